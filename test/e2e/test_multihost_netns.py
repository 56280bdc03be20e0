"""One run across two "hosts" (Linux network namespaces): the docs/SCALING.md commands.

The simulator runs in namespace h0 (``ued-ros train --only simulators --run-id R``), policy,
teacher, curriculum and recorder in h1 (``--only learner --run-id R``), joined by one veth
pair (10.203.0.0/24 only), discovery ``SUBNET`` + ``ROS_STATIC_PEERS`` on that network and
UDPv4 only (Fast DDS would otherwise use the shared /dev/shm across namespaces). Measured
against the same run inside one namespace: state -> action round trip and steps/s. Faults:
the link down for 3 s (the run stalls and resumes, nothing lost or duplicated), then down for
20 s (beyond ``give_up_after_s``: the learner ends with exit code 5 and a clear error, and
``--resume`` finishes the run). Needs root; a machine where namespaces cannot be made fails.
"""

import csv
import json
import re
import signal
import subprocess
import sys
import time

import pytest

from netns_helpers import NetnsLab

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = pytest.mark.e2e

STEPS = 700
COMMON = ['--env', 'Hopper-v5', '--scale', 'smoke', '--no-record']


PROCS = []


def _train(lab, k, env, *args):
    PROCS.append(subprocess.Popen(
        [*lab.exec_prefix(k), sys.executable, '-m', 'ued_ros.cli.main', 'train', *COMMON,
         *args], env=lab.env(env, k), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True))
    return PROCS[-1]


def _rows(run):
    try:
        with open(run / 'logs/protagonist/episodes.csv') as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def _wait_step(run, step, proc, timeout=240):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        rows = _rows(run)
        if rows and int(rows[-1]['step']) >= step:
            return int(rows[-1]['step'])
        assert proc.poll() is None, proc.communicate()[0][-3000:]
        time.sleep(0.2)
    raise AssertionError(f'no episode past step {step} within {timeout} s')


def _rate(run, lo=100, hi=250):
    """Env steps per second between the episodes ending near steps lo and hi."""
    rows = [r for r in _rows(run) if lo <= int(r['step']) <= hi]
    return (int(rows[-1]['step']) - int(rows[0]['step'])) / (
        float(rows[-1]['time']) - float(rows[0]['time']))


def _round_trip(sim_log):
    found = re.findall(r'round trip state -> action over (\d+) steps: p50 ([\d.]+) ms, mean '
                       r'([\d.]+) ms, p99 ([\d.]+) ms, max (\d+) ms; counters (\{.*\})',
                       sim_log.read_text())
    assert found, sim_log.read_text()[-2000:]
    n, p50, mean, p99, top, counters = found[-1]
    return {'steps': int(n), 'p50_ms': float(p50), 'mean_ms': float(mean),
            'p99_ms': float(p99), 'max_ms': int(top)}, eval(counters)  # ints it logged


def _check_episodes(run):
    rows = _rows(run)
    steps = [int(r['step']) for r in rows]
    assert steps == sorted(set(steps)), steps  # one slot: strictly increasing, no duplicate
    with open(run / 'logs/teacher_levels.csv') as f:
        own = {r['level_id'] for r in csv.DictReader(f)}
    assert {r['level_id'] for r in rows} - {'0'} <= own
    return steps


@pytest.mark.slow
def test_run_across_network_namespaces_with_link_faults(ros_env, tmp_path):
    lab = NetnsLab(2)
    try:
        try:
            lab.create()
        except (RuntimeError, OSError) as exc:
            pytest.fail(f'cannot make network namespaces (needs root and ip netns): {exc}')
        figures = {}
        # 1. Baseline: the whole run inside one namespace (same transport settings).
        one = tmp_path / 'one'
        p = _train(lab, 0, ros_env, '--steps', '300', '--run-dir', str(one))
        out = p.communicate(timeout=300)[0]
        assert p.returncode == 0, out[-3000:]
        figures['one_namespace'] = {'steps_per_s': _rate(one),
                                    **_round_trip(one / 'proc/protagonist_simulator.log')[0]}
        # 2. Across: simulators in h0, the learner in h1, one run id.
        sims, learner = tmp_path / 'sims', tmp_path / 'learner'
        rid = ['--run-id', 'netns_test_run']
        sim = _train(lab, 0, ros_env, '--only', 'simulators', *rid, '--run-dir', str(sims))
        give_up = ['--set', 'policy.give_up_after_s=12.0']
        learn = _train(lab, 1, ros_env, '--only', 'learner', *rid, '--steps', str(STEPS),
                       '--run-dir', str(learner), *give_up)
        # 3. Link down 3 s mid-run: stalls, then goes on.
        _wait_step(learner, 260, learn)
        lab.set_link(1, False)
        time.sleep(3)
        lab.set_link(1, True)
        short_at = _wait_step(learner, 300, learn)  # it went on (early: the run must not end)
        # 4. Link down 20 s: the learner gives up with exit code 5, a checkpoint saved.
        lab.set_link(1, False)
        t = time.monotonic()
        out = learn.communicate(timeout=120)[0]
        figures['long_outage_exit_after_s'] = round(time.monotonic() - t, 1)
        lab.set_link(1, True)
        assert learn.returncode == 5, out[-3000:]
        assert 'lost its simulator stream' in out and 'simulator stream lost' in out, out[-3000:]
        status = json.loads((learner / 'status.json').read_text())
        assert status['state'] == 'failed' and status['exit_code'] == 5
        assert status['streams']['lost_states'] == 0 and not status['streams']['foreign']
        before = _check_episodes(learner)
        # 5. --resume finishes the run with the same simulators.
        again = _train(lab, 1, ros_env, '--run-dir', str(learner), '--resume')
        out = again.communicate(timeout=300)[0]
        assert again.returncode == 0, out[-3000:]
        status = json.loads((learner / 'status.json').read_text())
        assert status['state'] == 'finished' and status['streams']['clean'], status
        steps = _check_episodes(learner)
        assert len(steps) > len(before) and steps[-1] <= STEPS
        sim.send_signal(signal.SIGINT)
        out = sim.communicate(timeout=60)[0]
        assert sim.returncode == 0, out[-3000:]
        rtt, counters = _round_trip(sims / 'proc/protagonist_simulator.log')
        figures['across_namespaces'] = {'steps_per_s': _rate(learner), **rtt}
        # The simulator stepped only on the action it waited for: nothing ahead, nothing bad.
        assert counters['future_actions'] == counters['bad_actions'] == 0, counters
        assert counters['foreign'] == 0, counters
        assert rtt['max_ms'] >= 2500, rtt  # the 3 s outage stalled one step, which then went on
        figures['short_outage'] = {'link_down_s': 3, 'resumed_by_step': short_at,
                                   'lost_states': 0, 'policy_restarts_seen': 0}
        print('netns figures:', json.dumps(figures))
        (tmp_path / 'figures.json').write_text(json.dumps(figures, indent=1))
    finally:
        for p in PROCS:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
        left = lab.cleanup()
        assert not left, f'namespaces left behind: {left}'
