"""Building a training run from its config: :class:`TrainerSetup`, a base of
:class:`cramp.training.loop.Trainer`.

``_setup`` seeds, builds the model, loss and optimizer (and the curriculum), then restores the
latest valid checkpoint (``resume=true``) or warm-starts (``pretrain.init_from``);
``_build_run`` builds what the iterations use: the held-out evaluation env
(:func:`held_out_instances`), the collector and the metrics writer (columns:
:func:`_csv_columns`), and restores the learner RNG streams last.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np
import torch
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector

from cramp.envs.config import REWARD_TERMS
from cramp.instances import random_instance
from cramp.models import build_policy
from cramp.training import checkpoint as ckpt
from cramp.training.collectors import build_collector
from cramp.training.config import EXPERT_PLANNERS, TrainConfig, flatten, to_plain_dict
from cramp.training.curriculum_feedback import CurriculumFeedback
from cramp.training.curriculum_feedback import csv_columns as curriculum_csv_columns
from cramp.training.demonstrations import with_expert_override
from cramp.training.environment import CurriculumEnvConfig, make_training_env
from cramp.training.loop_state import TrainerState
from cramp.training.metrics import MetricsWriter
from cramp.training.objective import LOGGED_TERMS, build_objective
from cramp.training.rng import restore_rng_state, seed_everything


def held_out_instances(cfg: TrainConfig) -> list:
    """The fixed evaluation set: ``eval.num_instances`` random instances from ``eval.seed``."""
    ev = cfg.eval
    rng = np.random.default_rng(ev.seed)
    size = ev.size if ev.size is not None else cfg.env.size
    density = ev.density if ev.density is not None else cfg.env.density
    agents = ev.num_agents if ev.num_agents is not None else cfg.env.num_agents
    return [random_instance(size, density, agents, rng) for _ in range(ev.num_instances)]


class TrainerSetup(TrainerState):
    """The model, loss, optimizer, envs, collector and writer of one run, built from its config
    (and its checkpoint when it resumes)."""

    # -- setup --------------------------------------------------------------------------------
    def _setup(self) -> dict[str, Any] | None:
        cfg = self.cfg
        if cfg.deterministic:
            torch.use_deterministic_algorithms(True)
            torch.set_num_threads(1)
        seed_everything(cfg.seed)
        self.modules = build_policy(cfg.model, cfg.env.num_agents)
        self.loss = build_objective(self.modules, cfg.loss)
        self.params = list(self.loss.parameters())
        optim_cls = torch.optim.NAdam if cfg.optim.name == "nadam" else torch.optim.Adam
        self.optimizer = optim_cls(
            self.params, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay
        )
        if cfg.curriculum is not None:
            self.curriculum = CurriculumFeedback.from_node(
                cfg.curriculum, cfg.env.num_agents, self.run_dir
            )
        loaded = ckpt.load_latest_valid(self.ckpt_dir) if cfg.resume else None
        if cfg.resume and loaded is None:
            warnings.warn(
                f"resume=true but no valid checkpoint in {self.ckpt_dir}; starting fresh",
                RuntimeWarning, stacklevel=2,
            )
        if loaded is not None:
            self._load(loaded)
        else:
            self._retire_earlier_best()
            if cfg.pretrain.init_from is not None:
                self._warm_start(cfg.pretrain.init_from)
        return loaded.payload if loaded is not None else None

    def _build_run(
        self, loaded_payload: dict[str, Any] | None
    ) -> tuple[Collector | MultiSyncCollector | MultiAsyncCollector, MetricsWriter]:
        """The evaluation env (``self.eval_env``), the collector and the metrics writer of the
        run after :meth:`_setup`; ``loaded_payload`` is what ``_setup`` returned."""
        cfg = self.cfg
        policy = self.modules.policy
        if cfg.expert.p_demo > 0:
            policy = with_expert_override(policy)
        self.eval_env = None
        if cfg.eval.every_iterations > 0:
            eval_env_cfg = dataclasses.replace(cfg.env, max_steps=cfg.eval.max_steps)
            self.eval_env = make_training_env(
                eval_env_cfg, cfg.model, cfg.eval.num_instances, seed=0,
                instances=held_out_instances(cfg),
            )
        collector_cfg = cfg
        if self.curriculum is not None:
            # Workers start from the current (possibly restored) state, then follow the file.
            spec = self.curriculum.env_spec(round=self.iteration)
            collector_cfg = dataclasses.replace(cfg, env=CurriculumEnvConfig.wrap(cfg.env, spec))
        collector = build_collector(collector_cfg, policy, epoch=self.iteration)
        writer = MetricsWriter(
            self.run_dir, cfg.logger.exp_name, cfg.logger.tensorboard, cfg.logger.csv,
            hparams=flatten(to_plain_dict(cfg)), csv_columns=_csv_columns() + (
                curriculum_csv_columns() if self.curriculum is not None else []
            ),
            append=loaded_payload is not None,
        )
        if loaded_payload is not None:
            # Last, so that building models/envs/collectors above did not consume the streams.
            restore_rng_state(loaded_payload["rng"])
        return collector, writer


def _csv_columns() -> list[str]:
    episode = ["return", "success_rate", "length", "makespan", "collisions_agent",
               "collisions_obstacle", "collisions_bounds", "collisions_total", "moves"]
    evaluation = ["success_rate", "makespan_all", "makespan_success", "collisions_agent",
                  "collisions_obstacle", "collisions_bounds", "collisions_total", "total_moves"]
    return [
        "loss/total", *_loss_term_names(),
        "optim/lr", "optim/grad_norm", "optim/critic_only",
        "time/collect_s", "time/update_s", "time/agent_steps_per_s", "episodes",
        *(f"episode/{k}" for k in episode),
        *(f"reward/{k}" for k in (*REWARD_TERMS, "total")),
        "demo/share", "demo/expert_failures_total",
        "pretrain/round", "pretrain/updates", "pretrain/seconds", "pretrain/loss_imitation",
        "pretrain/loss_valid", "pretrain/loss_blocking", "pretrain/loss_critic",
        "pretrain/accuracy",
        *(f"pretrain/labels_{k}" for k in (*EXPERT_PLANNERS, "on_goal", "missing")),
        "pretrain/relabelled_episodes",
        *(f"eval/{k}" for k in evaluation),
    ]


def _loss_term_names() -> list[str]:
    return list(LOGGED_TERMS)
