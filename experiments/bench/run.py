"""``make bench``: how fast dqn_patrol trains, against Stable-Baselines3 DQN, and where its time goes.

``python -m experiments.bench.run [--quick] [--out FILE]`` prints a Markdown report and writes it to
``experiments/bench/results.md`` (and the raw numbers to ``results.json`` beside it). Sections, each from its
module here:

1. training throughput of ``python -m dqn_patrol.train`` against SB3 DQN with the same hyperparameters
   (``throughput.py``, ``sb3_worker.py``): alternating processes, several repeats, medians, the ratio;
2. the env alone with random actions (``env_alone.py``);
3. the batched mode ``train.num_seeds=K``: its aggregate rate, the ceiling of its arithmetic, where its time
   goes, what the batched goal would leave the learning step (``ceiling.py``, ``breakdown.py``; ``batched.py``
   writes it);
4. one agent's run timed by component and under cProfile (``profiling.py``);
5. the TensorBoard logging cost (``logcost.py``);
6. the replay memory footprint (``footprint.py``);
7. the cost of each DQN extension per learning step, and the hand learner against autograd (``extensions.py``,
   on the loop's learning step outside the loop: ``learnstep.py``);
8. what the periodic checkpoint costs (``checkpoints.py``);
9. the learning step's matrix products alone, numpy's and torch.bmm's (``products.py``).

Every run is a fresh process (or, in-process, a fresh ``Training``) in a temporary directory, deleted after.
``--quick`` is a smoke mode (tiny budgets, one repeat) for tests; its numbers mean nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from experiments.bench.breakdown import batched_breakdown
from experiments.bench.ceiling import arithmetic_ceiling
from experiments.bench.checkpoints import checkpoint_cost
from experiments.bench.common import FULL, HERE, QUICK, SECTIONS, Budget, log
from experiments.bench.env_alone import env_ceiling
from experiments.bench.extensions import extension_costs
from experiments.bench.footprint import replay_footprint
from experiments.bench.logcost import log_point_cost, logging_ab
from experiments.bench.machine import loadavg, machine
from experiments.bench.products import products_alone
from experiments.bench.profiling import profile
from experiments.bench.report import report
from experiments.bench.throughput import throughput

__all__ = ["DEFAULT_OUT", "SECTIONS", "main"]

DEFAULT_OUT = HERE / "results.md"


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return dataclasses.asdict(x)
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def measure(budget: Budget, quick: bool) -> dict[str, Any]:
    """Every section's measurements, in the order they run."""
    res: dict[str, Any] = {"quick": quick, "budget": budget, "load_start": loadavg(), "machine": machine()}
    with tempfile.TemporaryDirectory(prefix="dqn_patrol-bench-") as tmp_name:
        tmp = Path(tmp_name)
        res["throughput"] = throughput(budget, tmp)
        res["ceiling"] = arithmetic_ceiling(budget)
        res["ceiling_single"] = arithmetic_ceiling(budget, k=1)
        res["batched_breakdown"] = batched_breakdown(budget, tmp)
        res["env"] = env_ceiling(budget)
        res["profile"] = profile(budget, tmp)
        res["log_point"] = log_point_cost(200 if quick else 2000, tmp)
        res["log_ab"] = logging_ab(budget, tmp)
        res["extensions"] = extension_costs(budget)
        res["checkpoints"] = checkpoint_cost(budget, tmp)
        res["products"] = products_alone(budget)
    res["replay"] = replay_footprint(budget)
    res["load_end"] = loadavg()
    return res


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="dqn_patrol throughput benchmark against Stable-Baselines3 DQN")
    parser.add_argument("--quick", action="store_true", help="smoke mode: tiny budgets, one repeat")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"Markdown report (default {DEFAULT_OUT})")
    parser.add_argument("--steps", type=int, help="env steps per training run (and of the profile)")
    parser.add_argument("--repeats", type=int, help="alternating repeats")
    args = parser.parse_args(argv)
    budget = QUICK if args.quick else FULL
    if args.steps is not None:
        budget = dataclasses.replace(budget, steps=args.steps, profile_steps=args.steps)
    if args.repeats is not None:
        budget = dataclasses.replace(budget, repeats=args.repeats)

    started = time.perf_counter()
    res = measure(budget, args.quick)
    res["elapsed_s"] = time.perf_counter() - started
    text = report(res)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps(_jsonable(res), indent=2) + "\n")
    log(f"wrote {args.out} and {args.out.with_suffix('.json')} in {res['elapsed_s']:.0f} s")


if __name__ == "__main__":
    main()
