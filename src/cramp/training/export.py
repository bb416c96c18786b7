"""Export a training checkpoint as a small, policy-only file.

A training checkpoint carries the optimizer, the loss module (a second copy of the network), the
RNG streams and the counters; a user who only wants to *run* the policy needs the network and
the config that builds it. :func:`export_policy` keeps exactly that, casts the floating-point
weights to a smaller dtype (half precision by default) and adds a ``provenance`` record of
where the weights came from (the run, its frames and wall time, the command).

The file is a checkpoint in the same format (``format``, ``schema_version``, SHA-256 ``digest``;
see :mod:`cramp.policy.checkpoint`), so ``checkpoint.load`` verifies it and
:func:`cramp.policy.load_policy` runs it unchanged: ``load_state_dict`` copies the
half-precision tensors into the network's float32 parameters.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import torch

from cramp import __version__
from cramp.models import build_policy
from cramp.policy.checkpoint import exported_summary
from cramp.policy.loading import resolve_checkpoint
from cramp.policy.stored import stored_policy_config
from cramp.training import checkpoint as ckpt

__all__ = ["DTYPES", "MAX_POLICY_BYTES", "export_policy", "exported_summary"]

# The repository ships the weights in git, so the file is kept small (at most 20 MB).
MAX_POLICY_BYTES = 20 * 1024 * 1024

DTYPES: dict[str, torch.dtype] = {
    "float16": torch.float16,
    "bfloat16": torch.bfloat16,
    "float32": torch.float32,
}

# Counters of the training loop's checkpoint (loop.py: payload["counters"]) carried over, as
# provenance key <- counter name.
_COUNTERS = {
    "frames": "frames",
    "iterations": "iteration",
    "agent_steps": "agent_steps",
    "wall_s": "wall_s",
    "checkpoint_reason": "reason",
}
# Fields describing the training run; re-exporting an exported file keeps them.
_TRAINING_FIELDS = (*_COUNTERS, "command", "notes")



def _as_dtype(dtype: torch.dtype | str) -> torch.dtype:
    if isinstance(dtype, str):
        if dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
        return DTYPES[dtype]
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype must be a floating-point torch dtype, got {dtype!r}")
    return dtype


def _cast_state(model: Mapping[str, Any], dtype: torch.dtype, where: Path) -> dict[str, Any]:
    """A compact copy of ``model`` with floating tensors in ``dtype``; integer buffers (e.g. the
    policy version tag) unchanged. Refuses a cast that turns finite weights into inf (a float16
    overflow, |w| > 65504)."""
    out: dict[str, Any] = {}
    for name, value in model.items():
        if not isinstance(value, torch.Tensor):
            out[name] = value
            continue
        # clone(): a view would drag its whole storage into the file.
        tensor = value.detach().cpu()
        if tensor.is_floating_point():
            cast = tensor.to(dtype).clone()
            if bool(torch.isfinite(tensor).all()) and not bool(torch.isfinite(cast).all()):
                raise ValueError(
                    f"{where}: weight '{name}' overflows {dtype} (max |w| "
                    f"{tensor.abs().max().item():.4g}); export with a wider dtype"
                )
            out[name] = cast
        else:
            out[name] = tensor.clone()
    return out


def _parameter_count(config_yaml: str, model: Mapping[str, Any], where: Path) -> int:
    """Rebuild the network from the stored config and load ``model`` into it (strictly), so a
    file that ``load_policy`` could not run is never written; returns its parameter count."""
    network = build_policy(stored_policy_config(config_yaml, str(where)).model, 1).network
    try:
        network.load_state_dict(model)
    except RuntimeError as err:
        raise ValueError(
            f"{where}: 'model' does not fit the network its config builds: {err}"
        ) from err
    return sum(p.numel() for p in network.parameters())


def _provenance(
    source: Path,
    payload: Mapping[str, Any],
    model: Mapping[str, Any],
    dtype: torch.dtype,
    parameters: int,
    command: str | None,
    notes: str | None,
) -> dict[str, str | int | float]:
    record: dict[str, str | int | float] = {}
    previous = payload.get("provenance")
    if isinstance(previous, Mapping):  # re-exporting an exported file: keep its run's record
        record.update({k: previous[k] for k in _TRAINING_FIELDS if k in previous})
    counters = payload.get("counters")
    if isinstance(counters, Mapping):
        for key, name in _COUNTERS.items():
            value = counters.get(name)
            if isinstance(value, (str, int, float)) and not isinstance(value, bool):
                record[key] = value
    if command is not None:
        record["command"] = str(command)
    if notes is not None:
        record["notes"] = str(notes)
    # The digest the source file stores (checkpoint.load verified it, then dropped it).
    stored = {**payload, "format": ckpt.FORMAT, "schema_version": ckpt.SCHEMA_VERSION}
    record.update({
        "source": str(source),
        "source_digest": ckpt.payload_digest(stored),
        "exported_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "dtype": str(dtype).removeprefix("torch."),
        "parameters": int(parameters),
        "model_sha256": ckpt.payload_digest(model),
        "torch_version": str(torch.__version__),
        "cramp_version": str(__version__),
    })
    return record


def export_policy(
    source: str | Path,
    out: str | Path,
    *,
    dtype: torch.dtype | str = torch.float16,
    command: str | None = None,
    notes: str | None = None,
    max_bytes: int = MAX_POLICY_BYTES,
) -> Path:
    """Write the policy of ``source`` to ``out`` as a policy-only checkpoint; return ``out``.

    ``source`` is a checkpoint file, a run dir or its ``checkpoints/`` folder (the newest valid
    checkpoint, as ``load_policy`` resolves it). ``out`` holds ``config_yaml``, ``model`` (the
    network's floating tensors in ``dtype``) and ``provenance``: ``source``, ``source_digest``,
    the run's ``frames``, ``iterations``, ``agent_steps``, ``wall_s`` and ``checkpoint_reason``
    when the source records them, ``command`` and ``notes`` when given, ``exported_at`` (UTC),
    ``dtype``, ``parameters``, ``model_sha256``, ``torch_version``, ``cramp_version``; no
    optimizer, loss state or RNG. The write is atomic. A file larger than ``max_bytes`` is
    refused with ``ValueError`` before anything is written (an existing ``out`` is kept).
    """
    if source is None:
        raise ValueError("export_policy: 'source' must be a checkpoint file or a run folder")
    if isinstance(max_bytes, bool) or not isinstance(max_bytes, int) or max_bytes < 1:
        raise ValueError(f"max_bytes must be an integer >= 1, got {max_bytes!r}")
    dtype = _as_dtype(dtype)
    src = resolve_checkpoint(source)
    out = Path(out)
    if out.exists() and out.samefile(src):
        raise ValueError(f"export_policy: out {out} is the source checkpoint itself")
    payload = ckpt.load(src)
    config_yaml = payload.get("config_yaml")
    model = payload.get("model")
    if not isinstance(config_yaml, str) or not isinstance(model, Mapping):
        raise ckpt.CheckpointError(
            f"{src}: no policy in it (needs a 'config_yaml' string and a 'model' state_dict)"
        )
    cast = _cast_state(model, dtype, src)
    parameters = _parameter_count(config_yaml, cast, src)
    body = ckpt.sealed({
        "config_yaml": config_yaml,
        "model": cast,
        "provenance": _provenance(src, payload, cast, dtype, parameters, command, notes),
    })
    # Measured in memory first, so an oversized export never replaces a good file at `out`.
    buffer = io.BytesIO()
    torch.save(body, buffer)
    size = buffer.getbuffer().nbytes
    if size > max_bytes:
        raise ValueError(
            f"export_policy: {out} would be {size:,} bytes ({size / 2**20:.1f} MiB), over the "
            f"limit of {max_bytes:,} bytes ({max_bytes / 2**20:.1f} MiB); use dtype=float16 "
            "or a smaller model"
        )
    ckpt.atomic_torch_save(body, out)
    ckpt.load(out)  # read back through the verifying loader: the file on disk is usable
    return out
