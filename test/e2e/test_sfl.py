"""SFL through the whole graph, with each outcome rule, and over the sim-to-real level space.

A short run per case (``--scale smoke``: a rebuild every 200 training steps, 4 levels x 2
scoring episodes cut at 50 steps, K = 2): the teacher hands scoring episodes to the slots with
learn=false, the simulator cuts them at ``scoring_max_steps``, the policy stores none of them
but counts their steps in the budget, the teacher builds its buffer from their outcomes and
replays it. All nodes in one process (``--composed``) to keep the runs short.
"""

import collections
import csv
import json
import subprocess
import sys

import pytest
import yaml

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

CASES = {  # env, outcome (auto: survival for Hopper, threshold for HalfCheetah), steps
    'survival': ('Hopper-v5', 'auto', 1100),
    # HalfCheetah never terminates: 200-step episodes. The teacher assigns a slot's levels two
    # episodes ahead, so the two episodes after a round were assigned before its buffer was
    # built; with T = 600 the next two (steps 1900-2300) replay it before round 2 begins.
    'threshold': ('HalfCheetah-v5', 'auto', 2300),
    'variance': ('InvertedPendulum-v5', 'variance', 1000),
}


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _train(ros_env, run, env, steps, *extra):
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', env, '--algo', 'sfl',
         '--steps', str(steps), '--scale', 'smoke', '--composed', '--no-record',
         '--run-dir', str(run),
         # rho = 1: every training episode assigned after a rebuild replays a buffer level, so
         # the replay assertion below does not hang on a coin (at rho 0.5 a short HalfCheetah run
         # drew no replay); the rho mix itself is tested over many draws in
         # test/unit/test_teachers_sfl.py.
         '--set', 'teacher.algo_config.buffer_prob=1.0', *extra],
        env=ros_env, capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def _check_sfl_run(run, steps, outcome_rule):
    proposals = _rows(run / 'logs' / 'teacher_levels.csv')
    origins = collections.Counter(r['origin'] for r in proposals)
    assert origins['scoring'] >= 8 and origins['new'] > 0 and origins['replay'] > 0, origins
    assert {r['learn'] for r in proposals if r['origin'] == 'scoring'} == {'0'}
    assert {r['learn'] for r in proposals if r['origin'] != 'scoring'} == {'1'}
    events = _rows(run / 'logs' / 'teacher_events.csv')
    kinds = collections.Counter(e['kind'] for e in events)
    assert kinds['rebuild'] >= 1 and kinds['insert'] >= 1, kinds
    rebuild = next(e for e in events if e['kind'] == 'rebuild')
    assert f'({outcome_rule})' in rebuild['detail'], rebuild
    # Every buffer level was a scoring level of the round that built it, replayed with learn=1.
    scored = {r['level_id'] for r in proposals if r['origin'] == 'scoring'}
    inserted = {e['level_id'] for e in events if e['kind'] == 'insert'}
    assert inserted <= scored
    assert {r['level_id'] for r in proposals if r['origin'] == 'replay'} <= inserted
    episodes = _rows(run / 'logs' / 'protagonist' / 'episodes.csv')
    scoring = [e for e in episodes if e['origin'] == 'scoring']
    assert scoring and all(e['learn'] == '0' and int(e['length']) <= 50 for e in scoring)
    # The scoring steps are part of the budget: training and scoring episodes together fill
    # --steps, up to the one episode in flight at the end (<= 200 steps at this scale).
    assert steps - 200 <= sum(int(e['length']) for e in episodes) <= steps
    return scoring, episodes


@pytest.mark.parametrize('rule', list(CASES))
def test_sfl_trains_with_each_outcome_rule(ros_env, tmp_path, rule):
    env, outcome, steps = CASES[rule]
    run = tmp_path / rule
    extra = [] if outcome == 'auto' else ['--set', f'teacher.algo_config.outcome={outcome}']
    if rule == 'threshold':
        extra += ['--set', 'teacher.algo_config.rebuild_every=600']
    _train(ros_env, run, env, steps, *extra)
    params = yaml.safe_load((run / 'params.yaml').read_text())
    [sim] = [v['ros__parameters'] for k, v in params.items() if k.endswith('simulator')]
    assert sim['scoring_max_steps'] == 50
    scoring, episodes = _check_sfl_run(run, steps, rule)
    if rule == 'threshold':
        # The default level (the threshold's reference) is scored in every round.
        assert any(float(e['level.gravity']) == pytest.approx(9.81)
                   and float(e['level.gear_scale']) == 1.0 for e in scoring)
    cost = subprocess.run([sys.executable, '-m', 'ued_ros.cli.main', 'sfl-cost', str(run),
                           '--json'], env=ros_env, capture_output=True, text=True, timeout=120)
    assert cost.returncode == 0, cost.stderr
    c = json.loads(cost.stdout)[str(run)]
    assert c['scoring'] == sum(int(e['length']) for e in scoring) > 0
    assert 0 < c['scoring_fraction'] < 1


def test_sfl_with_vary_sim2real(ros_env, tmp_path):
    run = tmp_path / 'sim2real'
    _train(ros_env, run, 'Hopper-v5', 1100, '--vary', 'sim2real',
           '--set', 'simulator.max_episode_steps=100')
    scoring, episodes = _check_sfl_run(run, 1100, 'survival')
    varied = ('gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std')
    for name in varied:
        assert len({round(float(e[f'level.{name}']), 6) for e in scoring}) >= 2, name
    assert all(float(e['level.action_delay']).is_integer() for e in episodes)
    assert all(float(e['level.gravity']) == pytest.approx(9.81) for e in episodes)
