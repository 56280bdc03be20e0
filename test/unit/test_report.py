"""Report statistics (normalisation, IQM, bootstrap CIs, smoothing), tables and transfer levels."""

import csv
import io
import json
import pathlib

import numpy as np
import pytest

from ued_ros.analysis import curves as CU
from ued_ros.analysis import figures as F
from ued_ros.analysis import labels as L
from ued_ros.analysis import report as R
from ued_ros.analysis import runs as RU
from ued_ros.analysis import stats as ST
from ued_ros.analysis import tables as TB
from ued_ros.analysis import transfer as T
from ued_ros.core.errors import ConfigError, LevelError, UnknownNameError
from ued_ros.core.levels import level_space
from ued_test_helpers import write_csv


# --------------------------------------------------------------------------- normalisation
def _samples():
    """A: best default mean 30 (accel); B: best default mean 4 (dr); Swimmer with density."""
    return {
        ('default', 'A', 'dr'): [np.array([10.0, 20.0])],            # mean 15
        ('default', 'A', 'accel'): [np.array([30.0, 30.0, 30.0])],   # mean 30 -> normaliser
        ('level1', 'A', 'dr'): [np.array([6.0, 9.0])],               # 7.5 / 30 = 0.25
        ('level1', 'A', 'accel'): [np.array([15.0])],                # 15 / 30 = 0.5
        ('level3', 'A', 'accel'): [np.array([3.0]), np.array([9.0])],  # pooled 6 / 30 = 0.2
        ('default', 'B', 'dr'): [np.array([4.0])],                   # normaliser 4
        ('default', 'B', 'accel'): [np.array([2.0])],                # 0.5
        ('level2', 'B', 'accel'): [np.array([1.0, 3.0])],            # 2 / 4 = 0.5
        ('default', 'Swimmer-v5', 'dr'): [np.array([40.0, 60.0])],   # normaliser 50
        ('level2', 'Swimmer-v5', 'dr'): [np.array([25.0])],          # 0.5
        ('level2_density', 'Swimmer-v5', 'dr'): [np.array([10.0])],  # 0.2
    }


def test_normalisation_matches_hand_computed_values():
    t = TB.score_tables(_samples(), algos=['dr', 'accel'], envs=['A', 'B', 'Swimmer-v5'],
                       n_resamples=200)
    assert t.normalisers == {'A': 30.0, 'B': 4.0, 'Swimmer-v5': 50.0}
    assert t.cell('default', 'A', 'accel').mean == pytest.approx(1.0)
    assert t.cell('default', 'A', 'dr').mean == pytest.approx(0.5)
    assert t.cell('level1', 'A', 'dr').mean == pytest.approx(0.25)
    assert t.cell('level1', 'A', 'accel').mean == pytest.approx(0.5)
    assert t.cell('level3', 'A', 'accel').mean == pytest.approx(0.2)
    assert t.cell('default', 'B', 'dr').mean == pytest.approx(1.0)
    assert t.cell('default', 'B', 'accel').mean == pytest.approx(0.5)
    assert t.cell('level2', 'B', 'accel').mean == pytest.approx(0.5)
    assert t.cell('level2', 'Swimmer-v5', 'dr').mean == pytest.approx(0.5)
    assert t.cell('level2', 'Swimmer-v5', 'dr', 'density').mean == pytest.approx(0.2)
    # Every statistic of a cell is divided by the same normaliser.
    raw = t.cell('level3', 'A', 'accel', normalised=False)
    norm = t.cell('level3', 'A', 'accel')
    assert raw.mean == pytest.approx(6.0)
    for name in ('mean_lo', 'mean_hi', 'iqm', 'iqm_lo', 'iqm_hi'):
        assert getattr(norm, name) == pytest.approx(getattr(raw, name) / 30.0)
    assert (norm.n_models, norm.n_rollouts, norm.ci_over) == (2, 2, 'models')
    # Missing data is an explicit empty cell.
    assert t.cell('level1', 'B', 'dr') is None


def test_the_best_default_score_per_env_is_one():
    t = TB.score_tables(_samples(), n_resamples=100)
    for env in t.envs:
        means = [t.cell('default', env, a).mean for a in t.algos
                 if t.cell('default', env, a) is not None]
        assert max(means) == pytest.approx(1.0)


def test_non_positive_best_default_has_no_normaliser():
    assert ST.normalisers({'E': {'dr': -5.0, 'plr': 0.0}, 'F': {'dr': 2.0}, 'G': {}}) == \
        pytest.approx({'E': float('nan'), 'F': 2.0, 'G': float('nan')}, nan_ok=True)
    t = TB.score_tables({('default', 'E', 'dr'): [np.array([-3.0, -1.0])]}, n_resamples=50)
    assert t.cell('default', 'E', 'dr') is None
    assert t.cell('default', 'E', 'dr', normalised=False).mean == pytest.approx(-2.0)
    assert '| DR | n/a |' in TB.tables_markdown(t)


# --------------------------------------------------------------------------- IQM and CIs
def test_iqm_of_known_data():
    assert ST.iqm(np.arange(1, 9)) == pytest.approx(4.5)            # mean of 3, 4, 5, 6
    # 10 values: 2 cut at each end, the outliers never count.
    assert ST.iqm([-1000, 0, 1, 2, 3, 4, 5, 6, 7, 1000]) == pytest.approx(3.5)
    np.testing.assert_allclose(ST.iqm(np.array([[1, 2, 3, 4], [0, 0, 10, 10]]), axis=-1),
                               [2.5, 5.0])


def test_bootstrap_ci_over_rollouts_of_one_model():
    x = np.random.default_rng(0).normal(5.0, 1.0, size=400)
    lo, hi, over = ST.bootstrap_ci([x], 'mean', n_resamples=2000, seed=1)
    assert over == 'rollouts'
    assert lo < x.mean() < hi
    # Normal-theory half width 1.96 / sqrt(400) = 0.098.
    assert 0.15 < hi - lo < 0.25
    assert ST.bootstrap_ci([x], 'mean', n_resamples=2000, seed=1) == (lo, hi, over)
    ilo, ihi, _ = ST.bootstrap_ci([x], 'iqm', n_resamples=2000, seed=1)
    assert ilo < ST.iqm(x) < ihi


def test_bootstrap_ci_resamples_models_not_rollouts():
    # Five models, each perfectly consistent: all uncertainty is between models.
    models = [np.full(10, float(m)) for m in (1, 2, 3, 4, 5)]
    lo, hi, over = ST.bootstrap_ci(models, 'mean', n_resamples=3000, seed=0)
    assert over == 'models'
    assert 1.0 <= lo < 3.0 < hi <= 5.0
    assert hi - lo > 1.0                 # rollout resampling would give a zero-width interval
    # Ragged models weigh equally (cut to the fewest rollouts).
    lo2, hi2, _ = ST.bootstrap_ci([np.full(3, 1.0), np.full(30, 5.0)], 'mean', n_resamples=500)
    assert lo2 == pytest.approx(1.0) and hi2 == pytest.approx(5.0)


def test_bootstrap_ci_degenerate_inputs():
    assert ST.bootstrap_ci([np.full(10, 7.0)], 'mean', n_resamples=200) == (7.0, 7.0,
                                                                          'rollouts')
    lo, hi, over = ST.bootstrap_ci([np.array([3.0])], 'mean')
    assert over == 'none' and np.isnan(lo) and np.isnan(hi)
    assert ST.cell_stats([]) is None
    with pytest.raises(ConfigError, match="statistic 'median'"):
        ST.bootstrap_ci([np.ones(3)], 'median')


def test_cell_stats_pool_every_rollout():
    s = ST.cell_stats([np.array([1.0, 2.0, 3.0]), np.array([7.0])], n_resamples=100)
    assert (s.n_models, s.n_rollouts) == (2, 4)
    assert s.mean == pytest.approx(13.0 / 4.0)
    assert s.iqm == pytest.approx(2.5)


# --------------------------------------------------------------------------- tables
def test_tables_have_every_algorithm_env_cell():
    algos = list(L.PAPER_ALGOS)
    envs = list(L.PAPER_ENVS)
    rng = np.random.default_rng(3)
    samples = {}
    for level in L.TABLE_LEVELS:
        for env in envs:
            for algo in algos[:-1]:            # no CLUTR runs at all
                samples[(level, env, algo)] = [rng.normal(100, 10, 10) for _ in range(2)]
    t = TB.score_tables(samples, algos=algos, envs=envs, n_resamples=50)
    for table in L.TABLE_LEVELS:
        assert [c.env for c in t.columns[table]] == envs
        for col in t.columns[table]:
            for algo in algos:
                assert (table, col, algo) in t.normalised
                assert (t.normalised[(table, col, algo)] is None) == (algo == 'clutr')
    md = TB.tables_markdown(t)
    assert md.count('| CLUTR | — | — | — | — | — | — |') == 2 * len(L.TABLE_LEVELS)
    assert '| | Cheet | Ant | Swim | Hop | Walk | Hum |'.replace('| |', '|  |') in md
    for label in ('DR', 'PLR', 'PLR⊥', 'ACCEL', 'PAIRED', 'REPAIRED', 'CLUTR'):
        assert md.count(f'| {label} |') == 2 * len(L.TABLE_LEVELS)


def test_csv_tables_are_complete(tmp_path):
    t = TB.score_tables(_samples(), algos=['dr', 'accel', 'plr'], envs=['A', 'B'],
                       n_resamples=50)
    TB._write_tables_csv(t, tmp_path)
    with open(tmp_path / 'scores.csv') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(L.TABLE_LEVELS) * 2 * 3
    a = next(r for r in rows if (r['table'], r['env'], r['algo']) == ('level1', 'A', 'dr'))
    assert float(a['mean']) == pytest.approx(0.25) and float(a['raw_mean']) == 7.5
    with open(tmp_path / 'table_default.csv') as f:
        wide = list(csv.reader(f))
    assert wide[0] == ['algo', 'A', 'B'] and [r[0] for r in wide[1:]] == ['DR', 'ACCEL', 'PLR']
    assert wide[3][1:] == ['', '']


# --------------------------------------------------------------------------- smoothing, curves
@pytest.mark.parametrize('n,window', [(100, 29), (29, 29), (28, 27), (10, 9), (6, 5), (5, 5),
                                      (4, None), (3, None), (1, None), (0, None)])
def test_savgol_window_shrinks_to_the_largest_odd_above_the_order(n, window):
    assert CU.savgol_window(n) == window


def test_smooth_keeps_cubics_and_leaves_short_series_alone():
    x = np.linspace(-1, 1, 60)
    cubic = 2 * x ** 3 - x + 0.5
    y, w = CU.smooth(cubic)
    assert w == 29
    np.testing.assert_allclose(y, cubic, atol=1e-9)    # SG of order 3 preserves cubics
    y, w = CU.smooth(cubic[:9] + np.array([0, 1, 0, 1, 0, 1, 0, 1, 0]))
    assert w == 9
    short = np.array([1.0, 5.0, 2.0])
    y, w = CU.smooth(short)
    assert w is None and np.array_equal(y, short) and y is not short
    with pytest.raises(ConfigError, match='odd window'):
        CU.savgol_window(10, window=28)


def test_bin_series():
    centres, means = CU.bin_series(np.array([0, 5, 10, 35, np.nan]),
                                  np.array([1.0, 3.0, 5.0, 7.0, 9.0]), 10)
    np.testing.assert_allclose(centres, [5, 15, 25, 35])
    np.testing.assert_allclose(means, [2.0, 5.0, np.nan, 7.0])


def test_aggregate_curves_align_seeds():
    a = (np.array([0, 10, 20]), np.array([0.0, 10.0, 20.0]))
    b = (np.array([0, 20]), np.array([2.0, 22.0]))               # 12 at step 10 by interp
    c = CU.aggregate_curves([a, b], n_resamples=200)
    np.testing.assert_allclose(c['step'], [0, 10, 20])
    np.testing.assert_allclose(c['mean'], [1.0, 11.0, 21.0])
    np.testing.assert_allclose(c['n'], [2, 2, 2])
    assert np.all(c['lo'] <= c['mean']) and np.all(c['mean'] <= c['hi'])
    one = CU.aggregate_curves([a, (np.array([0]), np.array([4.0]))], n_resamples=100)
    assert one['n'].tolist() == [2, 1, 1] and np.isnan(one['lo'][1:]).all()


# --------------------------------------------------------------------------- transfer levels
def test_named_levels_follow_table_3():
    hop = T.named_levels(level_space('Hopper-v5'))
    assert list(hop) == ['default', 'level1', 'level2', 'level3']
    assert hop['level2'].as_dict() == pytest.approx(level_space('Hopper-v5').make(
        {'gravity': 9.81 * 1.11, 'gear_scale': 0.55}).as_dict())  # the rest at default
    swim = T.named_levels(level_space('Swimmer-v5'))
    assert set(swim) == {'default', 'level1', 'level2', 'level3', 'level1_density',
                         'level2_density', 'level3_density'}
    assert swim['level3']['viscosity'] == pytest.approx(0.133)
    assert swim['level3_density']['density'] == pytest.approx(5320.0)
    assert swim['level3_density']['viscosity'] == pytest.approx(0.1)


def test_user_levels_are_checked_against_the_schema():
    space = level_space('Hopper-v5')
    assert T.parse_assignments(['gravity=12.0', ' gear_scale = 0.6'], space) == \
        {'gravity': 12.0, 'gear_scale': 0.6}
    with pytest.raises(LevelError, match=r"'gravity' = 30 is outside the allowed range "
                                         r'\[4.905, 14.715\] m/s\^2'):
        T.parse_assignments(['gravity=30'], space)
    with pytest.raises(LevelError, match="must be a number.*got 'heavy'"):
        T.parse_assignments(['gravity=heavy'], space)
    with pytest.raises(LevelError, match="'gravity' must look like name=value"):
        T.parse_assignments(['gravity'], space)
    with pytest.raises(UnknownNameError, match="'viscosity'; allowed: action_delay, .*, "
                                               'gear_scale, gravity, mass_scale'):
        T.parse_assignments(['viscosity=0.1'], space)
    with pytest.raises(LevelError, match='set twice'):
        T.parse_assignments(['gravity=9', 'gravity=10'], space)


def test_resolve_levels():
    space = level_space('Hopper-v5')
    assert list(T.resolve_levels(space)) == ['default', 'level1', 'level2', 'level3']
    custom = T.resolve_levels(space, [], {'gear_scale': 0.6})
    assert custom['custom'].as_dict() == space.make({'gravity': 9.81, 'gear_scale': 0.6}
                                                    ).as_dict()
    both = T.resolve_levels(space, ['level3'], {'gear_scale': 0.6})
    assert both['level3+gear_scale=0.6'].as_dict() == pytest.approx(space.make(
        {'gravity': 9.81 * 1.33, 'gear_scale': 0.6}).as_dict())
    with pytest.raises(UnknownNameError, match="'level4'; allowed: default, level1"):
        T.resolve_levels(space, ['level4'])


def _fake_run(tmp_path, name='run'):
    """A run directory with an untrained InvertedPendulum checkpoint."""
    from ued_ros.core import checkpoint
    from ued_ros.core.sac import SACAgent, SACConfig

    run = tmp_path / name
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'run.json').write_text(json.dumps({'env': 'InvertedPendulum-v5', 'algo': 'dr',
                                              'seed': 0, 'steps': 0, 'roles': ['protagonist']}))
    agent = SACAgent(4, np.array([-3.0]), np.array([3.0]),
                     SACConfig(hidden_sizes=(8,), buffer_size=64))
    checkpoint.save(run / 'checkpoints' / 'policy_protagonist.pt',
                    {'env': 'InvertedPendulum-v5', 'role': 'protagonist', 'steps': 7,
                     'updates_run': 0, 'next_eval': 0, 'agent': agent.state_dict()})
    return run


def test_evaluate_run_writes_transfer_json(tmp_path):
    pytest.importorskip('mujoco')
    run = _fake_run(tmp_path)
    result = T.evaluate_run(run, episodes=2, max_episode_steps=50)
    data = json.loads((run / 'transfer.json').read_text())
    assert data['format'] == T.TRANSFER_FORMAT and data['checkpoint_steps'] == 7
    assert list(data['levels']) == ['default', 'level1', 'level2', 'level3']
    for res in data['levels'].values():
        assert len(res['returns']) == 2 and all(0 < n <= 50 for n in res['lengths'])
    assert data['levels']['level2']['params']['gear_scale'] == pytest.approx(0.55)
    assert result['levels']['default']['mean'] == data['levels']['default']['mean']
    assert T.transfer_is_current(run, episodes=2)
    assert not T.transfer_is_current(run, episodes=10)
    policy = T.load_policy(run / 'checkpoints' / 'policy_protagonist.pt')
    a = policy.act(np.zeros(4, np.float32))
    assert a.shape == (1,) and np.array_equal(a, policy.act(np.zeros(4, np.float32)))


# --------------------------------------------------------------------------- whole report
def _synthetic_run(root, algo, seed, finished=True, rng=None, commit='c' * 40):
    run = root / f'Hopper-v5_{algo}_s{seed}'
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'checkpoints' / 'policy_protagonist.pt').write_bytes(b'x')
    prov = {'git': {'commit': commit, 'dirty': False}, 'packages': {'torch': '2.13.0'},
            'host': {'cpu': 'Test CPU', 'cpu_count': 2}}
    (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': algo, 'seed': seed,
                                              'steps': 4000, 'scale': 'smoke',
                                              'roles': ['protagonist'], 'provenance': prov}))
    (run / 'params.yaml').write_text('/**/policy:\n  ros__parameters:\n    eval_interval: 100\n')
    if finished:
        (run / 'status.json').write_text(json.dumps({'exit_code': 0, 'seconds': 12.0}))
    steps = np.arange(100, 4001, 100)
    write_csv(run / 'logs' / 'protagonist' / 'eval.csv',
               ['step', 'time', 'mean_return', 'std_return', 'returns', 'seconds'],
               [[s, 0, s / 10 + rng.normal(), 0, '[]', 0] for s in steps])
    ep_steps = np.arange(20, 4001, 20)
    write_csv(run / 'logs' / 'protagonist' / 'episodes.csv',
               ['step', 'slot', 'episode_index', 'learn', 'return'],
               [[s, 0, i, 1, 1.0] for i, s in enumerate(ep_steps)])
    write_csv(run / 'logs' / 'teacher_levels.csv',
               ['time', 'role', 'slot', 'episode_index', 'level_id', 'origin', 'learn', 'score',
                'gravity', 'gear_scale'],
               [[0, 'protagonist', 0, i, i + 1, 'dr', 1, 0, rng.uniform(6.9, 12.7),
                 rng.uniform(0.7, 1.3)] for i in range(len(ep_steps) + 3)])
    levels = {k: {'returns': (rng.normal(300 - 50 * j, 10, 10)).tolist()}
              for j, k in enumerate(('default', 'level1', 'level2', 'level3'))}
    (run / 'transfer.json').write_text(json.dumps({'format': T.TRANSFER_FORMAT,
                                                   'env': 'Hopper-v5', 'levels': levels}))
    return run


@pytest.mark.slow
def test_build_report_writes_tables_figures_and_configs(tmp_path):
    rng = np.random.default_rng(0)
    runs_dir = tmp_path / 'runs'
    for algo in ('dr', 'accel'):
        for seed in (0, 1):
            _synthetic_run(runs_dir, algo, seed, rng=rng,
                           commit='d' * 40 if (algo, seed) == ('dr', 1) else 'c' * 40)
    _synthetic_run(runs_dir, 'plr', 0, finished=False, rng=rng)
    runs = [RU.load_run(p) for p in RU.find_runs([tmp_path])]
    assert len(runs) == 5
    rep = R.build_report(runs, tmp_path / 'report', algos=['dr', 'plr', 'accel'],
                         envs=['Hopper-v5'], n_resamples=200)
    out = tmp_path / 'report'
    assert [r.algo for r in rep.runs] == ['accel', 'accel', 'dr', 'dr']
    assert [why for r, why in rep.skipped] == ['incomplete']
    for png in ('learning_curves.png', 'level_trends_Hopper-v5.png'):
        data = (out / png).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000
    md = (out / 'report.md').read_text()
    assert '| PLR | — |' in md and '![learning curves](learning_curves.png)' in md
    assert '- Hopper-v5: seeds that hop (transfer mean on the default level > 2,000): DR 0 of ' \
        '2; ACCEL 0 of 2.' in md  # ~300 each; PLR has no finished run
    assert max(rep.tables.cell('default', 'Hopper-v5', a).mean for a in ('dr', 'accel')) == \
        pytest.approx(1.0)
    with open(out / 'scores.csv') as f:
        assert len(list(csv.DictReader(f))) == len(L.TABLE_LEVELS) * 3
    manifest = json.loads((out / 'manifest.json').read_text())
    assert {r['name'] for r in manifest['runs']} == {r.name for r in runs}
    by_name = {r['name']: r for r in manifest['runs']}
    assert by_name['Hopper-v5_dr_s1']['provenance']['git']['commit'] == 'd' * 40
    assert by_name['Hopper-v5_dr_s0']['commits'] == ['c' * 40]
    assert manifest['report_provenance']['packages']['torch']
    # One of the runs in the tables comes from another commit: warned in all three places.
    assert len(rep.warnings) == 1 and '2 different commits' in rep.warnings[0]
    assert 'dddddddddddd: Hopper-v5_dr_s1' in rep.warnings[0]
    assert manifest['warnings'] == rep.warnings
    assert '## Provenance' in md and f'**warning:** {rep.warnings[0]}' in md
    assert rep.provenance[0].startswith('Hopper-v5_accel_s0: commit cccccccccccc')
    from ued_ros.cli.report import print_provenance

    buf = io.StringIO()
    print_provenance(rep, buf)
    assert 'warning: the runs of these tables come from 2 different commits' in buf.getvalue()
    assert 'Hopper-v5_dr_s1: commit dddddddddddd, torch 2.13.0; Test CPU x2' in buf.getvalue()
    assert (out / 'configs' / 'Hopper-v5_dr_s0.run.json').is_file()
    assert (out / 'configs' / 'Hopper-v5_dr_s0.params.yaml').is_file()
    with open(out / 'level_trends.csv') as f:
        trend = list(csv.DictReader(f))
    assert {r['param'] for r in trend} == {'gravity', 'gear_scale'}
    assert {r['window'] for r in trend} == {'29'}          # 40 bins of 100 steps
    # The report's copies are not mistaken for runs when the directory is scanned again.
    assert len(RU.find_runs([tmp_path])) == 5


def test_seeds_that_hop_count_transfer_means_above_the_bar():
    from types import SimpleNamespace as NS

    def run(algo, seed, env='Hopper-v5'):
        return NS(env=env, algo=algo, path=pathlib.Path(f'{env}_{algo}_s{seed}'))

    runs = [run('dr', 0), run('dr', 1), run('dr', 2), run('sfl', 0), run('sfl', 1),
            run('dr', 0, 'Walker2d-v5')]
    means = [2500.0, 2000.0, 900.0, 3100.0, None, 5000.0]  # 2,000 itself does not hop
    transfer_of = {r.path: {'levels': {'default': {'mean': m}}} for r, m in zip(runs, means)
                   if m is not None}
    lines = R.competence_lines(['dr', 'plr', 'sfl'], ['Hopper-v5', 'Walker2d-v5'], runs,
                               transfer_of)
    # PLR has no run, SFL's seed 1 no transfer result; Walker2d has no bar.
    assert lines == ['- Hopper-v5: seeds that hop (transfer mean on the default level > '
                     '2,000): DR 1 of 3; SFL 1 of 1.', '']
    assert R.competence_lines(['dr'], ['Walker2d-v5'], runs, transfer_of) == []


def test_find_runs_errors(tmp_path):
    with pytest.raises(ConfigError, match='no run directory'):
        RU.find_runs([tmp_path])
    with pytest.raises(ConfigError, match='is not a directory'):
        RU.find_runs([tmp_path / 'nope'])
    (tmp_path / 'r').mkdir()
    (tmp_path / 'r' / 'run.json').write_text('{"env": "Hopper-v5"}')
    with pytest.raises(ConfigError, match='run.json'):
        RU.load_run(tmp_path / 'r')


# --------------------------------------------------------------------------- sweep planning
def test_sweep_plans_skip_finished_runs_and_refuse_other_configs(tmp_path):
    from ued_ros.cli import sweep as S

    scale = S.SCALES['smoke']
    assert S.default_jobs(False, 2) == 1 and S.default_jobs(True, 2) == 2
    assert S.default_jobs(False, 1) == 1
    argv = S.train_argv(scale, 'Hopper-v5', 'dr', 3, tmp_path / 'r')
    assert argv[1:4] == ['-m', 'ued_ros.cli.main', 'train']
    assert {'--composed', '--no-record'} <= set(argv)
    assert argv[argv.index('--seed') + 1] == '3' and argv[argv.index('--set') + 1] == \
        'policy.eval_interval=200'

    plans = S.plan_runs(scale, ['dr', 'accel'], tmp_path)
    assert [p.name for p in plans] == [f'{e}_{a}_s0' for e in scale.envs
                                       for a in ('dr', 'accel')]
    assert {p.status for p in plans} == {'todo'}

    def finish(name, steps):
        run = tmp_path / 'runs' / name
        (run / 'checkpoints').mkdir(parents=True)
        (run / 'checkpoints' / 'policy_protagonist.pt').write_bytes(b'x')
        env, algo, _ = name.rsplit('_', 2)
        (run / 'run.json').write_text(json.dumps({
            'env': env, 'algo': algo, 'seed': 0, 'steps': steps, 'num_envs': 1,
            'scale': 'smoke', 'roles': ['protagonist'], 'params_files': [],
            'overrides': list(scale.overrides)}))
        (run / 'status.json').write_text(json.dumps({'exit_code': 0}))
        return run

    finish('Hopper-v5_dr_s0', scale.steps)
    interrupted = tmp_path / 'runs' / 'Hopper-v5_accel_s0'
    interrupted.mkdir(parents=True)
    (interrupted / 'run.json').write_text('{broken')
    status = {p.name: p.status for p in S.plan_runs(scale, ['dr', 'accel'], tmp_path)}
    assert status['Hopper-v5_dr_s0'] == 'skip' and status['Hopper-v5_accel_s0'] == 'todo'
    finish('InvertedPendulum-v5_dr_s0', 5)
    with pytest.raises(ConfigError, match='steps is 5, requested 1000.*another --out'):
        S.plan_runs(scale, ['dr', 'accel'], tmp_path)


def test_level_trends_have_one_panel_per_varied_parameter(tmp_path, monkeypatch):
    """A run with ``varied: [sim2real]``: five trend series and five panels (3 + 2)."""
    rng = np.random.default_rng(1)
    run = _synthetic_run(tmp_path, 'dr', 0, rng=rng)
    names = ['gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std']
    (run / 'params.yaml').write_text(
        '/**/policy:\n  ros__parameters:\n    eval_interval: 100\n'
        '/**/teacher:\n  ros__parameters:\n    varied: [sim2real]\n')
    n = 203
    write_csv(run / 'logs' / 'teacher_levels.csv',
               ['role', 'slot', 'episode_index', 'level_id', 'origin', 'learn', *names],
               [['protagonist', 0, i, i + 1, 'dr', 1, rng.uniform(0.7, 1.3),
                 rng.uniform(0.7, 1.3), rng.uniform(0.7, 1.3), int(rng.integers(3)),
                 rng.uniform(0, 0.05)] for i in range(n)])
    trends = R._level_trends([RU.load_run(run)], 'protagonist')
    by_param, specs, _ = trends['Hopper-v5']
    assert list(by_param) == names
    delay = by_param['action_delay']['dr']['raw']
    assert delay.size and np.all((0 <= delay) & (delay <= 2))
    figures = []
    monkeypatch.setattr(F, '_finish', lambda fig, *a, **k: figures.append(fig))
    F.plot_level_trends('Hopper-v5', by_param, specs, tmp_path / 'trend.png', 100.0)
    axes = [ax for ax in figures[0].axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == [f'Hopper-v5: {p}' for p in names]
    assert axes[3].get_ylabel() == 'action_delay [control periods]'


def test_sim2real_levels_are_named_but_not_in_the_standard_evaluation():
    space = level_space('Hopper-v5')
    assert list(T.named_levels(space)) == ['default', 'level1', 'level2', 'level3']
    levels = T.resolve_levels(space, ['sim2real'])
    assert list(levels) == ['sim2real1', 'sim2real2', 'sim2real3']
    assert levels['sim2real2'].as_dict() == space.make(
        {'action_delay': 2, 'obs_noise_std': 0.02, 'friction_scale': 0.7,
         'mass_scale': 1.2}).as_dict()
    name, level = T.parse_level_spec(space, 'sim2real1,friction_scale=0.6')
    assert name == 'sim2real1+friction_scale=0.6'
    assert (level['friction_scale'], level['action_delay']) == (0.6, 1.0)
    assert T.parse_assignments(['action_delay=2', 'mass_scale=1.4'], space) == \
        {'action_delay': 2.0, 'mass_scale': 1.4}
    with pytest.raises(LevelError, match="'action_delay' = 0.5 is not whole"):
        T.parse_assignments(['action_delay=0.5'], space)
    with pytest.raises(UnknownNameError, match="'sim2real4'; allowed: .*sim2real3"):
        T.resolve_levels(space, ['sim2real4'])
