"""``checkpoint.keep_best`` and ``eval.patience``: the best held-out weights survive a later
phase that lowers held-out success, and RL can stop when it no longer improves.

The held-out evaluation is scripted (``Trainer.evaluate`` replaced) so every comparison is
known in advance; the rest of the run (imitation, RL, checkpoints, resume) is the real one.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from cramp.config_tree import config_dir
from cramp.policy import load_policy
from cramp.training import checkpoint as ckpt
from cramp.training.config import ConfigError, build_config
from cramp.training.export import export_policy
from cramp.training.loop import Trainer, run_training
from cramp.training.loop_state import _beats


def _cfg(*overrides: str):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        raw = compose(config_name="config", overrides=[
            "experiment=smoke", "logger.tensorboard=false", *overrides])
    return build_config(raw)


def _record(success: float, makespan: float) -> dict[str, float]:
    return {"success_rate": success, "makespan_all": makespan}


def test_higher_success_wins_then_shorter_makespan_then_the_earlier() -> None:
    assert _beats(_record(0.5, 30), _record(0.25, 10))
    assert not _beats(_record(0.25, 10), _record(0.5, 30))
    assert _beats(_record(0.5, 20), _record(0.5, 30))
    assert not _beats(_record(0.5, 30), _record(0.5, 20))
    assert not _beats(_record(0.5, 30), _record(0.5, 30))  # a tie keeps the earlier weights


class Script:
    """Scripted held-out results: ``imitation`` for evaluations before the first RL frame,
    then ``rl`` in order (the last one repeats). Keeps a copy of the weights each time."""

    def __init__(self, imitation: list[float], rl: list[float]) -> None:
        self.imitation, self.rl = list(imitation), list(rl)
        self.weights: list[tuple[float, int, dict[str, torch.Tensor]]] = []

    def install(self, monkeypatch: pytest.MonkeyPatch) -> None:
        script = self

        def evaluate(trainer: Trainer) -> dict[str, float]:
            queue = script.imitation if trainer.frames == 0 else script.rl
            success = queue.pop(0) if len(queue) > 1 else queue[0]
            state = {k: v.detach().clone() for k, v in trainer.modules.network.state_dict().items()}
            script.weights.append((success, trainer.frames, state))
            return {"eval/success_rate": success, "eval/makespan_all": 32.0 * (1 - success)}

        monkeypatch.setattr(Trainer, "evaluate", evaluate)


def _same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k].to(a[k].dtype)) for k in a)


def test_patience_stops_rl_and_best_pt_keeps_the_imitation_weights(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    script = Script(imitation=[0.25, 0.5], rl=[0.25])
    script.install(monkeypatch)
    cfg = _cfg("total_frames=640", "eval.patience=2")
    assert run_training(cfg, tmp_path) == 0
    latest = ckpt.load(tmp_path / "checkpoints" / "latest.pt")
    # Evaluations at iterations 2 and 4 do not beat imitation's 0.5: RL stops at iteration 4.
    assert latest["counters"]["reason"] == "eval_patience"
    assert latest["counters"]["frames"] == 4 * 64
    assert latest["counters"]["best"]["success_rate"] == 0.5
    assert latest["counters"]["evals_since_best"] == 2
    best = ckpt.load(tmp_path / "checkpoints" / "best.pt")
    assert best["best"]["success_rate"] == 0.5 and best["best"]["frames"] == 0
    assert best["counters"]["reason"] == "best (imitation)"
    kept = [w for s, f, w in script.weights if s == 0.5]
    assert len(kept) == 1 and _same_weights(best["model"], kept[0])
    # The last weights are not the best ones, and best.pt is a policy like any checkpoint.
    assert not _same_weights(latest["model"], kept[0])
    _, modules = load_policy(tmp_path / "checkpoints" / "best.pt", num_agents=4)
    assert _same_weights(modules.network.state_dict(), kept[0])
    out = export_policy(tmp_path / "checkpoints" / "best.pt", tmp_path / "best-export.pt")
    assert ckpt.load(out)["provenance"]["checkpoint_reason"] == "best (imitation)"


def test_resume_keeps_the_bar_and_a_later_best_replaces_best_pt(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    Script(imitation=[0.5], rl=[0.25]).install(monkeypatch)
    assert run_training(_cfg("total_frames=640", "eval.patience=1"), tmp_path) == 0
    first = ckpt.load(tmp_path / "checkpoints" / "best.pt")
    assert first["best"]["success_rate"] == 0.5

    # Resumed: 0.25 at the next evaluation is no new best (the bar is the stored 0.5) ...
    script = Script(imitation=[0.0], rl=[0.25, 0.75])
    script.install(monkeypatch)
    assert run_training(_cfg("total_frames=640", "eval.patience=3", "resume=true"),
                        tmp_path) == 0
    # ... then 0.75 is: best.pt now holds the RL weights of that evaluation.
    best = ckpt.load(tmp_path / "checkpoints" / "best.pt")
    assert best["best"]["success_rate"] == 0.75 and best["best"]["frames"] > 0
    assert best["counters"]["reason"] == "best (rl)"
    kept = [w for s, f, w in script.weights if s == 0.75]
    assert _same_weights(best["model"], kept[0])
    latest = ckpt.load(tmp_path / "checkpoints" / "latest.pt")
    assert latest["counters"]["reason"] == "total_frames"
    assert latest["counters"]["best"]["success_rate"] == 0.75


def test_a_best_pt_newer_than_the_checkpoint_is_the_bar_and_a_damaged_one_is_moved_aside(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    Script(imitation=[0.5], rl=[0.25]).install(monkeypatch)
    assert run_training(_cfg("total_frames=640", "eval.patience=1"), tmp_path) == 0
    best_path = tmp_path / "checkpoints" / "best.pt"
    # As if the run had died after writing a better best.pt but before its next checkpoint.
    stored = ckpt.load(best_path)
    stored["best"]["success_rate"] = 0.9
    ckpt.atomic_torch_save(ckpt.sealed(stored), best_path)
    before = best_path.read_bytes()
    Script(imitation=[0.0], rl=[0.75]).install(monkeypatch)
    assert run_training(_cfg("total_frames=512", "eval.patience=0", "resume=true"),
                        tmp_path) == 0
    assert best_path.read_bytes() == before  # 0.75 does not beat the 0.9 on disk

    # A damaged best.pt is moved aside; its weights are gone, so its record is no bar and the
    # next evaluation writes best.pt again.
    garbage = b"not a checkpoint" * 8
    best_path.write_bytes(garbage)
    Script(imitation=[0.0], rl=[0.3]).install(monkeypatch)
    assert run_training(_cfg("total_frames=640", "resume=true"), tmp_path) == 0
    assert (tmp_path / "checkpoints" / "best.pt.unreadable").read_bytes() == garbage
    assert ckpt.load(best_path)["best"]["success_rate"] == 0.3


def test_a_fresh_run_moves_an_earlier_runs_best_aside_and_keep_best_false_writes_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    earlier = folder / "best.pt"
    earlier.write_bytes(b"the earlier run's best")
    Script(imitation=[0.5], rl=[0.25]).install(monkeypatch)
    assert run_training(_cfg("total_frames=256", "checkpoint.keep_best=false"), tmp_path) == 0
    assert (folder / "best.pt.earlier").read_bytes() == b"the earlier run's best"
    assert not earlier.exists()
    # Without best.pt the bar is still kept, so patience works the same.
    latest = ckpt.load(folder / "latest.pt")
    assert latest["counters"]["best"]["success_rate"] == 0.5


def test_bad_values_are_named() -> None:
    with pytest.raises(ConfigError) as err:
        _cfg("eval.patience=-1", "checkpoint.keep_best=3")
    text = str(err.value)
    assert "eval.patience" in text and "checkpoint.keep_best" in text
    with pytest.raises(ConfigError, match="patience needs evaluations"):
        _cfg("eval.patience=2", "eval.every_iterations=0")


def test_a_foreign_best_pt_or_another_held_out_set_is_moved_aside_not_overwritten(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    Script(imitation=[0.5], rl=[0.25]).install(monkeypatch)
    assert run_training(_cfg("total_frames=640", "eval.patience=1"), tmp_path) == 0
    folder = tmp_path / "checkpoints"
    # A readable checkpoint without a best record (e.g. a step file copied there by hand).
    step = ckpt.step_checkpoints(folder)[0][1]
    (folder / "best.pt").write_bytes(step.read_bytes())
    copied = (folder / "best.pt").read_bytes()
    Script(imitation=[0.0], rl=[0.125]).install(monkeypatch)
    assert run_training(_cfg("total_frames=320", "resume=true"), tmp_path) == 0
    assert (folder / "best.pt.earlier").read_bytes() == copied
    # The bar went with it: 0.125 is the new best, with patience counted from there.
    assert ckpt.load(folder / "best.pt")["best"]["success_rate"] == 0.125
    latest = ckpt.load(folder / "latest.pt")
    assert latest["counters"]["evals_since_best"] == 0

    # Resumed on another held-out set: the old bar and best.pt no longer compare.
    previous = (folder / "best.pt").read_bytes()
    Script(imitation=[0.0], rl=[0.0625]).install(monkeypatch)
    assert run_training(_cfg("total_frames=448", "resume=true", "eval.num_instances=3"),
                        tmp_path) == 0
    assert (folder / "best.pt.earlier.1").read_bytes() == previous
    assert ckpt.load(folder / "best.pt")["best"]["success_rate"] == 0.0625
