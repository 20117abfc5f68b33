"""The convergence step of a loss curve: where "the loss function tends to be balanced" (section 4.3).

The paper reads Table 2's "convergence steps" off the training-loss curves of Figures 7 and 8 by eye ("when the
training times reach about 1800, the loss function of the improved DQN algorithm tends to be balanced") and
tabulates the loss there ("the loss function tabulation of convergence"). We make that reading a definition:

1. **Smooth.** ``s(t)`` is the centred moving average of the per-step loss over a window of ``W`` learning
   steps (steps ``t - W//2 ... t + W - W//2 - 1``), defined only where the whole window lies on the curve.
   The default ``W = 200`` is one Target_net period (``replace_target_iter``), over which the loss has its
   saw-tooth, so the smoothed curve shows the trend rather than the copies of the target network.
2. **Final level.** ``L`` is the median of ``s`` over its tail: the last ``TAIL_FRAC = 20%`` of the smoothed
   curve, and at least ``W`` points.
3. **Band.** ``tol = max(atol, rtol * |L|, drop_frac * (max(s) - L))``: a relative band around the final
   level (defaults: ``rtol = 0.5``, within ±50% of ``L``), widened to a fraction of the curve's own drop
   (``drop_frac = 0.1``: the height of the figure a reader judges flatness by, which matters when the final
   level is tiny next to the initial loss) and to an absolute floor (``atol = 0``). The band is two-sided on
   purpose: a loss still rising towards its final level (as with mu = 0.5) is not balanced either. A DQN loss
   keeps wandering after its transient (target copies, the patrol curriculum moving on), by some tens of
   percent on ring30, so a band much tighter than ±50% is met only by chance near the end of a run, and a
   band of ±100% no longer has a lower edge.
4. **Convergence step.** The first learning step ``t`` (1-based, ``losses[t - 1]`` is its loss) after which
   ``|s - L| <= tol`` holds at every point to the end. It is **undefined** (``None``) when the curve is shorter
   than ``3 W`` learning steps (too short to have a transient, a plateau and a tail), holds non-finite values,
   or leaves the band inside its own tail (it never settles: the final level is not a plateau).

:func:`loss_at_convergence` is Table 2's "loss function": the mean raw loss from the convergence step to the
end, the level the curve balances at.
"""

from __future__ import annotations

import math

import numpy as np

WINDOW = 200
"""Moving-average window in learning steps (one Target_net period, ``agent.replace_target_iter``)."""
RTOL = 0.5
"""Band half-width relative to the final level."""
DROP_FRAC = 0.1
"""Band half-width as a fraction of the smoothed curve's drop from its peak to the final level."""
ATOL = 0.0
"""Absolute floor of the band half-width."""
TAIL_FRAC = 0.2
"""Fraction of the smoothed curve (at least ``window`` points) whose median is the final level."""
MIN_WINDOWS = 3
"""A curve needs at least ``MIN_WINDOWS * window`` learning steps to have a convergence step."""


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Means of every run of ``window`` consecutive values (length ``len(x) - window + 1``; empty if shorter)."""
    if window < 1:
        raise ValueError(f"window={window}: must be >= 1")
    x = np.asarray(x, dtype=np.float64)
    if len(x) < window:
        return np.empty(0)
    c = np.concatenate([[0.0], np.cumsum(x)])
    return (c[window:] - c[:-window]) / window


def smoothed_steps(n: int, window: int) -> np.ndarray:
    """The learning step (1-based) each point of ``moving_average(losses, window)`` is centred on."""
    return np.arange(max(0, n - window + 1)) + window // 2 + 1


def convergence_step(
    losses: np.ndarray,
    *,
    window: int = WINDOW,
    rtol: float = RTOL,
    drop_frac: float = DROP_FRAC,
    atol: float = ATOL,
    tail_frac: float = TAIL_FRAC,
) -> int | None:
    """The learning step after which the smoothed loss stays in the band of its final level (module docstring).

    ``losses[i]`` is the loss of learning step ``i + 1`` (``losses.npy``). Returns ``None`` where the step is
    undefined: fewer than ``3 * window`` steps, a non-finite loss, or a curve that leaves the band in its tail.
    """
    x = np.asarray(losses, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError(f"losses must be 1-D, got shape {x.shape}")
    if len(x) < MIN_WINDOWS * window or not np.isfinite(x).all():
        return None
    s = moving_average(x, window)
    tail = min(len(s), max(window, math.ceil(tail_frac * len(s))))
    level = float(np.median(s[-tail:]))
    tol = max(atol, rtol * abs(level), drop_frac * (float(s.max()) - level))
    outside = np.abs(s - level) > tol
    if outside[-tail:].any():
        return None  # the tail itself is not a plateau: the curve never settles
    last_out = np.flatnonzero(outside)
    first_in = int(last_out[-1]) + 1 if len(last_out) else 0
    return int(smoothed_steps(len(x), window)[first_in])


def loss_at_convergence(losses: np.ndarray, step: int | None) -> float | None:
    """Table 2's "loss function": the mean loss of learning steps ``step ... end`` (``None`` if ``step`` is)."""
    x = np.asarray(losses, dtype=np.float64)
    if step is None or not 1 <= step <= len(x):
        return None
    return float(x[step - 1 :].mean())
