"""The paper's tables parsed into the markdown layouts, and the suites' protocol."""

from __future__ import annotations

import numpy as np
import pytest

from cramp.evaluation import tables
from cramp.evaluation.protocol import build_suite, primal_step_cap


def _row(markdown: str, agents: int, name: str) -> list[str]:
    block = markdown.split(f"**{agents} agents**")[1]
    line = next(line for line in block.splitlines() if line.startswith(f"| {name} |"))
    return [cell.strip() for cell in line.strip("|").split("|")][1:]


def test_paper_table1_csv_parses():
    paper = tables.load_paper_table1()
    assert paper[("CRAMP", 8, 0.3, "success_rate")] == 64
    assert paper[("PICO", 64, 0.1, "collisions")] == pytest.approx(128.40)
    assert paper[("DHC", 64, 0.1, "makespan")] is None  # '-' in the paper


def test_table1_layout_marks_best_and_second_like_the_paper():
    summary = {"success_rate": 50.0, "successes": 1, "makespan_success": 20.0,
               "total_moves_success": 100.0, "collisions_total_success": 0.25}
    empty = {"success_rate": 0.0, "successes": 0}
    measured = {("policy", 8, 0.0): summary, ("lacam", 8, 0.0): summary,
                ("policy", 8, 0.1): empty}
    md = tables.table1_markdown(measured, ["policy", "lacam"])
    # 8 agents, success rate at density 0: 100 (PICO, CPL, CRAMP) best, PRIMAL's 93 second.
    assert _row(md, 8, "PRIMAL")[0] == "_93_"
    assert _row(md, 8, "CRAMP")[:4] == ["**100**", "**100**", "**95**", "_64_"]
    measured_row = _row(md, 8, "policy (measured, pure)")
    assert measured_row[0] == "50"
    assert measured_row[4] == "**20**"  # makespan 20 beats the paper's 25
    assert measured_row[12] == "**0.25**"
    assert measured_row[5] == "-"  # no successful episode at density 0.1
    # The centralised reference is printed but never ranked.
    assert _row(md, 8, "lacam (measured, centralised)")[4] == "20"
    # 64 agents, density 0.3: every method fails, nothing marked, '-' for the rest.
    cramp64 = _row(md, 64, "CRAMP")
    assert cramp64[3] == "0" and cramp64[7] == "-" and cramp64[15] == "-"
    assert cramp64[2] == "**2**"


def test_mark_best_ranks_distinct_values():
    assert tables.mark_best([3.0, 1.0, None, 1.0, 2.0], higher_is_better=False) == [
        "", "best", "", "best", "second"]


def test_ablation_layout_has_the_paper_values():
    md = tables.ablation_markdown({("greedy", 4): {"success_rate": 10.0, "successes": 1,
                                                  "makespan_success": 50.0}}, ["greedy"])
    line = next(x for x in md.splitlines() if x.startswith("| 4 |"))
    assert line == "| 4 | 75 | 99.78 | 79 | 96.54 | 85 | 67.34 | 10 | 50.00 |"


def test_pogema_layout_uses_the_measured_maps():
    published = tables.load_pogema_published()
    name = "validation-random-seed-000"
    row = {"map": name, "CSR": 1.0, "ISR": 1.0, "SoC": 90.0, "makespan": 23.0}
    md = tables.pogema_markdown({("greedy", 8): [row]}, ["greedy"], published)
    lacam = next(x for x in md.splitlines() if x.startswith("| LaCAM"))
    assert lacam == "| LaCAM (published) | 1.000 | 1.000 | 82.0 | 22.0 |"
    assert "| greedy (measured, baseline) | 1.000 | 1.000 | 90.0 | 23.0 |" in md


def test_suite_protocols():
    table1 = build_suite("table1", limit=2)
    assert len(table1) == 16
    assert {(s.max_steps, s.collision_system) for s in table1} == {(256, "priority")}
    assert {s.num_agents for s in table1} == {8, 16, 32, 64}
    assert all(len(s.instances) == 2 for s in table1)
    large = build_suite("large", limit=1)
    assert {(s.size, s.max_steps) for s in large} == {(40, 256), (80, 384)}
    assert {s.max_steps for s in build_suite("ablation", limit=1)} == {1024}
    pogema = build_suite("pogema_random", limit=3, options={"agents": [8, 64]})
    assert [(s.num_agents, s.max_steps, s.collision_system) for s in pogema] == [
        (8, 128, "soft"), (64, 128, "soft")]
    assert pogema[0].ids[0].startswith("validation-random-seed-")
    assert primal_step_cap(20) == 256 and primal_step_cap(160) == 512
    with pytest.raises(ValueError, match="unknown suite"):
        build_suite("table3")
    with pytest.raises(ValueError, match="movingai.folder"):
        build_suite("movingai")


def test_random_suite_is_seeded_and_movingai_reads_a_folder(tmp_path):
    options = {"size": 8, "densities": [0.1], "agents": [3], "count": 2, "seed": 5}
    first = build_suite("random", options=options)
    again = build_suite("random", options=options)
    assert first[0].instances == again[0].instances
    first[0].instances[0].to_movingai(tmp_path / "a.map", tmp_path / "a.scen")
    (movingai,) = build_suite("movingai", options={"folder": tmp_path, "agents": [2]})
    assert movingai.ids == ["a.scen"] and movingai.num_agents == 2
    assert np.array_equal(movingai.instances[0].grid, first[0].instances[0].grid)
