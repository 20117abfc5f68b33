"""One writer per run dir, whatever the directory: a lock on the directory itself and on every dir above it.

A writer holds an exclusive ``flock`` on its run dir, opened read-only as a directory (no lock file, so nothing
can be deleted to let a second writer in), and a shared one on every directory above it. So a second writer of
the same dir, a writer of a dir below it (a single run in ``R/seed0`` while a batch writes ``R``) and a writer of
a dir above it (a batch on ``R`` while a run writes ``R/seed0``) cannot take their locks, and are refused in one
line. Shared locks never conflict with each other: runs side by side under one parent do not see one another.
The kernel releases every lock when the process ends, even by SIGKILL.

The locks are taken top down, so two writers racing for nested dirs cannot both win. Directories this process
may not open (another user's, unreadable) are passed over: nobody who can write a run there is refused by them.
"""

from __future__ import annotations

import errno
import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


class RunDirBusy(RuntimeError):
    """Another process is writing this run directory, one above it or one below it."""

    @staticmethod
    def message(run_dir: Path, owner: Path | None = None) -> str:
        if owner is not None and owner != run_dir:
            return (
                f"{run_dir}: {owner}, a dir above it, is being written by another process (a run owns every dir "
                "below its run dir); wait for it or use a hydra.run.dir outside it"
            )
        return (
            f"{run_dir} is being written by another process (or a dir below it is); wait for it or use another "
            "hydra.run.dir"
        )


class RunDirError(OSError):
    """A path that cannot be a run dir (a file, under a file, a symlink loop, read-only); one line naming it."""


# The run dirs this process holds (resolved): their descriptors and how many holders (the CLI's pre-check takes
# the lock before Hydra writes anything, the training loop takes it again).
_held: dict[Path, tuple[list[int], int]] = {}


def resolve(run_dir: Path, key: str = "hydra.run.dir") -> Path:
    """``run_dir`` absolute, every symlink of it followed; a :class:`RunDirError` where it cannot be."""
    try:
        return Path(os.path.abspath(run_dir)).resolve()
    except (RuntimeError, OSError) as err:  # a symlink loop: RuntimeError up to Python 3.12, OSError after
        raise RunDirError(f"{key}={run_dir}: cannot be a run dir (a symlink loop: {err})") from None


def _lock(path: Path, exclusive: bool) -> int | None:
    """A descriptor of directory ``path`` holding its lock; None where it cannot be opened or flock does not work
    there; BlockingIOError where another process holds a conflicting lock."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise
    except OSError:  # a filesystem without flock on directories
        os.close(fd)
        return None
    return fd


def _lock_file(path: Path) -> int | None:
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise
    except OSError:
        os.close(fd)
        return None
    return fd


def _make(d: Path, run_dir: Path, key: str) -> None:
    try:
        d.mkdir()
    except FileExistsError:
        if not d.is_dir():
            what = "is a file" if d == run_dir else f"is under {d}, which is a file"
            raise RunDirError(f"{key}={run_dir}: cannot be a run dir ({run_dir} {what})") from None
    except OSError as err:
        why = err.strerror or err.__class__.__name__
        if err.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            why += ": a read-only place"
        elif err.errno == errno.ENOTDIR:
            why = f"it is under a file ({err.strerror})"
        raise RunDirError(f"{key}={run_dir}: cannot be a run dir ({d}: {why})") from None


def acquire(run_dir: Path, key: str = "hydra.run.dir") -> None:
    """Hold ``run_dir`` for this process (creating it), or raise :class:`RunDirBusy` / :class:`RunDirError` (naming
    ``key``) having created nothing. Taken again by the same process, it only counts the holder."""
    real = resolve(run_dir, key)
    if real in _held:
        mine, count = _held[real]
        _held[real] = (mine, count + 1)
        return
    if real.exists() and not real.is_dir():
        raise RunDirError(f"{key}={run_dir}: cannot be a run dir ({run_dir} is a file)")
    fds: list[int] = []
    created: list[Path] = []
    try:
        for d in [*reversed(real.parents), real]:
            if not d.exists():
                _make(d, run_dir, key)
                created.append(d)
            elif not d.is_dir():
                raise RunDirError(f"{key}={run_dir}: cannot be a run dir (it is under {d}, a file)")
            try:
                fd = _lock(d, exclusive=d == real)
            except BlockingIOError:
                raise RunDirBusy(RunDirBusy.message(run_dir, None if d == real else d)) from None
            if fd is None and d == real:  # no flock on directories here: a lock file inside it instead
                fd = _lock_file(real / ".lock")
            if fd is not None:
                fds.append(fd)
        if not os.access(real, os.W_OK):
            raise RunDirError(f"{key}={run_dir}: cannot be a run dir (it is read-only here)")
    except BaseException:
        for fd in fds:
            os.close(fd)
        for d in reversed(created):  # nothing left behind by a refused run
            with suppress(OSError):
                d.rmdir()
        raise
    _held[real] = (fds, 1)


def hold_sweep_dir(sweep_dir: Path) -> None:
    """For a ``-m`` sweep into ``sweep_dir``: refused (:class:`RunDirBusy`) while any process writes it, a dir
    below it (a job of another sweep, a run) or a dir above it; else it is held, with a shared lock, until this
    process ends. So a second sweep or run into it is refused before Hydra writes a job's ``.hydra/`` there, while
    this sweep's own jobs, here or in other processes, take their dirs' locks below it (shared ones on it)."""
    acquire(sweep_dir, "hydra.sweep.dir")
    fds, _ = _held[resolve(sweep_dir)]
    if not fds:  # no flock here at all: nothing to hold
        return
    try:  # exclusive while it was checked, shared while the sweep runs (the last descriptor is the dir's own)
        fcntl.flock(fds[-1], fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:  # the conversion is not atomic: another writer came in between
        release(sweep_dir)
        raise RunDirBusy(RunDirBusy.message(sweep_dir)) from None


def release(run_dir: Path) -> None:
    """Drop one hold of ``run_dir``; the locks go with the last."""
    real = resolve(run_dir)
    if real not in _held:
        return
    fds, count = _held.pop(real)
    if count > 1:
        _held[real] = (fds, count - 1)
        return
    for fd in fds:
        os.close(fd)


def held(run_dir: Path) -> bool:
    """Whether this process holds ``run_dir``."""
    return resolve(run_dir) in _held


@contextmanager
def run_dir_lock(run_dir: Path) -> Iterator[None]:
    """Hold ``run_dir`` (see :func:`acquire`) while the block runs."""
    acquire(run_dir)
    try:
        yield
    finally:
        release(run_dir)
