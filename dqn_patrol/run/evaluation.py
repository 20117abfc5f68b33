"""Greedy evaluation during and after training: a score per evaluation, the best one kept.

Every ``train.eval_period`` env steps each seed's greedy policy (argmax_a Q, no exploration) is scored: on the
patrol env by one greedy patrol from S (deterministic, so one is the whole distribution), on a Gymnasium env by
the mean return of ``train.eval_episodes`` episodes from fixed reset seeds. TensorBoard gets the score under
``eval/`` at x = the env step; the best score and its env step are kept, and with ``train.keep_best`` its
weights (a final policy is not the best one: Henderson et al. 2018). At the end of a run on a Gymnasium env the
final and the best weights are each scored on ``train.score_episodes`` other episodes (RL Zoo's evaluation).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from dqn_patrol.env.gym_rows import EVAL_SEED, EvalPool
from dqn_patrol.patrol import greedy_patrol

# The final scores' episodes start after the periodic evaluations' (whatever train.eval_episodes is).
SCORE_SEED = EVAL_SEED + 2**20


class Score(NamedTuple):
    value: float  # what "best" ranks by (higher is better; the earliest of equal scores is kept)
    scalars: dict[str, float]  # TensorBoard's eval/ curves


def patrol_score(env: Any, act: Callable[[np.ndarray], int]) -> Score:
    """One greedy patrol: ranked by completion, then segments reached, then fewer steps."""
    result = greedy_patrol(env, act)
    value = result.segments_reached + float(result.completed) - result.steps / 1e6
    return Score(
        value,
        {
            "eval/segments_reached": result.segments_reached,
            "eval/completed": float(result.completed),
            "eval/path_length": result.steps,
        },
    )


def episodes_score(pool: EvalPool, act: Callable[[np.ndarray], np.ndarray], episodes: int) -> Score:
    """The mean return of ``episodes`` greedy episodes (reset seeds EVAL_SEED + i)."""
    returns = pool.run(act, episodes)
    return Score(float(returns.mean()), {"eval/return": float(returns.mean()), "eval/return_std": float(returns.std())})


def final_scores(pool: EvalPool, act: Callable[[np.ndarray], np.ndarray], episodes: int) -> dict[str, Any]:
    """The score of weights at the end of a run: mean and standard deviation over ``episodes`` episodes."""
    returns = pool.run(act, episodes, first=SCORE_SEED)
    return {"mean": float(returns.mean()), "std": float(returns.std()), "episodes": episodes}
