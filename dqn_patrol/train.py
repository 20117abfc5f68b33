"""``python -m dqn_patrol.train``: train one agent (or ``train.num_seeds`` seeds in lockstep) with Algorithm 1.

The run dir is named by the command (``outputs/<variant or constant mu>/<other overrides>/seed<seed>``), so
running the same command again continues an interrupted run exactly and reports a finished one. Into it go
``metrics.json`` (docs/outputs.md), ``losses.npy`` (the loss of every learning step, the curve of Figures 7 and 8),
TensorBoard events under ``tb/``, ``checkpoint.pt`` and ``train.log`` (one ``seed{s}/`` each for several seeds).
The loop itself is :mod:`dqn_patrol.run.loop`, the run dir's side of it :mod:`dqn_patrol.run.session`.
"""

from __future__ import annotations

import logging
import signal
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from dqn_patrol.analysis.objective import name as objective_name
from dqn_patrol.analysis.objective import objective
from dqn_patrol.api import budget_note, end_line, start_line
from dqn_patrol.config import (
    compose_run,
    describe_config_error,
    register_configs,
    settle,
    validate,
)
from dqn_patrol.env.errors import SettingError
from dqn_patrol.run.checkpoint import CheckpointError, RunDirBusy, run_dir_busy
from dqn_patrol.run.loop import Training, make_env, train
from dqn_patrol.run.memory import check_memory
from dqn_patrol.run.resume import CHECKPOINT, CHECKPOINT_FORMAT
from dqn_patrol.run.session import Interrupted, TrainingError

__all__ = ["CHECKPOINT", "CHECKPOINT_FORMAT", "Training", "TrainingError", "main", "make_env", "train"]

# A SettingError is a bad value of the config or the env: config.ConfigError, env.maps.MapError, the env's own checks.
USER_ERRORS = (SettingError, CheckpointError, TrainingError, RunDirBusy)
log = logging.getLogger(__name__)

register_configs()


def say(line: str) -> None:
    """A line for the user (stdout) and for the run's train.log."""
    print(line, flush=True)
    log.info(line)


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def main(dcfg: DictConfig) -> float:
    """Train the run; return its :func:`~dqn_patrol.analysis.objective.objective`, the number a sweeper minimises."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        cfg = settle(OmegaConf.to_object(dcfg))  # type: ignore[arg-type]
        validate(cfg)
        say(start_line(cfg, run_dir))
        note = budget_note(cfg)
        if note:
            log.warning(note)
        runs = train(cfg, run_dir)  # K = train.num_seeds > 1: one run dir per seed, run_dir/seed{s}
    except Interrupted as stop:
        sweep = f" (a sweep: with hydra.sweep.dir={HydraConfig.get().sweep.dir})" if multirun else ""
        log.warning(f"{stop}{sweep}")
        sys.exit(128 + stop.signum)  # the shell's convention: 130 for SIGINT, 143 for SIGTERM
    except KeyboardInterrupt:
        log.warning(f"interrupted before the state was saved; {run_dir} holds what its last checkpoint saved, if any")
        sys.exit(128 + signal.SIGINT)
    except (*USER_ERRORS, OSError) as err:
        # An OSError here is the machine's (a full disk, a read-only dir): name the file, keep what was written.
        message = f"{err.filename}: {err.strerror}" if isinstance(err, OSError) and err.filename else str(err)
        log.error(f"error: {message}")
        if multirun:
            raise  # Hydra marks this job failed and runs the others; SystemExit would end the whole sweep
        sys.exit(2)
    for metrics in runs:
        say(end_line(cfg, metrics))
    k = cfg.train.num_seeds
    where = run_dir if k == 1 else run_dir / f"seed{{{cfg.seed}..{cfg.seed + k - 1}}}"
    say(f"results in {where}: metrics.json, losses.npy, tb/ (make tensorboard LOGDIR={run_dir})")
    value = objective(runs)
    log.info(f"objective {value:g}: {objective_name(runs)} over {k} seed{'s' if k > 1 else ''}")
    return value  # what hydra/sweeper=optuna minimises (Hydra's single-run mode ignores it)


def sweep_checks(overrides: list[str]) -> list[list[str]]:
    """The single runs that check every value of a sweep: each swept value once, the other keys at their first.

    That is one run per value rather than the whole product, and it finds any value that is bad by itself. An
    interval (a tuner's range) is checked at both its ends.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import IntervalSweep

    parsed = OverridesParser.create().parse_overrides(overrides)
    values: list[tuple[str, list[str]]] = []
    for line, o in zip(overrides, parsed, strict=True):
        key = o.get_key_element()
        if not o.is_sweep_override():
            values.append((line, [line]))
        elif o.value_type is not None and o.value_type.name in ("CHOICE_SWEEP", "SIMPLE_CHOICE_SWEEP", "RANGE_SWEEP"):
            values.append((line, [f"{key}={v}" for v in o.sweep_string_iterator()]))
        elif o.value_type is not None and o.value_type.name == "INTERVAL_SWEEP":
            # A tuner's range: both ends, as the parser gives them to the tuner (floats, so an int key wants a
            # range() or a choice()), so that a range no trial could run with is refused here, not in every trial.
            interval = o.value()
            assert isinstance(interval, IntervalSweep)
            values.append((line, [f"{key}={v}" for v in (interval.start, interval.end)]))
    first = [options[0] for _, options in values]
    jobs = [first]
    for i, (_, options) in enumerate(values):
        jobs += [[*first[:i], option, *first[i + 1 :]] for option in options[1:]]
    return jobs


def precheck(argv: list[str]) -> None:
    """Compose and validate the run's config (every value of a ``-m`` sweep) before Hydra creates any directory.

    Hydra reports a bad override in several lines and only once it has made the run (or job) directory; this
    turns every such error (an unknown key, a value of the wrong type, an unknown variant, a value out of range, a
    malformed map file) into one line on stderr and exit status 2. Hydra's own flags go to Hydra as they are.
    """
    for arg in argv:  # every key exists in the schema: adding (+) or deleting (~) one is a typo or a silent no-op
        if arg[:1] in ("+", "~") and not arg.lstrip("+~").startswith(("hydra.", "hydra/")):
            key = arg.lstrip("+~").split("=", 1)[0]
            print(
                f"error: {arg}: config keys cannot be added or deleted here ({key!r}: set an existing key with "
                f"key=value; `python -m dqn_patrol.train --cfg job` lists them)",
                file=sys.stderr,
            )
            sys.exit(2)
    multirun = any(arg in ("-m", "--multirun") for arg in argv)
    if any(arg.startswith("-") and arg not in ("-m", "--multirun") for arg in argv):
        return  # Hydra's own flags (--cfg, --help, ...)
    overrides = [arg for arg in argv if not arg.startswith(("-", "hydra.", "hydra/"))]
    try:
        for job in sweep_checks(overrides) if multirun else [overrides]:
            cfg, run_dir = compose_run(job)
            if not multirun:
                given = next((Path(a.split("=", 1)[1]) for a in argv if a.startswith("hydra.run.dir=")), None)
                run_dir = given or run_dir
                if run_dir_busy(run_dir):  # Hydra writes .hydra/ into the run dir before the run starts
                    raise RunDirBusy(RunDirBusy.message(run_dir))
            validate(cfg)
            env = make_env(cfg)  # parses the map file and finds its loop
            check_memory(cfg, env.obs_dim, env.n_actions)
    except USER_ERRORS as err:
        message = str(err)
    except Exception as err:  # Hydra and OmegaConf raise many types; all of them are a bad command line here
        message = describe_config_error(err)
    else:
        return
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


class _CallableModule(types.ModuleType):
    """``dqn_patrol.train(overrides, run_dir)`` calls :func:`dqn_patrol.api.train`, also once this module is loaded."""

    def __call__(self, overrides: Sequence[str] = (), run_dir: str | Path | None = None, progress: bool = False) -> Any:
        from dqn_patrol import api

        return api.train(overrides, run_dir, progress)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    precheck(sys.argv[1:])
    main()
