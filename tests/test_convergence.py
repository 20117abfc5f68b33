"""The convergence detector on synthetic loss curves whose convergence step is known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dqn_patrol.convergence import (
    WINDOW,
    convergence_step,
    loss_at_convergence,
    moving_average,
    smoothed_steps,
)

W = WINDOW  # 200: the centred window of step t covers steps t-100 .. t+99


def steps(n: int) -> np.ndarray:
    return np.arange(1, n + 1, dtype=np.float64)


def exp_window_factor(tau: float, window: int = W) -> float:
    """The centred moving average of exp(-t/tau) at t is exp(-t/tau) times this factor."""
    j = np.arange(-(window // 2), window - window // 2)
    return float(np.exp(-j / tau).mean())


def test_moving_average_and_its_centred_steps():
    np.testing.assert_allclose(moving_average(np.arange(6.0), 3), [1, 2, 3, 4])
    assert moving_average(np.ones(2), 3).size == 0
    np.testing.assert_array_equal(smoothed_steps(6, 3), [2, 3, 4, 5])  # window steps 1..3 is centred on 2
    with pytest.raises(ValueError):
        moving_average(np.ones(3), 0)


def test_exponential_decay_to_a_plateau():
    # loss(t) = p + exp(-t/tau): smoothed, p + c exp(-t/tau). The final level is ~p, the drop term of the band
    # dominates (0.1 (max s - p) = 0.06 > 0.5 p), so the step solves c exp(-t/tau) = tol.
    p, tau, n = 0.01, 200.0, 4000
    losses = p + np.exp(-steps(n) / tau)
    c = exp_window_factor(tau)
    s_max = p + c * math.exp(-(W // 2 + 1) / tau)
    tol = 0.1 * (s_max - p)
    expected = tau * math.log(c / tol)
    got = convergence_step(losses)
    assert got is not None and abs(got - expected) <= 2, (got, expected)
    # Tighter band (only rtol * p = 0.005): converges later, at c exp(-t/tau) = 0.005.
    got = convergence_step(losses, rtol=0.5, drop_frac=0.0)
    assert got is not None and abs(got - tau * math.log(c / (0.5 * p))) <= 2
    # The loss there is the plateau plus the little left of the decay.
    level = loss_at_convergence(losses, got)
    assert level is not None and p < level < 1.5 * p


def test_step_function_converges_a_known_number_of_steps_after_the_step():
    # high before step s0, 0 from s0 on. The window of t holds (s0 - t + 100) high steps, the band is
    # drop_frac * high, so the first t in the band solves (s0 - t + 100) / 200 <= 0.1025: t = s0 + 80.
    s0, n, high = 1000, 3000, 1.0
    losses = np.where(steps(n) < s0, high, 0.0)
    assert convergence_step(losses, drop_frac=0.1025) == s0 + 80
    assert loss_at_convergence(losses, s0 + 80) == 0.0
    # Scaled and on a plateau above zero the answer is the same (atol instead of the drop term).
    losses = 0.05 + np.where(steps(n) < s0, 3.0, 0.0)
    assert convergence_step(losses, rtol=0.0, drop_frac=0.0, atol=0.1025 * 3.0) == s0 + 80


def test_flat_noise_is_converged_from_the_first_smoothed_step():
    rng = np.random.default_rng(0)
    losses = 0.02 + rng.normal(0.0, 0.005, 3000)
    assert convergence_step(losses) == W // 2 + 1


def test_noise_moves_the_answer_by_less_than_half_a_window():
    p, tau, n = 0.01, 200.0, 4000
    clean = p + np.exp(-steps(n) / tau)
    rng = np.random.default_rng(1)
    noisy = clean * rng.lognormal(0.0, 0.5, n) / math.exp(0.125)  # multiplicative, mean-preserving noise
    a, b = convergence_step(clean), convergence_step(noisy)
    assert a is not None and b is not None and abs(a - b) < W // 2


def test_a_curve_that_never_settles_has_no_convergence_step():
    t = steps(5000)
    diverging = 0.01 * np.exp(t / 300)  # grows by more than 2x across its own tail
    bursts = np.where((t % 1000) >= 700, 0.1, 0.01)  # like mu = 0.5: bursts of loss up to the end
    assert convergence_step(diverging) is None
    assert convergence_step(bursts) is None


def test_a_rising_loss_is_balanced_only_within_half_of_its_final_level():
    # 0.01 rising linearly to 0.08 at step 3000, then flat to 6000: the band is 0.08 +- 0.04, which the
    # smoothed (linear) curve enters where the line reaches 0.04, i.e. at 0.01 + 0.07 (t - 1) / 2999 = 0.04.
    t = steps(6000)
    losses = np.minimum(0.01 + 0.07 * (t - 1) / 2999, 0.08)
    expected = 1 + 0.03 / 0.07 * 2999
    got = convergence_step(losses)
    assert got is not None and abs(got - expected) <= 1, (got, expected)


def test_too_short_or_broken_curves_have_no_convergence_step():
    assert convergence_step(np.ones(3 * W - 1)) is None
    assert convergence_step(np.ones(3 * W)) == W // 2 + 1
    assert convergence_step(np.array([])) is None
    assert convergence_step(np.ones(50), window=10) == 6
    bad = np.ones(1000)
    bad[500] = np.nan
    assert convergence_step(bad) is None
    assert loss_at_convergence(np.ones(10), None) is None
    assert loss_at_convergence(np.ones(10), 11) is None
    with pytest.raises(ValueError):
        convergence_step(np.ones((10, 10)))
