"""Loss-curve summaries to a fixed horizon of learning steps, comparable across runs of different lengths: the
loss AUC (mean loss over the first H steps) and t90 (when the smoothed loss has made 90% of its drop and stays
there). ``losses[i]`` is the loss of learning step ``i + 1`` (``losses.npy``); the smoothing is
:mod:`dqn_patrol.convergence`'s (a centred moving average over whole windows only)."""

from __future__ import annotations

import math

import numpy as np

from dqn_patrol.convergence import MIN_WINDOWS, TAIL_FRAC, WINDOW, moving_average, smoothed_steps

HEAD_FRAC = 0.1
"""Fraction of the smoothed curve (at least one point) whose maximum is t90's start level."""
MIN_DROP = 0.1
"""t90 needs the start level to exceed the final level by this fraction of the start level."""


def loss_auc(losses: np.ndarray, horizon: int) -> float | None:
    """The area under the loss curve over learning steps 1..H divided by H, i.e. the mean loss of the first
    ``horizon`` steps (Riemann sum with unit steps); ``None`` if the curve is shorter than H or non-finite there."""
    x = np.asarray(losses, dtype=np.float64)
    if horizon < 1 or len(x) < horizon or not np.isfinite(x[:horizon]).all():
        return None
    return float(x[:horizon].mean())


def t90(
    losses: np.ndarray,
    *,
    horizon: int | None = None,
    window: int = WINDOW,
    hold: int | None = None,
    head_frac: float = HEAD_FRAC,
    tail_frac: float = TAIL_FRAC,
    min_drop: float = MIN_DROP,
) -> int | None:
    """The learning step by which the loss has made 90% of its drop and stays there, or ``None`` (censored).

    1. The curve is cut to its first ``horizon`` steps (``None`` if shorter); ``s`` is the centred moving average
       over ``window`` steps (defined where the whole window lies on the curve; the point for steps
       ``t - window//2 ... t + window - window//2 - 1`` belongs to step t).
    2. Start level ``L0``: the maximum of ``s`` over its first ``head_frac`` (10%, at least one point), which
       allows for a loss that first rises while the replay buffer fills; the search starts at that maximum.
    3. Final level ``L1``: the median of ``s`` over its last ``tail_frac`` (20%, at least ``window`` points), as
       :func:`dqn_patrol.convergence.convergence_step`'s final level.
    4. t90 is the first step t at or after the start level's with ``s <= L0 - 0.9 (L0 - L1)`` at t and at every
       one of the next ``hold - 1`` points (``hold`` defaults to ``window``): a dip shorter than ``hold`` does
       not count, and smoothing first takes single spikes and dips down by a factor ``window``.

    ``None`` when the curve (to the horizon) is shorter than ``MIN_WINDOWS * window`` steps or non-finite, when it
    does not drop (``L0 - L1 <= min_drop * |L0|``: a flat noisy curve's max-over-the-head exceeds its tail median
    by chance), or when it never stays under the threshold for ``hold`` points.
    """
    x = np.asarray(losses, dtype=np.float64)
    if horizon is not None:
        if len(x) < horizon:
            return None
        x = x[:horizon]
    if len(x) < MIN_WINDOWS * window or not np.isfinite(x).all():
        return None
    hold = window if hold is None else hold
    s = moving_average(x, window)
    head = max(1, math.ceil(head_frac * len(s)))
    start = int(np.argmax(s[:head]))
    l0 = float(s[start])
    tail = min(len(s), max(window, math.ceil(tail_frac * len(s))))
    l1 = float(np.median(s[-tail:]))
    if l0 - l1 <= min_drop * abs(l0):
        return None
    below = np.concatenate([[0], np.cumsum(s <= l0 - 0.9 * (l0 - l1))])
    stays = np.flatnonzero(below[hold:] - below[:-hold] == hold)  # s[j : j + hold] all under the threshold
    stays = stays[stays >= start]
    return int(smoothed_steps(len(x), window)[stays[0]]) if stays.size else None
