"""What a CLI of dqn_patrol does before its run starts: a Ctrl-C then is one line and exit 130, no traceback."""

from __future__ import annotations

import os
import sys
from types import TracebackType

_previous_hook = sys.excepthook


def _caused_by_ctrl_c(value: BaseException | None) -> bool:
    """Whether ``value`` is a KeyboardInterrupt or was raised from one (its ``__cause__``): a Ctrl-C inside a class
    being made surfaces as "RuntimeError: Error calling __set_name__" with the KeyboardInterrupt as its cause."""
    seen: set[int] = set()
    while value is not None and id(value) not in seen:
        if isinstance(value, KeyboardInterrupt):
            return True
        seen.add(id(value))
        value = value.__cause__
    return False


def _interrupted(kind: type[BaseException], value: BaseException, tb: TracebackType | None) -> None:
    if not _caused_by_ctrl_c(value):
        _previous_hook(kind, value, tb)
        return
    print("interrupted while starting: nothing was trained or saved; run the same command to start", file=sys.stderr)
    sys.stderr.flush()
    os._exit(130)  # the shell's convention for SIGINT


def install() -> None:
    """Where the process runs ``python -m dqn_patrol.<cli>`` (``sys.argv[0]`` is "-m" while the package loads),
    a KeyboardInterrupt no handler caught (the imports, Hydra's start) ends it in one line with exit 130."""
    if sys.argv[:1] == ["-m"]:
        sys.excepthook = _interrupted
