"""What a checkpoint must say to run its policy: the env rules and the network's sizes.

A checkpoint (training or exported) stores the config it was trained with as a YAML string.
Running the policy needs two parts of it: ``env`` (the observation window, neighbour count and
the other rules of :class:`cramp.envs.EnvConfig`, so the policy sees what it was trained on)
and ``model`` (:class:`cramp.models.ModelConfig`, to rebuild the network). Everything else in
it (optimiser, curriculum, collectors, the random-instance distribution of training) is the
training package's business and is not parsed here, so a policy file keeps loading while
training's own schema grows.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import yaml

from cramp.envs import EnvConfig
from cramp.envs.config import RewardConfig
from cramp.models import ModelConfig

__all__ = ["StoredPolicyConfig", "stored_policy_config"]


@dataclass(frozen=True)
class StoredPolicyConfig:
    """The env rules and the model sizes a checkpoint's policy was trained with."""

    env: EnvConfig
    model: ModelConfig


def _fields_of(cls: type, raw: Any, where: str, errors: list[str]) -> dict[str, Any]:
    """The entries of ``raw`` that are fields of ``cls``; nested dataclasses converted, lists
    kept as given (the dataclasses turn them into tuples themselves)."""
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        errors.append(f"{where}: expected a mapping, got {type(raw).__name__}")
        return {}
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for field in dataclasses.fields(cls):
        if field.name not in raw:
            continue
        value = raw[field.name]
        if field.name == "reward" and cls is EnvConfig:
            value = RewardConfig(**_fields_of(RewardConfig, value, f"{where}.reward", errors))
        elif hints[field.name] is bool and not isinstance(value, bool):
            errors.append(f"{where}.{field.name}: expected true/false, got {value!r}")
            continue
        out[field.name] = value
    return out


def stored_policy_config(config_yaml: str, where: str) -> StoredPolicyConfig:
    """Parse the ``env`` and ``model`` sections of a checkpoint's ``config_yaml``.

    Keys of other sections, and keys of ``env`` that are not rules (``size``, ``density``,
    ``num_agents``: the training distribution), are ignored; missing keys take their defaults
    (files written before an option existed). A value the rules or the model reject raises
    ``ValueError`` naming ``where`` (the file) and every problem at once.
    """
    try:
        raw = yaml.safe_load(config_yaml)
    except yaml.YAMLError as err:
        raise ValueError(f"{where}: the stored config is not valid YAML: {err}") from err
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: the stored config is not a mapping")
    errors: list[str] = []
    env_fields = _fields_of(EnvConfig, raw.get("env"), "env", errors)
    model_fields = _fields_of(ModelConfig, raw.get("model"), "model", errors)
    env = model = None
    if not errors:
        try:
            env = EnvConfig(**env_fields)
            errors.extend(f"env.{problem}" for problem in env.problems())
        except (TypeError, ValueError) as err:
            errors.append(f"env: {err}")
        try:
            model = ModelConfig(**model_fields).validate()
        except (TypeError, ValueError) as err:
            errors.append(str(err))
    if errors or env is None or model is None:
        listing = "\n  - ".join(errors)
        raise ValueError(f"{where}: the stored policy config is invalid:\n  - {listing}")
    return StoredPolicyConfig(env=env, model=model)
