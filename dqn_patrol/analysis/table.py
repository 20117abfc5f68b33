"""Table 2's rows: which metrics it shows, and per group the mean and bootstrap interval of each."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from dqn_patrol.analysis.jobs import Job, group_values
from dqn_patrol.analysis.stats import bootstrap_mean


@dataclass(frozen=True)
class Metric:
    key: str
    label: str
    paper_key: str | None
    fmt: Callable[[float], str]


def _f(digits: int) -> Callable[[float], str]:
    return lambda x: f"{x:.{digits}f}"


def _g(x: float) -> str:
    return f"{x:.3g}"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


TABLE_METRICS = (
    Metric("operation_time_s", "Operation time (s)", "operation_time_s", _f(1)),
    Metric("convergence_step", "Convergence steps", "convergence_step", _f(0)),
    Metric("total_training_steps", "Total training steps", "total_training_steps", _f(0)),
    Metric("loss_at_convergence", "Loss at convergence", "loss", _g),
    Metric("final_loss", "Final loss (last 100 steps)", None, _g),
    Metric("first_greedy_loop_learn_step", "Learning steps to first greedy loop", None, _f(0)),
    Metric("greedy_loop_completed", "Greedy loop-completion rate", None, _pct),
)


@dataclass
class Cell:
    mean: float
    ci: tuple[float, float] | None
    n: int
    of: int


def summarise(jobs: Sequence[Job], groups: Sequence[str], resamples: int, seed: int) -> dict[str, dict[str, Cell]]:
    """``table[metric key][group]``: the cell of every metric of :data:`TABLE_METRICS` for every group."""
    table: dict[str, dict[str, Cell]] = {}
    for m in TABLE_METRICS:
        table[m.key] = {}
        for g in groups:
            vals = group_values(jobs, g, m.key)
            of = sum(1 for j in jobs if j.finished and j.group == g)
            mean, ci = bootstrap_mean(vals, resamples=resamples, seed=seed)
            table[m.key][g] = Cell(mean, ci, len(vals), of)
    return table


def format_cell(cell: Cell, fmt: Callable[[float], str]) -> str:
    """``mean [lo, hi] (runs with a value/finished runs)``, or a dash where no run has a value."""
    if cell.n == 0:
        return f"— (0/{cell.of})"
    ci = f" [{fmt(cell.ci[0])}, {fmt(cell.ci[1])}]" if cell.ci else ""
    return f"{fmt(cell.mean)}{ci} ({cell.n}/{cell.of})"
