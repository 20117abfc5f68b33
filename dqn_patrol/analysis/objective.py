"""The number a tuner minimises: the IQM of learning steps to the first greedy loop over a run's seeds.

``python -m dqn_patrol.train`` returns it, so a Hydra sweeper (``hydra/sweeper=optuna``) can optimise any config
key against the task itself. A seed that never completed a greedy loop counts at the learning steps it trained
(its budget): it is right-censored, so the IQM is then a lower bound on the uncensored one (censored.py), and a
trial whose seeds all fail scores its whole budget, never better than one that succeeds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dqn_patrol.analysis.stats import iqm

NAME = "IQM of learning steps to the first greedy loop (a seed that never completed one counts at its budget)"
GYM_NAME = "minus the IQM of the final greedy score (a Gymnasium env: higher scores are better)"


def name(runs: Sequence[Mapping[str, Any]]) -> str:
    """What :func:`objective` computes for these runs."""
    return GYM_NAME if runs and "env_id" in runs[0] else NAME


def steps_to_first_loop(metrics: Mapping[str, Any]) -> tuple[int, bool]:
    """A seed's learning steps to its first greedy loop, or its whole training when censored; and whether observed."""
    first = metrics["first_greedy_loop_learn_step"]
    if first is None:
        return int(metrics["total_training_steps"]), False
    return int(first), True


def objective(runs: Sequence[Mapping[str, Any]]) -> float:
    """The IQM (Agarwal et al. 2021) of :func:`steps_to_first_loop` over the seeds of one run; lower is better."""
    if not runs:
        raise ValueError("no runs")
    if "env_id" in runs[0]:  # a Gymnasium env: the score of the final weights, negated for a minimiser
        return -float(iqm(np.array([m["final_score"] for m in runs], dtype=float)))
    return float(iqm(np.array([steps_to_first_loop(m)[0] for m in runs], dtype=float)))
