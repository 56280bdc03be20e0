"""The seven curricula over the sim-to-real level space (``ued-ros train --vary sim2real``).

A short run per algorithm through the whole graph (teacher, curriculum, simulator, policy):
the teacher varies gear, friction, mass, action delay and observation noise; the curriculum
sets them on the simulator (``env_<i>.action_delay`` as an integer parameter), the simulator
runs them, and the episodes the students played carry them, read back from the model. All
nodes run in one process (``--composed``) to keep the seven runs within a few minutes.
"""

import collections
import csv
import subprocess
import sys

import pytest
import yaml

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STEPS = {'dr': 400, 'plr': 500, 'plr_robust': 500, 'accel': 600, 'paired': 400,
         'repaired': 400, 'clutr': 400}
VARIED = ('gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std')
BOX = {'gear_scale': (0.7, 1.3), 'friction_scale': (0.7, 1.3), 'mass_scale': (0.7, 1.3),
       'action_delay': (0, 2), 'obs_noise_std': (0.0, 0.05)}


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize('algo', list(STEPS))
def test_algorithm_runs_with_vary_sim2real(ros_env, tmp_path, algo):
    run = tmp_path / algo
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'Hopper-v5', '--algo',
         algo, '--steps', str(STEPS[algo]), '--scale', 'smoke', '--vary', 'sim2real',
         '--composed', '--no-record', '--run-dir', str(run),
         '--set', 'simulator.max_episode_steps=100'],
        env=ros_env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    params = yaml.safe_load((run / 'params.yaml').read_text())
    [teacher] = [v['ros__parameters'] for k, v in params.items() if k.endswith('teacher')]
    assert tuple(teacher['varied']) == VARIED      # the preset, expanded by --vary
    proposals = [r for r in _rows(run / 'logs' / 'teacher_levels.csv')
                 if r['status'] == 'assigned']
    assert proposals and set(VARIED) <= set(proposals[0])
    episodes = _rows(run / 'logs' / 'protagonist' / 'episodes.csv')
    ran = [e for e in episodes if e['level_id'] != '0']
    assert len(ran) >= 3, 'too few teacher levels ran'
    seen = collections.defaultdict(set)
    for e in ran:
        # Every level that ran lies in the training box; the delay is whole periods; the
        # parameters nobody varies stay at their defaults (read back from the model).
        for name, (low, high) in BOX.items():
            value = float(e[f'level.{name}'])
            assert low - 1e-9 <= value <= high + 1e-9, (name, value)
            seen[name].add(round(value, 6))
        assert float(e['level.action_delay']).is_integer()
        assert float(e['level.gravity']) == pytest.approx(9.81)
        assert float(e['level.damping_scale']) == 1.0
        assert float(e['level.action_noise_std']) == 0.0
    for name in VARIED:
        assert len(seen[name]) >= 2, f'{name} never varied: {seen[name]}'
    origins = collections.Counter(r['origin'] for r in proposals)
    expected = {'dr': 'dr', 'plr': 'new', 'plr_robust': 'new', 'accel': 'new',
                'paired': 'generator', 'repaired': 'new', 'clutr': 'latent'}[algo]
    assert origins[expected] > 0, origins
    if algo in ('paired', 'repaired', 'clutr'):
        anta = _rows(run / 'logs' / 'antagonist' / 'episodes.csv')
        assert {e['level_id'] for e in ran} & {e['level_id'] for e in anta}
