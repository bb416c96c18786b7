"""Combine finished ``python -m cramp.evaluate`` output folders into one report.

The paper's tables compare several methods on the same instances (Paper IV-C Table I, IV-D
Table II, the POGEMA comparison), but each method is often evaluated in its own run: the policy
in one, LaCAM in another, three ablation checkpoints in three runs that all call their planner
``policy``. This module reads those folders and writes the Markdown sections the runner would
have written had all of them been one run (`cramp.evaluation.runner`), each planner renamed by
the label given with its folder, plus a line per label saying where it came from.

Numbers are never recomputed: the Table I / Table II layouts and the per-set table read the
``aggregate`` summaries back from ``summary.csv`` (written with ``repr``-exact floats), and the
POGEMA comparison reads the per-instance rows the runner wrote to ``pogema_comparison.csv``.
So a single folder without a label reproduces the sections of its own ``table.md`` exactly.

Labels (``FOLDER=LABEL``): a folder with one planner shows it as ``LABEL``; a folder with
several planners shows each as ``LABEL/planner``; without a label the planner names stay.
Seeds (``--seeds``): folders that share a label are runs of one variant with different training
seeds (same suite, planner, row kind and instance limit). The variant is one row in every
table, pooled over its seeds (episodes and successes summed), and a "Seeds" section gives each
set's success rate over the seeds as mean, standard deviation and range
(`cramp.evaluation.seeds`). Without ``--seeds`` a label used twice is an error.

A label given to a centralised reference or a baseline (`tables.UNRANKED_PLANNERS`) stays
unranked in Table I; a learned policy's label is ranked with the paper's rows, unless its run
was a quick look (``limit=``: the first N instances of every set): such rows are labelled
``quick look`` and never ranked against the paper's rows, which are means over all 100
instances. `mark_quick_look` applies the same rule to a quick-look run's own ``table.md``
(``python -m cramp.evaluate limit=N`` calls it).
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cramp.evaluation import seeds as seed_groups
from cramp.evaluation import tables

__all__ = [
    "ReportError",
    "RunOutput",
    "Source",
    "load_run",
    "main",
    "mark_quick_look",
    "parse_source",
    "read_summary",
    "report_markdown",
    "source_problems",
]

SUMMARY = "summary.csv"
POGEMA_ROWS = "pogema_comparison.csv"
TABLE = "table.md"

# summary.csv columns that hold text; every other column is a number (or empty).
TEXT_COLUMNS = ("suite", "set_name", "planner", "collision_system", "checkpoint", "kind",
                "execution")
REQUIRED_COLUMNS = ("suite", "set_name", "planner", "num_agents", "density", "max_steps",
                    "collision_system", "episodes", "successes", "success_rate")
POGEMA_KEYS = ("CSR", "ISR", "SoC", "makespan", "ep_length")

# Lines of the runner's table.md that say what was run (runner._markdown).
_POLICY_LINE = re.compile(r"^Policy: (?P<origin>.+) `(?P<path>.+)`\.$")
_QUICK_LOOK_LINE = re.compile(r"^Quick look: the first (?P<limit>\d+) instances of every set\.$")


class ReportError(ValueError):
    """An output folder that cannot be read, or folders that cannot be combined."""


@dataclass(frozen=True)
class Source:
    """One command-line argument: an evaluation output folder and its optional label."""

    folder: Path
    label: str | None = None


@dataclass
class RunOutput:
    """What one evaluation output folder holds, as the report needs it.

    ``rows`` are the ``summary.csv`` rows with numbers parsed back (ints stay ints, so counts
    print as the runner printed them). ``pogema_rows`` are the ``pogema_comparison.csv`` rows
    (``pogema_random`` only). ``policy_origin`` / ``limit`` come from ``table.md`` when it is
    there ("the shipped default policy" or "checkpoint"; the quick-look instance limit).
    """

    folder: Path
    suite: str
    planners: list[str]
    rows: list[dict[str, Any]]
    checkpoint: str | None = None
    policy_origin: str | None = None
    limit: int | None = None
    pogema_rows: list[dict[str, Any]] | None = None


def parse_source(text: str) -> Source:
    """``FOLDER`` or ``FOLDER=LABEL``. An argument that is itself an existing folder has no
    label (so folder names that contain ``=``, as Hydra's sweep folders do, still work);
    otherwise the text after the last ``=`` is the label."""
    if Path(text).is_dir() or "=" not in text:
        return Source(Path(text))
    folder, _, label = text.rpartition("=")
    if not folder:
        raise ReportError(f"{text!r}: give FOLDER=LABEL, the folder is missing")
    problem = _label_problem(label)
    if problem:
        raise ReportError(f"{text!r}: label {label!r} {problem}")
    return Source(Path(folder), label)


def _label_problem(label: str) -> str | None:
    if not label.strip():
        return "is empty"
    if label != label.strip():
        return "starts or ends with a space"
    bad = [c for c in ("|", "`", "\n", "\r") if c in label]
    if bad:
        return f"contains {bad[0]!r}, which breaks the Markdown tables"
    return None


def _value(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _read_csv(path: Path, text_columns: Sequence[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """The columns and rows of ``path``, numbers parsed back (every column but
    ``text_columns`` holds a number or nothing); `ReportError` naming the line of a row with
    more or fewer fields than the header or text in a number column (a truncated or
    hand-edited file)."""
    with open(path, encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle)
        columns = list(reader.fieldnames or ())
        rows = []
        for row in reader:
            if None in row or any(value is None for value in row.values()):
                count = "more" if None in row else "fewer"
                raise ReportError(f"{path}:{reader.line_num}: {count} fields than the "
                                  f"{len(columns)} columns of its header")
            parsed = {key: (value if key in text_columns else _value(value))
                      for key, value in row.items()}
            bad = [key for key, value in parsed.items()
                   if key not in text_columns and isinstance(value, str)]
            if bad:
                raise ReportError(f"{path}:{reader.line_num}: {bad[0]} must be a number, got "
                                  f"{parsed[bad[0]]!r}")
            rows.append(parsed)
    return columns, rows


def read_summary(folder: str | Path) -> list[dict[str, Any]]:
    """``FOLDER/summary.csv`` as dict rows with numbers parsed back; raises `ReportError` naming
    the file when it is missing, empty or lacks a column the tables need."""
    path = Path(folder) / SUMMARY
    if not path.is_file():
        where = "is not a folder" if not Path(folder).is_dir() else f"has no {SUMMARY}"
        raise ReportError(
            f"{path}: missing ({folder} {where}; give output folders of python -m cramp.evaluate)"
        )
    columns, rows = _read_csv(path, TEXT_COLUMNS)
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise ReportError(f"{path}: missing columns {missing}")
    if not rows:
        raise ReportError(f"{path}: no rows")
    for line, row in enumerate(rows, start=2):
        for key in ("num_agents", "max_steps", "episodes", "successes"):
            if not isinstance(row[key], int):
                raise ReportError(f"{path}:{line}: {key} must be an integer, got {row[key]!r}")
    return rows


def _table_md_facts(folder: Path) -> tuple[str | None, str | None, int | None]:
    """(policy origin, policy checkpoint, quick-look limit) from the runner's ``table.md``."""
    path = folder / TABLE
    if not path.is_file():
        return None, None, None
    origin = checkpoint = None
    limit = None
    # The facts sit above the first section; stop there so table cells are never read as facts.
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            break
        if match := _POLICY_LINE.match(line):
            origin, checkpoint = match["origin"], match["path"]
        elif match := _QUICK_LOOK_LINE.match(line):
            limit = int(match["limit"])
    return origin, checkpoint, limit


def load_run(folder: str | Path) -> RunOutput:
    """Read one evaluation output folder (see the runner's module docstring for its files);
    raises `ReportError` naming the folder or file for anything it cannot read."""
    folder = Path(folder)
    try:
        return _load_run(folder)
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        reason = getattr(error, "strerror", None) or str(error).splitlines()[0]
        raise ReportError(f"{folder}: cannot be read ({type(error).__name__}: {reason})") \
            from error


def _load_run(folder: Path) -> RunOutput:
    rows = read_summary(folder)
    suites = sorted({row["suite"] for row in rows})
    if len(suites) != 1:
        raise ReportError(f"{folder / SUMMARY}: rows of several suites {suites}")
    planners = list(dict.fromkeys(row["planner"] for row in rows))
    origin, table_checkpoint, limit = _table_md_facts(folder)
    # summary.csv names the checkpoint on planner=policy rows (newer runs); table.md always did.
    recorded = {row["checkpoint"] for row in rows if row.get("checkpoint")}
    if len(recorded) > 1:
        raise ReportError(f"{folder / SUMMARY}: policy rows name several checkpoints {recorded}")
    checkpoint = recorded.pop() if recorded else table_checkpoint
    run = RunOutput(folder, suites[0], planners, rows, checkpoint, origin, limit)
    if run.suite == "pogema_random":
        path = folder / POGEMA_ROWS
        if not path.is_file():
            raise ReportError(
                f"{path}: missing (the per-instance POGEMA rows that the runner writes for "
                "suite pogema_random; the comparison table is built from them)"
            )
        columns, pogema_rows = _read_csv(path, ("map", "planner"))
        missing = [c for c in ("map", "agents", "planner", *POGEMA_KEYS) if c not in columns]
        if missing:
            raise ReportError(f"{path}: missing columns {missing}")
        run.pogema_rows = pogema_rows
    return run


def _shown_names(run: RunOutput, label: str | None) -> dict[str, str]:
    """Planner name in the folder -> name in the report (see the module docstring)."""
    if label is None:
        return {p: p for p in run.planners}
    if len(run.planners) == 1:
        return {run.planners[0]: label}
    return {p: f"{label}/{p}" for p in run.planners}


@dataclass
class _Entry:
    """One measured row of the report: a planner of a folder under its shown name."""

    name: str
    planner: str
    run: RunOutput
    seeds: list[RunOutput] = field(default_factory=list)  # --seeds: the runs pooled in `run`

    @property
    def kind(self) -> str:
        """The row kind the run recorded (`tables.ROW_KINDS`); folders written before kinds
        existed ran the pure policy."""
        for row in self.run.rows:
            if row["planner"] == self.planner and row.get("kind"):
                return str(row["kind"])
        return tables.row_kind(self.planner)

    @property
    def execution(self) -> str | None:
        for row in self.run.rows:
            if row["planner"] == self.planner and row.get("execution"):
                return str(row["execution"])
        return None


def _entries(sources: Sequence[Source], seeds: bool = False) -> list[_Entry]:
    if not sources:
        raise ReportError("give at least one evaluation output folder")
    runs = [(load_run(s.folder), s.label) for s in sources]
    by_suite: dict[str, list[str]] = {}
    for run, _ in runs:
        by_suite.setdefault(run.suite, []).append(str(run.folder))
    if len(by_suite) > 1:
        listed = "; ".join(f"{suite}: {', '.join(folders)}" for suite, folders in by_suite.items())
        raise ReportError(f"the folders are runs of different suites ({listed}); "
                          "a report combines runs of one suite")
    entries: list[_Entry] = []
    origin_of: dict[str, Path] = {}
    groups: dict[str, list[_Entry]] = {}
    for run, label in runs:
        for planner, name in _shown_names(run, label).items():
            if seeds and name in origin_of and label is not None:
                groups[name].append(_Entry(name, planner, run))
                continue
            if name in origin_of:
                raise ReportError(
                    f"label {name!r} names planner {planner!r} of {run.folder} and a planner of "
                    f"{origin_of[name]}; tell them apart with FOLDER=LABEL (or pass --seeds if "
                    "they are seeds of one variant)"
                )
            if name in tables.UNRANKED_PLANNERS and planner != name:
                raise ReportError(
                    f"label {name!r} (for planner {planner!r} of {run.folder}) is the name of a "
                    "reference or baseline planner; choose another"
                )
            origin_of[name] = run.folder
            entries.append(_Entry(name, planner, run))
            groups[name] = [entries[-1]]
    _check_protocols([member for group in groups.values() for member in group])
    return [_pooled(groups[entry.name]) if len(groups[entry.name]) > 1 else entry
            for entry in entries]


def _pooled(members: list[_Entry]) -> _Entry:
    """The seeds of one variant as one entry (``--seeds``): rows pooled over the members."""
    first = members[0]
    for member in members[1:]:
        for what, mine, theirs in (("planner", member.planner, first.planner),
                                   ("row kind", member.kind, first.kind),
                                   ("execution", member.execution, first.execution),
                                   ("instance limit", member.run.limit, first.run.limit)):
            if mine != theirs:
                raise ReportError(
                    f"--seeds: label {first.name!r} pools {first.run.folder} ({what} {theirs}) "
                    f"and {member.run.folder} ({what} {mine}); seeds of one variant must share it"
                )
    try:
        rows = seed_groups.pooled_rows([_planner_rows(m) for m in members])
    except ValueError as error:
        folders = ", ".join(str(m.run.folder) for m in members)
        raise ReportError(f"--seeds: label {first.name!r} ({folders}): {error}") from error
    run = RunOutput(first.run.folder, first.run.suite, [first.planner], rows, None,
                    first.run.policy_origin, first.run.limit)
    return _Entry(first.name, first.planner, run, seeds=[m.run for m in members])


def _planner_rows(entry: _Entry) -> list[dict[str, Any]]:
    return [row for row in entry.run.rows if row["planner"] == entry.planner]


def _check_protocols(entries: Sequence[_Entry]) -> None:
    """A set must have been played under one protocol (step cap, collision rule) by all."""
    seen: dict[str, tuple[tuple[int, str], Path]] = {}
    for entry in entries:
        for row in entry.run.rows:
            protocol = (row["max_steps"], row["collision_system"])
            first = seen.setdefault(row["set_name"], (protocol, entry.run.folder))
            if first[0] != protocol:
                raise ReportError(
                    f"set {row['set_name']!r} ran with max_steps={first[0][0]}, "
                    f"collision_system={first[0][1]} in {first[1]} but max_steps={protocol[0]}, "
                    f"collision_system={protocol[1]} in {entry.run.folder}; "
                    "the tables compare runs of one protocol"
                )


_ROLES = {
    "pure": "learned policy, pure",
    "shielded": "learned policy through the CS-PIBT shield",
    "guided": "learned policy with cost-to-go guidance",
    "no learning": "no learning",
    "centralised": "centralised reference",
    "baseline": "baseline",
}


QUICK_LOOK = "quick look"


def _role(kind: str, suite: str, quick_look: bool = False) -> str:
    role = _ROLES.get(kind, kind)
    if suite != "table1":
        return role
    if quick_look and kind == "pure":
        return role + f", not ranked ({QUICK_LOOK})"
    return role + (", ranked" if kind == "pure" else ", not ranked")


def _source_line(entry: _Entry) -> str:
    if entry.seeds:
        return _seeds_source_line(entry)
    run = entry.run
    episodes = sum(row["episodes"] for row in run.rows if row["planner"] == entry.planner)
    sets = sum(1 for row in run.rows if row["planner"] == entry.planner)
    role = _role(entry.kind, run.suite, quick_look=run.limit is not None)
    text = f"- `{entry.name}` ({role}): planner `{entry.planner}` of `{run.folder}`"
    if entry.planner == "policy" and run.checkpoint:
        origin = f"{run.policy_origin} " if run.policy_origin else "checkpoint "
        text += f", {origin}`{run.checkpoint}`"
    if entry.execution:
        text += f", execution `{entry.execution}`"
    text += f"; {episodes} episodes in {sets} set{'s' if sets != 1 else ''}"
    if run.limit is not None:
        text += f" (quick look: the first {run.limit} instances of every set)"
    return text + "."


def _seeds_source_line(entry: _Entry) -> str:
    runs = entry.seeds
    role = _role(entry.kind, entry.run.suite, quick_look=entry.run.limit is not None)
    each = []
    for run in runs:
        text = f"`{run.folder}`"
        if entry.planner == "policy" and run.checkpoint:
            text += f" (checkpoint `{run.checkpoint}`)"
        each.append(text)
    episodes = sum(row["episodes"] for row in entry.run.rows)
    sets = len(entry.run.rows)
    text = (f"- `{entry.name}` ({role}): {len(runs)} seeds pooled, planner `{entry.planner}` of "
            f"{', '.join(each)}")
    if entry.execution:
        text += f", execution `{entry.execution}`"
    text += f"; {episodes} episodes in {sets} set{'s' if sets != 1 else ''} in all"
    if entry.run.limit is not None:
        text += f" (quick look: the first {entry.run.limit} instances of every set)"
    return text + "."


def _seeds_section(entries: Sequence[_Entry]) -> list[str]:
    groups = {}
    for entry in entries:
        if entry.seeds:
            groups[entry.name] = [[row for row in run.rows if row["planner"] == entry.planner]
                                  for run in entry.seeds]
    if not groups:
        return []
    return ["## Seeds", "", seed_groups.seeds_markdown(groups)]


def _count_notes(entries: Sequence[_Entry]) -> list[str]:
    """Sets whose episode count differs between the measured rows (e.g. one run had limit=)."""
    counts: dict[str, dict[str, int]] = {}
    for entry in entries:
        # A pooled variant is compared by one seed's counts, not by the sum over its seeds.
        for row in (entry.seeds[0] if entry.seeds else entry.run).rows:
            if row["planner"] == entry.planner:
                counts.setdefault(row["set_name"], {})[entry.name] = row["episodes"]
    uneven = [name for name, per in counts.items() if len(set(per.values())) > 1]
    if not uneven:
        return []
    where = "every set" if len(uneven) == len(counts) else f"sets {', '.join(uneven)}"
    return [f"Note: the episode counts differ between the measured rows on {where}; "
            "compare those rows with care.", ""]


def _measured_rows(entries: Sequence[_Entry]) -> list[tuple[str, dict[str, Any]]]:
    """(shown name, summary row) for every measured row, sets in first-seen order and, within a
    set, planners in argument order (the runner's order for a single folder)."""
    order: dict[str, int] = {}
    found: list[tuple[int, int, str, dict[str, Any]]] = []
    for position, entry in enumerate(entries):
        for row in entry.run.rows:
            if row["planner"] == entry.planner:
                index = order.setdefault(row["set_name"], len(order))
                found.append((index, position, entry.name, row))
    found.sort(key=lambda item: (item[0], item[1]))
    return [(name, row) for _, _, name, row in found]


def _pogema_section(entries: Sequence[_Entry], names: list[str]) -> list[str]:
    per_instance: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for entry in entries:
        for row in entry.run.pogema_rows or ():
            if row["planner"] == entry.planner:
                per_instance.setdefault((entry.name, int(row["agents"])), []).append(
                    {"map": row["map"], **{key: row[key] for key in POGEMA_KEYS}}
                )
    kinds = {entry.name: entry.kind for entry in entries}
    return ["## POGEMA random maps, beside the published results", "",
            tables.pogema_markdown(per_instance, names, kinds=kinds)]


def _table1_section(entries: Sequence[_Entry], names: list[str],
                    rows: list[tuple[str, dict[str, Any]]]) -> list[str]:
    """The "Paper Table I layout" section: quick-look rows are labelled and never ranked."""
    measured = {(name, r["num_agents"], r["density"]): r for name, r in rows}
    quick = {e.name for e in entries if e.run.limit is not None}
    unranked = {e.name for e in entries if e.planner in tables.UNRANKED_PLANNERS} | quick
    kinds = {e.name: e.kind + (f", {QUICK_LOOK}" if e.name in quick else "") for e in entries}
    section = ["## Paper Table I layout", "",
               tables.table1_markdown(measured, names, unranked=unranked, kinds=kinds)]
    if quick:
        limits = sorted({e.run.limit for e in entries
                         if e.name in quick and e.run.limit is not None})
        firsts = "/".join(str(limit) for limit in limits)
        section += [f"*{QUICK_LOOK.capitalize()}* rows (`limit=`: the first {firsts} instances "
                    "of every set) are not ranked: the paper's rows are means over all 100 "
                    "instances of a set. Evaluate without `limit=` to rank a policy.", ""]
    return section


def mark_quick_look(folder: str | Path) -> bool:
    """Rewrite the Table I section of a quick-look run's ``table.md`` (``limit=``) so that its
    rows say ``quick look`` and are not ranked against the paper's rows (`_table1_section`);
    the rest of the file is kept. Returns whether the file changed."""
    folder = Path(folder)
    path = folder / TABLE
    if not path.is_file():
        return False
    run = load_run(folder)
    text = path.read_text(encoding="utf-8")
    head, mark, rest = text.partition("## Paper Table I layout")
    if run.limit is None or run.suite != "table1" or not mark:
        return False
    _, tail_mark, tail = rest.partition("## Per set")
    entries = [_Entry(p, p, run) for p in run.planners]
    section = "\n".join(_table1_section(entries, list(run.planners), _measured_rows(entries)))
    new = head + section + "\n" + tail_mark + tail
    if new == text:
        return False
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(new, encoding="utf-8")
    tmp.replace(path)
    return True


def report_markdown(sources: Sequence[Source], seeds: bool = False) -> str:
    """The combined report of ``sources`` (see the module docstring) as Markdown; ``seeds``:
    folders sharing a label are pooled as seeds of one variant."""
    entries = _entries(sources, seeds=seeds)
    suite = entries[0].run.suite
    names = [entry.name for entry in entries]
    parts = [f"# Evaluation report: suite `{suite}`, planners {', '.join(names)}", "",
             "## Sources", "", *[_source_line(entry) for entry in entries], "",
             *_count_notes(entries)]
    rows = _measured_rows(entries)
    if suite == "table1":
        parts += _table1_section(entries, names, rows)
    elif suite == "ablation":
        measured = {(name, r["num_agents"]): r for name, r in rows}
        parts += ["## Paper Table II layout", "", tables.ablation_markdown(measured, names)]
    elif suite == "pogema_random":
        parts += _pogema_section(entries, names)
    parts += _seeds_section(entries)
    parts += ["## Per set", "",
              tables.sets_markdown((r["set_name"], name, r) for name, r in rows),
              "SR: success rate; MS: makespan; (succ.): mean over successful episodes; "
              "(all): mean over all episodes, failures at the cap.", ""]
    return "\n".join(parts)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error (exit 2) instead of the usage block plus a line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"error: {message} (usage: {self.prog} FOLDER[=LABEL] [FOLDER[=LABEL] ...] "
              "[--out FILE.md] [--seeds])", file=sys.stderr)
        raise SystemExit(2)


def source_problems(texts: Sequence[str]) -> tuple[list[Source], list[str]]:
    """The parsed sources and every problem of the arguments ``texts`` (a bad label, a folder
    that cannot be read), one line each, all of them at once."""
    sources: list[Source] = []
    problems: list[str] = []
    for text in texts:
        try:
            sources.append(parse_source(text))
        except ReportError as error:
            problems.append(str(error))
    for source in sources:
        try:
            load_run(source.folder)
        except ReportError as error:
            problems.append(str(error))
    return sources, problems


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m cramp.report FOLDER[=LABEL] ... [--out FILE.md]``; exit 0, or 2 on bad
    input, every problem on its own line (each names the folder or file)."""
    parser = _Parser(
        prog="python -m cramp.report",
        description="Put the tables of several python -m cramp.evaluate output folders (one "
                    "suite) side by side, each planner renamed by its folder's label.",
    )
    parser.add_argument("sources", nargs="+", metavar="FOLDER[=LABEL]",
                        help="an evaluation output folder; LABEL renames its planner "
                             "(LABEL/planner when it holds several)")
    parser.add_argument("--out", metavar="FILE.md", help="write the report here (default: print)")
    parser.add_argument("--seeds", action="store_true",
                        help="folders that share a LABEL are seeds of one variant: pooled in "
                             "the tables, with a table of their spread")
    args = parser.parse_args(argv)
    sources, problems = source_problems(args.sources)
    text = None
    if not problems:
        try:
            text = report_markdown(sources, seeds=args.seeds)
        except ReportError as error:
            problems.append(str(error))
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return 2
    assert text is not None  # report_markdown succeeded
    if args.out is None:
        sys.stdout.write(text)
        return 0
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    except OSError as error:
        print(f"error: --out {out}: cannot write ({error.strerror or error})", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0
