"""Typed, documented configuration: the dataclass schemas behind ``conf/`` (Hydra's ConfigStore).

Every field says where its default comes from: Table 1 of the paper, the tutorial DQN code whose names Table 1
uses (``memory_size``, ``replace_target_iter``, learning every 5 steps after 200, RMSProp), or our choice.
:func:`validate` checks every range and raises :class:`ConfigError` with a one-line message naming the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dqn_patrol import ENV_ID
from dqn_patrol.dqn.losses import LOSSES
from dqn_patrol.dqn.optim import OPTIMIZERS
from dqn_patrol.env.checks import SettingError, check_env_settings, check_gamma, check_mu

# Hydra and OmegaConf are imported where a config is composed, never at import: the core (dqn_patrol.dqn,
# dqn_patrol.env) imports this module for its schemas and runs without the experiment layer.
MISSING: Any = "???"  # omegaconf.MISSING's value: OmegaConf reads "???" as a missing value (composing refuses it)

VARIANTS = ("dqn", "mu05", "mu1e6", "changeable")
INITS = ("torch", "tutorial")  # agent.init
DISTRIBUTIONAL = ("none", "c51")  # agent.distributional
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
# The presets of conf/algo/ (a new file is a new preset everywhere: the bench, the tests), plain DQN first.
ALGOS = tuple(sorted((p.stem for p in (CONF_DIR / "algo").glob("*.yaml")), key=lambda name: (name != "dqn", name)))
FLOAT32_MAX = 3.4028234663852886e38  # the learning step is float32: a larger value overflows at the first step


class ConfigError(SettingError):
    """A config value out of range; the message names the key and what is allowed (the env's settings in the env's
    own words: :mod:`dqn_patrol.env.checks`)."""


@dataclass
class VariantConfig:
    """One column of Table 2 (a file in ``conf/variant/``)."""

    name: str = MISSING
    """dqn (mu = 0), mu05 (0.5), mu1e6 (1e-6) or changeable (1e-6, then 0)."""
    mu: float = MISSING
    """The bonus of eq. (7) for this variant."""
    mu_switch_step: int | None = None
    """Learning step from which mu is 0 (section 4.3's "changeable mu"); null keeps mu fixed."""


@dataclass
class EnvConfig:
    id: str = ENV_ID
    """The task: the paper's patrol env (its settings are the keys below), or any registered Gymnasium env with a
    Box observation and Discrete actions (CartPole-v1, ...; the keys below and the bonus mu are then unused)."""
    map: str = "ring30"
    """ring30 (Figure 5), corridor30 (Figure 6) or the path of an ASCII map file."""
    observation: str = "ptz"
    """ptz: camera window + relative target (section 3.1); coords: relative target only (the tutorial code)."""
    segments: int = 16
    """Targets round the loop (section 3.2), about 6 cells apart on ring30; 1 = plain DQN ablation."""
    actions: int = 4
    """4 moves, or 8 with diagonals."""
    view_size: int = 5
    """Side of the PTZ window in cells (odd); our choice, the paper gives none."""
    max_episode_steps: int = 200
    """Step cap of one episode (truncation, not a terminal)."""
    map_seed: int = 0
    """Seed of corridor30's random obstacles (a fixed map by default, like Figure 6)."""
    obstacles: int = 12
    """Random obstacles placed in corridor30."""


@dataclass
class RewardConfig:
    shaping: str = "none"
    """none: eq. (7) with its bonus mu. potential: eq. (7) at mu = 0 plus gamma Phi(s') - Phi(s) with
    Phi(s) = mu [s is a bonus cell] (Ng, Harada and Russell 1999: the optimal policy is mu = 0's); progress: the
    same with Phi(s) = mu gamma^d(s), d the walking distance to the target. Phi(s') = 0 at a real terminal."""


@dataclass
class AgentConfig:
    lr: float = 0.01
    """Learning rate alpha (Table 1)."""
    gamma: float = 0.9
    """Reward decay gamma (Table 1)."""
    batch_size: int = 32
    """Minibatch size (Table 1)."""
    epsilon_greedy: float = 0.9
    """P(greedy action) (Table 1, in the tutorial code's convention: 10% random actions)."""
    memory_size: int = 20000
    """Replay memory capacity N; ours: 10x the tutorial's 2000, so D still holds the early segments' data."""
    replace_target_iter: int = 200
    """Learning steps between Target_net <- Eval_net copies (tutorial code)."""
    learn_every: int = 5
    """Environment steps per learning step (tutorial code: every 5 steps)."""
    learn_start: int = 200
    """Environment steps stored before the first learning step (tutorial code: after 200)."""
    gradient_steps: int = 1
    """Learning steps in each learning period of ``learn_every`` env steps (SB3's ``gradient_steps``; Algorithm 1:
    one)."""
    target_update_env_steps: int | None = None
    """Target_net <- Eval_net every this many env steps (SB3's ``target_update_interval``); null: every
    ``replace_target_iter`` learning steps (Figure 2)."""
    exploration_fraction: float | None = None
    """A linear epsilon schedule (SB3's): the probability of a random action falls from
    ``exploration_initial_eps`` to ``exploration_final_eps`` over this fraction of ``train.max_env_steps``, then
    stays; ``agent.epsilon_greedy`` is then not used. null: ``epsilon_greedy``'s constant (Table 1)."""
    exploration_initial_eps: float = 1.0
    """The schedule's first probability of a random action (SB3's default)."""
    exploration_final_eps: float = 0.05
    """The schedule's last probability of a random action (SB3's default)."""
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    """Hidden layer widths of Eval_net / Target_net (our choice, the paper gives none)."""
    optimizer: str = "rmsprop"
    """rmsprop (tutorial code), adam or sgd (eq. (6))."""
    rmsprop_init: float = 0.0
    """RMSprop's running mean square at the start: torch.optim's 0, or 1 as the tutorial code's TF1 RMSProp."""
    init: str = "torch"
    """Initial weights: torch (nn.Linear's default, ours) or tutorial (weights N(0, 0.3), biases 0.1, the tutorial
    code's TF1 initialisers)."""
    # ---- the DQN extensions (all off by default: Algorithm 1 as the paper runs it) ----
    double: bool = False
    """Double DQN (van Hasselt et al. 2016): Eval_net picks a', Target_net values it in eq. (4)."""
    dueling: bool = False
    """Dueling head (Wang et al. 2016): Q = V + A - mean_a A."""
    loss: str = "mse"
    """mse (eq. (5)) or huber."""
    huber_delta: float = 1.0
    """Where the Huber loss turns from quadratic to linear."""
    n_step: int = 1
    """n-step returns: the target bootstraps after up to n rewards (1 = eq. (4))."""
    prioritized: bool = False
    """Prioritized replay (Schaul et al. 2016, proportional)."""
    per_alpha: float = 0.6
    """Priority exponent alpha (Schaul et al.'s proportional variant)."""
    per_beta0: float = 0.4
    """Importance-weight exponent beta at the first learning step, annealed linearly to 1."""
    per_beta_steps: int = 10000
    """Learning steps over which beta reaches 1."""
    per_eps: float = 1e-6
    """Added to |TD error| so that no transition has priority 0."""
    tau: float | None = None
    """Polyak averaging Target_net <- Target_net + tau (Eval_net - Target_net) every learning step; null = hard
    copy every replace_target_iter learning steps (Figure 2)."""
    max_grad_norm: float | None = None
    """Clip each agent's gradient to this 2-norm; null = off."""
    mask_terminal: bool = True
    """A terminal stops bootstrapping (Algorithm 1); false bootstraps through it, as the tutorial code does."""
    distributional: str = "none"
    """none (a Q value per action) or c51: a distribution over ``atoms`` returns per action, trained by the
    projected cross-entropy (Bellemare et al. 2017); prioritized replay then ranks by that cross-entropy."""
    atoms: int = 51
    """C51's number of atoms N (Bellemare et al.: 51)."""
    v_min: float = -10.0
    """C51's smallest return on the support; ours: -1 / (1 - gamma) at the paper's gamma 0.9 (eq. (7)'s
    rewards lie in [-1, 1])."""
    v_max: float = 10.0
    """C51's largest return on the support (ours: 1 / (1 - gamma))."""
    noisy: bool = False
    """NoisyNet (Fortunato et al. 2018): every dense layer factorised-Gaussian noisy, noise resampled at each
    learning step (Eval_net's and Target_net's apart) and used for acting; greedy patrols use the means."""
    noisy_sigma0: float = 0.5
    """sigma_0 of factorised NoisyNet: every sigma starts at sigma_0 / sqrt(fan_in) (Fortunato et al.: 0.5)."""
    autograd: bool = False
    """Train on the torch path (torch.autograd, the reference) even where the numpy fast path covers the config;
    a config the fast path does not cover (C51, noisy layers) or device=cuda runs the torch path by itself."""


@dataclass
class TrainConfig:
    max_episodes: int = 10000
    """Episode budget M (Table 1: 10,000)."""
    max_env_steps: int | None = None
    """Environment step budget; null = no cap."""
    stop_on_loop: bool = True
    """Stop once the greedy policy patrols the whole loop; false runs the whole budget."""
    eval_every: int = 10
    """Episodes between greedy patrols that test for a completed loop."""
    log_every: int = 20
    """Learning steps between TensorBoard points of the loss, the mean over them (every step's loss is in
    losses.npy; make bench states what a point costs)."""
    log_stats_every: int = 200
    """Learning steps between TensorBoard points of the episodes (reward, length: the means over them) and of
    the schedule (epsilon, mu, segment, episode); default one Target_net period."""
    checkpoint_every: int | None = None
    """Environment steps between resumable checkpoints; null = none by env steps."""
    checkpoint_every_s: float | None = 60.0
    """Wall seconds between resumable checkpoints (SIGINT and SIGTERM save too); null = none by time."""
    eval_period: int | None = None
    """Environment steps between greedy evaluations logged to TensorBoard (eval/); null = none. On the patrol
    env one greedy patrol, else ``eval_episodes`` greedy episodes (each from a fixed reset seed)."""
    eval_episodes: int = 10
    """Greedy episodes of each periodic evaluation (not the patrol env: its greedy patrol is deterministic)."""
    score_episodes: int = 100
    """Greedy episodes that score the final (and best) weights of a run on a Gymnasium env (RL Zoo's evaluation);
    other start states than the periodic evaluations', so that the best weights are not scored where chosen."""
    keep_best: bool = False
    """Keep the weights of the best periodic evaluation beside the final ones (in checkpoint.pt); metrics.json
    scores both, each with its env step. Needs train.eval_period."""
    progress: bool = True
    """Show a progress bar."""
    num_seeds: int = 1
    """K > 1 trains seeds seed..seed+K-1 in lockstep in one process (stacked (K, ...) arrays), one run dir each."""


@dataclass
class Config:
    algo: str = "dqn"
    """The preset of ``conf/algo/`` that set the agent's extensions (a label; the agent.* keys decide)."""
    variant: VariantConfig = field(default_factory=VariantConfig)
    mu: float | None = None
    """null: the variant's mu and its schedule. A number: a constant mu (the variant and its schedule are
    replaced; mu=0.5 is Table 2's mu = 0.5 column). ``variant.mu=X`` keeps the variant's schedule."""
    seed: int = 0
    """Seeds the networks, the replay sampling and the exploration (each its own stream)."""
    device: str = "cpu"
    """cpu, or cuda[:N] (the torch learning path on the GPU; the envs and the replay memory stay on the CPU)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


# A constant mu that is one of Table 2's columns takes that column's name.
CONSTANT_VARIANTS = {0.0: "dqn", 0.5: "mu05", 1e-6: "mu1e6"}


def constant_variant(mu: float) -> VariantConfig:
    """The variant of a constant ``mu=X``: Table 2's column of that value, else ``mu<X>`` (X exactly, as repr)."""
    return VariantConfig(name=CONSTANT_VARIANTS.get(mu, f"mu{mu!r}"), mu=mu, mu_switch_step=None)


def run_name(variant: str, mu: float | None, env_id: str = ENV_ID) -> str:
    """The name a run is filed under (its run dir's first part): the variant's, or the constant mu's; on another
    env than the patrol env, the env's id (one dir level)."""
    if env_id != ENV_ID:
        return env_id.replace("/", "_")
    return variant if mu is None else constant_variant(float(mu)).name


def is_patrol(cfg: Config) -> bool:
    """Whether ``cfg`` trains on the paper's patrol env (else on the Gymnasium env ``env.id``)."""
    return cfg.env.id == ENV_ID


def settle(cfg: Config) -> Config:
    """``cfg`` with a constant ``mu=X`` folded into its variant (then ``cfg.mu`` is None); idempotent.

    After it, ``cfg.variant`` alone says what mu does, so ``mu=0.5`` and ``variant=mu05`` are the same config (and
    the same run dir, continued by either command).
    """
    if not is_patrol(cfg):
        # eq. (7)'s bonus is the patrol env's: another env runs with none, whatever variant was composed (a mu
        # given for it is named by validate)
        return cfg if cfg.mu not in (None, 0) else dataclasses.replace(cfg, mu=None, variant=constant_variant(0.0))
    if cfg.mu is None or not _finite(cfg.mu) or not 0.0 <= cfg.mu <= 1.0:
        return cfg  # the variant's mu and schedule; a bad mu is named by validate
    return dataclasses.replace(cfg, mu=None, variant=constant_variant(float(cfg.mu)))


def describe_mu(cfg: Config) -> str:
    """What the run's bonus of eq. (7) does, in words."""
    v = cfg.variant
    if v.mu_switch_step is None:
        return f"constant mu = {v.mu:g}"
    return f"mu = {v.mu:g} until learning step {v.mu_switch_step}, then 0 (changeable mu)"


SUBDIR_MAX = 100  # characters of the run dir's middle part; longer ones are cut and end in a hash of the whole


def _subdir(override_dirname: str) -> str:
    """The run dir's middle part: the overrides other than variant, mu and seed ("" for none), one dir level."""
    if not override_dirname:
        return ""
    name = override_dirname.replace("/", "_")
    if len(name) > SUBDIR_MAX:
        import hashlib

        name = f"{name[: SUBDIR_MAX - 13]}...{hashlib.sha256(override_dirname.encode()).hexdigest()[:10]}"
    return f"{name}/"


def register_configs() -> None:
    """The schema, and the resolvers that name run dirs (conf/config.yaml)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="base_config", node=Config)
    OmegaConf.register_new_resolver("patrol_name", run_name, replace=True)
    OmegaConf.register_new_resolver("patrol_subdir", _subdir, replace=True)


def _check(ok: bool, key: str, value: object, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"{key}={value}: {allowed}")


def _finite(x: float) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def env_settings(cfg: Config) -> dict[str, object]:
    """The env's settings of ``cfg`` (``env.*`` and ``reward.shaping``) as PatrolRingEnv and its checks take them."""
    e = cfg.env
    return {
        "map": e.map,
        "segments": e.segments,
        "observation": e.observation,
        "actions": e.actions,
        "view_size": e.view_size,
        "max_episode_steps": e.max_episode_steps,
        "map_seed": e.map_seed,
        "obstacles": e.obstacles,
        "shaping": cfg.reward.shaping,
    }


def _env_check(check: Callable[..., object], *args: object, **kwargs: object) -> None:
    """Run one of the env's checks (dqn_patrol.env.checks): its SettingError, same message, as a ConfigError."""
    try:
        check(*args, **kwargs)
    except SettingError as err:
        raise ConfigError(str(err)) from None


def validate(cfg: Config) -> None:
    """Raise :class:`ConfigError` for the first value out of range."""
    name, mu, v = cfg.variant.name, cfg.mu, cfg.variant
    constant = v.mu_switch_step is None and _finite(v.mu) and name == constant_variant(float(v.mu)).name
    _check(name in VARIANTS or constant, "variant", name, f"allowed {', '.join(VARIANTS)}")
    if mu is not None:
        _check(is_patrol(cfg) or mu == 0, "mu", mu, f"the patrol env's bonus (eq. 7): env.id={cfg.env.id} has none")
        _env_check(check_mu, mu)
    _env_check(check_mu, cfg.variant.mu, key="variant.mu")
    sw = cfg.variant.mu_switch_step
    _check(sw is None or sw >= 0, "variant.mu_switch_step", sw, "must be >= 0 or null")
    _check(cfg.device == "cpu" or cfg.device.startswith("cuda"), "device", cfg.device, "allowed cpu, cuda, cuda:N")
    if cfg.device.startswith("cuda"):
        import torch

        _check(torch.cuda.is_available(), "device", cfg.device, "CUDA is not available here; use device=cpu")
    if is_patrol(cfg):
        _env_check(check_env_settings, **env_settings(cfg))
        episode_cap = cfg.env.max_episode_steps
    else:
        from dqn_patrol.env.gym_rows import check_gym

        _env_check(check_gym, cfg.env.id)
        episode_cap = cfg.agent.memory_size
    a = cfg.agent
    _check(_finite(a.lr) and 0 < a.lr <= FLOAT32_MAX, "agent.lr", a.lr, "must be a positive number (float32)")
    _env_check(check_gamma, a.gamma)
    _check(a.batch_size >= 1, "agent.batch_size", a.batch_size, "must be a positive integer")
    _check(
        _finite(a.epsilon_greedy) and 0.0 <= a.epsilon_greedy <= 1.0,
        "agent.epsilon_greedy",
        a.epsilon_greedy,
        "must be in [0, 1] (the probability of the greedy action)",
    )
    _check(a.memory_size >= 1, "agent.memory_size", a.memory_size, "must be a positive integer")
    _check(a.replace_target_iter >= 1, "agent.replace_target_iter", a.replace_target_iter, "must be >= 1")
    _check(a.learn_every >= 1, "agent.learn_every", a.learn_every, "must be >= 1")
    _check(a.learn_start >= 0, "agent.learn_start", a.learn_start, "must be >= 0")
    _check(a.gradient_steps >= 1, "agent.gradient_steps", a.gradient_steps, "must be >= 1")
    tu = a.target_update_env_steps
    _check(tu is None or tu >= 1, "agent.target_update_env_steps", tu, "must be >= 1 or null")
    ef = a.exploration_fraction
    _check(ef is None or (_finite(ef) and 0 < ef <= 1), "agent.exploration_fraction", ef, "must be in (0, 1] or null")
    _check(
        ef is None or cfg.train.max_env_steps is not None,
        "agent.exploration_fraction",
        ef,
        "a fraction of train.max_env_steps: set train.max_env_steps too",
    )
    for key in ("exploration_initial_eps", "exploration_final_eps"):
        x = getattr(a, key)
        _check(_finite(x) and 0 <= x <= 1, f"agent.{key}", x, "must be in [0, 1] (the probability of a random action)")
    _check(len(a.hidden) >= 1 and all(u >= 1 for u in a.hidden), "agent.hidden", a.hidden, "positive widths")
    _check(a.optimizer in OPTIMIZERS, "agent.optimizer", a.optimizer, f"allowed {', '.join(OPTIMIZERS)}")
    ri = a.rmsprop_init
    _check(_finite(ri) and 0 <= ri <= FLOAT32_MAX, "agent.rmsprop_init", ri, "must be a number >= 0 (float32)")
    _check(a.init in INITS, "agent.init", a.init, f"allowed {', '.join(INITS)}")
    _check(a.loss in LOSSES, "agent.loss", a.loss, f"allowed {', '.join(LOSSES)}")
    hd = a.huber_delta
    _check(_finite(hd) and 0 < hd <= FLOAT32_MAX, "agent.huber_delta", hd, "must be > 0 (float32)")
    n_max = min(episode_cap, a.memory_size)  # no return is longer than an episode or the memory
    limit = "env.max_episode_steps" if is_patrol(cfg) else "agent.memory_size"
    _check(1 <= a.n_step <= n_max, "agent.n_step", a.n_step, f"must be in 1..{n_max} ({limit})")
    _check(_finite(a.per_alpha) and a.per_alpha >= 0, "agent.per_alpha", a.per_alpha, "must be >= 0")
    _check(_finite(a.per_beta0) and 0 <= a.per_beta0 <= 1, "agent.per_beta0", a.per_beta0, "must be in [0, 1]")
    _check(a.per_beta_steps >= 1, "agent.per_beta_steps", a.per_beta_steps, "must be >= 1")
    _check(_finite(a.per_eps) and a.per_eps > 0, "agent.per_eps", a.per_eps, "must be > 0")
    _check(a.tau is None or (_finite(a.tau) and 0 < a.tau <= 1), "agent.tau", a.tau, "must be in (0, 1] or null")
    _check(
        a.distributional in DISTRIBUTIONAL,
        "agent.distributional",
        a.distributional,
        f"allowed {', '.join(DISTRIBUTIONAL)}",
    )
    _check(a.atoms >= 2, "agent.atoms", a.atoms, "must be an integer >= 2")
    _check(_finite(a.v_min) and abs(a.v_min) <= FLOAT32_MAX, "agent.v_min", a.v_min, "must be a number (float32)")
    vmax_ok = _finite(a.v_max) and abs(a.v_max) <= FLOAT32_MAX and a.v_max > a.v_min
    _check(vmax_ok, "agent.v_max", a.v_max, f"must be a number > agent.v_min={a.v_min}")
    c51_loss = a.distributional == "none" or a.loss == "mse"
    _check(c51_loss, "agent.loss", a.loss, "with agent.distributional=c51 the loss is C51's cross-entropy: leave mse")
    s0 = a.noisy_sigma0
    _check(_finite(s0) and 0 < s0 <= FLOAT32_MAX, "agent.noisy_sigma0", s0, "must be > 0 (float32)")
    mg = a.max_grad_norm
    _check(mg is None or (_finite(mg) and 0 < mg <= FLOAT32_MAX), "agent.max_grad_norm", mg, "must be > 0 or null")
    t = cfg.train
    _check(t.max_episodes >= 0, "train.max_episodes", t.max_episodes, "must be >= 0")
    _check(t.max_env_steps is None or t.max_env_steps >= 0, "train.max_env_steps", t.max_env_steps, ">= 0 or null")
    _check(t.eval_every >= 1, "train.eval_every", t.eval_every, "must be >= 1")
    _check(t.log_every >= 1, "train.log_every", t.log_every, "must be >= 1")
    _check(t.log_stats_every >= 1, "train.log_stats_every", t.log_stats_every, "must be >= 1")
    for key in ("log_every", "log_stats_every"):  # TensorBoard's x is the env step: at most one point per env step
        gs = a.gradient_steps
        _check(getattr(t, key) >= gs, f"train.{key}", getattr(t, key), f"must be >= agent.gradient_steps={gs}")
    _check(t.num_seeds >= 1, "train.num_seeds", t.num_seeds, "must be >= 1")
    ep = t.eval_period
    _check(ep is None or ep >= 1, "train.eval_period", ep, "must be >= 1 (env steps) or null")
    _check(t.eval_episodes >= 1, "train.eval_episodes", t.eval_episodes, "must be >= 1")
    _check(t.score_episodes >= 1, "train.score_episodes", t.score_episodes, "must be >= 1")
    _check(not t.keep_best or ep is not None, "train.keep_best", t.keep_best, "needs train.eval_period (env steps)")
    last = cfg.seed + t.num_seeds - 1
    _check(cfg.seed >= 0 and last < 2**32, "seed", cfg.seed, f"seeds seed..seed+num_seeds-1 must be in 0..{2**32 - 1}")
    ce = t.checkpoint_every
    _check(ce is None or ce >= 1, "train.checkpoint_every", ce, "must be >= 1 or null")
    cs = t.checkpoint_every_s
    _check(cs is None or (_finite(cs) and cs > 0), "train.checkpoint_every_s", cs, "must be > 0 or null")
    check_float32(cfg)


# The keys whose values the learning step or the env's reward uses in float32 (the replay rows, the networks, the
# optimizers): a value float32 cannot hold (it rounds to 0, to a subnormal, or overflows to inf) trains another run.
FLOAT32_KEYS = (
    "mu",
    "variant.mu",
    "agent.lr",
    "agent.gamma",
    "agent.huber_delta",
    "agent.per_alpha",
    "agent.per_beta0",
    "agent.per_eps",
    "agent.tau",
    "agent.max_grad_norm",
    "agent.rmsprop_init",
    "agent.v_min",
    "agent.v_max",
    "agent.noisy_sigma0",
)
FLOAT32_TINY = 1.1754943508222875e-38  # float32's smallest normal number


def check_float32(cfg: Config) -> None:
    """Refuse a value that float32 turns into another: nonzero but rounding to 0 or to a subnormal (flushed to 0
    in the learning step), or finite but overflowing to inf; the one-line error names the key and the range."""
    for key in FLOAT32_KEYS:
        node: Any = cfg
        for part in key.split("."):
            node = getattr(node, part)
        if not _finite(node) or node == 0 or isinstance(node, bool):
            continue  # null, 0 and non-numbers are validate's
        if abs(node) < FLOAT32_TINY:
            zero = (
                "0 is its own setting; " if key in ("mu", "variant.mu", "agent.per_alpha", "agent.rmsprop_init") else ""
            )
            raise ConfigError(
                f"{key}={node}: too small for float32, the precision it runs in (it becomes a subnormal or 0, and the "
                f"learning step flushes subnormals to 0); {zero}a nonzero value must be at least {FLOAT32_TINY:.8g}"
            )
        if abs(node) > FLOAT32_MAX:
            raise ConfigError(
                f"{key}={node}: overflows to inf in float32, the precision it runs in; at most {FLOAT32_MAX:.8g}"
            )


def compose_run(
    overrides: list[str] | None = None, config_name: str = "config", config_dir: Path | None = None
) -> tuple[Config, Path]:
    """The config ``python -m dqn_patrol.train OVERRIDES`` would run and the run dir it would write (conf/config.yaml's
    ``hydra.run.dir``), from one composition (``-cn NAME`` and ``-cp DIR``: ``config_name`` and ``config_dir``)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf, open_dict

    overrides = list(overrides or [])
    check_mu_overrides(overrides)
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir or CONF_DIR), version_base=None):
        dcfg = compose(config_name, overrides=overrides, return_hydra_config=True)
    run_dir = Path(str(dcfg.hydra.run.dir))
    with open_dict(dcfg):
        del dcfg["hydra"]
    cfg: Config = OmegaConf.to_object(dcfg)  # type: ignore[assignment]
    return settle(cfg), run_dir


def compose_config(overrides: list[str] | None = None) -> Config:
    """The config ``python -m dqn_patrol.train OVERRIDES`` would run, for notebooks and tests."""
    return compose_run(overrides)[0]


def check_mu_overrides(overrides: list[str]) -> None:
    """A constant ``mu=X`` replaces the variant: setting one of the variant's keys beside it would be ignored."""
    mu = next((o for o in overrides if o.startswith("mu=")), None)
    tweak = next((o for o in overrides if o.startswith("variant.")), None)
    if mu and tweak:
        raise ConfigError(
            f"{mu} with {tweak}: a number for mu is a constant mu, which replaces the variant and its schedule; "
            "for a schedule set variant.mu=X (and variant.mu_switch_step=N) instead of mu"
        )


def default_run_dir(overrides: list[str] | None = None) -> Path:
    """The run dir ``python -m dqn_patrol.train OVERRIDES`` writes (conf/config.yaml's ``hydra.run.dir``)."""
    return compose_run(overrides)[1]


def config_keys(node: type = Config, prefix: str = "") -> list[str]:
    """Every key of the schema, dotted (``agent.lr``), for a "did you mean"."""
    keys = []
    for f in dataclasses.fields(node):
        sub = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if isinstance(sub, type) and dataclasses.is_dataclass(sub):
            keys += config_keys(sub, f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def describe_config_error(err: BaseException) -> str:
    """One line for an error Hydra or OmegaConf raised while composing the config, naming the key."""
    cause = err.__cause__
    first = str(err).strip().splitlines()[0] if str(err).strip() else err.__class__.__name__
    full_key = ""
    if cause is not None:
        for line in str(cause).splitlines():
            if line.strip().startswith("full_key:"):
                full_key = line.split(":", 1)[1].strip()
        cause_first = str(cause).strip().splitlines()[0]
        if "not in" in cause_first and full_key:
            near = difflib.get_close_matches(full_key, config_keys(), n=1)
            hint = f"did you mean {near[0]}? " if near else ""
            return f"{full_key}: no such config key ({hint}`python -m dqn_patrol.train --cfg job` lists them)"
        if full_key:
            return f"{full_key}: {cause_first}"
        return f"{first}: {cause_first}"
    if "Could not find '" in first:
        group = first.split("Could not find '", 1)[1].split("'", 1)[0]
        options = [ln.strip() for ln in str(err).splitlines() if ln.startswith("\t") and "=" not in ln]
        name, _, choice = group.partition("/")
        return f"{name}={choice}: unknown; allowed {', '.join(options)}"
    return first
