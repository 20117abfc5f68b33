"""Atomic files: a checkpoint or a result is written to a temporary file beside it, then renamed.

A rename within one directory is atomic on POSIX, so a reader (or a run started again after SIGKILL) sees
either the previous complete file or the new complete file, never a half-written one.

A checkpoint file is ``MAGIC``, the SHA-256 of the payload, then the payload (``torch.save`` of the state): a
changed or truncated file fails the digest and is refused, never loaded with other numbers. The payload is
loaded with torch's restricted unpickler (``weights_only=True``), which builds tensors, numpy arrays of plain
dtypes and Python containers and numbers only: nothing in a run directory can run code when it is loaded.

Every file read from a run directory is read by :func:`read_run_file`: it must be a regular file (a FIFO, a
device, a directory or a link to ``/dev/zero`` is refused before a byte is read) no larger than a bound the caller
gives, which for a checkpoint is what the run's own shapes allow (:func:`dqn_patrol.run.schema.checkpoint_bound`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import stat
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dqn_patrol.run.lock import RunDirBusy, run_dir_lock

__all__ = [
    "MAGIC",
    "CheckpointError",
    "RunDirBusy",
    "RunFileError",
    "load_checkpoint",
    "read_run_file",
    "run_dir_lock",
    "save_checkpoint",
    "write_json",
    "write_npy",
]


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file."""


class RunFileError(CheckpointError):
    """A file of a run dir that is not what the run writes there (not a regular file, too large); names it."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device")):
        if test(mode):
            return name
    return "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a regular file"


def check_regular(path: Path, max_bytes: int | None = None, what: str = "file") -> os.stat_result:
    """Raise :class:`RunFileError` unless ``path`` (a link followed) is a regular file of at most ``max_bytes``."""
    try:
        st = os.stat(path)
    except OSError as err:
        raise RunFileError(f"{what} {path} cannot be read ({err.strerror})") from None
    _check_stat(path, st, max_bytes, what)
    return st


def _check_stat(path: Path, st: os.stat_result, max_bytes: int | None, what: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise RunFileError(
            f"{what} {path} is {_kind(st.st_mode)}, not a regular file: it is not what dqn_patrol writes there; "
            "remove it (or use a new run dir)"
        )
    if max_bytes is not None and st.st_size > max_bytes:
        raise RunFileError(
            f"{what} {path} is {st.st_size:,} bytes, more than this run can write there ({max_bytes:,} bytes at "
            "most, from its shapes); it is not this run's: remove it (or use a new run dir)"
        )


def read_run_file(path: Path, max_bytes: int, what: str = "file") -> bytes:
    """The bytes of ``path`` if it is a regular file of at most ``max_bytes`` (checked on the open descriptor, so
    a FIFO never blocks and a file swapped in between is still checked); :class:`RunFileError` naming it else."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as err:
        raise RunFileError(f"{what} {path} cannot be read ({err.strerror})") from None
    try:
        _check_stat(path, os.fstat(fd), max_bytes, what)
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as fh:
        try:
            data = fh.read(max_bytes + 1)
        except OSError as err:
            raise RunFileError(f"{what} {path} cannot be read ({err.strerror})") from None
    if len(data) > max_bytes:
        raise RunFileError(f"{what} {path} grew past {max_bytes:,} bytes while it was read; remove it")
    return data


def _atomic_write(path: Path, write: Callable[[Any], object]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as err:  # name the file the run could not write, not its temporary one
        tmp.unlink(missing_ok=True)
        raise OSError(err.errno, f"{err.strerror} (writing it)", str(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)  # a failed write (disk full, a kill signal raised here) leaves nothing behind
        raise


MAGIC = b"dqn_patrol checkpoint\n"


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getvalue()
    _atomic_write(path, lambda fh: fh.write(MAGIC + hashlib.sha256(payload).digest() + payload))


# What a checkpoint may hold besides tensors and plain Python values: numpy arrays of these dtypes.
_DTYPES = (np.float32, np.float64, np.int64, np.int32, np.int8, np.uint8, np.bool_)
SAFE_GLOBALS = [
    np._core.multiarray._reconstruct,  # type: ignore[attr-defined]
    np.ndarray,
    np.dtype,
    bytes,  # an array's raw data
    *(type(np.dtype(d)) for d in _DTYPES),
]


# Containers inside containers a checkpoint may hold (seeds/<s>/agent/optimizer/<buffer>/<name> is 6 deep).
MAX_DEPTH = 12
# The bound on a checkpoint read without knowing its run (evaluate, before the config it holds is known).
ANY_CHECKPOINT_BYTES = 1 << 34


def too_deep(value: object, limit: int = MAX_DEPTH) -> bool:
    """Whether containers nest more than ``limit`` deep in ``value`` (walked without recursion)."""
    stack: list[tuple[object, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = [*item.keys(), *item.values()]
        elif isinstance(item, list | tuple | set):
            children = item
        else:
            continue
        if depth >= limit:
            return True
        stack.extend((c, depth + 1) for c in children)
    return False


def load_checkpoint(path: Path, max_bytes: int = ANY_CHECKPOINT_BYTES) -> dict[str, Any]:
    """The state in checkpoint ``path``, a regular file of at most ``max_bytes`` whose checksum matches, loaded
    without running code, its containers at most ``MAX_DEPTH`` deep; :class:`CheckpointError` naming it else."""
    data = read_run_file(path, max_bytes, "checkpoint")
    if not data.startswith(MAGIC):  # no version has written another header: this file is no checkpoint at all
        raise CheckpointError(f"{path} is not a dqn_patrol checkpoint (a run dir's checkpoint.pt)")
    digest, payload = data[len(MAGIC) : len(MAGIC) + 32], data[len(MAGIC) + 32 :]
    if hashlib.sha256(payload).digest() != digest:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated (its checksum does not match); "
            "delete it to start this run again from scratch"
        )
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS):
            state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights_only" in str(err) or "Unsupported global" in str(err):
            raise CheckpointError(
                f"checkpoint {path} holds objects other than arrays, tensors and plain values; refusing to load it "
                "(it was not written by dqn_patrol)"
            ) from None
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated (UnpicklingError); delete it to start this run again"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, zipfile.BadZipFile, MemoryError) as err:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({err.__class__.__name__}); "
            "delete it to start this run again from scratch"
        ) from None
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"checkpoint {path} is not a dqn_patrol checkpoint")
    if too_deep(state):
        raise CheckpointError(f"checkpoint {path} nests containers more than {MAX_DEPTH} deep: not a dqn_patrol state")
    return state


def write_json(path: Path, data: dict[str, Any]) -> None:
    _atomic_write(path, lambda fh: fh.write((json.dumps(data, indent=2, sort_keys=True) + "\n").encode()))


def write_npy(path: Path, array: np.ndarray) -> None:
    _atomic_write(path, lambda fh: np.save(fh, array))
