"""Schedules over learning steps: the bonus mu (section 4.3) and prioritized replay's beta.

Table 2's "changeable mu" is 1e-6 "only in the initial learning" and "adjusted to 0 after training". The
paper calls fewer than 500 training times "the initial training stage" (section 4.3, Figures 7 and 8), so the
``changeable`` variant pays mu for learning steps 0..499 and 0 from step 500 on; ``variant.mu_switch_step``
moves the switch, and ``null`` keeps mu fixed (the other three variants).
"""

from __future__ import annotations


def mu_at(learn_step: int, mu: float, switch_step: int | None) -> float:
    """The bonus of eq. (7) in force after ``learn_step`` learning steps."""
    if switch_step is None or learn_step < switch_step:
        return mu
    return 0.0


def per_beta(learn_step: int, beta0: float, anneal_steps: int) -> float:
    """Prioritized replay's importance exponent: beta0 at step 0, linearly to 1 at ``anneal_steps`` (Schaul et al.)."""
    return beta0 + (1.0 - beta0) * min(1.0, learn_step / anneal_steps)
