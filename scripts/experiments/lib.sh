# Shared steps of the experiment scripts (sourced by them, not run). Needs UED (the ued-ros
# executable) set by the caller.

# run_finished RUN: true when RUN finished training (status.json with exit code 0).
run_finished() {
  [ -f "$1/status.json" ] && grep -q '"exit_code": 0' "$1/status.json"
}
export -f run_finished

# deploy_eval_once RUN DOMAIN NAME ARGS...: `ued-ros deploy-eval RUN ARGS... --no-bag --out
# RUN/NAME.json` on ROS domain DOMAIN (localhost discovery, its own ROS log directory), the
# output in RUN/NAME.log. Skipped for a run that has not finished training (status.json exit
# code 0) and for one that has RUN/NAME.json already (resumable).
deploy_eval_once() {
  local run=$1 dom=$2 name=$3 log
  shift 3
  run_finished "$run" || return 0
  [ -f "$run/$name.json" ] && return 0
  log=$(mktemp -d)
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$dom ROS_LOG_DIR=$log \
    "$UED" deploy-eval "$run" "$@" --no-bag --out "$run/$name.json" > "$run/$name.log" 2>&1 \
    || { echo "deploy-eval failed: $run (see $run/$name.log)"; return 1; }
  echo "deploy-eval done: $run/$name.json"
}
export -f deploy_eval_once
