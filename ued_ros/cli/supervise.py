"""Supervision of a running graph: progress lines, restarts of dead nodes, the end of the run
and its ``status.json`` (see docs/RELIABILITY.md)."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import time

from ued_ros.cli.bags import repair_bags
from ued_ros.cli.processes import _Elsewhere, _Proc
from ued_ros.cli.run_spec import EXIT_DISTURBED, FATAL, RunSpec
from ued_ros.cli.stream_health import StreamHealth
from ued_ros.core.procs import stop_groups


def _progress_line(run: pathlib.Path, roles: tuple[str, ...], t0: float,
                   final: bool = False) -> str:
    """One line per role: step, steps/s, mean return of the last 10 episodes, level.

    ``final``: the step is the policy checkpoint's (the run's final step count) where that is
    past the last finished episode's.
    """
    import csv

    parts = []
    for role in roles:
        path = run / 'logs' / role / 'episodes.csv'
        rows = []
        if path.is_file():
            with open(path) as f:
                rows = list(csv.DictReader(f))[-10:]
        if rows:
            step = int(rows[-1]['step'])
            if final:
                step = max(step, _checkpoint_steps(run, role))
            ret = sum(float(r['return']) for r in rows) / len(rows)
            lv = {k[6:]: float(v) for k, v in rows[-1].items() if k.startswith('level.')}
            level = ' '.join(f'{k}={v:.3g}' for k, v in lv.items())
            parts.append(f'{role}: step {step} ({step / max(time.time() - t0, 1e-9):.0f}/s) '
                         f'return(10) {ret:.1f} level[{rows[-1]["origin"]}] {level}')
        elif final and _checkpoint_steps(run, role) >= 0:
            parts.append(f'{role}: step {_checkpoint_steps(run, role)} (no episode finished)')
        else:
            parts.append(f'{role}: starting')
    return f'[{time.time() - t0:6.0f}s] ' + ' | '.join(parts)


def _supervise(spec: RunSpec, run: pathlib.Path, procs: dict[str, _Proc],
               roles: tuple[str, ...], out) -> int:
    t0 = time.time()
    last = 0.0
    main = 'composed' if spec.composed else f'{roles[0]}/policy'
    if main not in procs:  # --only simulators: they serve the learner host until stopped
        procs[main] = _Elsewhere(main)
    health = StreamHealth(run / 'proc')
    code = 0
    stop = {'flag': False}

    def on_signal(signum, frame):
        stop['flag'] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop['flag']:
            time.sleep(0.2)
            rc = procs[main].poll()
            if rc not in (None, 0) and rc not in FATAL and \
                    _reached_total(run, roles[0], spec.steps):
                procs[main].exits.append(rc)
                print(f'{main} finished (its checkpoint is at --steps {spec.steps}) but exited '
                      f'with {rc} (a hang in DDS teardown ends with 1)', file=out)
                break
            failed = _restart_dead(procs, main, spec, run, out)
            if failed is not None:
                code = failed
                break
            if procs[main].poll() == 0:
                procs[main].exits.append(0)
                print(f'{main} finished', file=out)
                break
            if time.time() - last > spec.progress_period_s:
                last = time.time()
                print(_progress_line(run, roles, t0), file=out, flush=True)
                health.scan(out)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        by_popen = {p.popen: p for p in procs.values() if p.popen is not None}
        stop_groups(by_popen, signal.SIGINT, timeout_s=10.0, kill_timeout_s=5.0,
                    on_kill=lambda popen: print(f'{by_popen[popen].name} did not stop within '
                                                '10 s of SIGINT; sending SIGKILL', file=out))
        for p in procs.values():
            if p.fh is not None:
                p.fh.close()
    procs = {k: p for k, p in procs.items() if not isinstance(p, _Elsewhere)}
    repair_bags(run, out)
    print(_progress_line(run, roles, t0, final=True), file=out)
    health.scan(out)
    streams = health.summary(procs, judge_restarts=spec.only == 'all')
    # A simulator host's normal end is a stop (when the learner host is done): exit 0.
    user_stop = stop['flag'] and spec.only != 'simulators'
    if code == 0 and not user_stop and not streams['clean']:
        code = EXIT_DISTURBED
        print(f'streams disturbed ({health.describe(streams)}): exit code {code}, status.json '
              'state "disturbed" (docs/RELIABILITY.md, exit codes)', file=out)
    code = 130 if user_stop and code == 0 else code
    status = {
        'exit_code': code, 'seconds': time.time() - t0,
        'state': _state(code), 'run_id': spec.run_id, 'only': spec.only,
        'stopped_by_user': stop['flag'], 'streams': streams,
        'restarts': {k: p.restarts for k, p in procs.items()},
        'exits': {k: p.exits for k, p in procs.items()}}
    _write_status(run, status)
    return status['exit_code']


def _write_status(run: pathlib.Path, status: dict) -> None:
    """Write ``RUN/status.json`` atomically."""
    tmp = run / 'status.json.tmp'
    tmp.write_text(json.dumps(status, indent=2))
    os.replace(tmp, run / 'status.json')


def finish_trained(spec: RunSpec, run: pathlib.Path, roles: tuple[str, ...], out) -> 'int | None':
    """``--resume`` of a run whose checkpoint is already at ``--steps``: nothing to train.

    A run stopped after its last checkpoint but before its supervisor wrote status.json (a
    Ctrl-C at the end, a lost node) is complete. Write its status.json (exit 0, state
    'finished', ``already_trained``) instead of starting the graph; return 0. None when the
    run still has steps to train (or was trained past ``--steps``: preflight refuses that).
    """
    steps = _checkpoint_steps(run, roles[0])
    if steps != spec.steps:
        return None
    print(f'{run}: the {roles[0]} checkpoint is already at --steps {steps}: nothing to train '
          '(the run was stopped after its last checkpoint); status.json written', file=out)
    status = {'exit_code': 0, 'seconds': 0.0, 'state': _state(0), 'run_id': spec.run_id,
              'only': spec.only, 'stopped_by_user': False, 'already_trained': True,
              'streams': {'clean': True}, 'restarts': {}, 'exits': {}}
    _write_status(run, status)
    return 0


def _state(code: int) -> str:
    """``status.json`` state: finished (clean), disturbed, stopped (by the user) or failed."""
    if code == 0:
        return 'finished'
    if code == EXIT_DISTURBED:
        return 'disturbed'
    return 'stopped' if code == 130 else 'failed'


def _reached_total(run: pathlib.Path, role: str, steps: int) -> bool:
    """Whether the policy checkpoint of ``role`` is at ``steps`` or beyond."""
    return _checkpoint_steps(run, role) >= steps


def _checkpoint_steps(run: pathlib.Path, role: str) -> int:
    """Env steps of ``role``'s policy checkpoint (-1 if there is none or it is unreadable)."""
    from ued_ros.core import checkpoint

    return checkpoint.policy_steps(run / 'checkpoints' / f'policy_{role}.pt')


def _restart_dead(procs: dict[str, _Proc], main: str, spec: RunSpec, run: pathlib.Path,
                  out) -> 'int | None':
    """Restart crashed nodes (policy and teacher resume from checkpoints).

    Returns None while the run goes on, else the run's exit code: the node's own code for 2 (bad
    input) and 3 (numerical fault), 1 when a node died more than ``max_restarts`` times. The
    main policy exiting 0 has finished and is not restarted.
    """
    for name, p in procs.items():
        rc = p.poll()
        if rc is None or (name == main and rc == 0):
            continue  # running, or finished (_supervise ends the run)
        p.exits.append(rc)
        if rc in FATAL:
            print(f'{name} {FATAL[rc]} (exit {rc}); stopping the run:\n{p.tail()}', file=out)
            return rc
        if p.restarts >= spec.max_restarts:
            print(f'{name} died {p.restarts + 1} times (last exit {rc}); giving up:\n'
                  f'{p.tail()}', file=out)
            return 1
        p.restarts += 1
        how = {'policy': 'resumes from its last checkpoint',
               'teacher': 'resumes from its last checkpoint',
               'simulator': 'starts new episodes; the interrupted ones are discarded',
               'recorder': 'writes a new bag; the unfinished one is repaired',
               'curriculum': 'assignments in flight are lost (levels repeat once)',
               'composed': 'resumes from the last checkpoints'}.get(
                   name.split('/')[-1].split('_')[0], '')  # simulator_<k>: a simulator
        print(f'{name} exited with {rc}; restarting ({p.restarts}/{spec.max_restarts})'
              + (f': {how}' if how else ''), file=out, flush=True)
        if name == 'recorder':
            repair_bags(run, out)
        p.start()
    return None
