"""One training run under fire, then resumed: nodes killed, numerical faults, supervisor killed.

``ued-ros train`` runs Hopper (smoke scale) with a simulator whose MuJoCo state is blown up
every few hundred steps (a real instability: the episode must end as a flagged fault that the
teacher ignores). At seeded random points the test SIGKILLs the simulator, the policy, the
teacher and the recorder and SIGTERMs the curriculum; the supervisor must restart each, the
policy and teacher from their checkpoints. Then the supervisor itself is SIGKILLed: every node
must exit by itself (no orphans). ``ued-ros train --resume`` finishes the run. The metrics must
continue without gaps or duplicated steps, level ids must never be reused, the teacher must
ignore every fault episode and every bag must be readable.
"""

import json
import os
import re
import signal
import subprocess

import pytest
from fault_helpers import node_pids, read_csv, train_argv, wait_for, with_injection

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STEPS = 2000  # the resumed run's --steps; the first run asks for more and never gets there
FIRST_STEPS = 2400
EVAL = 400
KILLS = [('protagonist/simulator_node', signal.SIGKILL), ('protagonist/policy_node',
         signal.SIGKILL), ('teacher_node', signal.SIGKILL), ('curriculum_node', signal.SIGTERM),
         ('recorder_node', signal.SIGKILL)]


def _max_step(run, seen):
    """Largest step in episodes.csv so far (``seen[0]``: a restarted policy cuts rows back)."""
    rows = read_csv(run / 'logs/protagonist/episodes.csv')
    if rows:
        seen[0] = max(seen[0], max(int(r['step']) for r in rows))
    return seen[0]


def test_kills_faults_supervisor_death_and_resume(ros_env, tmp_path, procs, fault_rng):
    run = tmp_path / 'run'
    env = with_injection(ros_env, sim_unstable_every=211)
    args = ['--env', 'Hopper-v5', '--steps', str(FIRST_STEPS), '--scale', 'smoke', '--run-dir',
            str(run), '--max-restarts', '2', '--set', 'teacher.checkpoint_every_episodes=10',
            '--set', 'recorder.flush_every_s=0.5', '--set', 'curriculum.heartbeat_timeout_s=4.0',
            '--set', 'policy.state_timeout_s=3.0']
    train = procs.spawn(train_argv(*args), env, 'train1')
    seen = [0]

    def progress():
        assert train.poll() is None, train.log.read_text()[-3000:]
        return _max_step(run, seen)

    # Seeded kill plan: order and steps; the policy dies only after its first checkpoint.
    order = [KILLS[i] for i in fault_rng.permutation(len(KILLS))]
    steps = sorted(int(s) for s in fault_rng.uniform(300, 1300, size=len(order)))
    plan = sorted(((kill, max(at, EVAL + 150) if kill[0].endswith('policy_node') else at)
                   for kill, at in zip(order, steps)), key=lambda x: x[1])
    injected = []
    for (key, sig), at in plan:
        wait_for(lambda: progress() >= at, 180, what=f'step {at} before killing {key}')
        pids = wait_for(lambda: node_pids(train.pid).get(key) and node_pids(train.pid), 30,
                        what=f'{key} running')
        os.kill(pids[key], sig)
        injected.append((key, sig.name, progress()))
        wait_for(lambda: node_pids(train.pid).get(key) not in (None, pids[key]), 60,
                 what=f'{key} restarted by the supervisor')
        # The graph must be training again (a new episode row past the one at the kill) before
        # the next kill: a policy killed before a restarted simulator's first state would never
        # see that restart.
        wait_for(lambda: progress() > injected[-1][2], 180,
                 what=f'training to continue after the restart of {key}')
    # Finally the supervisor dies by SIGKILL: the nodes get SIGTERM (PR_SET_PDEATHSIG) and end.
    # First let the restarted policy train again (its steps went back to its checkpoint).
    policy_log = run / 'proc' / 'protagonist_policy.log'
    found = wait_for(lambda: re.findall(r'resumed from \S+ at step (\d+)',
                                        policy_log.read_text()), 120, what='the policy resumed')
    resumed_at = int(found[-1])
    wait_for(lambda: max(int(r['step']) for r in read_csv(run / 'logs/protagonist/episodes.csv'))
             >= max(1400, resumed_at + 100), 180, what='training after the policy restart')
    nodes = node_pids(train.pid)
    at_kill = progress()
    os.kill(train.pid, signal.SIGKILL)
    train.wait(10)
    injected.append(('ued-ros train (supervisor)', 'SIGKILL', at_kill))

    def alive():
        return sorted(k for k, p in nodes.items()
                      if os.path.exists(f'/proc/{p}') and 'zombie' not in _state(p))

    wait_for(lambda: not alive(), 30,
             what=lambda: f'the nodes to exit after the supervisor died (alive: {alive()})')
    assert not (run / 'status.json').exists()
    first = read_csv(run / 'logs/protagonist/episodes.csv')

    # Resume with a new budget (below the first run's, above its checkpoint), without faults.
    resumed = subprocess.run(train_argv('--run-dir', str(run), '--resume', '--steps',
                                        str(STEPS)), env=ros_env, capture_output=True,
                             text=True, timeout=300)
    out = resumed.stdout + resumed.stderr
    assert resumed.returncode == 0, out[-4000:]
    status = json.loads((run / 'status.json').read_text())
    assert status['exit_code'] == 0
    assert json.loads((run / 'run.json').read_text())['steps'] == STEPS

    # Metrics continue: strictly increasing steps, the first run's rows are a prefix.
    rows = read_csv(run / 'logs/protagonist/episodes.csv')
    steps = [int(r['step']) for r in rows]
    assert steps == sorted(set(steps)), 'duplicated or out-of-order steps in episodes.csv'
    assert rows[:len(first)] == first
    assert STEPS - 300 < steps[-1] <= STEPS
    evals = [int(r['step']) for r in read_csv(run / 'logs/protagonist/eval.csv')]
    assert evals == list(range(EVAL, STEPS + 1, EVAL)), evals
    # Numerical faults: flagged, never scored, and ignored by the teacher.
    faults = [r for r in rows if r['fault'] == '1']
    assert faults, 'no fault episode although the simulator was blown up every 211 steps'
    assert all(r['l1_value_loss'] in ('nan', '') for r in faults)
    levels = [int(r['level_id']) for r in read_csv(run / 'logs/teacher_levels.csv')
              if r['status'] == 'assigned']
    assert len(levels) == len(set(levels)), 'a level id was handed out twice'

    from ued_ros.bag import bag_dirs, is_unfinished, read_bag

    bags = bag_dirs(run)
    assert len(bags) >= 3 and not any(is_unfinished(b) for b in bags)  # kill, restart, resume
    from ued_test_helpers import run_ns

    events = [m.msg for m in read_bag(bags, [f'{run_ns(run)}/teacher_events'])]
    ignored = [e for e in events if e.kind == 'fault_ignored']
    assert ignored, 'the teacher did not report ignoring fault episodes'

    # ued-ros check: the records agree; what the kills explain is noted (issue 19).
    check = subprocess.run(train_argv()[:3] + ['check', str(run)], capture_output=True,
                           text=True, timeout=300)
    assert check.returncode == 0, check.stdout + check.stderr
    assert 'explained: the teacher was restarted' in check.stdout, check.stdout

    logs = {p.stem: p.read_text() for p in (run / 'proc').glob('*.log')}
    assert 'simulator restarted; interrupted episodes discarded' in logs['protagonist_policy']
    assert 'resumed from' in logs['protagonist_policy']
    assert 'resumed teacher from' in logs['teacher'] or 'level ids continue' in logs['teacher']
    assert 'numerical fault' in logs['protagonist_simulator']
    text = {k: v for k, v in logs.items()}
    summary = {
        'policy resumed at steps': re.findall(r'resumed from \S+ at step (\d+)',
                                              text['protagonist_policy']),
        'csv rows cut back': re.findall(r'removed (\d+) rows', text['protagonist_policy']),
        'teacher resumed with episodes': re.findall(
            r'\((\d+) episodes observed\)', text['teacher']),
        'simulator silences logged (curriculum)': text['curriculum'].count('silent for'),
        'simulator silences logged (policy)': text['protagonist_policy'].count(
            'no state from the simulator'),
        'bag repairs': re.findall(r'repaired, (\d+) messages kept',
                                  train.log.read_text() + out),
    }
    print('\nfaults injected (node, signal, step):', injected)
    print(f'episodes {len(rows)}, fault episodes {len(faults)}, teacher fault_ignored events '
          f'{len(ignored)}, bags {len(bags)}: {summary}')


def _state(pid: int) -> str:
    try:
        with open(f'/proc/{pid}/status') as f:
            return next((line for line in f if line.startswith('State:')), '')
    except OSError:
        return 'zombie'
