"""``python -m experiments.final_kill WRITE OVERRIDE...``: ``python -m dqn_patrol.train OVERRIDE...`` that SIGKILLs
itself just after the first time it writes the end's file WRITE (``checkpoint.pt`` when finished, ``losses.npy`` or
``metrics.json``): a kill inside the final writes, at a known instant, for the tests and ``make faults``."""

from __future__ import annotations

import os
import runpy
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

FINAL_WRITES = ("checkpoint.pt", "losses.npy", "metrics.json")


def killing(write: Callable[..., Any], name: str) -> Callable[..., Any]:
    """``write`` that SIGKILLs the process once it has written ``name`` (a checkpoint: only a finished one)."""

    def wrapped(path: Path, *args: Any, **kwargs: Any) -> Any:
        out = write(path, *args, **kwargs)
        if path.name == name and (name != "checkpoint.pt" or args[0].get("finished")):
            os.kill(os.getpid(), signal.SIGKILL)
        return out

    return wrapped


def main() -> None:
    from dqn_patrol.run import checkpoint, record, session

    which = sys.argv.pop(1)
    if which not in FINAL_WRITES:
        sys.exit(f"final_kill: WRITE is one of {', '.join(FINAL_WRITES)}, not {which}")
    if which == "checkpoint.pt":
        session.save_checkpoint = killing(checkpoint.save_checkpoint, which)
    elif which == "losses.npy":
        record.write_npy = killing(checkpoint.write_npy, which)
    else:
        record.write_json = killing(checkpoint.write_json, which)
    sys.argv = ["train", *sys.argv[1:]]
    runpy.run_module("dqn_patrol.train", run_name="__main__")  # python -m dqn_patrol.train, the patch in place


if __name__ == "__main__":
    main()
