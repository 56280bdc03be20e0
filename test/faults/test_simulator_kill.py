"""One of K = 2 simulator processes SIGKILLed mid-run: the other keeps stepping, nothing is lost
twice or counted twice.

``ued-ros train --simulators 2 --num-envs 2`` (InvertedPendulum, PLR: every episode is value
scored, smoke scale): simulator 0 serves global slots 0-1, simulator 1 (``sim_1``) slots 2-3,
one policy learns from both. At a seeded step the test SIGKILLs simulator 1. Then:

* simulator 0 keeps stepping while simulator 1 is down (its episodes keep ending, the step
  count keeps rising, between the kill and the policy seeing the restart);
* the supervisor restarts simulator 1 with the same parameters (index 1, slots 2-3), it rejoins
  and its new episodes are reported (episode indices from 0 again);
* simulator 1's interrupted episodes are never reported, and simulator 0's episodes in flight
  at the restart are not cut (every reported episode of both is whole: value scored);
* no (simulator, slot, episode) is reported twice and the episode lengths add up to no more
  than the steps taken; the run finishes cleanly with exactly one simulator restart.
"""

import json
import math
import os
import re
import signal
import time

import pytest
from fault_helpers import node_pids, read_csv, train_argv, wait_for

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STEPS = 4000  # simulator 1 restarts in 3-10 s; the run must last long enough to see it rejoin
SLOTS = 2  # per simulator


def _rows(run):
    return read_csv(run / 'logs/protagonist/episodes.csv')


def _log_time(line: str) -> 'float | None':
    """The wall-clock stamp of an rclpy log line ``[WARN] [1718000000.123456789] [...]``."""
    m = re.search(r'\[(\d{9,}\.\d+)\]', line)
    return float(m.group(1)) if m else None


def test_kill_one_of_two_simulators(ros_env, tmp_path, procs, fault_rng):
    run = tmp_path / 'run'
    args = ['--env', 'InvertedPendulum-v5', '--algo', 'plr', '--steps', str(STEPS), '--scale',
            'smoke', '--simulators', '2', '--num-envs', str(SLOTS), '--run-dir', str(run),
            '--no-record', '--set', 'policy.state_timeout_s=2.0',
            '--set', 'curriculum.heartbeat_timeout_s=3.0']
    train = procs.spawn(train_argv(*args), ros_env, 'train')

    def step():
        assert train.poll() is None, train.log.read_text()[-3000:]
        rows = _rows(run)
        return max((int(r['step']) for r in rows), default=0)

    kill_at = int(fault_rng.uniform(250, 500))
    wait_for(lambda: step() >= kill_at and {r['simulator'] for r in _rows(run)} == {'0', '1'},
             240, what=lambda: f'step {kill_at} with episodes of both simulators '
             f'(step {step()})')
    pids = node_pids(train.pid)
    assert {'protagonist/simulator_node', 'sim_1/simulator_node'} <= set(pids), pids
    victim = pids['sim_1/simulator_node']
    t_kill = time.time()
    os.kill(victim, signal.SIGKILL)
    before = [r for r in _rows(run) if r['simulator'] == '1']
    last_index = {s: max(int(r['episode_index']) for r in before if int(r['slot']) == s)
                  for s in (2, 3)}

    # The supervisor restarts simulator 1 (a new process) and the policy sees its seq go back.
    policy_log = run / 'proc' / 'protagonist_policy.log'
    wait_for(lambda: node_pids(train.pid).get('sim_1/simulator_node', victim) != victim, 60,
             what='simulator 1 restarted by the supervisor')
    def tails():
        return ''.join(f'\n--- {n}:\n' + '\n'.join(
            (run / 'proc' / f'{n}.log').read_text().splitlines()[-8:])
            for n in ('curriculum', 'protagonist_simulator_1', 'protagonist_policy'))

    # (seq back, or generation only: 'state generation A -> B at seq N')
    restart_line = wait_for(lambda: next((ln for ln in policy_log.read_text().splitlines()
                                          if 'restarted; interrupted episodes discarded' in ln),
                                         None), 120,
                            what=lambda: 'the policy seeing simulator 1 restart' + tails())
    assert 'simulator 1 (sim_1) restarted' in restart_line, restart_line
    assert 'slots 2..3' in restart_line and 'the other simulators go on' in restart_line
    t_back = _log_time(restart_line)
    assert t_back is not None and t_back > t_kill, restart_line

    assert train.wait(300) == 0, train.log.read_text()[-3000:]
    rows = _rows(run)
    final = json.loads((run / 'status.json').read_text())
    assert final['restarts']['protagonist/simulator_1'] == 1, final['restarts']
    assert all(n == 0 for k, n in final['restarts'].items() if k != 'protagonist/simulator_1')
    # (status.json 'streams': the run-isolation checks; clean = one restart, made by us)
    assert final.get('streams', {'clean': True})['clean'], final.get('streams')

    # Simulator 0 kept stepping while simulator 1 was down.
    down = [r for r in rows if r['simulator'] == '0' and t_kill < float(r['time']) < t_back]
    assert len(down) >= 3, (t_back - t_kill, len(down))
    assert int(down[-1]['step']) - int(down[0]['step']) >= 20
    print(f'simulator 1 SIGKILLed at step {kill_at}; restart seen by the policy after '
          f'{t_back - t_kill:.1f} s, meanwhile simulator 0 ended {len(down)} episodes (step '
          f'{down[0]["step"]} -> {down[-1]["step"]})')
    assert all(int(r['slot']) in (0, 1) for r in rows if r['simulator'] == '0')
    assert all(int(r['slot']) in (2, 3) for r in rows if r['simulator'] == '1')

    # Simulator 1 rejoined: per slot, episode indices 0, 1, ... of the dead process (all
    # written before the policy saw the restart: what ended before the kill), then 0, 1, ...
    # of the new process; no half of the dead process pairs after the restart.
    for slot in (2, 3):
        mine = [r for r in rows if int(r['slot']) == slot and r['simulator'] == '1']
        idx = [int(r['episode_index']) for r in mine]
        cut = next(i for i in range(1, len(idx)) if idx[i] <= idx[i - 1])
        old, new = idx[:cut], idx[cut:]
        assert old == list(range(len(old))) and max(old) >= last_index[slot], (slot, idx)
        assert all(float(r['time']) <= t_back for r in mine[:cut]), (slot, t_back)
        assert new[0] == 0 and new == list(range(len(new))) and len(new) >= 2, (slot, idx)
        assert all(float(r['time']) > t_back for r in mine[cut:]), (slot, t_back)

    # Interrupted episodes were never reported and no episode was cut: every reported episode
    # (both simulators, before and after the restart) is whole, hence value scored.
    assert rows and not any(int(r['fault']) for r in rows)
    unscored = [r for r in rows if not math.isfinite(float(r['l1_value_loss']))]
    assert not unscored, unscored[:3]

    # Nothing counted twice.
    keys = [(r['simulator'], r['slot'], r['episode_index'], r['step']) for r in rows]
    assert len(set(keys)) == len(keys)
    assert len({(r['step'], r['slot']) for r in rows}) == len(rows)
    assert sum(int(r['length']) for r in rows) <= max(int(r['step']) for r in rows)
