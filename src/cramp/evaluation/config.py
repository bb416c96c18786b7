"""`EvaluationConfig`: what ``python -m cramp.evaluate`` runs (the keys of
``conf/evaluate/evaluate.yaml``). Imports nothing heavy, so a bad command line is refused
before torch loads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from cramp.contracts import COLLISION_SYSTEMS as _COLLISION_SYSTEM_CODES
from cramp.experts.registry import planners

__all__ = [
    "BASELINE_POLICIES",
    "CENTRALISED_PLANNERS",
    "COLLISION_SYSTEMS",
    "DECODES",
    "MASKS",
    "PLANNERS",
    "SEARCH_PLANNERS",
    "SHIELDS",
    "STEPWISE_PLANNERS",
    "SUITES",
    "EvaluationConfig",
    "override_problems",
]

# The search planners by kind, as registered (cramp.experts.registry).
CENTRALISED_PLANNERS = tuple(sorted(planners("centralised")))
STEPWISE_PLANNERS = tuple(sorted(planners("stepwise")))
"""No-learning planners that act step by step under the set's protocol (PIBT on BFS
preferences): run through ``cramp.solve`` like the centralised ones, with the set's collision
system and step cap."""
SEARCH_PLANNERS = (*CENTRALISED_PLANNERS, *STEPWISE_PLANNERS)
"""Planners run instance by instance through ``cramp.solve`` in worker processes."""
BASELINE_POLICIES = ("stay", "random", "greedy")
PLANNERS = ("policy", *SEARCH_PLANNERS, *BASELINE_POLICIES)
# The execution choices of planner=policy (cramp.policy.decoding; repeated here so a bad
# command line is refused before torch loads, and held equal to it by a test).
DECODES = ("greedy", "sample")
MASKS = ("valid", "walls", "none")
SHIELDS = ("none", "pibt", "pibt_swap")
# The suites of cramp.evaluation.protocol.SUITES (repeated so that a bad command line is refused
# before numpy-heavy modules load; held equal by a test) and the env's collision rules.
SUITES = ("table1", "large", "ablation", "movingai", "random", "pogema_random")
COLLISION_SYSTEMS = tuple(_COLLISION_SYSTEM_CODES)


@dataclass
class EvaluationConfig:
    """What `evaluate` runs; the fields of ``conf/evaluate/evaluate.yaml`` (docs/evaluation.md)."""

    suite: str = "table1"
    planners: Sequence[str] = ("policy",)
    # planner=policy: a checkpoint file or run folder; None is the policy shipped in the
    # package (cramp.pretrained.default_policy_path).
    checkpoint: str | None = None
    limit: int | None = None
    workers: int = 1
    time_limit: float = 10.0
    max_steps: int | None = None
    collision_system: str | None = None
    device: str = "cpu"
    render: int = 0
    # The random baseline's seed, planner=policy's sampling seed, planner=pibt's tie-breaks.
    seed: int = 0
    progress: bool = True
    # How planner=policy acts (cramp.policy.Execution; docs/evaluation.md).
    decode: str = "sample"
    temperature: float = 1.0
    mask: str = "valid"
    shield: str = "none"
    guidance: float = 0.0
    suite_options: dict[str, Any] = field(default_factory=dict)

    def planner_problems(self) -> list[str]:
        """The problems of ``planners``: unknown names, none, or one named twice."""
        out = []
        unknown = [p for p in self.planners if p not in PLANNERS]
        if unknown:
            out.append(f"planner: unknown {unknown}; choose from {', '.join(PLANNERS)}")
        if not self.planners:
            out.append("planner: give at least one planner")
        if len(set(self.planners)) != len(self.planners):
            out.append(f"planner: {list(self.planners)} names a planner twice")
        return out

    def problems(self) -> list[str]:
        """Every invalid field, one message each."""
        out = self.planner_problems()
        if isinstance(self.checkpoint, str) and not self.checkpoint.strip():
            out.append("checkpoint is empty; give a file or run folder, or null for the "
                       "shipped policy")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            out.append(f"workers must be an integer >= 1, got {self.workers!r}")
        if not isinstance(self.time_limit, (int, float)) or not self.time_limit > 0:
            out.append(f"time_limit must be a positive number of seconds, got {self.time_limit!r}")
        if isinstance(self.render, bool) or not isinstance(self.render, int) or self.render < 0:
            out.append(f"render must be an integer >= 0, got {self.render!r}")
        for name in ("limit", "max_steps"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                      or value < 1):
                out.append(f"{name} must be null or an integer >= 1, got {value!r}")
        if self.collision_system is not None and self.collision_system not in COLLISION_SYSTEMS:
            out.append(f"collision_system must be null or one of {', '.join(COLLISION_SYSTEMS)}, "
                       f"got {self.collision_system!r}")
        if self.suite not in SUITES:
            out.append(f"suite: unknown {self.suite!r}; choose from {', '.join(SUITES)}")
        elif self.suite == "movingai" and not self.suite_options.get("folder"):
            out.append("suite=movingai needs movingai.folder=<folder of .map/.scen files>")
        if not isinstance(self.device, str) or not self.device:
            out.append(f"device must be a torch device name such as cpu, got {self.device!r}")
        return out + self.execution_problems()

    def execution_problems(self) -> list[str]:
        """The problems of the execution keys (decode, temperature, mask, shield, seed,
        guidance)."""
        out = []
        for name, allowed in (("decode", DECODES), ("mask", MASKS), ("shield", SHIELDS)):
            value = getattr(self, name)
            if value not in allowed:
                out.append(f"{name}: unknown value {value!r}; allowed: {', '.join(allowed)}")
        t = self.temperature
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < float("inf"):
            out.append(f"temperature must be a finite number > 0, got {t!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            out.append(f"seed must be an integer, got {self.seed!r}")
        g = self.guidance
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0 <= g < float("inf"):
            out.append(f"guidance must be a finite number >= 0, got {g!r}")
        changed = [name for name, default in (("decode", "sample"), ("mask", "valid"),
                                              ("shield", "none"), ("guidance", 0.0))
                   if getattr(self, name) != default]
        if changed and "policy" not in self.planners:
            out.append(
                f"{', '.join(changed)}: apply only to planner=policy, which is not among "
                f"the planners {list(self.planners)}"
            )
        return out

    def execution_options(self) -> dict[str, Any]:
        """The keyword arguments of `cramp.policy.Execution` for planner=policy."""
        return {"decode": self.decode, "temperature": self.temperature, "mask": self.mask,
                "shield": self.shield, "seed": self.seed, "guidance": self.guidance}


# --------------------------------------------------------------------------------------------
# Command lines of the Hydra entry points (``python -m cramp.train``, ``python -m cramp.evaluate``)
#
# Hydra composes the config before the entry point's code runs and stops at the first override
# it cannot apply (an unknown key without ``+``, a group option that does not exist, a ``+`` on a
# key that exists, an unparsable value), printing its own multi-line message with exit status 1.
# `override_problems` composes the command line beforehand with Hydra's compose API; whenever an
# override fails it records one line, repairs the override (an unknown key is force-added so the
# entry point's own check reports it with the known keys, a missing option is dropped) and
# composes again, so every problem is found in one pass. Nothing heavy is imported here.


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0].strip() if text else type(error).__name__


def _hydra_flags(argv: Sequence[str]) -> tuple[Any, list[str]] | None:
    """Hydra's own reading of ``argv`` (flags, overrides); None when Hydra should handle the
    command line alone (help, --cfg, --info, another config, shell completion)."""
    try:
        from hydra._internal.utils import get_args_parser
    except ImportError:  # pragma: no cover - Hydra moved its parser
        return None
    try:
        args = get_args_parser().parse_args(list(argv))
    except SystemExit:
        return None  # argparse already printed its usage error
    if (args.help or args.hydra_help or args.cfg or args.info or args.shell_completion
            or args.config_path or args.config_name or args.config_dir
            or args.experimental_rerun):
        return None
    return args, list(args.overrides)


def _prefix(override: Any) -> str:
    if override.is_delete():
        return "~"
    if override.is_force_add():
        return "++"
    return "+" if override.is_add() else ""


def _override_string(override: Any, value: str, prefix: str | None = None) -> str:
    """The override ``[prefix]key[@package]=value`` (``prefix`` None: the override's own)."""
    key = override.key_or_group + (f"@{override.package}" if override.package else "")
    prefix = _prefix(override) if prefix is None else prefix
    return f"{prefix}{key}" + ("" if override.is_delete() and not value else f"={value}")


def _plugin_missing(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is None
    except ImportError:  # the parent package (hydra_plugins) is missing too
        return True


def _launcher_problem(override: Any, config_dir: str) -> str | None:
    """``hydra/launcher=<option>`` whose plugin is not installed: which extra to install."""
    from pathlib import Path

    if override.key_or_group != "hydra/launcher" or override.is_delete():
        return None
    values = list(override.sweep_string_iterator()) if override.is_sweep_override() else [
        override.get_value_element_as_str()]
    for value in values:
        preset = Path(config_dir) / "hydra" / "launcher" / f"{value}.yaml"
        text = preset.read_text(encoding="utf-8") if preset.is_file() else value
        if "submitit" in text and _plugin_missing("hydra_plugins.hydra_submitit_launcher"):
            return (f"hydra/launcher={value}: needs Hydra's submitit launcher, which is not "
                    "installed; install the slurm extra: pip install 'cramp[slurm]'")
    return None


def override_problems(
    config_dir: str,
    config_name: str,
    argv: Sequence[str],
    check: Any = None,
) -> list[str]:
    """Every problem of the command line ``argv`` of a Hydra app (one line each; empty when
    Hydra composes it cleanly, in which case ``check`` is not called and the app validates the
    composed config itself).

    ``check(composed) -> list[str]`` is the app's own validation (unknown keys, ranges); it runs
    on the repaired composition when Hydra found a problem, so its problems come in the same
    list. Overrides of ``hydra.*`` are Hydra's own and are left to it (except a launcher preset
    whose plugin is missing). In multirun mode every value of a sweep over a config group is
    checked; other sweeps are composed with their first value.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException, MissingConfigException

    read = _hydra_flags(argv)
    if read is None:
        return []
    args, lines = read
    parser = OverridesParser.create()
    problems: list[str] = []
    parsed = []
    for line in lines:
        try:
            parsed.append((line, parser.parse_override(line)))
        except HydraException as err:
            problems.append(f"{line}: not a valid override ({_first_line(err)}; see "
                            "https://hydra.cc/docs/advanced/override_grammar/basic)")
    overrides: list[str] = []
    sweeps = []
    for line, override in parsed:
        if override.is_hydra_override() or override.key_or_group.startswith("hydra/"):
            problem = _launcher_problem(override, config_dir)
            if problem:
                problems.append(problem)
            continue
        if override.is_sweep_override():
            if not args.multirun:
                problems.append(f"{line}: several values need -m (multirun); for a list "
                                "write key=[a,b], for a string with commas quote it")
                continue
            if not override.is_discrete_sweep():
                continue  # interval(...): a sweeper's search space, not composable values
            values = list(override.sweep_string_iterator())
            sweeps.append((line, override, values))
            if values:
                overrides.append(_override_string(override, values[0]))
        else:
            overrides.append(line)
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=config_dir, version_base="1.3", job_name="check"):
        loader = GlobalHydra.instance().config_loader()
        for line, override, values in sweeps:
            options = loader.get_group_options(override.key_or_group)
            if options:
                missing = [v for v in values if v not in options]
                if missing:
                    problems.append(f"{line}: no option {', '.join(missing)} in group "
                                    f"{override.key_or_group!r}; choose from {', '.join(options)}")
        refused = False
        forced: list[tuple[str, str]] = []  # (line, key) force-added after "Could not override"
        composed = None
        for _ in range(len(overrides) + 2):
            try:
                composed = compose(config_name=config_name, overrides=overrides)
                break
            except MissingConfigException as err:
                refused = True
                group, _, option = str(err.missing_cfg_file or "").rpartition("/")
                index = next((i for i, o in enumerate(overrides)
                              if _key_of(parser, o) == group and option in o), None)
                choices = ", ".join(err.options or [])
                where = overrides[index] if index is not None else f"{group}={option}"
                problems.append(f"{where}: no option {option!r} in group {group!r}"
                                + (f"; choose from {choices}" if choices else ""))
                if index is None:
                    break
                del overrides[index]
            except HydraException as err:
                refused = True
                repaired = _repair(parser, overrides, str(err))
                if repaired is None:
                    problems.append(_first_line(err))
                    break
                problem, overrides, forced_key = repaired
                if problem:
                    problems.append(problem)
                if forced_key:
                    forced.append(forced_key)
        if (refused or problems) and composed is not None:
            found = [p for p in (check(composed) if check is not None else [])
                     if p not in problems]
            problems.extend(found)
            for line, key in forced:
                if not any(p.startswith(key) for p in found):
                    problems.append(f"{line}: {key} is not a key of the composed config "
                                    f"(to add it anyway: ++{line.lstrip('+')})")
    return problems


def _key_of(parser: Any, line: str) -> str | None:
    try:
        return parser.parse_override(line).key_or_group
    except Exception:  # noqa: BLE001 - unparsable lines were reported already
        return None


def _repair(
    parser: Any, overrides: list[str], text: str
) -> tuple[str | None, list[str], tuple[str, str] | None] | None:
    """``(problem or None, repaired overrides, (line, key) when force-added)`` for Hydra's
    composition error ``text``; None when the error names no override that can be repaired."""
    import re

    patterns = (
        # An unknown key without "+": force-add it; the app's check names it with the known keys.
        (r"^Could not override '([^']+)'", "unknown"),
        # "+key=value" on a key the config has: apply it as a plain override.
        (r"^Could not append to config\. An item is already at '([^']+)'", "exists"),
        (r"^Could not delete from config\. '([^']+)' does not exist", "delete"),
    )
    for pattern, what in patterns:
        match = re.search(pattern, text)
        if not match:
            continue
        key = match.group(1)
        for index, line in enumerate(overrides):
            try:
                override = parser.parse_override(line)
            except Exception:  # noqa: BLE001
                continue
            if override.key_or_group != key:
                continue
            value = override.get_value_element_as_str() if not override.is_delete() else ""
            rest = overrides[:index] + overrides[index + 1:]
            if what == "unknown":
                return None, [*rest[:index], _override_string(override, value, "++"),
                              *rest[index:]], (line, key)
            if what == "exists":
                return (f"{line}: {key} is already in the config; write {key}={value} "
                        "(no +)"), [*rest[:index], _override_string(override, value, ""),
                                    *rest[index:]], None
            return f"{line}: {key} is not in the config, nothing to delete", rest, None
    return None
