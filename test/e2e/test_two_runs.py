"""Two (here three) `ued-ros train` at once in one shell environment never mix their data.

Same ROS_DOMAIN_ID, same discovery range: two seeds of one env and a different env. Before run
ids and per-run namespaces (issue 12) each policy acted on the other runs' states and each
simulator took levels from every teacher, and all runs still ended with exit code 0.
"""

import csv
import json
import re
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = pytest.mark.e2e

RUNS = (('Hopper-v5', 0), ('Hopper-v5', 1), ('Walker2d-v5', 0))


def _levels(path):
    with open(path) as f:
        return {(int(r['level_id']), round(float(r['gravity']), 6),
                 round(float(r['gear_scale']), 6)) for r in csv.DictReader(f)
                if r['status'] == 'assigned'}


@pytest.mark.slow
def test_concurrent_runs_consume_only_their_own_messages(ros_env, tmp_path):
    procs = []
    for env, seed in RUNS:
        run = tmp_path / f'{env}_s{seed}'
        procs.append((run, subprocess.Popen(
            [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', env, '--seed',
             str(seed), '--steps', '400', '--scale', 'smoke', '--no-record', '--run-dir',
             str(run)], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True)))
    outs = [(run, p.communicate(timeout=400)[0], p.returncode) for run, p in procs]
    ids = set()
    levels = {run: _levels(run / 'logs/teacher_levels.csv') for run, _, _ in outs}
    for run, out, rc in outs:
        assert rc == 0, out[-3000:]
        info = json.loads((run / 'run.json').read_text())
        ids.add(info['run_id'])
        assert re.search(rf'ros2 topic echo /ued/{info["run_id"]}/protagonist/episode', out)
        status = json.loads((run / 'status.json').read_text())
        assert status['state'] == 'finished' and status['run_id'] == info['run_id']
        streams = status['streams']
        assert streams['clean'], streams
        assert streams['foreign_origins'] == streams['lost_states'] == 0, streams
        assert streams['simulator_restarts_seen'] == 0, streams
        policy_log = (run / 'proc/protagonist_policy.log').read_text()
        assert 'foreign message' not in policy_log and 'expects slots' not in policy_log
        with open(run / 'logs/protagonist/episodes.csv') as f:
            rows = list(csv.DictReader(f))
        assert rows and max(int(r['step']) for r in rows) <= 400
        # Every teacher level an episode ran is this run's teacher's (id and values; the two
        # Hopper seeds' teachers give the same ids to different values).
        ran = {(int(r['level_id']), round(float(r['level.gravity']), 6),
                round(float(r['level.gear_scale']), 6)) for r in rows if r['level_id'] != '0'}
        assert ran and ran <= levels[run], ran - levels[run]
    assert len(ids) == len(RUNS)
