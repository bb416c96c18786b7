"""Plain config trees to typed dataclasses and back, collecting every problem on the way.

Hydra composes plain YAML; :func:`to_dataclass` turns a mapping into a (nested) dataclass by
its type hints, appending each wrong type or unknown key to a list of problems instead of
raising at the first one, so :func:`cramp.training.config.build_config` can report them all
at once. :func:`to_plain_dict` and :func:`flatten` go the other way (the YAML a checkpoint
stores, tensorboard's hparams). :func:`is_int`, :func:`is_number` and :func:`is_finite` are
the value tests the groups' range checks share.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any

__all__ = ["convert", "flatten", "is_finite", "is_int", "is_number", "join", "to_dataclass",
           "to_plain_dict"]


def is_int(value: Any) -> bool:
    """An integer that is not a bool (YAML ``true`` is not a count)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """An int or float that is not a bool and not NaN."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value


def is_finite(value: Any) -> bool:
    """A number (`is_number`) that is not infinite."""
    return is_number(value) and abs(value) != float("inf")


def convert(value: Any, hint: Any, path: str, errors: list[str]) -> Any:
    """``value`` converted to type ``hint``; problems are appended to ``errors``."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return convert(value, inner[0], path, errors)
        # Several arms (the curriculum's ``num_agents: int | tuple[int, int]``): a list takes
        # the sequence arm; anything else is left to the schema's own checks.
        if isinstance(value, (list, tuple)):
            for arm in inner:
                if typing.get_origin(arm) in (tuple, list):
                    return convert(value, arm, path, errors)
        return value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return to_dataclass(value, hint, path, errors)
    if origin in (tuple, list):
        return _sequence(value, origin, args, path, errors)
    if hint is bool:
        if isinstance(value, bool):
            return value
        errors.append(f"{path}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if is_int(value):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        errors.append(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if is_number(value):
            return float(value)
        errors.append(f"{path}: expected a number, got {value!r}")
        return value
    if hint is str:
        if isinstance(value, str):
            return value
        errors.append(f"{path}: expected a string, got {value!r}")
        return value
    return value


def _sequence(value: Any, origin: Any, args: tuple[Any, ...], path: str,
              errors: list[str]) -> Any:
    """A list or tuple hint: ``tuple[X, ...]``, a fixed ``tuple[X, Y]`` or ``list[X]``."""
    if not isinstance(value, (list, tuple)):
        errors.append(f"{path}: expected a list, got {value!r}")
        return value
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        items = [convert(v, args[0], f"{path}[{i}]", errors) for i, v in enumerate(value)]
    elif origin is tuple and args:
        if len(value) != len(args):
            errors.append(f"{path}: expected {len(args)} items, got {len(value)}")
            return tuple(value)
        items = [convert(v, a, f"{path}[{i}]", errors) for i, (v, a) in
                 enumerate(zip(value, args, strict=True))]
    else:
        item_hint = args[0] if args else Any
        items = [convert(v, item_hint, f"{path}[{i}]", errors) for i, v in enumerate(value)]
    return tuple(items) if origin is tuple else list(items)


def to_dataclass(value: Any, cls: type, path: str, errors: list[str]) -> Any:
    """An instance of dataclass ``cls`` from a mapping of its fields (null: the defaults);
    unknown keys and wrong types go to ``errors``, and the defaults stand in for them."""
    if isinstance(value, cls):
        return value
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        errors.append(f"{path}: expected a mapping of {cls.__name__} fields, got {value!r}")
        return cls()
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(value) - set(fields))
    for name in unknown:
        errors.append(
            f"{join(path, name)}: unknown key (known keys of {path or 'the config'}: "
            f"{', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name in fields:
        if name in value:
            kwargs[name] = convert(value[name], hints[name], join(path, name), errors)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        errors.append(f"{path or 'config'}: {err}")
        return cls()


def join(path: str, name: str) -> str:
    """The dotted key ``path.name`` (``name`` at the root)."""
    return f"{path}.{name}" if path else name


def to_plain_dict(cfg: Any) -> Any:
    """Dataclasses to nested dicts/lists of plain values (for YAML, hparams and checkpoints)."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_plain_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_plain_dict(v) for v in cfg]
    if isinstance(cfg, Mapping):
        return {k: to_plain_dict(v) for k, v in cfg.items()}
    return cfg


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; lists become strings (tensorboard hparams)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, (list, tuple)):
            out[name] = str(list(value))
        elif value is None:
            out[name] = "null"
        else:
            out[name] = value
    return out
