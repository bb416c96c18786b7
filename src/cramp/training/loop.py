"""The training loop: collect -> advantages -> minibatch updates -> log -> eval -> checkpoint.

Paper III-B (A2C/A3C with auxiliary heads), III-C (demonstrations). One iteration consumes one
collector batch of ``num_workers x envs_per_worker x steps_per_batch`` env-steps.

Stopping: ``total_frames``, ``max_minutes``, SIGINT or SIGTERM end the run at the next
iteration boundary with a final checkpoint and exit status 0 (a second SIGINT aborts at once).
A collector worker that dies raises :class:`CollectorWorkerError` and leaves the checkpoints as
they were.

Resume rule (episode boundary): a checkpoint holds the model, optimizer, counters and every
learner RNG, not the envs' in-flight episodes. A resumed run starts fresh episodes whose
instance streams are seeded from ``(seed, iterations done)``. With ``collector.kind=single``
and ``collector.reset_each_batch=true`` every batch starts fresh episodes from
``(seed, iteration)`` anyway, so the resumed run reproduces the uninterrupted one bit for bit.

The :class:`Trainer` is one class built from one module per concern, re-exported here:

1. :mod:`cramp.training.loop_state`: :class:`~cramp.training.loop_state.TrainerState`, what a
   checkpoint holds, writing it, resuming from it and warm-starting (``pretrain.init_from``).
2. :mod:`cramp.training.loop_setup`: :class:`~cramp.training.loop_setup.TrainerSetup`, the
   model, loss, optimizer, evaluation env, collector and metrics writer built from the config.
3. :mod:`cramp.training.loop_update`: :class:`~cramp.training.loop_update.TrainerUpdate`, one
   learner update of a collected batch, and the learning-rate schedule (:func:`learning_rate`).
4. This module: the run itself (:meth:`Trainer.run`: pretraining, then the RL iterations with
   their logging, evaluation, checkpoints and stop conditions, :class:`StopFlag`).
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import time
import warnings
from pathlib import Path
from types import FrameType
from typing import Any

import torch

from cramp.policy.rollout import greedy_episodes
from cramp.training.collectors import CollectorWorkerError, derive_seed, next_batch
from cramp.training.config import TrainConfig
from cramp.training.loop_setup import TrainerSetup, held_out_instances
from cramp.training.loop_setup import _csv_columns as _csv_columns
from cramp.training.loop_setup import _loss_term_names as _loss_term_names
from cramp.training.loop_state import TrainerState
from cramp.training.loop_state import _comparable as _comparable
from cramp.training.loop_state import _plain_pretrain as _plain_pretrain
from cramp.training.loop_state import _widened_inputs as _widened_inputs
from cramp.training.loop_update import TrainerUpdate, learning_rate, starts_pretrained
from cramp.training.metrics import MetricsWriter, batch_metrics, console_numbers, console_text
from cramp.training.preemption import hand_over, requeue_signal
from cramp.training.pretrain import run_pretraining
from cramp.training.pretrain_resume import PretrainProgress
from cramp.training.provenance import collection_metrics

__all__ = [
    "EXIT_OK",
    "StopFlag",
    "Trainer",
    "TrainerSetup",
    "TrainerState",
    "TrainerUpdate",
    "held_out_instances",
    "learning_rate",
    "run_training",
    "starts_pretrained",
]

log = logging.getLogger(__name__)

EXIT_OK = 0


class StopFlag:
    """SIGINT/SIGTERM set a flag the loop checks at iteration boundaries; a second SIGINT
    raises ``KeyboardInterrupt`` (forced exit). Handlers are restored by :meth:`restore`."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._previous: dict[int, Any] = {}

    def install(self) -> StopFlag:
        # Inside a submitit job its requeue signal also stops at the next boundary (with a
        # checkpoint); preemption.hand_over then passes it on to submitit (docs/sweeps.md).
        requeue = requeue_signal()
        for sig in (signal.SIGINT, signal.SIGTERM, *([requeue] if requeue else [])):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.reason is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.reason = signal.Signals(signum).name

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class Trainer(TrainerSetup, TrainerUpdate):
    """One training run in ``run_dir`` (checkpoints in ``run_dir/<checkpoint.dir>``)."""

    # -- evaluation ------------------------------------------------------------------------------
    def evaluate(self) -> dict[str, float]:
        """Greedy episodes on the held-out set; does not touch the training RNG streams."""
        with torch.random.fork_rng(devices=[]):
            results = greedy_episodes(self.eval_env, self.modules.greedy_policy,
                                      self.cfg.eval.max_steps)
        return {f"eval/{k}": v for k, v in results.summary().items()}

    def _held_out(self, phase: str) -> tuple[dict[str, float], bool]:
        """:meth:`evaluate`, then the best-so-far bookkeeping (``best.pt``,
        :meth:`~cramp.training.loop_state.TrainerState.note_evaluation`); True on a new best."""
        row = self.evaluate()
        return row, self.note_evaluation(row, phase)

    # -- offline pretraining -------------------------------------------------------------------
    def _pretrain(self, writer: MetricsWriter, stop: StopFlag, start: float,
                  start_wall: float, resume: PretrainProgress | None = None) -> None:
        """Imitation pretraining (:mod:`cramp.training.pretrain`) before the first RL batch,
        or the rest of it (``resume``). A checkpoint after the cloning pass and after every
        DAgger round records where the phase stands."""

        def checkpoint(progress: PretrainProgress) -> None:
            self.wall_s = start_wall + (time.monotonic() - start)
            if progress.finished:
                # Done: only the position is kept, not the phase's optimizer and averages.
                progress = dataclasses.replace(progress, state={})
            self.pretrain_progress = progress
            self.save_checkpoint("pretrain")

        def write_row(row: dict[str, float]) -> None:
            self.wall_s = start_wall + (time.monotonic() - start)
            row.update({"iteration": self.iteration, "frames": self.frames,
                        "agent_steps": self.agent_steps, "wall_s": self.wall_s})
            writer.write(row, int(row.get("pretrain/updates", 0)))

        def evaluate() -> dict[str, float]:
            self.wall_s = start_wall + (time.monotonic() - start)
            return self._held_out("imitation")[0]

        run_pretraining(self.cfg, self.modules, self.run_dir,
                        evaluate if self.eval_env is not None else None, write_row,
                        lambda: stop.reason is not None,
                        seed=derive_seed(self.cfg.seed, "pretrain"), resume=resume,
                        checkpoint=checkpoint, console=self.console)
        self.wall_s = start_wall + (time.monotonic() - start)

    # -- the run --------------------------------------------------------------------------------
    def run(self) -> int:
        cfg = self.cfg
        loaded_payload = self._setup()
        collector, writer = self._build_run(loaded_payload)
        stop = StopFlag().install()
        start = time.monotonic()
        start_wall = self.wall_s
        last_ckpt_time = time.monotonic()
        iterator = iter(collector)
        rl_bar = None
        shown: dict[str, float] = {}
        try:
            progress = self.pretrain_progress
            continuing = progress is not None and not progress.finished
            if cfg.pretrain.episodes > 0 and (loaded_payload is None or continuing):
                self._pretrain(writer, stop, start, start_wall,
                               resume=progress if continuing else None)
                if stop.reason is not None or cfg.pretrain.only:
                    reason = stop.reason or "pretrain_only"
                    self.save_checkpoint(reason)
                    log.info("stopping (%s); checkpoint %s", reason, self.last_checkpoint)
                    return EXIT_OK
            rl_bar = self.console.bar("RL", total=cfg.total_frames or None, unit="frame",
                                      initial=min(self.frames, cfg.total_frames or self.frames))
            while True:
                if cfg.collector.kind == "single" and cfg.collector.reset_each_batch:
                    collector.env.set_seed(derive_seed(cfg.seed, "batch", self.iteration))
                t0 = time.monotonic()
                try:
                    batch = next_batch(iterator, cfg.collector.kind)
                except CollectorWorkerError:
                    if stop.reason is None:
                        raise
                    # SIGTERM sent to the whole process group (timeout, Slurm, a shell's kill
                    # of the job) also stops the workers: the batch in flight is lost, the last
                    # update is complete, so this is still a clean stop.
                    self.save_checkpoint(stop.reason)
                    log.info("stopping (%s); checkpoint %s", stop.reason,
                             self.last_checkpoint)
                    break
                t1 = time.monotonic()
                row = self.update(batch)
                t2 = time.monotonic()
                self.iteration += 1
                frames = int(batch.numel())
                self.frames += frames
                self.agent_steps += frames * cfg.env.num_agents
                self.wall_s = start_wall + (t2 - start)
                row.update(batch_metrics(batch))
                if self.curriculum is not None:
                    row.update(self.curriculum.after_batch(batch, round=self.iteration))
                # Worker ids and policy staleness (docs/scaling.md).
                row.update(collection_metrics(batch))
                row.update({
                    "iteration": self.iteration,
                    "frames": self.frames,
                    "agent_steps": self.agent_steps,
                    "wall_s": self.wall_s,
                    "time/collect_s": t1 - t0,
                    "time/update_s": t2 - t1,
                    "time/agent_steps_per_s": frames * cfg.env.num_agents / max(t2 - t0, 1e-9),
                })
                if self.eval_env is not None and self.iteration % cfg.eval.every_iterations == 0:
                    results, improved = self._held_out("rl")
                    row.update(results)
                    # eval.patience counts RL evaluations only: the bar may be imitation's.
                    self.evals_since_best = 0 if improved else self.evals_since_best + 1
                writer.write(row, self.frames)
                shown.update(console_numbers(row))
                rl_bar.describe(f"RL it {self.iteration}")
                rl_bar.advance(frames, **shown)
                self.console.iteration_line(log, self.iteration, "%s", console_text(row))
                done_reason = self._stop_reason(stop, start)
                due = (
                    self.iteration % cfg.checkpoint.every_iterations == 0
                    or time.monotonic() - last_ckpt_time >= cfg.checkpoint.every_seconds
                )
                if done_reason is not None or due:
                    self.save_checkpoint(done_reason or "periodic")
                    last_ckpt_time = time.monotonic()
                if done_reason is not None:
                    log.info("stopping (%s); checkpoint %s", done_reason, self.last_checkpoint)
                    break
        finally:
            if rl_bar is not None:
                rl_bar.close()
            stop.restore()
            writer.close()
            try:
                collector.shutdown()
            except (RuntimeError, ValueError, OSError) as err:
                # After a worker died TorchRL has already torn the others down.
                warnings.warn(f"collector shutdown: {err}", RuntimeWarning, stacklevel=2)
        hand_over(stop.reason)  # submitit requeues the job now that the checkpoint is written
        return EXIT_OK

    def _stop_reason(self, stop: StopFlag, start: float) -> str | None:
        cfg = self.cfg
        if stop.reason is not None:
            return stop.reason
        if cfg.total_frames and self.frames >= cfg.total_frames:
            return "total_frames"
        if cfg.max_minutes and (time.monotonic() - start) >= cfg.max_minutes * 60:
            return "max_minutes"
        if cfg.eval.patience and self.evals_since_best >= cfg.eval.patience:
            log.info("no new best held-out evaluation in %d RL evaluations (eval.patience); "
                     "best weights: %s", self.evals_since_best, self.best_path)
            return "eval_patience"
        return None


def run_training(cfg: TrainConfig, run_dir: Path) -> int:
    """Train ``cfg`` in ``run_dir``; returns the process exit status."""
    return Trainer(dataclasses.replace(cfg), run_dir).run()
