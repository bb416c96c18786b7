"""Where the Hydra config tree lives: ``cramp/conf`` in an installed wheel (pyproject's
force-include packages the repo's ``conf/`` there), else the repo's ``conf/`` (editable
installs). Entry points (`cramp.train`, `cramp.evaluate`) take their ``config_path`` from here;
the packages read their presets from it (`load_option`, `OptionPresets`: ``MODEL_PRESETS`` and
``LOSS_PRESETS`` are the ``conf/model`` and ``conf/loss`` files). It imports nothing of cramp,
so every layer may use it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from importlib import resources
from pathlib import Path
from typing import Any, cast


def config_dir(*parts: str) -> str:
    """Absolute path of the config tree, or of a sub-folder of it (``config_dir("evaluate")``).

    Raises ``FileNotFoundError`` naming both places looked at when neither exists.
    """
    packaged = Path(str(resources.files("cramp"))) / "conf"
    repo = Path(__file__).resolve().parents[2] / "conf"
    for root in (packaged, repo):
        candidate = root.joinpath(*parts)
        if candidate.is_dir():
            return str(candidate)
    looked = " and ".join(str(root.joinpath(*parts)) for root in (packaged, repo))
    raise FileNotFoundError(f"cramp's config tree is missing: looked for {looked}")


def option_names(group: str) -> list[str]:
    """The options of a config group: the ``conf/<group>/*.yaml`` file names, sorted."""
    return sorted(path.stem for path in Path(config_dir(group)).glob("*.yaml"))


def load_option(group: str, name: str) -> dict[str, Any]:
    """``conf/<group>/<name>.yaml`` as a plain mapping, as Hydra composes it inside its group:
    the options its ``defaults:`` list names (same group) first, then its own keys on top
    (``_self_`` last unless the list places it). Interpolations are left unresolved.

    Raises ``ValueError`` for an unknown option (naming the known ones) or a defaults entry
    that leaves the group (``override /x: y``; only experiments do that).
    """
    from omegaconf import OmegaConf

    path = Path(config_dir(group)) / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(
            f"unknown {group} option {name!r}; choose one of {option_names(group)}"
        )
    node = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    assert isinstance(node, dict), path
    defaults = node.pop("defaults", [])
    if "_self_" not in defaults:
        defaults = [*defaults, "_self_"]
    merged: Any = OmegaConf.create({})
    for entry in defaults:
        if not isinstance(entry, str):
            raise ValueError(f"{path}: defaults entry {entry!r} leaves the {group} group")
        part = node if entry == "_self_" else load_option(group, entry)
        merged = OmegaConf.merge(merged, OmegaConf.create(part))
    plain = OmegaConf.to_container(merged, resolve=False)
    assert isinstance(plain, dict)
    return cast(dict[str, Any], plain)  # YAML mapping keys


class OptionPresets(Mapping[str, Any]):
    """A read-only mapping ``option name -> dataclass`` over the YAML options of a config
    group (``MODEL_PRESETS``, ``LOSS_PRESETS``): the YAML files are the one source, read on
    first use. ``build`` turns a plain mapping into the dataclass."""

    def __init__(self, group: str, build: Callable[[dict[str, Any]], Any]) -> None:
        self._group = group
        self._build = build
        self._cache: dict[str, Any] | None = None

    def _items(self) -> dict[str, Any]:
        if self._cache is None:
            self._cache = {
                name: self._build(load_option(self._group, name))
                for name in option_names(self._group)
            }
        return self._cache

    def __getitem__(self, name: str) -> Any:
        return self._items()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._group!r}: {sorted(self._items())})"
