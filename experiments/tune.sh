#!/usr/bin/env bash
# `make tune`: tune with Optuna, then check the best parameters on seeds the tuner never saw.
#
#   TRIALS=30 SEEDS=8 SWEEP=multirun/tune/... OUT=experiments/tune bash experiments/tune.sh
#
# 1. The sweep (conf/hydra/sweeper/tune.yaml): TRIALS trials, each SEEDS batched seeds (0..SEEDS-1), every trial
#    returning the IQM of learning steps to the first greedy loop (dqn_patrol/analysis/objective.py).
# 2. Held out: the best trial's parameters and the defaults (variant=dqn: mu = 0, the paper's agent) each on seeds
#    1000..1000+SEEDS-1, so that the report compares them on seeds that played no part in choosing the best.
# 3. The report: OUT/tune.md, trials.csv, objective.png.
# Every step reports a finished run instead of retraining it, so a rerun after an interruption continues.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

TRIALS="${TRIALS:-30}"
SEEDS="${SEEDS:-8}"
BUDGET="${BUDGET:-30000}"
SWEEP="${SWEEP:-multirun/tune/trials${TRIALS}_seeds$SEEDS}"
OUT="${OUT:-$SWEEP/report}"
PYTHON="${PYTHON:-.venv/bin/python}"
HELD_OUT_SEED=1000
common=("train.num_seeds=$SEEDS" "train.max_env_steps=$BUDGET" train.progress=false)

status=0
"$PYTHON" -m dqn_patrol.train -m hydra/sweeper=tune "hydra.sweeper.n_trials=$TRIALS" hydra/launcher=joblib \
    "${common[@]}" "hydra.sweep.dir=$SWEEP/trials" 'hydra.sweep.subdir=trial${hydra.job.num}' || status=$?
if [[ $status -eq 0 ]]; then
    line="$("$PYTHON" -m dqn_patrol.analysis.tune "$SWEEP/trials" --best-overrides)" || exit
    [[ -n "$line" ]] || { echo "error: $SWEEP/trials: no best trial to hold out" >&2; exit 1; }
    read -r -a best <<<"$line"  # key=value overrides, none with a space (numbers and choices)
    "$PYTHON" -m dqn_patrol.train "${best[@]}" "seed=$HELD_OUT_SEED" "${common[@]}" \
        "hydra.run.dir=$SWEEP/held_out/best" || status=$?
    "$PYTHON" -m dqn_patrol.train variant=dqn "seed=$HELD_OUT_SEED" "${common[@]}" \
        "hydra.run.dir=$SWEEP/held_out/default" || status=$?
fi
"$PYTHON" -m dqn_patrol.analysis.tune "$SWEEP/trials" --held-out "$SWEEP/held_out" --out "$OUT" || status=$?
exit "$status"
