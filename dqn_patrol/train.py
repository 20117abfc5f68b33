"""``python -m dqn_patrol.train``: train one agent (Algorithm 1) and write metrics, curves and a checkpoint.

Into Hydra's run directory it writes ``metrics.json``, ``losses.npy`` (the loss of every learning step, the
curve of Figures 7 and 8), TensorBoard events under ``tb/`` and ``checkpoint.pt``. Running the same command on
the same run directory resumes from its last checkpoint; a finished run is reported, not retrained.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from dqn_patrol.agent import DQNAgent
from dqn_patrol.checkpoint import CheckpointError, load_checkpoint, save_checkpoint, write_json, write_npy
from dqn_patrol.config import Config, ConfigError, compose_config, describe_config_error, register_configs, validate
from dqn_patrol.convergence import convergence_step, loss_at_convergence
from dqn_patrol.env import PatrolRingEnv
from dqn_patrol.learner import flush_denormals
from dqn_patrol.maps import MapError
from dqn_patrol.patrol import greedy_patrol
from dqn_patrol.replay import ReplayMemory
from dqn_patrol.schedule import mu_at

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
LOSSES = "losses.npy"
FINAL_LOSS_WINDOW = 100  # learning steps averaged for final_loss (Table 2's "loss function")
CHECKPOINT_FORMAT = 2  # 2: replay minibatches drawn as floor(u * size) (the same state samples others)
# Keys that may differ between a run and its resumption (they change how it is shown, not what it computes).
RESUME_FREE_KEYS = ("train.progress", "device")


def empty_window() -> dict[str, float]:
    """Sums over one TensorBoard logging window: loss and its count, episode returns, lengths and count."""
    return {"loss": 0.0, "n": 0, "ret": 0.0, "len": 0, "eps": 0}


@dataclass
class Progress:
    """Counters and records of a run: all of it goes into the checkpoint."""

    episode: int = 0
    env_steps: int = 0
    in_episode: bool = False
    episode_return: float = 0.0
    episode_length: int = 0
    train_loops: int = 0  # times the training run got round the loop
    first_train_loop_learn_step: int | None = None
    first_greedy_loop_learn_step: int | None = None
    first_greedy_loop_env_step: int | None = None
    first_greedy_loop_time_s: float | None = None
    elapsed_s: float = 0.0  # wall seconds of training over every resumption
    stop_reason: str = ""
    losses: list[float] = field(default_factory=list)
    window: dict[str, float] = field(default_factory=empty_window)


def make_env(cfg: Config) -> PatrolRingEnv:
    e = cfg.env
    return PatrolRingEnv(
        map=e.map,
        mu=cfg.mu,
        segments=e.segments,
        observation=e.observation,
        actions=e.actions,
        view_size=e.view_size,
        max_episode_steps=e.max_episode_steps,
        map_seed=e.map_seed,
        obstacles=e.obstacles,
    )


def make_agent(cfg: Config, env: PatrolRingEnv, rng: np.random.Generator) -> DQNAgent:
    """The DQN agent of ``cfg`` for ``env``'s observation and action spaces, exploring with ``rng``."""
    a = cfg.agent
    return DQNAgent(
        obs_dim=env.obs_dim,
        n_actions=env.n_actions,
        hidden=a.hidden,
        lr=a.lr,
        gamma=a.gamma,
        epsilon_greedy=a.epsilon_greedy,
        replace_target_iter=a.replace_target_iter,
        optimizer=a.optimizer,
        rng=rng,
        device=cfg.device,
    )


def seeded_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """One independent stream per component (replay sampling, exploration), all from the one seed."""
    replay_seq, explore_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(replay_seq), np.random.default_rng(explore_seq)


def config_dict(cfg: Config) -> dict[str, Any]:
    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)  # type: ignore[return-value]


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _config_mismatch(saved: dict[str, Any], current: dict[str, Any]) -> str | None:
    a, b = _flat(saved), _flat(current)
    for key in sorted(set(a) | set(b)):
        if key not in RESUME_FREE_KEYS and a.get(key) != b.get(key):
            return f"{key}={b.get(key)} (the checkpoint has {a.get(key)})"
    return None


class Trainer:
    """Everything one training run holds; :meth:`run` is the loop of Algorithm 1."""

    def __init__(self, cfg: Config, run_dir: Path, *, replay_storage: np.ndarray | None = None) -> None:
        """``replay_storage``: rows for the replay memory to use instead of its own (a batch's column)."""
        validate(cfg)
        self.cfg, self.run_dir = cfg, run_dir
        torch.set_num_threads(1)  # a tiny network: threads only add overhead and nondeterminism
        torch.manual_seed(cfg.seed)  # Eval_net's random initial weights (Algorithm 1, line 2)
        self.env = make_env(cfg)
        self.eval_env = make_env(cfg)  # greedy patrols run here, never disturbing the training curriculum
        replay_rng, explore_rng = seeded_generators(cfg.seed)
        # D with capacity N
        self.memory = ReplayMemory(cfg.agent.memory_size, self.env.obs_dim, replay_rng, storage=replay_storage)
        self.agent = make_agent(cfg, self.env, explore_rng)
        self.progress = Progress()
        self.env.mu = self.current_mu()

    def current_mu(self) -> float:
        return mu_at(self.agent.learn_steps, self.cfg.mu, self.cfg.variant.mu_switch_step)

    # ---------------------------------------------------------------------------------- checkpoints

    def state_dict(self, finished: bool, metrics: dict[str, Any] | None = None) -> dict[str, Any]:
        """The training state; a finished run's leaves out the replay memory, which nothing reads again (a
        finished run is reported, not resumed): 0.1 MB instead of 13 MB at the default memory_size."""
        return {
            "format": CHECKPOINT_FORMAT,
            "config": config_dict(self.cfg),
            "finished": finished,
            "metrics": metrics,
            "agent": self.agent.state_dict(),
            "memory": None if finished else self.memory.state_dict(),
            "env": self.env.state_dict(),
            "progress": asdict(self.progress),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict[str, Any], path: Path) -> None:
        if state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(
                f"checkpoint {path} has format {state.get('format')}, expected {CHECKPOINT_FORMAT}: it was written "
                "by another version of dqn_patrol; delete its run dir (or use a new one) to train again"
            )
        mismatch = _config_mismatch(state["config"], config_dict(self.cfg))
        if mismatch:
            raise ConfigError(f"{mismatch}: {self.run_dir} holds a run with another config; use a new run dir")
        try:
            self.agent.load_state_dict(state["agent"])
            if not state["finished"]:
                self.memory.load_state_dict(state["memory"])
            self.env.load_state_dict(state["env"])
            self.progress = Progress(**state["progress"])
            torch.set_rng_state(state["torch_rng"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise CheckpointError(f"checkpoint {path} does not hold a complete training state ({err})") from None

    def save(self, finished: bool = False, metrics: dict[str, Any] | None = None) -> None:
        save_checkpoint(self.run_dir / CHECKPOINT, self.state_dict(finished, metrics))

    # ----------------------------------------------------------------------------------------- loop

    def run(self) -> dict[str, Any]:
        ckpt, tb_dir = self.run_dir / CHECKPOINT, self.run_dir / "tb"
        purge: int | None = None
        if ckpt.exists():
            state = load_checkpoint(ckpt)
            self.load_state_dict(state, ckpt)
            if state["finished"]:
                return self._finish_again(state)
            print(f"resuming {self.run_dir} at env step {self.progress.env_steps}", file=sys.stderr)
            # Hide the events a killed run wrote after its last checkpoint, so that no step is duplicated.
            purge = self.agent.learn_steps + 1
        elif (self.run_dir / METRICS).exists():
            raise CheckpointError(f"{self.run_dir} holds {METRICS} but no {CHECKPOINT}: refusing to train over it")
        elif tb_dir.exists() and any(tb_dir.iterdir()):
            print(
                f"{self.run_dir}: an earlier run left no checkpoint; starting again from scratch "
                "(its TensorBoard curves are hidden; train.checkpoint_every=N makes a run resumable)",
                file=sys.stderr,
            )
            purge = 0
        from torch.utils.tensorboard import SummaryWriter  # deferred: it costs a second to import

        writer = SummaryWriter(str(tb_dir), purge_step=purge)
        bar = self._progress_bar()
        if self.cfg.train.checkpoint_every and not ckpt.exists():
            self.save()  # a run killed before its first checkpoint can then resume too
        with flush_denormals():  # as the batched trainer, so the two compute the same numbers
            try:
                self._loop(writer, bar)
            finally:
                writer.close()
                if bar is not None:
                    bar.close()
            return self._finish()

    def _loop(self, writer: Any, bar: Any) -> None:
        cfg, env, agent, memory, p = self.cfg, self.env, self.agent, self.memory, self.progress
        a, t = cfg.agent, cfg.train
        obs = env.observe() if p.in_episode else None
        started = time.perf_counter() - p.elapsed_s
        while True:
            if not p.in_episode:
                if p.episode >= t.max_episodes:
                    p.stop_reason = "max_episodes"
                    break
                obs, _ = env.reset()  # s_1: the current segment's start (section 3.2)
                p.in_episode, p.episode_return, p.episode_length = True, 0.0, 0
            if t.max_env_steps is not None and p.env_steps >= t.max_env_steps:
                p.stop_reason = "max_env_steps"
                break
            assert obs is not None
            # ---- Algorithm 1, one step t ------------------------------------------------------------
            action = agent.act(obs)  # epsilon-greedy a_t
            next_obs, reward, terminated, truncated, info = env.step(action)  # r_t, s_{t+1}
            memory.add(obs, action, reward, next_obs, terminated)  # store (s_t, a_t, r_t, s_{t+1}) in D
            p.env_steps += 1
            if p.env_steps > a.learn_start and p.env_steps % a.learn_every == 0:
                loss = agent.learn(memory.sample(a.batch_size))  # minibatch, y_j, gradient step on L
                if not math.isfinite(loss):
                    raise TrainingError(
                        f"loss became {loss} at learning step {agent.learn_steps}; stopped, "
                        f"the last checkpoint in {self.run_dir} is kept (try a smaller agent.lr)"
                    )
                p.losses.append(loss)
                env.mu = self.current_mu()
                self._log_learn(writer, loss)
            obs = next_obs
            # -------------------------------------------------------------------------------------------
            p.episode_return += reward
            p.episode_length += 1
            if terminated or truncated:
                p.in_episode = False
                p.episode += 1
                self._end_episode(info)
                if bar is not None:
                    bar.update(1)
                    if p.episode % 10 == 0:
                        loss_txt = f"{p.losses[-1]:.4f}" if p.losses else "-"
                        bar.set_postfix(segment=env.segment, loss=loss_txt, refresh=False)
                check = info["loop_completed"] or p.episode % t.eval_every == 0
                if check and agent.learn_steps > 0 and self._greedy_check(started) and t.stop_on_loop:
                    p.stop_reason = "greedy_loop_completed"
                    break
            if t.checkpoint_every and p.env_steps % t.checkpoint_every == 0:
                p.elapsed_s = time.perf_counter() - started
                writer.flush()  # every point up to the checkpoint is on disk: a resumed run re-logs only later ones
                self.save()
        p.elapsed_s = time.perf_counter() - started

    def _end_episode(self, info: dict[str, Any]) -> None:
        p = self.progress
        w = p.window
        w["ret"] += p.episode_return
        w["len"] += p.episode_length
        w["eps"] += 1
        if info["loop_completed"]:
            p.train_loops += 1
            if p.first_train_loop_learn_step is None:
                p.first_train_loop_learn_step = self.agent.learn_steps

    def _greedy_check(self, started: float) -> bool:
        p = self.progress
        if p.first_greedy_loop_learn_step is not None:
            return True
        result = greedy_patrol(self.eval_env, self.agent.greedy)
        if result.completed:
            p.first_greedy_loop_learn_step = self.agent.learn_steps
            p.first_greedy_loop_env_step = p.env_steps
            p.first_greedy_loop_time_s = time.perf_counter() - started
        return result.completed

    def _log_learn(self, writer: Any, loss: float) -> None:
        """TensorBoard, every ``train.log_every`` learning steps: means over the window, x = learning step."""
        w, step = self.progress.window, self.agent.learn_steps
        w["loss"] += loss
        w["n"] += 1
        if step % self.cfg.train.log_every:
            return
        writer.add_scalar("train/loss", w["loss"] / w["n"], step)
        if w["eps"]:
            writer.add_scalar("train/episode_reward", w["ret"] / w["eps"], step)
            writer.add_scalar("train/episode_length", w["len"] / w["eps"], step)
        writer.add_scalar("train/epsilon_random", 1.0 - self.cfg.agent.epsilon_greedy, step)
        writer.add_scalar("train/mu", self.env.mu, step)
        writer.add_scalar("train/segment", self.env.segment, step)
        writer.add_scalar("train/episode", self.progress.episode, step)
        self.progress.window = empty_window()

    def _progress_bar(self) -> Any:
        if not self.cfg.train.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.cfg.train.max_episodes, initial=self.progress.episode, unit="ep", desc="train")

    # -------------------------------------------------------------------------------------- results

    def metrics(self) -> dict[str, Any]:
        p, cfg = self.progress, self.cfg
        final = greedy_patrol(self.eval_env, self.agent.greedy)
        window = p.losses[-FINAL_LOSS_WINDOW:]
        losses = np.asarray(p.losses)
        converged = convergence_step(losses)  # Table 2's "convergence steps", read off the loss curve
        return {
            "seed": cfg.seed,
            "variant": cfg.variant.name,
            "mu": cfg.mu,
            "mu_switch_step": cfg.variant.mu_switch_step,
            "map": cfg.env.map,
            "segments": cfg.env.segments,
            "observation": cfg.env.observation,
            "operation_time_s": round(p.elapsed_s, 3),
            "total_training_steps": self.agent.learn_steps,
            "final_loss": float(np.mean(window)) if window else None,
            "convergence_step": converged,
            "loss_at_convergence": loss_at_convergence(losses, converged),
            "loop_completed": p.train_loops > 0,
            "train_loops": p.train_loops,
            "eval_loop_completed": final.completed,
            "eval_path_length": final.steps,
            "eval_collisions": final.collisions,
            "eval_segments_reached": final.segments_reached,
            "eval_end": final.reason,
            "env_steps": p.env_steps,
            "episodes": p.episode,
            "first_train_loop_learn_step": p.first_train_loop_learn_step,
            "first_greedy_loop_learn_step": p.first_greedy_loop_learn_step,
            "first_greedy_loop_env_step": p.first_greedy_loop_env_step,
            "first_greedy_loop_time_s": p.first_greedy_loop_time_s,
            "stop_reason": p.stop_reason,
            "replay_bytes_per_transition": ReplayMemory.bytes_per_transition(self.memory.obs_dim),
        }

    def _finish(self) -> dict[str, Any]:
        metrics = self.metrics()
        # Order matters for a kill at any moment: the checkpoint marked finished (holding the metrics) first,
        # then the loss curve and metrics.json, each atomic; a rerun rewrites whichever is missing.
        self.save(finished=True, metrics=metrics)
        self._write_results(metrics)
        return metrics

    def _finish_again(self, state: dict[str, Any]) -> dict[str, Any]:
        print(f"run already finished: {self.run_dir} (delete {CHECKPOINT} to train again)", file=sys.stderr)
        metrics: dict[str, Any] = state["metrics"]
        if not (self.run_dir / METRICS).exists() or not (self.run_dir / LOSSES).exists():
            self._write_results(metrics)
        return metrics

    def _write_results(self, metrics: dict[str, Any]) -> None:
        write_npy(self.run_dir / LOSSES, np.asarray(self.progress.losses, dtype=np.float32))
        write_json(self.run_dir / METRICS, metrics)


def train(cfg: Config, run_dir: Path) -> dict[str, Any]:
    """Train (or resume) one run in ``run_dir`` and return its metrics."""
    run_dir.mkdir(parents=True, exist_ok=True)
    return Trainer(cfg, run_dir).run()


class TrainingError(RuntimeError):
    """A fault during training (a loss that is no longer finite)."""


USER_ERRORS = (ConfigError, MapError, CheckpointError, TrainingError)

register_configs()


@hydra.main(version_base=None, config_path="../conf", config_name="config")
def main(dcfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    try:
        cfg: Config = OmegaConf.to_object(dcfg)  # type: ignore[assignment]
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        if cfg.train.num_seeds > 1:
            from dqn_patrol.batched import train_batched  # deferred: batched.py imports this module

            runs = train_batched(cfg, run_dir)  # one run dir per seed: run_dir/seed{s}
        else:
            runs = [train(cfg, run_dir)]
    except USER_ERRORS as err:
        print(f"error: {err}", file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # Hydra marks this job failed and runs the others; SystemExit would end the whole sweep
        sys.exit(2)
    for metrics in runs:
        done = "completed" if metrics["eval_loop_completed"] else "did NOT complete"
        print(
            f"{metrics['variant']} seed {metrics['seed']}: greedy patrol {done} the loop; "
            f"{metrics['total_training_steps']} learning steps, {metrics['env_steps']} env steps, "
            f"{metrics['operation_time_s']:.1f} s, final loss {metrics['final_loss']}"
        )


def precheck(argv: list[str]) -> None:
    """Compose and validate a single run's config before Hydra creates any run directory.

    Hydra reports a bad override in several lines and only once it has made the run directory; this turns every
    such error (an unknown key, a value of the wrong type, an unknown variant, a value out of range, a malformed
    map file) into one line on stderr and exit status 2. Multiruns and Hydra's own flags go to Hydra as they are.
    """
    if any(arg.startswith("-") for arg in argv):
        return
    overrides = [arg for arg in argv if not arg.lstrip("+~").startswith(("hydra.", "hydra/"))]
    try:
        cfg = compose_config(overrides)
        validate(cfg)
        make_env(cfg)  # parses the map file and finds its loop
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
