"""Run a suite with one or more planners and write every output.

Files under the output folder:

* ``episodes.jsonl`` / ``episodes.csv``: one record per (planner, instance) (`EpisodeRecord`).
* ``summary.csv``: one row per (set, planner): `aggregate` over successes and over all, plus
  the set's wall time and the row's ``kind`` (pure / shielded / no learning / centralised /
  baseline); ``policy`` rows also name the ``checkpoint`` file and the ``execution``.
* ``table.md``: the checkpoint of ``planner=policy`` (the shipped default when none was
  given), the paper's layout where there is one (Table I for ``table1``, Table II for
  ``ablation``, the published POGEMA methods for ``pogema_random``) and the per-set table.
* ``pogema_comparison.csv`` (``pogema_random`` only): each measured instance beside the
  published LaCAM, SCRIMP, DCC and MAMBA results on the same map and agent count.
* ``plot_success_rate.png``, ``plot_makespan.png``: against agents, per density and planner.
* ``renders/``: GIF + SVG of the first ``render`` instances of each set, per planner, and side
  by side for the first two planners.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from cramp.evaluation import plots, tables
from cramp.evaluation.checkpoint_policy import load_checkpoint_provider
from cramp.evaluation.config import PLANNERS, EvaluationConfig
from cramp.evaluation.metrics import EpisodeRecord, aggregate
from cramp.evaluation.planners import SEARCH_PLANNERS, run_planner_on_set
from cramp.evaluation.policies import (
    BASELINE_POLICIES,
    PolicyProvider,
    baseline_provider,
    run_policy_on_set,
)
from cramp.evaluation.protocol import InstanceSet, build_suite
from cramp.evaluation.rendering import Episode, render_gif, render_svg
from cramp.policy import Execution, resolve_checkpoint
from cramp.policy.threads import THREADS_ENV, inference_threads, torch_threads

__all__ = [
    "PLANNERS", "EvaluationConfig", "EvaluationResult", "evaluate", "worker_pool", "write_outputs",
]



@dataclass
class EvaluationResult:
    """Records of every planner on every set, and the wall time of each (set, planner).

    ``checkpoint`` is the file ``planner=policy`` ran: ``config.checkpoint`` resolved (a run
    folder's newest valid checkpoint; the shipped policy's file where ``config.checkpoint`` is
    None). None when no policy was evaluated.
    """

    config: EvaluationConfig
    sets: list[InstanceSet]
    records: list[EpisodeRecord]
    wall_s: dict[tuple[str, str], float]
    checkpoint: str | None = None


def _provider(
    name: str, config: EvaluationConfig, checkpoint: str | None
) -> PolicyProvider | None:
    if name == "policy":
        return load_checkpoint_provider(
            checkpoint, device=config.device, execution=Execution(**config.execution_options())
        )
    if name in BASELINE_POLICIES:
        return baseline_provider(name, seed=config.seed)
    return None


def _init_worker(threads: int) -> None:
    """Start of a planner worker process: its torch / OpenMP / MKL thread counts, set in the
    environment before anything imports torch (which reads them then), and on torch itself
    if something already imported it."""
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", THREADS_ENV):
        os.environ[name] = str(threads)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


def worker_pool(workers: int, threads: int) -> Any:
    """`cramp.evaluation.planners.planner_pool` whose workers run ``threads`` torch / OpenMP
    threads each (`_init_worker`); None for one worker (the planners then run here)."""
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if workers == 1:
        return None
    # spawn: the parent may hold torch/numba threads, which fork would copy in a broken state.
    return multiprocessing.get_context("spawn").Pool(
        processes=int(workers), initializer=_init_worker, initargs=(int(threads),)
    )


def evaluate(config: EvaluationConfig, *, threads: int | None = None) -> EvaluationResult:
    """Build the suite and run every planner on every set (policies batched over the set,
    centralised planners in ``workers`` processes).

    ``threads``: torch threads of the policy episodes here and of each worker process
    (default 1, or ``CRAMP_TORCH_THREADS``; :mod:`cramp.policy.threads`); the caller's count
    is restored afterwards."""
    problems = config.problems()
    try:
        threads = inference_threads(threads)
    except ValueError as err:
        problems = [*problems, str(err)]
    if problems:
        raise ValueError("invalid evaluation config:\n  - " + "\n  - ".join(problems))
    assert threads is not None  # inference_threads() gave the count
    checkpoint = None
    if "policy" in config.planners:
        # Resolved once to a file (a run folder's newest step file), so every set runs the same
        # weights even while a training run keeps saving, and the outputs can name that file.
        checkpoint = str(resolve_checkpoint(config.checkpoint))
    sets = build_suite(
        config.suite,
        limit=config.limit,
        max_steps=config.max_steps,
        collision_system=config.collision_system,
        options=config.suite_options,
    )
    providers = {name: _provider(name, config, checkpoint) for name in config.planners}
    records: list[EpisodeRecord] = []
    wall: dict[tuple[str, str], float] = {}
    uses_pool = any(name in SEARCH_PLANNERS for name in config.planners)
    pool = worker_pool(config.workers, threads) if uses_pool else None
    try:
        with torch_threads(threads):
            _run_sets(config, sets, providers, pool, records, wall)
    finally:
        if pool is not None:
            pool.terminate()
    return EvaluationResult(config, sets, records, wall, checkpoint)


def _run_sets(
    config: EvaluationConfig,
    sets: list[InstanceSet],
    providers: dict[str, PolicyProvider | None],
    pool: Any,
    records: list[EpisodeRecord],
    wall: dict[tuple[str, str], float],
) -> None:
    for instance_set in sets:
        for name in config.planners:
            provider = providers[name]
            total = instance_set.max_steps if provider is not None else len(instance_set.instances)
            unit = "step" if provider is not None else "inst"
            with tqdm(total=total, desc=f"{name} {instance_set.name}", unit=unit,
                      disable=not config.progress, leave=False) as bar:
                began = time.perf_counter()
                if provider is not None:
                    found = run_policy_on_set(provider, instance_set, device=config.device,
                                              progress=bar.update)
                else:
                    found = run_planner_on_set(name, instance_set, time_limit=config.time_limit,
                                               pool=pool, progress=bar.update, seed=config.seed)
                wall[(instance_set.name, name)] = time.perf_counter() - began
            records.extend(found)
            if config.progress:
                summary = aggregate(found)
                tqdm.write(
                    f"{name:>9} {instance_set.name}: SR {summary['success_rate']:.0f}% "
                    f"MS {summary['makespan_success']:.1f} "
                    f"({wall[(instance_set.name, name)]:.1f} s)"
                )


def _execution(config: EvaluationConfig) -> Execution:
    return Execution(**config.execution_options())


def _kinds(config: EvaluationConfig) -> dict[str, str]:
    """Each planner's row kind (`tables.row_kind`), the policy's from its execution."""
    execution = _execution(config)
    return {
        planner: tables.row_kind(planner, shielded=execution.shielded,
                                 guided=execution.guidance > 0)
        for planner in config.planners
    }


def _summary_rows(result: EvaluationResult) -> list[dict[str, Any]]:
    kinds = _kinds(result.config)
    execution = _execution(result.config)
    rows = []
    for instance_set in result.sets:
        for planner in result.config.planners:
            found = [r for r in result.records
                     if r.set_name == instance_set.name and r.planner == planner]
            rows.append({
                "suite": instance_set.suite,
                "set_name": instance_set.name,
                "planner": planner,
                "num_agents": instance_set.num_agents,
                "size": instance_set.size,
                "density": instance_set.density,
                "max_steps": instance_set.max_steps,
                "collision_system": instance_set.collision_system,
                **aggregate(found),
                "wall_s": result.wall_s[(instance_set.name, planner)],
                "kind": kinds[planner],
                **({"checkpoint": result.checkpoint, "execution": execution.label()}
                   if planner == "policy" else {}),
            })
    return rows


def _markdown(result: EvaluationResult, rows: list[dict[str, Any]], out: Path) -> str:
    config = result.config
    planners = list(config.planners)
    parts = [f"# Evaluation: suite `{config.suite}`, planners {', '.join(planners)}", ""]
    if config.limit is not None:
        parts += [f"Quick look: the first {config.limit} instances of every set.", ""]
    if result.checkpoint is not None:
        origin = "the shipped default policy" if config.checkpoint is None else "checkpoint"
        parts += [f"Policy: {origin} `{result.checkpoint}`.", ""]
        parts += [f"Execution: {_execution(config).label()}.", ""]
    kinds = _kinds(config)
    if config.suite == "table1":
        measured = {(r["planner"], r["num_agents"], r["density"]): r for r in rows}
        parts += ["## Paper Table I layout", "",
                  tables.table1_markdown(measured, planners, kinds=kinds)]
    elif config.suite == "ablation":
        by_variant = {(r["planner"], r["num_agents"]): r for r in rows}
        parts += ["## Paper Table II layout", "", tables.ablation_markdown(by_variant, planners)]
    elif config.suite == "pogema_random":
        goals = {(s.name, i): inst.goals for s in result.sets for i, inst in
                 enumerate(s.instances)}
        per_instance: dict[tuple[str, int], list[dict[str, Any]]] = {}
        comparison = []
        published = tables.load_pogema_published()
        for record in result.records:
            row = tables.pogema_row(record, goals[(record.set_name, record.instance)])
            per_instance.setdefault((record.planner, record.num_agents), []).append(row)
            line = {"map": record.instance_id, "agents": record.num_agents,
                    "planner": record.planner, **{k: v for k, v in row.items() if k != "map"}}
            for algorithm in tables.POGEMA_ALGORITHMS:
                theirs = published.get((algorithm, record.instance_id, record.num_agents), {})
                for key in ("CSR", "ISR", "SoC", "makespan"):
                    line[f"{algorithm}_{key}"] = theirs.get(key)
            comparison.append(line)
        tables.write_csv(out / "pogema_comparison.csv", comparison)
        parts += ["## POGEMA random maps, beside the published results", "",
                  tables.pogema_markdown(per_instance, planners, published, kinds=kinds)]
    parts += ["## Per set", "",
              tables.sets_markdown((r["set_name"], r["planner"], r) for r in rows),
              "SR: success rate; MS: makespan; (succ.): mean over successful episodes; "
              "(all): mean over all episodes, failures at the cap.", ""]
    return "\n".join(parts)


def _render(result: EvaluationResult, out: Path, count: int) -> list[str]:
    written = []
    folder = out / "renders"
    folder.mkdir(parents=True, exist_ok=True)
    by_key = {(r.set_name, r.instance, r.planner): r for r in result.records}
    for instance_set in result.sets:
        for index in range(min(count, len(instance_set.instances))):
            instance = instance_set.instances[index]
            episodes = []
            for planner in result.config.planners:
                record = by_key[(instance_set.name, index, planner)]
                outcome = f"{record.makespan} steps" if record.success else "failed"
                assert record.paths is not None  # a run keeps its episodes' paths
                episodes.append((planner, Episode(record.paths, f"{planner}: {outcome}")))
            panels = [[e] for e in episodes]
            if len(episodes) >= 2:
                panels.append(episodes[:2])
            for panel in panels:
                stem = folder / f"{instance_set.name}_{index}_{'_vs_'.join(p for p, _ in panel)}"
                eps = [e for _, e in panel]
                render_gif(f"{stem}.gif", instance.grid, instance.goals, eps)
                render_svg(f"{stem}.svg", instance.grid, instance.goals, eps)
                written += [f"{stem}.gif", f"{stem}.svg"]
    return written


def write_outputs(result: EvaluationResult, out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Write the files listed in the module docstring under ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(r.to_json_dict()) for r in result.records]
    (out / "episodes.jsonl").write_text("\n".join(lines) + "\n", encoding="utf-8")
    tables.write_csv(out / "episodes.csv", [r.to_json_dict() for r in result.records])
    rows = _summary_rows(result)
    tables.write_csv(out / "summary.csv", rows)
    (out / "table.md").write_text(_markdown(result, rows, out), encoding="utf-8")
    points = {(r["planner"], r["size"], round(r["density"], 3), r["num_agents"]): r for r in rows}
    paper_lines = None
    if result.config.suite == "table1":
        paper = tables.load_paper_table1()
        paper_lines = {}
        for density in tables.TABLE1_DENSITIES:
            for metric, suffix in (("success_rate", ""), ("makespan", ":makespan")):
                paper_lines[(f"CRAMP{suffix}", density)] = [
                    (agents, paper.get(("CRAMP", agents, density, metric)))
                    for agents in tables.TABLE1_AGENTS
                ]
    pngs = plots.plot_against_agents(points, out / "plot", paper_lines=paper_lines,
                                     title=result.config.suite)
    renders = _render(result, out, result.config.render) if result.config.render else []
    return {"dir": str(out), "plots": pngs, "renders": renders}
