"""``python -m dqn_patrol.train``: train one agent (or ``train.num_seeds`` seeds in lockstep) with Algorithm 1.

The run dir is named by the command (``outputs/<variant or constant mu>/<other overrides>/seed<seed>``), so
running the same command again continues an interrupted run exactly and reports a finished one. Into it go
``metrics.json`` (docs/outputs.md), ``losses.npy`` (the loss of every learning step, the curve of Figures 7 and 8),
TensorBoard's event files, ``checkpoint.pt`` and ``train.log`` (one ``seed{s}/`` each for several seeds).
The loop itself is :mod:`dqn_patrol.run.loop`, the run dir's side of it :mod:`dqn_patrol.run.session`.
"""

from __future__ import annotations

import dataclasses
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
from dqn_patrol.api import budget_note, check_run, claim_run_dir, end_line, quiet_print, start_line
from dqn_patrol.config import (
    CONF_DIR,
    Config,
    ConfigError,
    compose_run,
    describe_config_error,
    register_configs,
    settle,
    validate,
)
from dqn_patrol.env.errors import SettingError
from dqn_patrol.env.maps import BUILTIN_MAPS
from dqn_patrol.run.checkpoint import CheckpointError, RunDirBusy
from dqn_patrol.run.lock import RunDirError, hold_sweep_dir
from dqn_patrol.run.loop import Training, make_env, train
from dqn_patrol.run.resume import CHECKPOINT, CHECKPOINT_FORMAT
from dqn_patrol.run.session import Interrupted, TrainingError

__all__ = ["CHECKPOINT", "CHECKPOINT_FORMAT", "Training", "TrainingError", "main", "make_env", "train"]

# A SettingError is a bad value of the config or the env: config.ConfigError, env.maps.MapError, the env's own checks.
USER_ERRORS = (SettingError, CheckpointError, TrainingError, RunDirBusy, RunDirError)
log = logging.getLogger(__name__)

register_configs()


def say(line: str) -> None:
    """A line for the user (stdout) and for the run's train.log; a closed stdout (``| head -1``) ends the printing,
    not the run."""
    log.info(line)
    quiet_print(line)


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def main(dcfg: DictConfig) -> float:
    """Train the run; return its :func:`~dqn_patrol.analysis.objective.objective`, the number a sweeper minimises."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from hydra.utils import get_original_cwd

    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        cfg = settle(OmegaConf.to_object(dcfg))  # type: ignore[arg-type]
        if HydraConfig.get().job.chdir:  # Hydra has moved into the run dir; a relative map path is the caller's
            cfg = map_from(cfg, Path(get_original_cwd()))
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
    say(f"results in {where}: metrics.json, losses.npy, TensorBoard events (make tensorboard LOGDIR={run_dir})")
    value = objective(runs)
    log.info(f"objective {value:g}: {objective_name(runs)} over {k} seed{'s' if k > 1 else ''}")
    return value  # what hydra/sweeper=optuna minimises (Hydra's single-run mode ignores it)


def map_from(cfg: Config, cwd: Path) -> Config:
    """``cfg`` with a map file's relative path made absolute from ``cwd`` (the dir the command was run in)."""
    if cfg.env.map in BUILTIN_MAPS or Path(cfg.env.map).is_absolute():
        return cfg
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, map=str(cwd / cfg.env.map)))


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


# Hydra's flags: those that only show something (nothing is trained or written), and those that choose the config.
SHOW_FLAGS = ("-h", "--help", "--hydra-help", "--version", "-c", "--cfg", "-i", "--info", "-sc", "--shell-completion")
WITH_VALUE = ("-cn", "--config-name", "-cp", "--config-path", "-p", "--package")
MULTIRUN_FLAGS = ("-m", "--multirun")
FLAGS = (*SHOW_FLAGS, *WITH_VALUE, *MULTIRUN_FLAGS, "--resolve")


def split_flags(argv: list[str]) -> tuple[dict[str, str], list[str]]:
    """Hydra's flags (``-cn NAME`` and ``--config-name=NAME`` alike, by their long names) and the overrides.

    A flag dqn_patrol does not know (a typo, ``-cd``, ``--experimental-rerun``) raises :class:`ConfigError`."""
    flags, rest, _ = _split(argv)
    return flags, rest


def flags_first(argv: list[str]) -> list[str]:
    """``argv`` with Hydra's flags (and their values) before the overrides, each kept in its order: Hydra's parser
    takes no override after a flag that follows an override (``seed=0 -m lr=1`` is refused in a usage text)."""
    _, rest, flag_args = _split(argv)
    return [*flag_args, *rest]


def _split(argv: list[str]) -> tuple[dict[str, str], list[str], list[str]]:
    flags: dict[str, str] = {}
    rest: list[str] = []
    flag_args: list[str] = []
    long = {"-cn": "--config-name", "-cp": "--config-path", "-p": "--package", "-m": "--multirun", "-c": "--cfg"}
    long |= {"-h": "--help", "-i": "--info", "-sc": "--shell-completion"}
    i = 0
    while i < len(argv):
        arg = argv[i]
        name, eq, value = arg.partition("=")
        if not arg.startswith("-") or arg == "-":
            rest.append(arg)
            i += 1
            continue
        if name not in FLAGS:
            allowed = "-m, -cn NAME, -cp DIR, --cfg job|hydra|all, --help, --hydra-help, --info, --version"
            raise ConfigError(f"{arg}: not a flag of python -m dqn_patrol.train (allowed {allowed})")
        taken = [arg]
        if name in WITH_VALUE and not eq:
            if i + 1 >= len(argv):
                raise ConfigError(f"{arg}: needs a value ({arg} NAME)")
            value = argv[i + 1]
            taken.append(value)
        flags[long.get(name, name)] = value
        flag_args += taken
        i += len(taken)
    return flags, rest, flag_args


def given_run_dir(overrides: list[str], key: str = "hydra.run.dir") -> Path | None:
    """``hydra.run.dir`` (or ``key``, e.g. ``hydra.sweep.dir``) as given on the command line (quotes removed); a
    comma in it must be quoted. None where it is not given, or holds an interpolation Hydra resolves later."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    line = next((o for o in overrides if o.split("=", 1)[0] == key), None)
    if line is None:
        return None
    try:
        parsed = OverridesParser.create().parse_override(line)
    except Exception as err:  # Hydra's parser error, several lines: its first
        raise ConfigError(f"{line}: {describe_config_error(err)}") from None
    if "${" in line:  # an interpolation (${now:...}): Hydra resolves it as it starts; the run takes its own lock
        return None
    if parsed.is_sweep_override():
        value = line.split("=", 1)[1]
        raise ConfigError(
            f"{line}: an unquoted comma makes a sweep of run dirs; quote the path, as the shell passes it: "
            f"'{key}=\"{value}\"'"
        )
    return Path(str(parsed.value()))


def precheck(argv: list[str]) -> list[str]:
    """Compose and validate the run's config (every value of a ``-m`` sweep), then take the run dir's lock and
    check its files, all before Hydra creates or writes anything.

    Hydra reports a bad override in several lines and only once it has made the run (or job) directory, where it
    writes ``.hydra/`` and opens ``train.log``; this turns every such error (an unknown key or flag, a value of the
    wrong type, an unknown variant, a value out of range, a malformed map file, a run dir that cannot be one or is
    being written, a file of it that is not the run's) into one line on stderr and exit status 2. The lock taken
    here is held until the process ends (the run takes it again, as its own). Returns the command line for Hydra:
    Hydra's flags first (:func:`flags_first`); flags that only show something (``--cfg``, ``--help``, ...) go to
    Hydra as they were given.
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
    try:
        flags, args = split_flags(argv)
        if any(f in flags for f in SHOW_FLAGS):
            return argv  # Hydra shows what was asked (nothing trained, no dir made)
        multirun = "--multirun" in flags
        overrides = [arg for arg in args if not arg.startswith(("hydra.", "hydra/"))]
        name, path = flags.get("--config-name", "config"), flags.get("--config-path")
        config_dir = None if path is None else (Path(__file__).parent / path).resolve()
        primaries = sorted(p.stem for p in (config_dir or CONF_DIR).glob("*.yaml"))
        if name.removesuffix(".yaml") not in primaries:
            where = config_dir or CONF_DIR
            raise ConfigError(f"--config-name={name}: no such config in {where} (allowed {', '.join(primaries)})")
        for job in sweep_checks(overrides) if multirun else [overrides]:
            cfg, run_dir = compose_run(job, config_name=name, config_dir=config_dir)
            check_run(cfg)
        if not multirun:  # (an interpolated run dir is Hydra's to resolve: the run then takes its own lock)
            if not any(a.startswith("hydra.run.dir=") and "${" in a for a in args):
                claim_run_dir(cfg, given_run_dir(args) or run_dir)
        elif (sweep_dir := given_run_dir(args, "hydra.sweep.dir")) is not None:  # (else a new, timestamped one)
            try:  # a sweep's jobs take their own dirs' locks (Hydra names those dirs as it starts them)
                hold_sweep_dir(sweep_dir)
            except RunDirBusy:
                raise RunDirBusy(
                    f"hydra.sweep.dir={sweep_dir} is being written by another process (a job of a sweep running "
                    "there, a run in it or above it); wait for it or use another hydra.sweep.dir"
                ) from None
    except USER_ERRORS as err:
        message = str(err)
    except Exception as err:  # Hydra and OmegaConf raise many types; all of them are a bad command line here
        message = describe_config_error(err)
    else:
        return flags_first(argv)
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


class _CallableModule(types.ModuleType):
    """``dqn_patrol.train(overrides, run_dir)`` calls :func:`dqn_patrol.api.train`, also once this module is loaded."""

    def __call__(self, overrides: Sequence[str] = (), run_dir: str | Path | None = None, progress: bool = False) -> Any:
        from dqn_patrol import api

        return api.train(overrides, run_dir, progress)


sys.modules[__name__].__class__ = _CallableModule

if __name__ == "__main__":
    sys.argv[1:] = precheck(sys.argv[1:])  # the command checked, Hydra's flags put before the overrides
    main()  # a Ctrl-C before the run starts: one line, exit 130 (dqn_patrol's start-up hook)
