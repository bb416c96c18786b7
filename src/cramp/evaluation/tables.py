"""Tables of evaluation results: the paper's Table I layout beside measured rows, the ablation
(Table II) layout, a generic per-set table, and the POGEMA comparison (Paper IV-C, IV-D).

Measured cells use the success-only means (`aggregate`'s ``*_success``): the paper's Table I
prints '-' for makespan, moves and collisions where the success rate is 0, which only a mean
over successful episodes leaves undefined (docs/evaluation.md, "Aggregation").
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Collection, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from cramp.evaluation.config import BASELINE_POLICIES, CENTRALISED_PLANNERS, STEPWISE_PLANNERS
from cramp.instances import benchmark_dir

__all__ = [
    "PAPER_METHODS",
    "REFERENCE_PLANNERS",
    "TABLE1_AGENTS",
    "TABLE1_DENSITIES",
    "TABLE1_METRICS",
    "UNRANKED_PLANNERS",
    "ROW_KINDS",
    "ablation_markdown",
    "load_paper_table1",
    "load_paper_table2",
    "load_pogema_published",
    "mark_best",
    "row_kind",
    "pogema_markdown",
    "pogema_row",
    "sets_markdown",
    "table1_markdown",
    "write_csv",
]

PAPER_METHODS = ("PRIMAL", "DHC", "PICO", "CPL", "CRAMP")
TABLE1_AGENTS = (8, 16, 32, 64)
TABLE1_DENSITIES = (0.0, 0.1, 0.2, 0.3)
# (column group title, metric name in paper-table1.csv and in `aggregate`, higher is better,
# decimals printed)
TABLE1_METRICS = (
    ("Success rate", "success_rate", True, 0),
    ("Makespan", "makespan", False, 0),
    ("Total moves", "total_moves", False, 0),
    ("Collision count", "collisions", False, 2),
)
REFERENCE_PLANNERS = CENTRALISED_PLANNERS
"""Centralised planners: shown beside the learned methods for scale, never marked best."""
NO_LEARNING_PLANNERS = STEPWISE_PLANNERS
"""Step-by-step planners with no learning (PIBT on BFS preferences): the baseline a learned
policy must beat, printed for comparison, never marked best."""
BASELINE_PLANNERS = BASELINE_POLICIES
UNRANKED_PLANNERS = (*REFERENCE_PLANNERS, *NO_LEARNING_PLANNERS, *BASELINE_PLANNERS)
"""Measured rows printed but not ranked: the centralised references, the no-learning planners
and the sanity baselines."""
ROW_KINDS = ("pure", "shielded", "guided", "no learning", "centralised", "baseline")
"""What a measured row is: ``pure`` a learned policy acting alone (the paper's methods are all
pure); ``shielded`` a learned policy whose action ranking went through the CS-PIBT shield;
``guided`` a learned policy whose ranking was guided by the cost-to-go (``guidance`` > 0),
through the shield or not;
``no learning`` PIBT alone; ``centralised`` LaCAM / ODrM* plans; ``baseline`` the sanity
policies. Only ``pure`` rows are ranked against the paper's rows."""

Cell = float | None  # None: '-' (undefined at 0 % success)


def _number(text: str, where: str) -> Cell:
    text = text.strip()
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{where}: expected a number or an empty cell, got {text!r}") from None


def load_paper_table1(
    path: str | os.PathLike[str] | None = None,
) -> dict[tuple[str, int, float, str], Cell]:
    """``paper-table1.csv`` as ``{(method, agents, density, metric): value}`` (None for '-')."""
    path = Path(path) if path is not None else benchmark_dir() / "paper-table1.csv"
    table: dict[tuple[str, int, float, str], Cell] = {}
    with open(path, encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle)
        expected = {"method", "agents", "density", "metric", "value"}
        if set(reader.fieldnames or ()) != expected:
            raise ValueError(f"{path}: columns must be {sorted(expected)}, got {reader.fieldnames}")
        for line, row in enumerate(reader, start=2):
            where = f"{path}:{line}"
            key = (row["method"], int(row["agents"]), float(row["density"]), row["metric"])
            table[key] = _number(row["value"], where)
    return table


def load_paper_table2(
    path: str | os.PathLike[str] | None = None,
) -> dict[tuple[str, int], dict[str, Cell]]:
    """``paper-table2-ablation.csv`` as ``{(variant, agents): {success_rate, makespan}}``."""
    path = Path(path) if path is not None else benchmark_dir() / "paper-table2-ablation.csv"
    table: dict[tuple[str, int], dict[str, Cell]] = {}
    with open(path, encoding="utf-8", newline="") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            where = f"{path}:{line}"
            table[(row["variant"], int(row["agents"]))] = {
                "success_rate": _number(row["success_rate"], where),
                "makespan": _number(row["makespan"], where),
            }
    return table


def load_pogema_published(
    path: str | os.PathLike[str] | None = None,
) -> dict[tuple[str, str, int], dict[str, Cell]]:
    """``pogema-random/published-results.csv`` as ``{(algorithm, map, agents): row}``."""
    path = (
        Path(path) if path is not None
        else benchmark_dir() / "pogema-random" / "published-results.csv"
    )
    table: dict[tuple[str, str, int], dict[str, Cell]] = {}
    with open(path, encoding="utf-8", newline="") as handle:
        for line, row in enumerate(csv.DictReader(handle), start=2):
            where = f"{path}:{line}"
            values = {
                name: _number(row[name], where)
                for name in ("CSR", "ISR", "SoC", "makespan", "ep_length", "runtime_s")
            }
            table[(row["algorithm"], row["map"], int(row["agents"]))] = values
    return table


def _format(value: Cell, decimals: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{decimals}f}"


def mark_best(values: Sequence[Cell], higher_is_better: bool) -> list[str]:
    """``"best"``, ``"second"`` or ``""`` for each value (ties share a rank; None never ranks).
    Ranks are by distinct values, as the paper colours them (green best, orange second)."""
    present = sorted(
        {v for v in values if v is not None and not math.isnan(v)}, reverse=higher_is_better
    )
    ranks = {value: rank for rank, value in enumerate(present[:2])}
    labels = []
    for value in values:
        rank = ranks.get(value) if value is not None and not math.isnan(value) else None
        labels.append("best" if rank == 0 else "second" if rank == 1 else "")
    return labels


def _styled(text: str, label: str) -> str:
    if text == "-" or not label:
        return text
    return f"**{text}**" if label == "best" else f"_{text}_"


def _measured_cell(summary: Mapping[str, Any] | None, metric: str) -> Cell:
    if summary is None:
        return None
    if metric == "success_rate":
        return float(summary["success_rate"])
    if summary["successes"] == 0:
        return None
    name = "collisions_total" if metric == "collisions" else metric
    return float(summary[f"{name}_success"])


def row_kind(planner: str, shielded: bool = False, guided: bool = False) -> str:
    """The `ROW_KINDS` entry of a measured planner (a learned one is ``pure`` unless
    ``guided`` or ``shielded``, in that order)."""
    if planner in REFERENCE_PLANNERS:
        return "centralised"
    if planner in NO_LEARNING_PLANNERS:
        return "no learning"
    if planner in BASELINE_PLANNERS:
        return "baseline"
    if guided:
        return "guided"
    return "shielded" if shielded else "pure"


def table1_markdown(
    measured: Mapping[tuple[str, int, float], Mapping[str, Any]],
    planners: Sequence[str],
    paper: Mapping[tuple[str, int, float, str], Cell] | None = None,
    *,
    unranked: Collection[str] = UNRANKED_PLANNERS,
    kinds: Mapping[str, str] | None = None,
) -> str:
    """Markdown in the layout of the paper's Table I: one block per agent count, columns
    metric x density, the paper's rows (PRIMAL, DHC, PICO, CPL, CRAMP) and then one row per
    measured planner (``measured[(planner, agents, density)]`` = an `aggregate` summary).

    Each measured row says its kind (``kinds[planner]``, default `row_kind`): pure, shielded,
    no learning, centralised or baseline. Best and second best per column are **bold** and
    _italic_ (the paper's green and orange), ranked over the paper's rows and the measured
    *pure* learned planners only; every other row (and any name in ``unranked``) is printed for
    comparison but not ranked; `cramp.evaluation.report` passes the labels it gave planners.
    """
    kinds = dict(kinds or {})
    for planner in planners:
        kinds.setdefault(planner, "centralised" if planner in REFERENCE_PLANNERS
                         else row_kind(planner))
    paper = load_paper_table1() if paper is None else paper
    dens = TABLE1_DENSITIES
    lines: list[str] = []
    for agents in TABLE1_AGENTS:
        lines.append(f"**{agents} agents**")
        lines.append("")
        groups = " | ".join(f"{title} {d:g}" for title, _, _, _ in TABLE1_METRICS for d in dens)
        lines.append(f"| Method | {groups} |")
        lines.append("|---" * (1 + len(TABLE1_METRICS) * len(dens)) + "|")
        rows: list[tuple[str, list[Cell], bool]] = []
        for method in PAPER_METHODS:
            cells = [paper.get((method, agents, d, metric)) for _, metric, _, _ in TABLE1_METRICS
                     for d in dens]
            rows.append((method, cells, True))
        for planner in planners:
            cells = [_measured_cell(measured.get((planner, agents, d)), metric)
                     for _, metric, _, _ in TABLE1_METRICS for d in dens]
            kind = kinds[planner]
            ranked = kind == "pure" and planner not in unranked
            rows.append((f"{planner} (measured, {kind})", cells, ranked))
        columns = [(higher, decimals) for _, _, higher, decimals in TABLE1_METRICS for _ in dens]
        labels_by_column = []
        for column, (higher, _) in enumerate(columns):
            values = [cells[column] if ranked else None for _, cells, ranked in rows]
            if column < len(dens):
                # A 0 % success rate is never marked, as in the paper.
                values = [None if v == 0 else v for v in values]
            labels_by_column.append(mark_best(values, higher))
        for row_index, (name, cells, _) in enumerate(rows):
            texts = [
                _styled(_format(cells[c], columns[c][1]), labels_by_column[c][row_index])
                for c in range(len(columns))
            ]
            lines.append(f"| {name} | " + " | ".join(texts) + " |")
        lines.append("")
    lines.append(
        "Measured rows: mean over successful episodes (as the paper's table); success rate in %. "
        "**Bold** best, _italic_ second best among the paper's rows and the measured *pure* "
        "policies (a learned policy acting alone, as every paper row does). Not ranked: "
        "*shielded* rows (the policy's action ranking executed through the CS-PIBT collision "
        "shield), *guided* rows (the ranking guided by the cost-to-go: PIBT's order with the "
        "policy breaking ties when shielded), *no learning* rows (PIBT on BFS distances), "
        "*centralised* planners and the *baseline* policies."
    )
    return "\n".join(lines) + "\n"


def ablation_markdown(
    measured: Mapping[tuple[str, int], Mapping[str, Any]],
    planners: Sequence[str],
    paper: Mapping[tuple[str, int], Mapping[str, Cell]] | None = None,
) -> str:
    """The paper's Table II layout (80x80, density 0.1; SR and MS per variant) with measured
    planners as extra column pairs (``measured[(planner, agents)]`` = an `aggregate` summary)."""
    paper = load_paper_table2() if paper is None else paper
    variants = sorted({variant for variant, _ in paper}, key=["without_crowd_reward",
                      "without_gnn", "cramp_full"].index)
    agent_counts = sorted({agents for _, agents in paper} | {a for _, a in measured})
    header = ["Agents"]
    for name in [*variants, *planners]:
        label = name if name in variants else f"{name} (measured)"
        header += [f"{label} SR", f"{label} MS"]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for agents in agent_counts:
        cells = [str(agents)]
        for variant in variants:
            row = paper.get((variant, agents), {})
            cells += [_format(row.get("success_rate"), 0), _format(row.get("makespan"), 2)]
        for planner in planners:
            summary = measured.get((planner, agents))
            cells += [_format(_measured_cell(summary, "success_rate"), 0),
                      _format(_measured_cell(summary, "makespan"), 2)]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("SR: success rate (%); MS: mean makespan over successful episodes.")
    return "\n".join(lines) + "\n"


SET_COLUMNS = (
    ("SR %", "success_rate", 1),
    ("MS (succ.)", "makespan_success", 1),
    ("MS (all)", "makespan_all", 1),
    ("moves (succ.)", "total_moves_success", 1),
    ("SoC (succ.)", "sum_of_costs_success", 1),
    ("coll. agent", "collisions_agent_all", 2),
    ("coll. obstacle", "collisions_obstacle_all", 2),
    ("coll. bounds", "collisions_bounds_all", 2),
    ("coll. total (succ.)", "collisions_total_success", 2),
    ("coll. total (all)", "collisions_total_all", 2),
    ("s / instance", "runtime_s_all", 3),
)


def sets_markdown(summaries: Iterable[tuple[str, str, Mapping[str, Any]]]) -> str:
    """One row per ``(set name, planner, summary)``: success, makespan and moves over successes
    and over all, collisions by kind, runtime."""
    header = ["Set", "Planner", "n", *[title for title, _, _ in SET_COLUMNS]]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for set_name, planner, summary in summaries:
        cells = [set_name, planner, str(summary["episodes"])]
        cells += [_format(summary[key], decimals) for _, key, decimals in SET_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


POGEMA_ALGORITHMS = ("LaCAM", "SCRIMP", "DCC", "MAMBA")


def pogema_markdown(
    measured: Mapping[tuple[str, int], Sequence[Mapping[str, Any]]],
    planners: Sequence[str],
    published: Mapping[tuple[str, str, int], Mapping[str, Cell]] | None = None,
    *,
    kinds: Mapping[str, str] | None = None,
) -> str:
    """One table per agent count: mean CSR, ISR, SoC and makespan of the published methods over
    exactly the maps that were measured, beside each measured planner (named with its kind,
    ``kinds[planner]``, default `row_kind`).

    ``measured[(planner, agents)]`` is a list of per-instance dicts with ``map`` and the
    POGEMA-convention numbers ``CSR``, ``ISR``, ``SoC``, ``makespan`` (see `pogema_row`).
    """
    published = load_pogema_published() if published is None else published
    lines: list[str] = []
    counts = sorted({agents for _, agents in measured})
    for agents in counts:
        maps = sorted({
            row["map"] for planner in planners for row in measured.get((planner, agents), [])
        })
        lines.append(f"**{agents} agents** ({len(maps)} maps)")
        lines.append("")
        lines.append("| Method | CSR | ISR | SoC | makespan |")
        lines.append("|---|---|---|---|---|")
        for algorithm in POGEMA_ALGORITHMS:
            found = [published.get((algorithm, name, agents)) for name in maps]
            known = [r for r in found if r is not None]
            cells = [_format(_mean_of(known, key), 3 if key in ("CSR", "ISR") else 1)
                     for key in ("CSR", "ISR", "SoC", "makespan")]
            lines.append(f"| {algorithm} (published) | " + " | ".join(cells) + " |")
        for planner in planners:
            rows = list(measured.get((planner, agents), []))
            cells = [_format(_mean_of(rows, key), 3 if key in ("CSR", "ISR") else 1)
                     for key in ("CSR", "ISR", "SoC", "makespan")]
            kind = (kinds or {}).get(planner) or row_kind(planner)
            lines.append(f"| {planner} (measured, {kind}) | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append(
        "Means over the listed maps, all episodes (POGEMA's convention): SoC and makespan count "
        "an agent's arrival step + 1 and an unfinished agent as the 128-step cap. SCRIMP's "
        "published results are not a bare policy: they come from its own conflict resolution "
        "(value-based tie-breaking) over sampled actions, so they compare with *shielded* (and "
        "*guided*) rows; "
        "*pure* rows are the policy acting alone, *no learning* rows PIBT on BFS distances."
    )
    return "\n".join(lines) + "\n"


def _mean_of(rows: Sequence[Mapping[str, Any]], key: str) -> float | None:
    values = [float(r[key]) for r in rows if r.get(key) is not None]
    return sum(values) / len(values) if values else None


def write_csv(path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """Write dict rows with the union of their keys as the header (first-seen order)."""
    columns: list[str] = []
    for row in rows:
        columns += [key for key in row if key not in columns]
    with open(path, "w", encoding="utf-8", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({key: row.get(key, "") for key in columns})



def pogema_row(record: Any, goals: Any) -> dict[str, Any]:
    """A measured episode (with ``paths``) in the published file's conventions: ``CSR`` (0/1),
    ``ISR`` (share of agents on goal at the end), ``ep_length`` (steps played), ``makespan`` =
    episode length + 1 on success and the cap on failure (the published rows show
    ``makespan = ep_length + 1``, and 128 for failures), ``SoC`` = sum of (arrival step + 1)
    over finished agents plus the cap for each unfinished one (pogema-random README)."""
    import numpy as np

    from cramp.experts.solution import arrival_times

    if record.paths is None:
        raise ValueError(f"pogema_row: the record of {record.instance_id!r} carries no paths")
    paths = np.asarray(record.paths)
    goals = np.asarray(goals)
    cap = int(record.max_steps)
    finished = np.all(paths[-1] == goals, axis=1)
    arrival = arrival_times(paths, goals)
    soc = int((arrival[finished] + 1).sum()) + cap * int((~finished).sum())
    return {
        "map": record.instance_id,
        "CSR": 1.0 if record.success else 0.0,
        "ISR": float(finished.mean()),
        "SoC": float(soc),
        "makespan": float(record.makespan + 1 if record.success else cap),
        "ep_length": float(record.makespan if record.success else cap),
    }
