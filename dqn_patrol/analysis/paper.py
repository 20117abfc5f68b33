"""What the paper reports: Table 2 of Zheng et al. (2022), its columns and their order."""

from __future__ import annotations

VARIANT_ORDER = ("dqn", "mu05", "mu1e6", "changeable")
PAPER_HEADER = {"dqn": "μ = 0", "mu05": "μ = 0.5", "mu1e6": "μ = 1e-6", "changeable": "changeable μ"}
PAPER: dict[str, dict[str, float]] = {
    # Table 2 of the paper: operation time (s), convergence steps, total training steps, loss function.
    "dqn": {"operation_time_s": 300, "convergence_step": 2000, "total_training_steps": 2600, "loss": 0.030},
    "mu05": {"operation_time_s": 80, "convergence_step": 1500, "total_training_steps": 1800, "loss": 0.040},
    "mu1e6": {"operation_time_s": 63, "convergence_step": 750, "total_training_steps": 5500, "loss": 0.010},
    "changeable": {"operation_time_s": 35, "convergence_step": 600, "total_training_steps": 3100, "loss": 0.015},
}


def paper_cell(group: str, key: str | None) -> str:
    """The paper's figure for a Table 2 column as printed there; empty for an ablation or a metric it lacks."""
    if key is None or group not in PAPER:
        return ""
    value = PAPER[group][key]
    return str(int(value)) if float(value).is_integer() else f"{value:.3f}"
