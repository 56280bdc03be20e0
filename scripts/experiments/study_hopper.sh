#!/usr/bin/env bash
# Issue 24's study: Hopper-v5, DR / PLR⊥ / ACCEL / SFL x 5 seeds at the budget B where DR hops
# (results/pilot_hop_300k/budget.md), the hop preset (params/scales/hop.yaml); every final
# policy evaluated three ways (transfer and the 7x7 robustness grid by the sweep, deploy-eval
# on the real-time robot stand-in here) and diagnosed (ued-ros sfl-diagnose); one report.
#
#   B=150000 scripts/experiments/study_hopper.sh [train|deploy|sfl|report|all]   (default all)
#
# Resumable: the sweep skips finished runs and resumes interrupted ones from their checkpoints
# (the hop preset checkpoints the replay buffer too); deploy-eval and sfl-diagnose skip runs
# that have their result. The sweep runs seed-major (all of seed 0, then seed 1, ...), so a
# study cut short is balanced; the report says how many seeds each cell has.
# Scale (environment variables): B (required; the pilot's budget.md says 150000), SCHEDULE
# (phases: the preset's 1,000 steps then 1,000 updates, or 1: an update after every step), CAPACITY (level buffer rows; default by the hop
# preset's rule 330 x B / 50k / 2), SEEDS (0,1,2,3,4), ALGOS (dr,plr_robust,accel,sfl),
# EPISODES (5 real-time episodes per deploy-eval cell), JOBS (2 runs at a time), SFL_LEVELS
# (24 levels per diagnosis).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
UED=${UED:-$ROOT/.venv/bin/ued-ros}
B=${B:?set B: protagonist steps per run, from results/pilot_hop_300k/budget.md}
case $B in ''|*[!0-9]*) echo "error: B=$B; allowed: a whole number of steps" >&2; exit 2 ;; esac
SCHEDULE=${SCHEDULE:-phases}
CAPACITY=${CAPACITY:-$(( (330 * B / 50000 + 1) / 2 ))}
SEEDS=${SEEDS:-0,1,2,3,4}
ALGOS=${ALGOS:-dr,plr_robust,accel,sfl}
EPISODES=${EPISODES:-5}
JOBS=${JOBS:-2}
SFL_LEVELS=${SFL_LEVELS:-24}
NAME=study_hopper_$((B / 1000))k
SWEEP=${SWEEP:-$ROOT/sweeps/$NAME}
OUT=${OUT:-$ROOT/results/$NAME}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST UED EPISODES SFL_LEVELS ALGOS
source "$ROOT/scripts/experiments/lib.sh"
phase=${1:-all}

case $SCHEDULE in
  phases) SCHED=() ;;  # the hop preset's own (chosen by the pilot)
  1) SCHED=(--set policy.sac.update_interval=1 --set policy.sac.updates_per_interval=1) ;;
  *) echo "error: SCHEDULE=$SCHEDULE; allowed: phases, 1" >&2; exit 2 ;;
esac

# The level buffer's capacity, for the curricula that have one (the sweep refuses the key
# when none of ALGOS has it).
CAP=()
case ",$ALGOS," in
  *,plr,*|*,plr_robust,*|*,accel,*) CAP=(--set "teacher.algo_config.capacity=$CAPACITY") ;;
esac

train() {
  "$UED" sweep --scale hop_study --algos "$ALGOS" --seeds "$SEEDS" --steps "$B" \
    --out "$SWEEP" --jobs "$JOBS" --domain-base 150 --no-report \
    ${CAP[@]+"${CAP[@]}"} ${SCHED[@]+"${SCHED[@]}"}
}

# The sim-to-real grid of issue 24 item 5: friction 1.0 / 0.7 / 0.5 x actuation latency
# 0 / 8 / 16 ms (0 / 1 / 2 control periods at 125 Hz) x observation noise 0 / 0.02 (absolute,
# joint units), EPISODES real-time episodes per cell at the run's own time limit.
deploy_study() {
  deploy_eval_once "$1" "$2" deploy_eval --level default --level friction_scale=0.7 \
    --level friction_scale=0.5 --latency-ms 0,8,16 --noise 0,0.02 --episodes "$EPISODES" \
    --trigger state
}
export -f deploy_study

deploy() {
  local i=0
  for run in "$SWEEP"/runs/*; do
    echo "$run $((170 + i % 20))"; i=$((i + 1))  # a ROS domain per concurrent deploy-eval
  done | xargs -P "$JOBS" -L 1 bash -c 'deploy_study "$0" "$1"'
}

# SFL's diagnosis of every final policy; the regret estimate uses the other curricula's
# policies of the same seed, so a run is diagnosed only when every run of its seed (ALGOS)
# has finished (a diagnosis is not redone, and one made with fewer policies would stand).
# Writes RUN/sfl_diagnosis (the report's section).
sfl_one() {
  local run=$1 seed base env others a o
  run_finished "$run" || return 0
  [ -f "$run/sfl_diagnosis/correlations.csv" ] && return 0
  seed=${run##*_s}
  base=$(basename "$run")
  env=${base%%_*}
  others=()
  for a in ${ALGOS//,/ }; do
    o=$(dirname "$run")/${env}_${a}_s$seed
    [ "$o" = "$run" ] && continue
    run_finished "$o" || { echo "sfl-diagnose waits: $run ($o has not finished)"; return 0; }
    others+=("$o")
  done
  "$UED" sfl-diagnose "$run" ${others[@]+--others "${others[@]}"} --levels "$SFL_LEVELS" \
    --episodes 2 --eval-episodes 2 > "$run/sfl_diagnosis.log" 2>&1 \
    || { echo "sfl-diagnose failed: $run (see $run/sfl_diagnosis.log)"; return 1; }
  echo "sfl-diagnose done: $run"
}
export -f sfl_one

sfl() {
  printf '%s\n' "$SWEEP"/runs/* | xargs -P "$JOBS" -L 1 bash -c 'sfl_one "$0"'
}

report() {
  "$UED" report "$SWEEP/runs" --out "$OUT" --episodes 10 --jobs 1
}

case $phase in
  train) train ;;
  deploy) deploy ;;
  sfl) sfl ;;
  report) report ;;
  all) train; deploy; sfl; report ;;
  *) echo "error: phase $phase; allowed: train, deploy, sfl, report, all" >&2; exit 2 ;;
esac
