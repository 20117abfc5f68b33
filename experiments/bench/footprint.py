"""Section 6: the replay memory's footprint, one agent and K, with and without prioritized replay."""

from __future__ import annotations

from typing import Any

from experiments.bench.common import SECTIONS, Budget


def replay_footprint(budget: Budget) -> dict[str, Any]:
    """The bytes the memories of the default config and of ``algo=per`` allocate (their arrays' nbytes)."""
    from dqn_patrol.config import compose_config
    from dqn_patrol.dqn.replay import ReplayMemory
    from experiments.bench.learnstep import new_memory

    def allocated(memory: ReplayMemory) -> int:
        return int(memory.rows.nbytes + (memory.priorities.nbytes if memory.prioritized else 0))

    cfg, per = compose_config([]), compose_config(["algo=per"])
    single = new_memory(cfg, 1)
    out = {
        "obs_dim": single.obs_dim,
        "capacity": single.capacity,
        "per_transition": ReplayMemory.bytes_per_transition(single.obs_dim),
        "allocated": allocated(single),
        "allocated_per": allocated(new_memory(per, 1)),
        "k": budget.batched_k,
    }
    del single
    out["allocated_k"] = allocated(new_memory(cfg, budget.batched_k))
    return out


def lines(res: dict[str, Any]) -> list[str]:
    rp = res["replay"]
    n, per = rp["capacity"], rp["per_transition"]
    out = [
        SECTIONS[6],
        "",
        f"`ReplayMemory.bytes_per_transition({rp['obs_dim']})` = **{per} bytes** (one float32 row: obs and next "
        f"obs {rp['obs_dim']} each, action, reward, terminal/truncated flag); the default memory_size {n:,} "
        f"preallocates **{rp['allocated']:,} bytes ({rp['allocated'] / 2**20:.1f} MiB)** (the memory's arrays' "
        f"nbytes; expected {per * n:,}), all at the start of a run. Prioritized replay (`algo=per`) adds a float64 "
        f"priority per transition: {rp['allocated_per']:,} bytes ({(rp['allocated_per'] - rp['allocated']) / n:.0f} "
        f"more per transition). `train.num_seeds={rp['k']}` holds one column per seed: {rp['allocated_k']:,} bytes "
        f"({rp['allocated_k'] / 2**20:.1f} MiB).",
    ]
    tp = res["throughput"]
    if tp["have_sb3"]:
        s0 = tp["runs"]["sb3"][0]
        out.append(
            f"For comparison SB3's ReplayBuffer for the same capacity holds {s0['replay_bytes']:,} bytes "
            f"({s0['replay_bytes'] / s0['replay_capacity']:.0f} bytes per transition)."
        )
    return [*out, ""]
