"""Crash-safe training checkpoints: the write side of the format of :mod:`cramp.policy.checkpoint`.

Write protocol (the order matters): serialise to a temp file in the same folder, flush and fsync
it, ``os.replace`` it onto ``ckpt-<frames>.pt``, fsync the folder, point ``latest.pt`` at it
(hard link swapped in with ``os.replace``), and only then prune old files. A crash at any moment
leaves the previous checkpoint loadable. Every file is sealed (format marker, schema version,
content digest) so the verifying loader catches truncation and corruption.

Unreadable files are never overwritten: :func:`load_latest_valid` (what ``resume=true`` calls)
renames every checkpoint that fails verification to ``<name>.unreadable`` (``.unreadable.1``,
... when taken) and names the new path in its warning, so neither the next save (which would
replace ``latest.pt`` or a ``ckpt-<frames>.pt`` of the same frame count) nor pruning can destroy
what may still be recovered by hand. When a file cannot be moved aside the run is refused
(:class:`CheckpointError`) instead of started over it.
"""

from __future__ import annotations

import os
import tempfile
import warnings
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
    checkpoint_candidates,
    load,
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
    "set_aside",
    "step_checkpoints",
    "step_file_name",
    "UNREADABLE_SUFFIX",
]

UNREADABLE_SUFFIX = ".unreadable"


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


def set_aside(path: Path, suffix: str = UNREADABLE_SUFFIX) -> Path:
    """Rename the unreadable checkpoint ``path`` to ``<name>.unreadable`` (``.unreadable.<n>``
    when that exists; another ``suffix`` for files set aside for another reason) in the same
    folder; returns the new path. Raises :class:`CheckpointError` when it cannot be moved (the
    caller must not write over it)."""
    path = Path(path)
    target = path.with_name(path.name + suffix)
    n = 1
    while target.exists() or target.is_symlink():
        target = path.with_name(f"{path.name}{suffix}.{n}")
        n += 1
    try:
        try:
            # A hard link then an unlink: never replaces a file that appeared at ``target``.
            os.link(path, target)
        except OSError:
            if target.exists():
                raise
            os.rename(path, target)  # file systems without hard links
        else:
            os.unlink(path)
    except OSError as err:
        try:
            if target.exists() and path.exists() and os.path.samefile(path, target):
                os.unlink(target)
        except OSError:
            pass
        raise CheckpointError(
            f"{path} could not be moved aside to {target} "
            f"({err.strerror or err}); move or delete it yourself, or start with resume=false"
        ) from err
    _fsync_dir(path.parent)
    return target


def load_latest_valid(
    directory: Path, set_aside_unreadable: bool = True
) -> LoadedCheckpoint | None:
    """The newest checkpoint in ``directory`` that verifies, or None when there is none.

    ``latest.pt`` is tried first, then ``ckpt-*.pt`` newest first. Every file that fails is
    reported with a warning naming it and the reason, and (``set_aside_unreadable``, the
    default: the training run is about to write into ``directory``) moved to
    ``<name>.unreadable`` by :func:`set_aside`, every name of it: ``latest.pt`` is a hard link
    to a step file, so both names go. The read-only lookup of inference is
    :func:`cramp.policy.checkpoint.load_latest_valid`.
    """
    directory = Path(directory)
    candidates = checkpoint_candidates(directory)
    bad: dict[tuple[int, int], Path] = {}
    for path in candidates:
        try:
            st = path.stat()
        except FileNotFoundError:
            continue
        inode = (st.st_dev, st.st_ino)
        if inode in bad:  # another name of a file that already failed
            if set_aside_unreadable:
                moved = set_aside(path)
                warnings.warn(f"skipping checkpoint: {path} is the same unreadable file as "
                              f"{bad[inode]}; moved it to {moved}", RuntimeWarning, stacklevel=2)
            continue
        try:
            return LoadedCheckpoint(path=path, payload=load(path))
        except CheckpointError as err:
            if not path.exists():  # pruned by a concurrent save in between
                continue
            bad[inode] = path
            where = ""
            if set_aside_unreadable:
                where = f"; moved it to {set_aside(path)}"
            warnings.warn(f"skipping checkpoint: {err}{where}", RuntimeWarning, stacklevel=2)
    return None

