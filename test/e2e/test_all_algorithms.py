"""Each curriculum trains through the real multi-process graph for a short budget.

The bag and CSV logs of each run must show the activity that defines the algorithm (Table 1 and
section 4.1 of the paper): DR samples, PLR replays, PLR-robust replays and never learns from new
levels, ACCEL edits, PAIRED/CLUTR update their generator from regret, REPAIRED replays
generator levels; SFL (beyond the paper) scores levels with learn=0 episodes and replays its
top-K buffer.
"""

import collections
import csv
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STEPS = {'dr': 600, 'plr': 900, 'plr_robust': 900, 'accel': 900, 'paired': 700,
         'repaired': 700, 'clutr': 700, 'sfl': 1100}


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize('algo', list(STEPS))
def test_algorithm_runs_in_the_graph(ros_env, tmp_path, algo):
    run = tmp_path / algo
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'Hopper-v5', '--algo',
         algo, '--steps', str(STEPS[algo]), '--scale', 'smoke', '--run-dir', str(run)],
        env=ros_env, capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    from ued_test_helpers import run_ns

    from ued_ros.bag import read_bag

    events = collections.Counter(
        m.msg.kind for m in read_bag(run / 'bag', [f'{run_ns(run)}/teacher_events']))
    # The teacher's proposals (its record of what ran and what was dropped: test_records.py)
    proposals = [r for r in _rows(run / 'logs' / 'teacher_levels.csv')
                 if r['status'] == 'assigned']
    origins = collections.Counter(r['origin'] for r in proposals)
    episodes = _rows(run / 'logs' / 'protagonist' / 'episodes.csv')
    ran = [e for e in episodes if e['level_id'] != '0']
    assert ran, 'no teacher level ever ran'
    # Every level that ran lies in the training box (+-30 % of the defaults).
    for e in ran:
        assert 6.867 - 1e-6 <= float(e['level.gravity']) <= 12.753 + 1e-6
        assert 0.7 - 1e-6 <= float(e['level.gear_scale']) <= 1.3 + 1e-6
    learn_by_origin = collections.defaultdict(set)
    for e in ran:
        learn_by_origin[e['origin']].add(e['learn'])

    if algo == 'dr':
        assert set(origins) == {'dr'} and learn_by_origin['dr'] == {'1'}
    if algo == 'plr':
        assert origins['new'] > 0 and origins['replay'] > 0
        assert learn_by_origin['new'] == {'1'}, 'PLR trains on new levels'
        assert events['insert'] > 0
    if algo in ('plr_robust', 'accel'):
        assert origins['new'] > 0 and origins['replay'] > 0
        assert learn_by_origin['new'] == {'0'}, 'no gradient updates on new levels'
        assert '1' in learn_by_origin['replay']
    if algo == 'accel':
        assert origins['edit'] > 0 and events['edit'] > 0
        assert learn_by_origin['edit'] <= {'0'}
    if algo in ('paired', 'repaired', 'clutr'):
        assert events['generator_update'] > 0 and events['regret'] > 0
        anta = _rows(run / 'logs' / 'antagonist' / 'episodes.csv')
        assert anta, 'the antagonist played no episode'
        shared = {e['level_id'] for e in ran} & {e['level_id'] for e in anta}
        assert shared, 'protagonist and antagonist never played the same level'
    if algo == 'paired':
        assert origins['generator'] > 0 and learn_by_origin['generator'] == {'1'}
    if algo == 'clutr':
        assert origins['latent'] > 0
    if algo == 'repaired':
        assert origins['new'] > 0 and learn_by_origin['new'] == {'0'}
    if algo == 'sfl':
        assert origins['scoring'] > 0 and origins['new'] > 0 and origins['replay'] > 0, origins
        assert learn_by_origin['scoring'] == {'0'}, 'no gradient updates on scoring rollouts'
        assert learn_by_origin['new'] == {'1'} and '1' in learn_by_origin['replay']
        assert events['rebuild'] > 0 and events['insert'] > 0
