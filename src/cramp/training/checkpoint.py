"""Crash-safe training checkpoints: the write side of the format of :mod:`cramp.policy.checkpoint`.

Write protocol (the order matters): serialise to a temp file in the same folder, flush and fsync
it, ``os.replace`` it onto ``ckpt-<frames>.pt``, fsync the folder, point ``latest.pt`` at it
(hard link swapped in with ``os.replace``), and only then prune old files. A crash at any moment
leaves the previous checkpoint loadable. Every file is sealed (format marker, schema version,
content digest) so the verifying loader catches truncation and corruption.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

# The read side of the format lives with inference (cramp.policy); training writes it.
from cramp.policy.checkpoint import (
    FORMAT,
    LATEST_NAME,
    SCHEMA_VERSION,
    CheckpointError,
    LoadedCheckpoint,
    load,
    load_latest_valid,
    payload_digest,
    sealed,
    step_checkpoints,
    step_file_name,
)

__all__ = [
    "FORMAT",
    "LATEST_NAME",
    "SCHEMA_VERSION",
    "CheckpointError",
    "LoadedCheckpoint",
    "atomic_torch_save",
    "load",
    "load_latest_valid",
    "payload_digest",
    "save",
    "sealed",
    "step_checkpoints",
    "step_file_name",
]


def _fsync_dir(directory: Path) -> None:
    # Directory fsync makes the rename itself durable; not every platform allows opening a dir.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _creation_mode() -> int:
    """The mode ``open()`` would give a new file (0o666 less the umask): ``mkstemp`` creates
    0o600, which would make exported policies unreadable to other users of a shared folder."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` to ``path`` so that readers see either the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _creation_mode())
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)


def _point_latest(directory: Path, target: Path) -> None:
    """Make ``latest.pt`` the same file as ``target``, atomically (hard link, else a copy)."""
    latest = directory / LATEST_NAME
    tmp = directory / f".{LATEST_NAME}.{os.getpid()}.tmp"
    try:
        if tmp.exists():
            tmp.unlink()
        os.link(target, tmp)
        os.replace(tmp, latest)
        _fsync_dir(directory)
    except OSError:
        if tmp.exists():
            tmp.unlink()
        # File systems without hard links get a full atomic copy instead.
        atomic_torch_save(torch.load(target, weights_only=True, map_location="cpu"), latest)


def save(directory: Path, payload: Mapping[str, Any], frames: int, keep_last: int) -> Path:
    """Write ``payload`` as ``directory/ckpt-<frames>.pt``, update ``latest.pt``, prune.

    ``keep_last`` step files survive pruning (>= 1). Pruning happens only after the new file and
    the ``latest.pt`` pointer are durable, so a failed save never removes a good checkpoint.
    """
    if keep_last < 1:
        raise ValueError(f"keep_last must be >= 1, got {keep_last}")
    directory = Path(directory)
    body = sealed(payload)
    target = directory / step_file_name(frames)
    atomic_torch_save(body, target)
    _point_latest(directory, target)
    for _, old in step_checkpoints(directory)[keep_last:]:
        try:
            old.unlink()
        except FileNotFoundError:
            pass
    return target


