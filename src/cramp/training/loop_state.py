"""The training run's state and its checkpoints: :class:`TrainerState`, the base of
:class:`cramp.training.loop.Trainer`.

It holds what a checkpoint records (model, loss, optimizer, counters, the curriculum and the
imitation phase's position, every learner RNG), writes it (:meth:`TrainerState.save_checkpoint`),
reads it back on resume (``_load``, refusing a checkpoint written with different settings) and
warm-starts from another run's weights (``_warm_start``, ``pretrain.init_from``). Building the
run is :mod:`cramp.training.loop_setup`; the resume rule is in :mod:`cramp.training.loop`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Any

import torch
import yaml
from torchrl.envs import TransformedEnv

from cramp.models import CrampModules
from cramp.objectives import CrampLoss
from cramp.policy.loading import resolve_checkpoint
from cramp.policy.stored import stored_policy_config
from cramp.training import checkpoint as ckpt
from cramp.training.config import ConfigError, TrainConfig, to_plain_dict
from cramp.training.console import Console
from cramp.training.curriculum_feedback import CurriculumFeedback
from cramp.training.pretrain_resume import PretrainProgress
from cramp.training.rng import capture_rng_state

BEST_NAME = "best.pt"
"""The best held-out weights of a run, beside its step checkpoints (``checkpoint.keep_best``)."""

# The Trainer's records keep the loop's logger name, whichever of its modules writes them.
log = logging.getLogger(f"{__package__}.loop")


def _comparable(tree: dict) -> dict:
    # Keys a resumed run may change freely (how long, how often, where logs go).
    # pretrain: a finished phase is never repeated, and one resumed mid-way checks its own
    # settings (PretrainProgress.setting_changes), so its budget may grow.
    skip = {"resume", "total_frames", "max_minutes", "logger", "checkpoint", "eval", "pretrain"}
    return {k: v for k, v in tree.items() if k not in skip}


class TrainerState:
    """What one training run holds and checkpoints: its config, counters, modules, optimizer,
    curriculum and imitation-phase position (the state of :class:`~cramp.training.loop.Trainer`).
    """

    # Built by TrainerSetup._setup (cramp.training.loop_setup) before anything else runs.
    modules: CrampModules
    loss: CrampLoss
    params: list[torch.nn.Parameter]
    optimizer: torch.optim.Optimizer
    # The held-out evaluation env (None when eval.every_iterations is 0), built with the run.
    eval_env: TransformedEnv | None

    def __init__(self, cfg: TrainConfig, run_dir: Path) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / cfg.checkpoint.dir
        self.config_yaml = yaml.safe_dump(to_plain_dict(cfg), sort_keys=True)
        self.iteration = 0
        self.frames = 0
        self.agent_steps = 0
        self.wall_s = 0.0
        self.last_checkpoint: Path | None = None
        # Where the imitation phase stands (saved in every checkpoint once it started), so a
        # resumed run continues it rather than skipping to RL.
        self.pretrain_progress: PretrainProgress | None = None
        # Curriculum (Paper III-G), when the ``curriculum`` group is set; built in _setup.
        self.curriculum: CurriculumFeedback | None = None
        # Bars and headline lines (cramp.training.console): logger.console_every, CRAMP_QUIET.
        self.console = Console(cfg.logger.console_every)
        # The best held-out evaluation so far (its weights are ``best.pt`` with
        # checkpoint.keep_best) and how many RL evaluations in a row did not beat it
        # (eval.patience). Both travel in every checkpoint, so a resumed run compares against
        # the same best; ``held_out_key`` says which held-out set a record belongs to.
        self.best: dict[str, Any] | None = None
        self.evals_since_best = 0
        self.held_out_key = _held_out_key(cfg)

    # -- warm start and resume ------------------------------------------------------------------
    def _warm_start(self, source: str) -> None:
        """``pretrain.init_from``: the model weights of another run (a checkpoint file or run
        dir; an exported half-precision file too, ``load_state_dict`` casts) before the first
        update. Weights only: the optimizer, counters and RNG streams start fresh. A checkpoint
        of a differently shaped model is refused, naming the differing ``model`` fields; the one
        difference allowed is more observation channels here (the cost-to-go channels of
        ``env.heuristic_channels``): the first convolution's weights for the new channels start
        at zero, so the warm-started network computes exactly what the stored one did and
        learns to use the new inputs from there."""
        path = resolve_checkpoint(source)
        payload = ckpt.load(path)
        stored_cfg = stored_policy_config(payload["config_yaml"], str(path)).model
        stored = dataclasses.asdict(stored_cfg)
        now = dataclasses.asdict(self.cfg.model)
        differing = sorted(k for k in now if stored.get(k) != now.get(k))
        grows = differing == ["observation_channels"] and (
            stored["observation_channels"] < now["observation_channels"]
        )
        if differing and not grows:
            raise ConfigError([
                f"pretrain.init_from: {path} holds a model with model.{k}={stored.get(k)!r}, "
                f"this run has model.{k}={now.get(k)!r}"
                for k in differing
            ])
        weights = payload["model"]
        if grows:
            weights = _widened_inputs(weights, self.modules.network.state_dict())
        self.modules.network.load_state_dict(weights)
        counters = payload.get("counters") or payload.get("provenance") or {}
        frames = counters.get("frames")
        log.info("pretrain.init_from: loaded model weights from %s%s", path,
                 f" ({frames} frames)" if frames is not None else "")

    def _load(self, loaded: ckpt.LoadedCheckpoint) -> None:
        payload = loaded.payload
        stored = yaml.safe_load(payload["config_yaml"])
        now = yaml.safe_load(self.config_yaml)
        if _comparable(stored) != _comparable(now):
            diff = sorted(
                k for k in set(_comparable(stored)) | set(_comparable(now))
                if stored.get(k) != now.get(k)
            )
            raise ConfigError(
                [f"resume: {loaded.path} was written with different {k!r} settings" for k in diff]
            )
        self.loss.load_state_dict(payload["loss"])
        self.optimizer.load_state_dict(payload["optimizer"])
        counters = payload["counters"]
        self.iteration = int(counters["iteration"])
        self.frames = int(counters["frames"])
        self.agent_steps = int(counters["agent_steps"])
        self.wall_s = float(counters["wall_s"])
        self._restore_best(counters)
        if self.curriculum is not None:
            # Level, counters and boost buffer continue where the checkpoint left them.
            self.curriculum.load_checkpoint_entry(payload["curriculum"])
        if payload.get("pretrain") is not None:
            try:
                self.pretrain_progress = PretrainProgress.from_payload(
                    payload["pretrain"], str(loaded.path))
            except (TypeError, ValueError) as err:
                raise ConfigError([f"resume: {err}"]) from None
            progress = self.pretrain_progress
            if not progress.finished:
                problems = progress.setting_changes(_plain_pretrain(self.cfg))
                if problems:
                    raise ConfigError(problems)
        log.info("resumed from %s (iteration %d, frames %d)", loaded.path, self.iteration,
                 self.frames)

    # -- checkpoints ----------------------------------------------------------------------------
    def _counters(self, reason: str) -> dict[str, Any]:
        return {"iteration": self.iteration, "frames": self.frames,
                "agent_steps": self.agent_steps, "wall_s": self.wall_s, "reason": reason}

    def save_checkpoint(self, reason: str) -> Path:
        payload = {
            "config_yaml": self.config_yaml,
            "model": self.modules.network.state_dict(),
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "counters": {
                **self._counters(reason),
                "best": self.best,
                "evals_since_best": self.evals_since_best,
            },
            "rng": capture_rng_state(),
        }
        if self.curriculum is not None:
            payload["curriculum"] = self.curriculum.checkpoint_entry()
        if self.pretrain_progress is not None:
            payload["pretrain"] = self.pretrain_progress.to_payload()
        self.last_checkpoint = ckpt.save(
            self.ckpt_dir, payload, frames=self.frames, keep_last=self.cfg.checkpoint.keep_last
        )
        return self.last_checkpoint

    # -- the best held-out weights --------------------------------------------------------------
    @property
    def best_path(self) -> Path:
        """``<checkpoint dir>/best.pt`` (written only with ``checkpoint.keep_best``)."""
        return self.ckpt_dir / BEST_NAME

    def note_evaluation(self, row: dict[str, float], phase: str) -> bool:
        """Compare a held-out evaluation (``eval/*`` keys) with the best so far; on a new best,
        record it and, with ``checkpoint.keep_best``, write the network's current weights (the
        ones that acted in the evaluation) to ``best.pt`` atomically. True on a new best."""
        record: dict[str, Any] = {
            "success_rate": float(row["eval/success_rate"]),
            "makespan_all": float(row["eval/makespan_all"]),
            "frames": float(self.frames),
            "iteration": float(self.iteration),
            "wall_s": float(self.wall_s),
            "held_out": self.held_out_key,
        }
        if self.best is not None and not _beats(record, self.best):
            return False
        self.best = record
        if self.cfg.checkpoint.keep_best:
            payload = {
                "config_yaml": self.config_yaml,
                "model": self.modules.network.state_dict(),
                "counters": self._counters(f"best ({phase})"),
                "best": record,
            }
            self.ckpt_dir.mkdir(parents=True, exist_ok=True)
            ckpt.atomic_torch_save(ckpt.sealed(payload), self.best_path)
            log.info("new best held-out evaluation (%s): success %.3f, makespan %.1f -> %s",
                     phase, record["success_rate"], record["makespan_all"], self.best_path)
        return True

    def _restore_best(self, counters: dict[str, Any]) -> None:
        """The bar and the patience count of a resumed run (see ``note_evaluation``)."""
        key = self.held_out_key
        self.best = _valid_record(counters.get("best"), key)
        try:
            self.evals_since_best = max(0, int(counters.get("evals_since_best", 0)))
        except (TypeError, ValueError):
            self.evals_since_best = 0
        if self.best is None:
            self.evals_since_best = 0
        on_disk = self._best_on_disk(key)
        if on_disk is not None and (self.best is None or _beats(on_disk, self.best)):
            # best.pt was written after the checkpoint resumed from (a crash in between):
            # its record is the bar, so a worse evaluation never replaces it, and the
            # evaluation that wrote it counts as a new best.
            self.best = on_disk
            self.evals_since_best = 0
        elif on_disk is None and self.cfg.checkpoint.keep_best:
            # best.pt is gone, unreadable or of another held-out set: its weights are not
            # there, so its record is no bar and the next evaluation writes best.pt again.
            self.best = None
            self.evals_since_best = 0

    def _retire_earlier_best(self) -> None:
        """A fresh run in a folder that holds another run's ``best.pt`` moves it to
        ``best.pt.earlier`` (``.earlier.<n>``) rather than comparing with it or writing over it."""
        if self.best_path.exists():
            moved = ckpt.set_aside(self.best_path, suffix=".earlier")
            log.warning("fresh run: the earlier run's %s moved to %s", self.best_path, moved)

    def _best_on_disk(self, key: str) -> dict[str, Any] | None:
        """The record of an existing ``best.pt`` made on the held-out set ``key``. Anything else
        there is moved aside, never overwritten, and None returned: an unreadable file to
        ``best.pt.unreadable``, a readable one without such a record (another held-out set, or
        a file that was not written as ``best.pt``) to ``best.pt.earlier``."""
        path = self.best_path
        if not path.exists():
            return None
        try:
            record = _valid_record(ckpt.load(path).get("best"), key)
        except ckpt.CheckpointError as err:
            moved = ckpt.set_aside(path)
            log.warning("unreadable %s (%s): moved to %s", path, err, moved)
            return None
        if record is None:
            moved = ckpt.set_aside(path, suffix=".earlier")
            log.warning("%s holds no best evaluation of this run's held-out set: moved to %s",
                        path, moved)
        return record


def _held_out_key(cfg: TrainConfig) -> str:
    """What makes two evaluations comparable: the held-out set's settings (``eval`` but its
    schedule) and the env rules it is played under."""
    tree = to_plain_dict(cfg)
    settings = {k: v for k, v in tree["eval"].items() if k not in ("every_iterations", "patience")}
    return json.dumps({"eval": settings, "env": tree["env"]}, sort_keys=True, default=str)


_RECORD_NUMBERS = ("success_rate", "makespan_all", "frames", "iteration", "wall_s")


def _valid_record(record: Any, key: str) -> dict[str, Any] | None:
    """A stored best-evaluation record of the held-out set ``key``, or None when it is absent,
    malformed (older checkpoints, other files) or of another held-out set."""
    if not isinstance(record, dict) or record.get("held_out") != key:
        return None
    try:
        numbers = {k: float(record[k]) for k in _RECORD_NUMBERS}
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in numbers.values()):
        return None
    return {**numbers, "held_out": key}


def _beats(new: dict[str, Any], old: dict[str, Any]) -> bool:
    """Higher held-out success wins; at equal success the shorter mean makespan (failures
    count at the cap); a tie keeps the earlier weights."""
    if new["success_rate"] != old["success_rate"]:
        return new["success_rate"] > old["success_rate"]
    return new["makespan_all"] < old["makespan_all"]


def _plain_pretrain(cfg: TrainConfig) -> dict[str, Any]:
    """``cfg.pretrain`` as the plain data a checkpoint's pretraining position records."""
    return json.loads(json.dumps(to_plain_dict(cfg)["pretrain"], default=str))


def _widened_inputs(stored: dict[str, Any], target: dict[str, Any]) -> dict[str, Any]:
    """``stored`` weights fitted to ``target``'s shapes where only the input channels of a
    convolution grew (dim 1): the new input channels get zero weights."""
    out = dict(stored)
    for name, want in target.items():
        have = stored.get(name)
        if have is None or tuple(have.shape) == tuple(want.shape):
            continue
        if have.dim() != 4 or have.shape[0] != want.shape[0] or have.shape[2:] != want.shape[2:] \
                or have.shape[1] > want.shape[1]:
            raise ConfigError([f"pretrain.init_from: weight {name!r} has shape "
                               f"{tuple(have.shape)}, this run needs {tuple(want.shape)}"])
        widened = torch.zeros(want.shape, dtype=have.dtype)
        widened[:, : have.shape[1]] = have
        out[name] = widened
    return out
