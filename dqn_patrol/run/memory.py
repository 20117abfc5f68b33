"""The memory a run allocates up front, estimated before anything is allocated (a run too large is refused)."""

from __future__ import annotations

from dqn_patrol.config import Config, ConfigError


def memory_needed(cfg: Config, obs_dim: int, n_actions: int) -> int:
    """Bytes a run of ``cfg`` allocates up front: the K replay memories and the K agents' flat buffers."""
    import math

    from dqn_patrol.dqn.learner import make_network
    from dqn_patrol.dqn.replay import SumTree, row_width

    a, k = cfg.agent, cfg.train.num_seeds
    network = make_network(a, obs_dim, n_actions)
    tree = 8 * 2 * (1 << SumTree(0, a.memory_size).depth) if a.prioritized else 0  # float64 nodes per agent
    replay = k * (a.memory_size * 4 * row_width(obs_dim) + tree)
    params = sum(math.prod(shape) for _, shape in network.params())
    buffers = 3 + {"sgd": 0, "rmsprop": 2, "adam": 3}[a.optimizer]  # weights, target, grads; optimizer state, work
    widest = max([obs_dim, *a.hidden, n_actions * network.atoms])
    activations = 4 * k * a.batch_size * widest * 4 * (len(a.hidden) + 2)  # forward and backward of a minibatch
    if network.atoms > 1:  # C51's projection: an atoms x atoms share matrix per transition
        activations += 4 * k * a.batch_size * network.atoms**2 * 2
    return replay + 4 * k * params * buffers + activations


def check_memory(cfg: Config, obs_dim: int, n_actions: int) -> None:
    """Refuse a run that cannot fit in this machine's available memory, before anything is allocated."""
    try:
        with open("/proc/meminfo") as fh:
            info = dict(line.split(":", 1) for line in fh)
        available = int(info["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        return  # not Linux: nothing to compare with
    need = memory_needed(cfg, obs_dim, n_actions)
    if need > available:
        a = cfg.agent
        raise ConfigError(
            f"agent.memory_size={a.memory_size}, agent.hidden={list(a.hidden)}, train.num_seeds="
            f"{cfg.train.num_seeds}: needs {need / 2**30:.1f} GiB, {available / 2**30:.1f} GiB available; "
            "make them smaller"
        )
