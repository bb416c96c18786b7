"""Finding and loading a policy: a checkpoint file, a run folder or the shipped default.

The network is rebuilt from the file's own stored config (:mod:`cramp.policy.stored`) and its
weights load through the verifying, weights-only reader (:mod:`cramp.policy.checkpoint`), so a
training checkpoint and an exported half-precision file load the same way:
``load_state_dict`` copies the stored tensors into the network's float32 parameters.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

from cramp.models import CrampModules, build_policy
from cramp.policy import checkpoint as ckpt
from cramp.policy import pretrained
from cramp.policy.stored import StoredPolicyConfig, stored_policy_config

__all__ = ["load_policy", "resolve_checkpoint"]


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.samefile(b)
    except OSError:  # pruned by a concurrent save in between
        return False


def resolve_checkpoint(checkpoint: str | os.PathLike[str] | None) -> Path:
    """The checkpoint file that ``checkpoint`` names, as an absolute path.

    ``None`` is the shipped policy (:func:`cramp.policy.pretrained.default_policy_path`, which
    raises ``FileNotFoundError`` when the package holds none). Otherwise ``checkpoint`` may be a
    run dir, its ``checkpoints/`` folder or a ``.pt`` file; for a folder the newest valid
    checkpoint is used (falling back past corrupt ones, as resume does), named by its
    ``ckpt-<frames>.pt`` file rather than the ``latest.pt`` link.
    """
    if checkpoint is None:
        return pretrained.default_policy_path().resolve()
    path = Path(checkpoint)
    if path.is_dir():
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = ckpt.load_latest_valid(folder)
        if found is None:
            raise ckpt.CheckpointError(f"{folder}: no valid checkpoint")
        path = found.path
        # latest.pt is a hard link that the next save swaps; name the step file it points at,
        # which never changes (and says how many frames it holds).
        if path.name == ckpt.LATEST_NAME:
            same = [f for _, f in ckpt.step_checkpoints(folder) if _same_file(f, path)]
            path = same[0] if same else path
    if not path.is_file():
        raise ckpt.CheckpointError(f"{path}: no such checkpoint file")
    return path.resolve()


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int, num_agents: int) -> tuple[StoredPolicyConfig, CrampModules]:
    payload = ckpt.load(Path(path))
    config_yaml = payload.get("config_yaml")
    model = payload.get("model")
    if not isinstance(config_yaml, str) or not isinstance(model, dict):
        raise ckpt.CheckpointError(
            f"{path}: no policy in it (needs a 'config_yaml' string and a 'model' state_dict)"
        )
    config = stored_policy_config(config_yaml, path)
    modules = build_policy(config.model, num_agents)
    try:
        modules.network.load_state_dict(model)
    except RuntimeError as err:
        raise ckpt.CheckpointError(
            f"{path}: the weights do not fit the network its config builds: {err}"
        ) from err
    modules.network.eval()
    return config, modules


def load_policy(
    checkpoint: str | os.PathLike[str] | None, num_agents: int
) -> tuple[StoredPolicyConfig, CrampModules]:
    """The stored env rules and model sizes of ``checkpoint`` and its network for
    ``num_agents`` agents (cached per file version; the same objects for repeated calls).

    ``checkpoint`` is resolved by :func:`resolve_checkpoint` (``None``: the shipped policy).
    Raises :class:`cramp.policy.checkpoint.CheckpointError` naming the file when it is missing,
    corrupt, foreign or holds no policy, and ``ValueError`` when its stored config is invalid.
    """
    resolved = resolve_checkpoint(checkpoint)
    return _load(str(resolved), resolved.stat().st_mtime_ns, int(num_agents))
