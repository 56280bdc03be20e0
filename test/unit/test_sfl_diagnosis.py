"""SFL's diagnosis: regret estimate, level scores and rank correlations by hand; a tiny run."""

import csv
import json
import math

import numpy as np
import pytest

from ued_ros.analysis.sfl_diagnosis import (LevelRow, diagnose, level_summary, regret_estimate,
                                            sample_levels, score_level, scoring_cost,
                                            scoring_plan, spearman_table, write_outputs)
from ued_ros.core.envs import LevelEnv
from ued_ros.core.levels import level_space
from ued_ros.core.teachers.sfl import ScoringEpisode

HOPPER = level_space('Hopper-v5')


def test_regret_is_the_best_policy_minus_this_one():
    returns = {'a': [10.0, 50.0, 30.0], 'b': [20.0, 40.0, 30.0], 'c': [5.0, 60.0, 0.0]}
    regret, best, who = regret_estimate(returns, 'a')
    assert regret.tolist() == [10.0, 10.0, 0.0]
    assert best.tolist() == [20.0, 60.0, 30.0] and who == ['b', 'c', 'a']
    with pytest.raises(ValueError, match='zzz'):
        regret_estimate(returns, 'zzz')


def test_score_level_by_hand():
    eps = [ScoringEpisode(100.0, True, 50), ScoringEpisode(300.0, False, 200)]
    vals = [{'positive_value_loss': 1.0, 'mean_value': 40.0},
            {'positive_value_loss': 3.0, 'mean_value': 80.0}]
    s = score_level(eps, vals, 'survival')
    # PVL: mean(1, 3) = 2; MaxMC: max return 300 - mean(40, 80) = 240; p = 1/2 -> 1/4
    assert s == {'positive_value_loss': 2.0, 'max_mc': 240.0, 'learnability': 0.25,
                 'scoring_success': 0.5}
    s = score_level(eps, vals, 'threshold', 250.0)
    assert s['scoring_success'] == 0.5 and s['learnability'] == 0.25
    assert all(math.isnan(v) for v in score_level([], [], 'survival').values())


def _rows(**cols):
    n = len(next(iter(cols.values())))
    rows = [LevelRow(i, HOPPER.default_level()) for i in range(n)]
    for k, vals in cols.items():
        for r, v in zip(rows, vals):
            setattr(r, k, v)
    return rows


def test_spearman_table_by_hand():
    rows = _rows(positive_value_loss=[1, 2, 3, 4], max_mc=[4, 3, 2, 1],
                 learnability=[0.0, 0.25, 0.25, 0.0], success_rate=[0.1, 0.2, 0.3, 0.4],
                 regret=[5.0, 1.0, float('nan'), 0.0])
    t = {(r['score'], r['target']): r for r in spearman_table(rows, 'Hopper-v5')}
    assert t[('positive_value_loss', 'success_rate')]['spearman'] == pytest.approx(1.0)
    assert t[('max_mc', 'success_rate')]['spearman'] == pytest.approx(-1.0)
    # learnability ranks (1.5, 3.5, 3.5, 1.5) against (1, 2, 3, 4): rho = 0 by hand
    assert t[('learnability', 'success_rate')]['spearman'] == pytest.approx(0.0)
    # the NaN regret drops level 2: PVL (1, 2, 4) vs regret (5, 1, 0) is perfectly reversed
    assert t[('positive_value_loss', 'regret')]['levels'] == 3
    assert t[('positive_value_loss', 'regret')]['spearman'] == pytest.approx(-1.0)
    summary = level_summary(rows)
    assert (summary['success_0'], summary['success_between'], summary['success_1'],
            summary['regret_positive'], summary['learnability_positive']) == (0, 4, 0, 2, 2)
    # the regret scores against learnability: (1, 2, 3, 4) vs ranks (1.5, 3.5, 3.5, 1.5): 0
    assert t[('positive_value_loss', 'learnability')]['spearman'] == pytest.approx(0.0)
    both = {(r['score'], r['target']): r['spearman'] for r in spearman_table(_rows(
        positive_value_loss=[1, 2, 3], max_mc=[3, 1, 2], learnability=[0.1, 0.2, 0.3],
        success_rate=[0, 0, 0], regret=[0, 0, 0]))}
    # MaxMC (3, 1, 2) vs (1, 2, 3): d = (2, -1, -1), rho = 1 - 6 * 6 / (3 * 8) = -0.5
    assert both[('positive_value_loss', 'learnability')] == pytest.approx(1.0)
    assert both[('max_mc', 'learnability')] == pytest.approx(-0.5)
    assert len(both) == 8  # 3 scores x 2 targets, and 2 regret scores vs learnability
    flat = _rows(positive_value_loss=[1, 1, 1], max_mc=[1, 2, 3], learnability=[1, 2, 3],
                 success_rate=[1, 2, 3], regret=[1, 2, 3])
    assert math.isnan(spearman_table(flat)[0]['spearman'])   # a constant score: no rho


def test_scoring_cost_counts_steps_by_kind(tmp_path):
    path = tmp_path / 'episodes.csv'
    rows = [('new', 1, 100), ('scoring', 0, 50), ('scoring', 0, 30), ('replay', 1, 20),
            ('new', 0, 7)]
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['origin', 'learn', 'length'])
        w.writerows(rows)
    c = scoring_cost(path)
    assert (c['scoring'], c['other_no_learn'], c['train'], c['total']) == (80, 7, 120, 207)
    assert c['scoring_fraction'] == pytest.approx(80 / 207) and c['episodes_scoring'] == 2


def test_scoring_plan_by_hand():
    # 50k budget, T = 10k, rounds of 16 x 2 x 200 = 6.4k: 10k train, 6.4k score (16.4k), 10k
    # (26.4k), 6.4k (32.8k), 10k (42.8k), 6.4k (49.2k), 0.8k train: 3 rounds, 19.2k scoring.
    c = scoring_plan(50_000, 10_000, 16, 2, 200)
    assert (c['rounds'], c['rounds_started'], c['scoring'], c['train']) == (3, 3, 19_200, 30_800)
    assert c['scoring_fraction'] == pytest.approx(0.384) and c['rounds_if_free'] == 4
    # + the default level: 17 x 2 x 200 = 6.8k a round; 10k, 6.8k, 10k, 6.8k (33.6k), 10k
    # (43.6k), then 6.4k of a third round before the budget ends it: 2 full rounds, 20k scoring.
    c = scoring_plan(50_000, 10_000, 16, 2, 200, reference_level=True)
    assert (c['rounds'], c['rounds_started'], c['scoring'], c['train']) == (2, 3, 20_000, 30_000)
    # the budget ends inside the first T: no round at all
    c = scoring_plan(900, 1000, 4, 2, 50)
    assert (c['rounds'], c['scoring'], c['train'], c['rounds_if_free']) == (0, 0, 900, 0)
    with pytest.raises(ValueError, match='rebuild_every = 0'):
        scoring_plan(100, 0, 4, 2, 50)


def test_cost_plan_reads_the_run_parameters(capsys):
    from ued_ros.cli.main import main

    # study budget at the cpu scale: T = 10k, N = 16, K = 4, 2 episodes of <= 200 steps
    assert main(['sfl-cost', '--plan', '--scale', 'cpu', '--steps', '50000', '--json']) == 0
    p = json.loads(capsys.readouterr().out)
    assert (p['rebuild_every'], p['num_levels'], p['buffer_size'], p['scoring_length'],
            p['outcome'], p['scoring']) == (10_000, 16, 4, 200, 'survival', 19_200)
    assert main(['sfl-cost', '--plan', '--scale', 'cpu', '--env', 'Swimmer-v5', '--set',
                 'simulator.scoring_max_steps=0', '--json']) == 0
    p = json.loads(capsys.readouterr().out)     # no cap: the time limit, and the default level
    assert (p['scoring_length'], p['outcome'], p['reference_level']) == (1000, 'threshold', True)
    assert main(['sfl-cost']) == 2 and 'no run directory' in capsys.readouterr().err


def test_a_tiny_diagnosis_runs_and_writes_its_files(tmp_path):
    from ued_ros.core.sac import SACAgent, SACConfig

    space = level_space('InvertedPendulum-v5')
    env = LevelEnv('InvertedPendulum-v5', space, 30)
    cfg = SACConfig(hidden_sizes=(16, 16), buffer_size=10, batch_size=4, device='cpu')
    agents = [SACAgent(env.observation_space.shape[0], env.action_space.low,
                       env.action_space.high, cfg, num_slots=1) for _ in range(2)]
    env.close()
    levels = sample_levels(space, 4, seed=1)
    assert all(space.in_training_box(lv) for lv in levels)
    rows, info = diagnose(agents[0], lambda: LevelEnv('InvertedPendulum-v5', space, 30), space,
                          levels, {'other': agents[1]}, episodes=2, eval_episodes=2, name='me')
    assert info['rule'] == 'survival' and len(rows) == 4 and info['env_steps'] > 0
    assert all(r.regret >= 0 and r.best_policy in ('me', 'other') for r in rows)
    assert all(np.isfinite([r.positive_value_loss, r.max_mc, r.learnability, r.success_rate])
               .all() for r in rows)
    paths = write_outputs(tmp_path / 'out', rows, info)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths.values())
    assert '| learnability p(1-p) |' in paths['md'].read_text()


def _diagnosis(run, rhos):
    """``run/sfl_diagnosis/correlations.csv`` with ``rhos[(score, target)]`` (NaN elsewhere)."""
    from ued_ros.analysis.sfl_diagnosis import PAIRS

    out = run / 'sfl_diagnosis'
    out.mkdir(parents=True)
    with open(out / 'correlations.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['env', 'score', 'target', 'spearman', 'p_value', 'levels'])
        for sc, t in PAIRS:
            w.writerow(['Hopper-v5', sc, t, rhos.get((sc, t), float('nan')), 0.5, 32])


def test_report_section_pools_each_algorithms_seeds_by_hand(tmp_path):
    from ued_ros.analysis.sfl_diagnosis import report_section

    pair = ('positive_value_loss', 'learnability')
    runs = []
    for algo, seed, rho in (('sfl', 0, 0.2), ('sfl', 1, 0.6), ('sfl', 2, None),
                            ('plr_robust', 0, -0.4)):
        run = tmp_path / f'Hopper-v5_{algo}_s{seed}'
        _diagnosis(run, {} if rho is None else {pair: rho})
        runs.append(('Hopper-v5', algo, run))
    runs.append(('Hopper-v5', 'dr', tmp_path / 'not_diagnosed'))
    # A diagnosis of an older checkpoint than the run's own is left out and said.
    from ued_ros.core import checkpoint

    old = tmp_path / 'Hopper-v5_accel_s0'
    _diagnosis(old, {pair: 0.9})
    (old / 'sfl_diagnosis' / 'diagnosis.json').write_text(json.dumps({'policy_steps': 500}))
    checkpoint.save(old / 'checkpoints' / 'policy_protagonist.pt', {'steps': 900})
    runs.append(('Hopper-v5', 'accel', old))
    lines, rows = report_section(runs)
    assert '- left out: `Hopper-v5_accel_s0`: its diagnosis is of the checkpoint at 500 ' \
        "steps, the run's is at 900" in '\n'.join(lines)
    assert not any(r['algo'] == 'accel' for r in rows)
    by = {(r['algo'], r['score'], r['target']): r for r in rows}
    sfl = by[('sfl', *pair)]
    assert (sfl['seeds'], sfl['undefined']) == (2, 1)
    assert sfl['mean'] == pytest.approx(0.4) and (sfl['min'], sfl['max']) == (0.2, 0.6)
    assert by[('plr_robust', *pair)]['mean'] == pytest.approx(-0.4)
    assert not any(a == 'dr' for a, _, _ in by)
    text = '\n'.join(lines)
    assert '| PLR⊥ | ' in text and '0.40 [0.20, 0.60] (2), 1 undefined' in text
    assert text.index('| PLR⊥ |') < text.index('| SFL |')  # the paper's row order
    assert report_section([('Hopper-v5', 'dr', tmp_path / 'not_diagnosed')]) == ([], [])


def test_cli_writes_into_the_run_directory_by_default(tmp_path, capsys):
    from ued_test_helpers import write_policy_checkpoint

    from ued_ros.cli.main import main

    run = tmp_path / 'InvertedPendulum-v5_dr_s0'
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'run.json').write_text(json.dumps({'env': 'InvertedPendulum-v5', 'algo': 'dr',
                                              'seed': 0, 'steps': 0, 'roles': ['protagonist']}))
    write_policy_checkpoint(run / 'checkpoints' / 'policy_protagonist.pt', 'InvertedPendulum-v5',
                            obs_dim=4, act_low=np.array([-3.0]), act_high=np.array([3.0]))
    assert main(['sfl-diagnose', str(run), '--levels', '3', '--episodes', '1',
                 '--eval-episodes', '1', '--max-episode-steps', '20']) == 0
    out = run / 'sfl_diagnosis'
    assert {p.name for p in out.iterdir()} >= {'correlations.csv', 'levels.csv',
                                                'diagnosis.json', 'scatter.png'}
    with open(out / 'correlations.csv') as f:
        assert len(list(csv.DictReader(f))) == 8
    # The checkpoint's step, which the report compares with the run's checkpoint now.
    assert json.loads((out / 'diagnosis.json').read_text())['policy_steps'] == 1234
    assert '| vs learnability |' in capsys.readouterr().out
    # A bare checkpoint has no run directory to write into: say so and what is allowed.
    bare = tmp_path / 'policy.pt'
    bare.write_bytes((run / 'checkpoints' / 'policy_protagonist.pt').read_bytes())
    assert main(['sfl-diagnose', str(bare), '--levels', '3']) == 2
    assert 'allowed: a RUN_DIR' in capsys.readouterr().err
