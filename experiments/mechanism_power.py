"""``python -m experiments.mechanism_power``: the power planning of the mechanism study, before its runs.

Prints the exact power of the one-sided Fisher test the study uses for each planned comparison of final greedy
completion (``dqn_patrol.analysis.stats.fisher_power``), at Holm's most stringent level for its 6 cells and at
0.05, for a few seed counts and the effects of interest. ``experiments/mechanism/power.txt`` is its output, and
``experiments/mechanism/design.md`` chooses the seed count from it.
"""

from __future__ import annotations

from dqn_patrol.analysis.stats import fisher_power

CELLS = 6  # per family of the design: 3 values of mu / (1 - gamma) x 2 values of gamma
EFFECTS = ((0.2, 0.6), (0.1, 0.5), (0.3, 0.8), (0.5, 0.9), (0.2, 0.5))
SEEDS = (20, 30, 40, 50)


def main() -> None:
    holm = 0.05 / CELLS
    print(f"exact power of a one-sided Fisher test, n seeds an arm, at alpha = 0.05 / {CELLS} (Holm's first step)")
    print("and at alpha = 0.05 (its last)")
    print("")
    print("| rates (smaller, larger) | " + " | ".join(f"n = {n}" for n in SEEDS) + " |")
    print("|---|" + "---|" * len(SEEDS))
    for p1, p2 in EFFECTS:
        cells = [f"{fisher_power(p1, p2, n, holm):.3f} / {fisher_power(p1, p2, n, 0.05):.3f}" for n in SEEDS]
        print(f"| {p1:g} -> {p2:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
