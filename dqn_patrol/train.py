"""``python -m dqn_patrol.train``: train one agent (or ``train.num_seeds`` seeds in lockstep) with Algorithm 1.

Into Hydra's run directory it writes ``metrics.json``, ``losses.npy`` (the loss of every learning step, the
curve of Figures 7 and 8), TensorBoard events under ``tb/`` and ``checkpoint.pt`` (one ``seed{s}/`` each for
several seeds). Running the same command on the same run directory resumes from its last checkpoint; a finished
run is reported, not retrained. The loop itself is :mod:`dqn_patrol.run.loop`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dqn_patrol.config import Config, ConfigError, compose_config, describe_config_error, register_configs, validate
from dqn_patrol.maps import MapError
from dqn_patrol.run.checkpoint import CheckpointError, RunDirBusy, run_dir_busy
from dqn_patrol.run.loop import Training, TrainingError, make_env, train
from dqn_patrol.run.memory import check_memory
from dqn_patrol.run.resume import CHECKPOINT, CHECKPOINT_FORMAT

__all__ = ["CHECKPOINT", "CHECKPOINT_FORMAT", "Training", "TrainingError", "main", "make_env", "train"]

USER_ERRORS = (ConfigError, MapError, CheckpointError, TrainingError, RunDirBusy)

register_configs()


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def main(dcfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    try:
        cfg: Config = OmegaConf.to_object(dcfg)  # type: ignore[assignment]
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        runs = train(cfg, run_dir)  # K = train.num_seeds > 1: one run dir per seed, run_dir/seed{s}
    except (*USER_ERRORS, OSError) as err:
        # An OSError here is the machine's (a full disk, a read-only dir): name the file, keep what was written.
        message = f"{err.filename}: {err.strerror}" if isinstance(err, OSError) and err.filename else str(err)
        print(f"error: {message}", file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # Hydra marks this job failed and runs the others; SystemExit would end the whole sweep
        sys.exit(2)
    for metrics in runs:
        done = "completed" if metrics["eval_loop_completed"] else "did NOT complete"
        print(
            f"{metrics['variant']}{'' if cfg.algo == 'dqn' else f' ({cfg.algo})'} seed {metrics['seed']}: "
            f"greedy patrol {done} the loop; "
            f"{metrics['total_training_steps']} learning steps, {metrics['env_steps']} env steps, "
            f"{metrics['operation_time_s']:.1f} s, final loss {metrics['final_loss']}"
        )


def precheck(argv: list[str]) -> None:
    """Compose and validate a single run's config before Hydra creates any run directory.

    Hydra reports a bad override in several lines and only once it has made the run directory; this turns every
    such error (an unknown key, a value of the wrong type, an unknown variant, a value out of range, a malformed
    map file) into one line on stderr and exit status 2. Multiruns and Hydra's own flags go to Hydra as they are.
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
    for arg in argv:  # Hydra writes .hydra/ into the run dir before the run starts: refuse a busy one first
        if arg.startswith("hydra.run.dir=") and run_dir_busy(Path(arg.split("=", 1)[1])):
            print(f"error: {RunDirBusy.message(Path(arg.split('=', 1)[1]))}", file=sys.stderr)
            sys.exit(2)
    if any(arg.startswith("-") for arg in argv):
        return
    overrides = [arg for arg in argv if not arg.startswith(("hydra.", "hydra/"))]
    try:
        cfg = compose_config(overrides)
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


if __name__ == "__main__":
    precheck(sys.argv[1:])
    main()
