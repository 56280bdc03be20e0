"""False trips of the deploy node's watchdog with a live robot stand-in, as a user runs them.

``.venv/bin/python scripts/measure_watchdog.py [--seconds 60] [--load 0] [--old-code DIR]
[-p name:=value ...]`` starts ``robot`` (Hopper-v5, real time) and ``deploy`` (autostart, the
given parameters on top of the defaults) in a private ROS domain and counts, while the robot
runs the whole time:

- commands received, zero-effort commands (the robot never stopped, so each is a false trip
  of the safe stage: a one-tick torque drop on hardware), held commands (the hold stage);
- level changes of the deploy node's /diagnostics (OK <-> WARN flaps) and the final counters.

``--load N`` runs N busy-looping processes beside it (ordinary load on a shared machine is
whatever else runs; the script prints the load average). ``--old-code DIR`` runs the deploy
node from another checkout's ``ued_ros`` (e.g. ``git archive 8088e2f | tar -x -C DIR``) to
measure the watchdog before the staged one; it then gets no ``autostart``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _busy() -> None:
    while True:
        pass


def _checkpoint(directory: str) -> str:
    """An untrained Hopper-v5 policy checkpoint (the watchdog does not care what it learned)."""
    import numpy as np

    from ued_ros.core import checkpoint
    from ued_ros.core.sac.agent import SACAgent
    from ued_ros.core.sac.config import SACConfig
    from ued_ros.robot.obs_mapping import robot_interface

    iface = robot_interface('Hopper-v5')
    agent = SACAgent(iface.obs_dim, iface.ctrl_low, iface.ctrl_high,
                     SACConfig(hidden_sizes=(64, 64), buffer_size=2, seed=0))
    agent.obs_norm.update(np.random.default_rng(0).normal(0.0, 1.0, (100, iface.obs_dim)))
    path = os.path.join(directory, 'policy_protagonist.pt')
    checkpoint.save(path, {'env': 'Hopper-v5', 'obs_mode': 'full', 'role': 'protagonist',
                           'steps': 0, 'agent': agent.state_dict()})
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--load', type=int, default=0)
    parser.add_argument('--old-code', default='')
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 161)))
    parser.add_argument('-p', action='append', default=[], dest='params')
    parser.add_argument('--json', default='')
    args = parser.parse_args()

    tmp = tempfile.mkdtemp(prefix='ued_watchdog_')
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), PYTHONUNBUFFERED='1',
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_LOG_DIR=os.path.join(tmp, 'ros'))
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                           'ROS_LOG_DIR')})
    ckpt = _checkpoint(tmp)
    deploy_env = dict(env)
    deploy_params = [f'checkpoint:={ckpt}', *args.params]
    if args.old_code:
        deploy_env['PYTHONPATH'] = os.path.abspath(args.old_code)
    else:
        deploy_params.append('autostart:=true')

    def start(module, params, penv, name):
        argv = [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args']
        for p in params:
            argv += ['-p', p]
        log = open(os.path.join(tmp, f'{name}.log'), 'w')
        # cwd: not the repository (python -m puts the cwd first on sys.path: --old-code).
        return subprocess.Popen(argv, env=penv, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, cwd=tmp)

    busy = [multiprocessing.Process(target=_busy, daemon=True) for _ in range(args.load)]
    for b in busy:
        b.start()
    robot = start('robot_node', ['env:=Hopper-v5'], env, 'robot')
    deploy = start('deploy_node', deploy_params, deploy_env, 'deploy')

    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64MultiArray

    rclpy.init()
    node = rclpy.create_node('watchdog_meter')
    commands: list[tuple[float, bool]] = []
    diags: list[tuple[float, int, dict]] = []
    node.create_subscription(Float64MultiArray, 'effort_controller/commands',
                             lambda m: commands.append((time.monotonic(),
                                                        bool(np.all(np.asarray(m.data) == 0)))),
                             1000)

    def on_diag(msg):
        for s in msg.status:
            if s.name.endswith(': controller'):
                diags.append((time.monotonic(), s.level[0], {kv.key: kv.value for kv in s.values}))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    try:
        deadline = time.monotonic() + 90.0
        # Warm-up: both up and 250 commands received (past the start-up WARN/ERROR and the soft
        # start; the old watchdog may never settle at OK under load, so OK is not waited for).
        while not (diags and len(commands) > 250 and
                   any(int(d[2].get('policy_commands', 0)) > 0 for d in diags)):
            if time.monotonic() > deadline or robot.poll() is not None or deploy.poll() is not None:
                raise SystemExit(f'start-up failed; logs in {tmp}')
            rclpy.spin_once(node, timeout_sec=0.05)
        t0 = time.monotonic()
        first = dict(diags[-1][2])
        load0 = os.getloadavg()[0]
        while time.monotonic() < t0 + args.seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
            if robot.poll() is not None or deploy.poll() is not None:
                raise SystemExit(f'a process died; logs in {tmp}')
        t1 = time.monotonic()
        end_wait = t1 + 2.5
        while time.monotonic() < end_wait:  # one more periodic diagnostics message
            rclpy.spin_once(node, timeout_sec=0.05)
        last = diags[-1][2]
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for proc in (deploy, robot):
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
        for b in busy:
            b.terminate()

    window = [c for c in commands if t0 <= c[0] < t1]
    levels = [d[1] for d in diags if t0 <= d[0] < t1]
    flaps = sum(1 for a, b in zip(levels, levels[1:]) if a == 0 and b != 0)
    timed = [(d[0], d[1]) for d in diags if d[0] < t1]
    not_ok = 0.0
    for (ta, la), (tb, _) in zip(timed, timed[1:] + [(t1, None)]):
        lo, hi = max(ta, t0), min(tb, t1)
        if hi > lo and la != 0:
            not_ok += hi - lo

    def delta(key):
        try:
            return int(last.get(key, 0)) - int(first.get(key, 0))
        except ValueError:
            return None

    minutes = (t1 - t0) / 60.0
    result = {
        'seconds': round(t1 - t0, 1), 'load': args.load, 'loadavg_1min_start': load0,
        'loadavg_1min_end': os.getloadavg()[0], 'old_code': bool(args.old_code),
        'params': args.params, 'commands_received': len(window),
        'zero_commands_received': sum(z for _, z in window),
        'ok_to_warn_flaps': flaps, 'flaps_per_min': round(flaps / minutes, 2),
        'level_changes': sum(1 for a, b in zip(levels, levels[1:]) if a != b),
        'share_of_time_not_ok': round(not_ok / (t1 - t0), 3),
        'commands_per_s': round(len(window) / (t1 - t0), 1),
        'safe_stale': delta('safe_stale'), 'safe_recovering': delta('safe_recovering'),
        'held_commands': delta('held_commands'), 'latch': last.get('latch', 'n/a'),
        'period_p99_ms': last.get('period_p99_ms'),
        'max_state_age_ms': last.get('max_state_age_ms'),
        'hold_after_ms': last.get('hold_after_ms', 'n/a'),
    }
    result['false_trips_per_min'] = round((result['safe_stale'] or 0) / minutes, 2)
    print(json.dumps(result, indent=1))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
