"""The CRAMP policy shipped inside the package.

``cramp.solve(instance, planner="policy")`` and ``python -m cramp.evaluate planner=policy``
use this file when no ``checkpoint`` is given. It is a policy-only checkpoint written by
``python -m cramp.export`` (:func:`cramp.training.export.export_policy`): the training config
as YAML, the network weights in half precision and a ``provenance`` record of the run and the
command that produced it (docs/training.md, "Exporting and the shipped policy").

``cramp.pretrained`` is this module under its older name.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Any

from cramp.policy.checkpoint import exported_summary

__all__ = ["DEFAULT_POLICY", "default_policy_path", "describe_default_policy"]

# Installed packages (wheel or editable) are plain folders, so the resource is a real file.
DEFAULT_POLICY = importlib.resources.files("cramp") / "data" / "policy" / "cramp-default.pt"


def default_policy_path() -> Path:
    """The shipped policy file; ``FileNotFoundError`` when this installation holds none."""
    path = Path(str(DEFAULT_POLICY))
    if not path.is_file():
        raise FileNotFoundError(
            f"the shipped CRAMP policy is missing ({path} does not exist); pass a trained "
            "checkpoint instead: cramp.solve(instance, planner='policy', "
            "checkpoint='runs/<run>/checkpoints/latest.pt') or "
            "python -m cramp.evaluate planner=policy checkpoint=<file or run folder>"
        )
    return path


def describe_default_policy() -> dict[str, Any]:
    """The ``provenance`` record of the shipped policy (source run, frames, wall time, command,
    dtype, versions) plus ``path`` and ``size_bytes`` of the file, which is verified first."""
    return exported_summary(default_policy_path())
