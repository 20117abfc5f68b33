#!/usr/bin/env bash
# Table 2 of Zheng et al. (2022), section 4.3: train every variant over SEEDS seeds, plus the plain-DQN ablation
# (env.segments=1), then aggregate into experiments/table2/ (table2.md, runs.csv, figures).
#
#   SEEDS=20 LAUNCHER=joblib SWEEP=multirun/table2 bash experiments/table2.sh
#
# Environment (defaults in brackets):
#   SEEDS [20]                     seeds 0..SEEDS-1 of each variant: more than each claim's verdict needs for
#                                  80% power at its measured effect (the report's "Seeds"; docs/table2.md)
#   LAUNCHER [joblib]              a hydra/launcher: joblib (every core), submitit_local (every job at once:
#                                  small sweeps only), slurm (conf/hydra/launcher/slurm.yaml: one Slurm job per
#                                  Hydra job; as it is, on the local cluster of cluster/slurm/up.sh, whose
#                                  slurm.conf is exported as SLURM_CONF when SLURM_CONF is unset and it is up),
#                                  ray_cluster (conf/hydra/launcher/ray_cluster.yaml: one Ray task per Hydra job
#                                  on the cluster of make ray-up; cluster/ray/env.sh is sourced here)
#   SWEEP [multirun/table2/seeds$SEEDS]  sweep dir; finished runs found there again are reported, not
#                                  retrained (delete it to train from scratch)
#   OUT                            aggregation output dir: experiments/table2 (the committed report) only for
#                                  the committed seed count (SEEDS=20), else $SWEEP/report, so that a quick run
#                                  never replaces the committed results
#   MAX_ENV_STEPS [60000]          env-step budget of a Table 2 run (mu = 0.5 rarely stops on its own)
#   ABLATION_MAX_ENV_STEPS [60000] env-step budget of an env.segments=1 run (the variants' own budget)
#   BATCHED [1]                    1: each group's seeds train in lockstep in one process (train.num_seeds;
#                                  the same runs bit for bit, 52 s instead of 78 s for 10 seeds on 2 cores), a
#                                  seed's operation_time_s being its share of the batch's wall time; 0: one
#                                  process per run (operation_time_s = the run's own wall time)
#   PYTHON [.venv/bin/python]
#
# The aggregation always runs, even when the sweep failed (a failing job stops Hydra before on_multirun_end, so
# aggregation is a command of its own); failed jobs are listed in table2.md. Exit status: the first failure
# (sweep, ablation or aggregation), 0 when everything ran.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

SEEDS="${SEEDS:-20}"
LAUNCHER="${LAUNCHER:-joblib}"
COMMITTED_SEEDS=20  # the seed count of the committed report in experiments/table2
SWEEP="${SWEEP:-multirun/table2/seeds$SEEDS}"
OUT_GIVEN="${OUT:+1}"  # the caller chose OUT: no word about the committed report's seed count
if [[ "$SEEDS" == "$COMMITTED_SEEDS" ]]; then OUT="${OUT:-experiments/table2}"; else OUT="${OUT:-$SWEEP/report}"; fi
MAX_ENV_STEPS="${MAX_ENV_STEPS:-60000}"
ABLATION_MAX_ENV_STEPS="${ABLATION_MAX_ENV_STEPS:-60000}"
PYTHON="${PYTHON:-.venv/bin/python}"
BATCHED="${BATCHED:-1}"

if ! [[ "$SEEDS" =~ ^[1-9][0-9]*$ ]]; then
    echo "error: SEEDS=$SEEDS: must be a positive integer" >&2
    exit 2
fi
if [[ "$LAUNCHER" == slurm ]]; then
    # The cluster of cluster/slurm/up.sh when it is up and no other is named; else Slurm's own default
    # (/etc/slurm/slurm.conf, a site cluster).
    local_conf="${SLURM_DIR:-/tmp/dqn_patrol_slurm}/etc/slurm.conf"
    if [[ -z "${SLURM_CONF:-}" && -f "$local_conf" && -s "$(dirname "$local_conf")/../run/slurmctld.pid" ]]; then
        export SLURM_CONF="$local_conf"
    fi
    if ! sinfo -h -o %P >/dev/null 2>&1; then
        echo "error: LAUNCHER=slurm: no Slurm cluster answers (sinfo, SLURM_CONF=${SLURM_CONF:-unset});" \
            "start the local one with: make slurm-up (as root)" >&2
        exit 2
    fi
    echo "== Slurm: SLURM_CONF=${SLURM_CONF:-/etc/slurm/slurm.conf (the default)}" >&2
fi
if [[ "$LAUNCHER" != slurm ]]; then
    rm -f "$SWEEP/slurm_jobs.tsv"  # an earlier Slurm run's job states would not describe this run's jobs
fi
if [[ "$LAUNCHER" == ray_cluster ]]; then
    # shellcheck source=cluster/ray/env.sh
    source cluster/ray/env.sh  # the address, the token, the loopback switch
    if ! timeout 2 bash -c ": </dev/tcp/127.0.0.1/$DQN_PATROL_RAY_PORT" 2>/dev/null; then
        echo "error: LAUNCHER=ray_cluster: no Ray cluster at $DQN_PATROL_RAY_ADDRESS; start it with: make ray-up" >&2
        exit 2
    fi
fi
if [[ "$BATCHED" == 1 ]]; then  # job dirs named by what is swept: variants/mu05/seed3/ holds seed 3 of mu05
    common=(seed=0 "train.num_seeds=$SEEDS" "hydra/launcher=$LAUNCHER" train.progress=false)
    subdir='${variant.name}'
else
    common=("seed=$(seq -s, 0 $((SEEDS - 1)))" "hydra/launcher=$LAUNCHER" train.progress=false)
    subdir='${variant.name}/seed${seed}'
fi

status=0
keep_going() {  # run a command; remember the first failure instead of stopping the script
    local rc=0
    "$@" || rc=$?
    if [[ $rc -ne 0 && $status -eq 0 ]]; then status=$rc; fi
}
# With BATCHED=1, a group (one job) whose every seed has its metrics.json is finished: it is left out of the
# sweep rather than submitted again (on a cluster, a job), and reported from its files. BATCHED=0 submits every
# run; a finished one reports itself in a second or two.
unfinished() {  # the variants among $2.. of sweep part $1 that still have a seed to train, comma-separated
    local part=$1 todo=() v s
    shift
    for v in "$@"; do
        for ((s = 0; s < SEEDS; s++)); do
            local dir="$SWEEP/$part/$v"
            [[ "$SEEDS" == 1 ]] || dir="$dir/seed$s"
            if [[ "$BATCHED" != 1 || ! -f "$dir/metrics.json" ]]; then
                todo+=("$v")
                break
            fi
        done
    done
    (IFS=,; echo "${todo[*]}")
}
variants() {
    local todo
    todo="$(unfinished variants dqn mu05 mu1e6 changeable)"
    if [[ -z "$todo" ]]; then echo "== variants: every group finished, nothing to train" >&2; return 0; fi
    "$PYTHON" -m dqn_patrol.train -m "variant=$todo" "${common[@]}" \
        "train.max_env_steps=$MAX_ENV_STEPS" "hydra.sweep.dir=$SWEEP/variants" "hydra.sweep.subdir=$subdir"
}
ablation() {
    if [[ -z "$(unfinished segments1 dqn)" ]]; then echo "== ablation: finished, nothing to train" >&2; return 0; fi
    "$PYTHON" -m dqn_patrol.train -m variant=dqn env.segments=1 "${common[@]}" \
        "train.max_env_steps=$ABLATION_MAX_ENV_STEPS" "hydra.sweep.dir=$SWEEP/segments1" "hydra.sweep.subdir=$subdir"
}
start=$SECONDS
echo "== Table 2 sweep: 4 variants x $SEEDS seeds, budget $MAX_ENV_STEPS env steps, launcher $LAUNCHER" >&2
echo "== ablation: plain DQN (env.segments=1) x $SEEDS seeds, budget $ABLATION_MAX_ENV_STEPS env steps" >&2
if [[ "$BATCHED" == 1 && ("$LAUNCHER" == joblib || "$LAUNCHER" == slurm) ]]; then
    # Five batched jobs (one per group) on a few cores: run the ablation beside the variants, or it would run
    # alone on one core after them (on Slurm: its job is queued with theirs).
    ablation_rc=0
    ablation &
    ablation_pid=$!
    keep_going variants
    wait "$ablation_pid" || ablation_rc=$?
    if [[ $ablation_rc -ne 0 && $status -eq 0 ]]; then status=$ablation_rc; fi
else
    keep_going variants
    keep_going ablation
fi
if [[ "$LAUNCHER" == slurm ]]; then
    # Hydra stops waiting at the first Slurm job that failed; wait for the others, then list every job's state
    # (CANCELLED, TIMEOUT, ...) before aggregating.
    "$PYTHON" cluster/slurm/sweep_jobs.py "$SWEEP" --wait --timeout "${SLURM_WAIT_S:-3600}" >&2 || true
fi
echo "== training took $((SECONDS - start)) s (sweep status $status); aggregating into $OUT" >&2
if [[ "$OUT" != experiments/table2 && -z "$OUT_GIVEN" ]]; then
    echo "== (the committed report, experiments/table2, is written only by SEEDS=$COMMITTED_SEEDS)" >&2
fi
keep_going "$PYTHON" -m dqn_patrol.table2 "$SWEEP" --out "$OUT"
echo "== done in $((SECONDS - start)) s" >&2
exit "$status"
