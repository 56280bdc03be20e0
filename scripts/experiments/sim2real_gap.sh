#!/usr/bin/env bash
# Issue 13's experiment: does a curriculum over the sim-to-real parameters close the gap on the
# robot side better than domain randomization? Hopper-v5; DR, PLR-robust and ACCEL; each trained
# (a) on the paper's level space (gravity, gear) and (b) on the `sim2real` preset (gear,
# friction, mass, action delay, observation noise); every final policy through `deploy-eval`
# (deploy node -> real-time robot stand-in) on a grid of delay x noise x friction and on the
# paper's and the sim-to-real test levels; one `ued-ros report` over both arms.
#
# Resumable: sweeps skip finished runs, deploy-evals skip runs that already have their result.
#   scripts/experiments/sim2real_gap.sh [train|deploy|report|all]   (default all)
# Scale (environment variables): STEPS (20000), SEEDS (0,1,2), EPISODES (2 per cell),
# MAX_STEPS (500 steps = 4 s of robot time per episode), JOBS (deploy-evals at once, 2).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
UED=${UED:-$ROOT/.venv/bin/ued-ros}
SWEEPS=${SWEEPS:-$ROOT/sweeps}
OUT=${OUT:-$ROOT/results/sim2real_hopper}
STEPS=${STEPS:-20000}
SEEDS=${SEEDS:-0,1,2}
EPISODES=${EPISODES:-2}
MAX_STEPS=${MAX_STEPS:-500}
JOBS=${JOBS:-2}
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
phase=${1:-all}

train() {  # arm (a) on domains 150.., arm (b) on 160.., side by side, one run each at a time
  "$UED" sweep --scale cpu --envs Hopper-v5 --algos dr,plr_robust,accel --seeds "$SEEDS" \
    --steps "$STEPS" --out "$SWEEPS/s2r_paper" --jobs 1 --composed --no-record \
    --domain-base 150 --set policy.eval_interval=2000 --no-report &
  "$UED" sweep --scale cpu --envs Hopper-v5 --algos dr,plr_robust,accel --seeds "$SEEDS" \
    --steps "$STEPS" --out "$SWEEPS/s2r_sim2real" --jobs 1 --composed --no-record \
    --domain-base 160 --set policy.eval_interval=2000 --set 'teacher.varied=[sim2real]' \
    --no-report &
  wait
}

source "$ROOT/scripts/experiments/lib.sh"

# One run's two deploy-evals. $1 = run dir, $2 = ROS domain.
deploy_one() {
  local run=$1 dom=$2
  # Grid: friction 1.0 / 0.7 / 0.5 x latency 0 / 8 / 16 ms (0 / 1 / 2 control periods at
  # 125 Hz) x observation noise 0 / 0.02 (absolute, joint units).
  deploy_eval_once "$run" "$dom" deploy_eval --level default --level friction_scale=0.7 \
    --level friction_scale=0.5 --latency-ms 0,8,16 --noise 0,0.02 --episodes "$EPISODES" \
    --max-episode-steps "$MAX_STEPS" --trigger state || return 1
  # The paper's transfer levels and the sim-to-real test levels, nominal signal.
  deploy_eval_once "$run" "$dom" deploy_eval_levels --level 1 --level 2 --level 3 \
    --level sim2real1 --level sim2real2 --level sim2real3 --episodes "$EPISODES" \
    --max-episode-steps "$MAX_STEPS" --trigger state
}
export -f deploy_one
export UED EPISODES MAX_STEPS

deploy() {
  local i=0
  for run in "$SWEEPS"/s2r_paper/runs/* "$SWEEPS"/s2r_sim2real/runs/*; do
    echo "$run $((170 + i))"; i=$((i + 1))  # one ROS domain per run
  done | xargs -P "$JOBS" -L 1 bash -c 'deploy_one "$0" "$1"'
}

report() {
  "$UED" report "$SWEEPS/s2r_paper/runs" "$SWEEPS/s2r_sim2real/runs" --out "$OUT" \
    --episodes 10 --jobs 1
}

case $phase in
  train) train ;;
  deploy) deploy ;;
  report) report ;;
  all) train; deploy; report ;;
  *) echo "error: phase $phase; allowed: train, deploy, report, all" >&2; exit 2 ;;
esac
