"""The checkpoint file format, read side: verified loading and finding the newest valid file.

A checkpoint is one ``torch.save`` file holding only tensors and plain Python values (dicts,
lists, tuples, str, int, float, bool, None), so it loads with ``torch.load(weights_only=True)``:
a checkpoint from a stranger cannot run code. The config it was trained with travels inside as
a YAML string, never as pickled classes.

Integrity: every file carries a SHA-256 digest over its own contents (keys, tensor bytes,
scalars). Loading recomputes it, so truncation, garbage bytes and flipped bits are all caught;
:func:`load_latest_valid` then warns and falls back to the next older file.

Inference needs only this half of the format; writing (atomic saves, the ``latest.pt`` link,
pruning) is the training package's (:mod:`cramp.training.checkpoint`), which imports it.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "FORMAT",
    "LATEST_NAME",
    "SCHEMA_VERSION",
    "CheckpointError",
    "LoadedCheckpoint",
    "checkpoint_candidates",
    "exported_summary",
    "load",
    "load_latest_valid",
    "payload_digest",
    "sealed",
    "step_checkpoints",
    "step_file_name",
]

FORMAT = "cramp-checkpoint"
SCHEMA_VERSION = 1
LATEST_NAME = "latest.pt"
_STEP_FILE = re.compile(r"^ckpt-(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be used; the message names the file and the reason."""


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A verified checkpoint: its path and its payload (the dict that was saved)."""

    path: Path
    payload: dict[str, Any]


def step_file_name(frames: int) -> str:
    """File name of the checkpoint taken after ``frames`` collected env-steps."""
    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")
    return f"ckpt-{frames:012d}.pt"


def _digest_into(h: hashlib._Hash, value: Any, where: str) -> None:
    """Feed ``value`` into ``h`` in a canonical order; reject anything not weights-only safe."""
    if isinstance(value, torch.Tensor):
        t = value.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(value, Mapping):
        h.update(f"D{len(value)}".encode())
        for key in sorted(value, key=repr):
            if not isinstance(key, (str, int)):
                raise TypeError(f"checkpoint key {key!r} at {where} is not str or int")
            h.update(f"K{key!r}".encode())
            _digest_into(h, value[key], f"{where}.{key}")
    elif isinstance(value, (list, tuple)):
        h.update(f"{'L' if isinstance(value, list) else 'U'}{len(value)}".encode())
        for i, item in enumerate(value):
            _digest_into(h, item, f"{where}[{i}]")
    elif value is None or isinstance(value, (bool, int, float, str)):
        h.update(f"S{type(value).__name__}{value!r}".encode())
    else:
        raise TypeError(
            f"checkpoint value at {where} has type {type(value).__name__}; only tensors, "
            "dicts, lists, tuples and str/int/float/bool/None are allowed (weights_only load)"
        )


def payload_digest(payload: Mapping[str, Any]) -> str:
    """SHA-256 over the canonical contents of ``payload`` (hex)."""
    h = hashlib.sha256()
    _digest_into(h, payload, "payload")
    return h.hexdigest()


def step_checkpoints(directory: Path) -> list[tuple[int, Path]]:
    """``(frames, path)`` of every ``ckpt-<frames>.pt`` in ``directory``, newest first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = []
    for entry in directory.iterdir():
        m = _STEP_FILE.match(entry.name)
        if m:
            found.append((int(m.group(1)), entry))
    return sorted(found, reverse=True)


def sealed(payload: Mapping[str, Any]) -> dict[str, Any]:
    """``payload`` with the format marker, the schema version and the content digest that
    :func:`load` checks: the one place a file's body is made loadable (training checkpoints,
    exported policies)."""
    body = {k: v for k, v in payload.items() if k != "digest"}
    body["format"] = FORMAT
    body["schema_version"] = SCHEMA_VERSION
    body["digest"] = payload_digest(body)
    return body


def load(path: Path) -> dict[str, Any]:
    """Load and verify one checkpoint file; :class:`CheckpointError` names what is wrong.

    Only ``torch.load(weights_only=True)`` is used, so a file that would execute code while
    unpickling is refused instead of run.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with open(path, "rb") as f:
            data = f.read()
        body = torch.load(io.BytesIO(data), weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path}: refused to unpickle (not a weights-only checkpoint): {err}".split("\n")[0]
        ) from err
    except Exception as err:
        # Damaged bytes fail wherever the zip reader or the weights-only unpickler happens to
        # trip (RuntimeError, EOFError, BadZipFile, but also IndexError, KeyError, ...): every
        # such failure means "unreadable", so load_latest_valid can fall back past it.
        msg = str(err).split("\n")[0]
        raise CheckpointError(f"{path}: unreadable (truncated or corrupt): {msg}") from err
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a cramp checkpoint (missing format marker)")
    if body.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(
            f"{path}: schema_version {body.get('schema_version')!r}, expected {SCHEMA_VERSION}"
        )
    stored = body.pop("digest", None)
    try:
        actual = payload_digest(body)
    except TypeError as err:
        raise CheckpointError(f"{path}: {err}") from err
    if stored != actual:
        raise CheckpointError(f"{path}: content digest mismatch (corrupt file)")
    body.pop("format")
    body.pop("schema_version")
    return body


def checkpoint_candidates(directory: Path) -> list[Path]:
    """The checkpoint files of ``directory`` in the order a resume tries them: ``latest.pt``
    (when present), then ``ckpt-*.pt`` newest first."""
    latest = directory / LATEST_NAME
    candidates = [latest] if latest.exists() else []
    candidates.extend(path for _, path in step_checkpoints(directory))
    return candidates


def load_latest_valid(directory: Path) -> LoadedCheckpoint | None:
    """The newest checkpoint in ``directory`` that verifies, or None when there is none.

    ``latest.pt`` is tried first, then ``ckpt-*.pt`` newest first; every file that fails is
    reported with a warning naming it and the reason, and the next older one is tried.
    """
    candidates = checkpoint_candidates(Path(directory))
    seen: set[tuple[int, int]] = set()
    for path in candidates:
        try:
            st = path.stat()
        except FileNotFoundError:
            continue
        inode = (st.st_dev, st.st_ino)
        if inode in seen:  # latest.pt is a hard link to the newest step file
            continue
        seen.add(inode)
        try:
            return LoadedCheckpoint(path=path, payload=load(path))
        except CheckpointError as err:
            warnings.warn(f"skipping checkpoint: {err}", RuntimeWarning, stacklevel=2)
    return None


def exported_summary(path: str | Path) -> dict[str, Any]:
    """The ``provenance`` of an exported policy file plus its ``path`` and ``size_bytes``;
    the file is verified (format, digest) first."""
    path = Path(path)
    provenance = load(path).get("provenance")
    if not isinstance(provenance, Mapping):
        raise CheckpointError(
            f"{path}: no 'provenance' record (not written by python -m cramp.export)"
        )
    return {**provenance, "path": str(path), "size_bytes": path.stat().st_size}
