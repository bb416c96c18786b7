"""The held-out validation set: fixed, disjoint from the benchmarks, and scored per cell."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cramp.evaluation import validation as V
from cramp.evaluation.protocol import build_suite
from cramp.instances import random_instance
from cramp.policy import Execution


def test_the_set_is_fixed_and_drawn_in_the_documented_order():
    sets = V.validation_sets()
    assert [(s.num_agents, s.density) for s in sets] == [
        (a, d) for a in (8, 16, 32) for d in (0.1, 0.2, 0.3)] + [(64, 0.0), (64, 0.1), (64, 0.2)]
    rng = np.random.default_rng(20261217)
    first = [random_instance(20, 0.1, 8, rng) for _ in range(16)]
    for got, want in zip(sets[0].instances, first, strict=True):
        assert np.array_equal(got.grid, want.grid) and np.array_equal(got.starts, want.starts)
    again = V.validation_sets()
    assert all(np.array_equal(a.goals, b.goals)
               for x, y in zip(sets, again, strict=True)
               for a, b in zip(x.instances, y.instances, strict=True))


def test_the_set_shares_no_map_with_the_table1_benchmark():
    # Every density-0 map is the same empty grid, so those cells are compared as instances
    # (map, starts and goals); the others by map alone.
    sets = V.validation_sets()
    grids = {i.grid.tobytes() for s in sets if s.density > 0 for i in s.instances}
    instances = {(i.grid.tobytes(), i.starts.tobytes(), i.goals.tobytes())
                 for s in sets for i in s.instances}
    assert any(s.density == 0 for s in sets)
    for bench in build_suite("table1"):
        for i in bench.instances:
            assert (i.grid.tobytes(), i.starts.tobytes(), i.goals.tobytes()) not in instances
            if bench.density > 0:
                assert i.grid.tobytes() not in grids


def test_a_checkpoint_is_scored_per_cell(capsys):
    sets = [dataclasses.replace(s, instances=s.instances[:1], ids=s.ids[:1])
            for s in V.validation_sets()[:2]]
    row = V.validate_checkpoint(None, Execution(decode="greedy"), sets)
    assert row.checkpoint == "shipped" and len(row.successes) == 2
    assert all(s in (0, 1) for s in row.successes) and row.per_cell == 1
    assert row.line().startswith("shipped")


def test_bad_arguments_are_refused_at_once_before_any_instance(tmp_path, capsys, monkeypatch):
    played = []
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    (tmp_path / "empty_run").mkdir()
    assert V.main(["shipped", str(tmp_path / "missing.pt"), str(corrupt),
                   str(tmp_path / "empty_run"), "--threads", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and all(line.startswith("error: ") for line in err), err
    assert err[0] == "error: --threads must be >= 1, got 0"
    assert f"{tmp_path / 'missing.pt'}: no such checkpoint file" in err[1]
    assert str(corrupt) in err[2] and "no valid checkpoint" in err[3]
    assert played == []
    with pytest.raises(SystemExit) as stop:
        V.main(["shipped", "--execution", "nope"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "invalid choice: 'nope'" in err[0], err


def test_guidance_is_checked_before_any_instance(tiny_policy_checkpoint, capsys, monkeypatch):
    played = []
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a))
    assert V.main(["shipped", "--guidance", "-1"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["error: argument 'guidance' must be a finite number >= 0, got -1.0"], err
    # The tiny checkpoint has the paper's four channels: no cost-to-go to guide with.
    assert V.main([str(tiny_policy_checkpoint), "--guidance", "2"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "needs the cost-to-go channels" in err[0], err
    assert played == []
    # Masks and guidances multiply the rows: one per (execution, mask, guidance).
    row = V.ValidationRow("shipped", "x", (1,), 1, 0.0)
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a) or row)
    assert V.main(["shipped", "--mask", "walls", "--mask", "valid", "--guidance", "0",
                   "--guidance", "3"]) == 0
    assert [(e.mask, e.guidance) for _, e, _ in played] == [
        ("walls", 0.0), ("walls", 3.0), ("valid", 0.0), ("valid", 3.0)]


def test_large_map_cells_follow_the_twelve_unchanged():
    small = V.validation_sets(per_cell=2)
    large = V.validation_sets(per_cell=2, large_maps=True)
    assert len(large) == len(small) + 3
    for a, b in zip(small, large, strict=False):
        assert a.name == b.name and all(
            np.array_equal(x.grid, y.grid) and np.array_equal(x.goals, y.goals)
            for x, y in zip(a.instances, b.instances, strict=True))
    assert [(s.size, s.num_agents, s.density, s.max_steps) for s in large[-3:]] == [
        (40, 32, 0.3, 256), (40, 64, 0.3, 256), (80, 64, 0.3, 384)]
    assert all(i.grid.shape == (s.size, s.size) for s in large[-3:] for i in s.instances)


def test_temperatures_multiply_the_sampled_rows_only(monkeypatch, capsys):
    played = []
    row = V.ValidationRow("shipped", "x", (1,), 1, 0.0)
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a) or row)
    assert V.main(["shipped", "--execution", "greedy", "--execution", "sample",
                   "--temperature", "0.5", "--temperature", "2"]) == 0
    assert [(e.decode, e.temperature) for _, e, _ in played] == [
        ("greedy", 1.0), ("sample", 0.5), ("sample", 2.0)]
    assert V.main(["shipped", "--temperature", "0"]) == 2
    assert "temperature" in capsys.readouterr().err


def test_further_draws_are_independent_of_the_standard_set(monkeypatch, capsys):
    assert V.draw_seed(0) == V.VALIDATION_SEED
    standard = V.validation_sets(V.draw_seed(0), per_cell=2)
    second = V.validation_sets(V.draw_seed(1), per_cell=3)
    assert [s.name for s in second] == [s.name for s in standard]
    assert all(len(s.instances) == 3 for s in second)
    grids = {i.grid.tobytes() for s in standard if s.density > 0 for i in s.instances}
    assert not any(i.grid.tobytes() in grids for s in second if s.density > 0
                   for i in s.instances)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="draw"):
            V.draw_seed(bad)
    played = []
    row = V.ValidationRow("shipped", "x", (1,), 1, 0.0)
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a) or row)
    assert V.main(["shipped", "--draw", "2", "--per-cell", "1"]) == 0
    sets = played[0][2]
    assert all(len(s.instances) == 1 for s in sets)
    want = V.validation_sets(V.draw_seed(2), per_cell=1)
    assert np.array_equal(sets[0].instances[0].goals, want[0].instances[0].goals)
    assert "draw 2" in capsys.readouterr().out
    assert V.main(["shipped", "--draw", "-1", "--per-cell", "0"]) == 2
    err = capsys.readouterr().err
    assert "--draw" in err and "--per-cell" in err


def test_shields_multiply_the_shielded_rows_only(monkeypatch):
    played = []
    row = V.ValidationRow("shipped", "x", (1,), 1, 0.0)
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: played.append(a) or row)
    assert V.main(["shipped", "--execution", "sample", "--execution", "shield",
                   "--shield", "pibt", "--shield", "pibt_swap"]) == 0
    assert [e.shield for _, e, _ in played] == ["none", "pibt", "pibt_swap"]
    assert V.main(["shipped", "--shield", "pibt_swap"]) == 2


def test_other_argument_errors_do_not_hide_a_checkpoint_without_channels(
        tiny_policy_checkpoint, capsys, monkeypatch):
    monkeypatch.setattr(V, "validate_checkpoint", lambda *a, **k: pytest.fail("played"))
    assert V.main([str(tiny_policy_checkpoint), "--guidance", "2", "--draw", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--draw" in err and "cost-to-go" in err
