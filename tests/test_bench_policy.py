"""``python -m cramp.bench policy``: both acting modules on the same states (identical actions),
per-step costs, and repeated episodes with their spread."""

from __future__ import annotations

import json

from cramp.bench import __main__ as bench_main


def test_policy_bench_runs_and_reports(tmp_path, capsys) -> None:
    out = tmp_path / "policy.json"
    code = bench_main.main(["policy", "--agents", "4", "--steps", "4", "--size", "10",
                            "--episodes", "2", "--episode-agents", "4", "--max-steps", "6",
                            "--json", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    (step,) = report["steps"]
    assert step["agents"] == 4 and step["identical"] is True
    assert step["fast_cpu_ms"] > 0 and step["reference_cpu_ms"] > 0
    assert {(row["path"], row["threads"]) for row in report["episodes"]} == {
        ("fast", 1), ("reference", 1)}
    for row in report["episodes"]:
        assert len(row["walls_s"]) == 2 and row["spread"] >= 1.0
        assert 1 <= row["steps"] <= 6
    printed = capsys.readouterr().out
    assert "| 4 |" in printed and "max / min" in printed


def test_shield_bench_times_the_swap_shield_too(capsys) -> None:
    assert bench_main.main(["shield", "--agents", "4", "--steps", "4", "--size", "10",
                            "--swap"]) == 0
    printed = capsys.readouterr().out
    assert "swap shield step (ms)" in printed and printed.count("| 4 |") == 1
