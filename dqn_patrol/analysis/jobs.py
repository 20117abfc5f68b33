"""One row per job of a sweep (:class:`Job`), the values derived from its loss curve, and its Table 2 group.

Runs are grouped into Table 2's columns by variant; any other override that changes what is trained
(``env.segments=1``, ``mu=0.25``, ...) makes a group of its own, e.g. ``dqn, env.segments=1``. Seeds, budgets,
display and launcher overrides do not.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dqn_patrol.analysis.paper import VARIANT_ORDER
from dqn_patrol.convergence import convergence_step, loss_at_convergence

# The loss measures' fixed horizon, in learning steps: a run's mean loss (AUC) and t90 over steps 1..LOSS_HORIZON.
# Fixed, so that the estimand does not move with the seeds (a horizon at the shortest run shrinks as runs are added);
# a run that stopped before it has neither.
LOSS_HORIZON = 1000

# Overrides that change only how long or how visibly a run trains (budgets, the stopping rule, logging), so they do
# not split a Table 2 column (hydra.* never does); the table shows each group's budgets and stop reasons.
RUN_CONTROL_KEYS = frozenset(
    {
        "variant",
        "seed",
        "device",
        "train.progress",
        "train.max_env_steps",
        "train.max_episodes",
        "train.stop_on_loop",
        "train.checkpoint_every",
        "train.num_seeds",
        "train.log_every",
    }
)


@dataclass
class Job:
    """One run (``metrics`` set) or one failed job (``metrics`` None, ``reason`` says why)."""

    path: Path
    overrides: list[str]
    variant: str | None
    seed: int | None
    metrics: dict[str, Any] | None = None
    reason: str = ""
    losses: np.ndarray | None = None
    max_env_steps: int | None = None
    group: str = ""
    derived: dict[str, Any] = field(default_factory=dict)

    @property
    def finished(self) -> bool:
        return self.metrics is not None

    def value(self, key: str) -> Any:
        """A metric, or a derived value (convergence step, loss at convergence)."""
        if key in self.derived:
            return self.derived[key]
        return None if self.metrics is None else self.metrics.get(key)


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def group_label(variant: str | None, overrides: Sequence[str]) -> str:
    """``dqn`` for a plain variant, ``dqn, env.segments=1`` for an ablation of it."""
    extra = sorted(
        o.lstrip("+")
        for o in overrides
        if not _override_key(o).startswith("hydra") and _override_key(o) not in RUN_CONTROL_KEYS
    )
    return ", ".join([variant or "?", *extra])


def derive(job: Job) -> None:
    """Convergence step and loss at convergence: from metrics.json if it has them, else from the loss curve."""
    assert job.metrics is not None
    if "convergence_step" in job.metrics:
        step = job.metrics["convergence_step"]
        job.derived["convergence_step"] = step
        if "loss_at_convergence" in job.metrics or job.losses is None:
            job.derived["loss_at_convergence"] = job.metrics.get("loss_at_convergence")
        else:
            job.derived["loss_at_convergence"] = loss_at_convergence(job.losses, step)
    elif job.losses is not None:
        step = convergence_step(job.losses)
        job.derived["convergence_step"] = step
        job.derived["loss_at_convergence"] = loss_at_convergence(job.losses, step)
    else:
        job.derived["convergence_step"] = job.derived["loss_at_convergence"] = None
    job.derived["learning_steps"] = None if job.losses is None else len(job.losses)
    job.derived["loss_auc"], job.derived["loss_t90"] = loss_summaries(job.losses)
    # Censored at the budget: a run that never completed a greedy loop counts its total steps (a lower bound).
    first = job.metrics.get("first_greedy_loop_learn_step")
    job.derived["learn_steps_to_loop_or_end"] = first if first is not None else job.metrics.get("total_training_steps")


def loss_summaries(losses: np.ndarray | None) -> tuple[float | None, int | None]:
    """A run's mean loss over learning steps 1..LOSS_HORIZON and its t90 there (None for a shorter curve)."""
    from dqn_patrol.analysis.losscurve import t90

    if losses is None or len(losses) < LOSS_HORIZON:
        return None, None
    return float(losses[:LOSS_HORIZON].mean()), t90(losses, horizon=LOSS_HORIZON)


def ordered_groups(jobs: Sequence[Job]) -> list[str]:
    """Table 2's columns first (dqn, mu05, mu1e6, changeable), then every other group by name."""
    names = {j.group for j in jobs}
    plain = [v for v in VARIANT_ORDER if v in names]
    return plain + sorted(names - set(plain))


def group_values(jobs: Sequence[Job], group: str, key: str) -> list[float]:
    """The defined (non-None) values of ``key`` over the finished runs of ``group``."""
    out = []
    for j in jobs:
        if j.finished and j.group == group:
            v = j.value(key)
            if v is not None and not (isinstance(v, float) and not math.isfinite(v)):
                out.append(float(v))
    return out
