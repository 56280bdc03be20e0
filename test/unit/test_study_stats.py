"""Study statistics: rliable's IQM over runs, stratified bootstrap, probability of improvement,
the paper's numbers and claims, the claims' verdicts and the report's study sections."""

import csv
import json
import pathlib
import re

import numpy as np
import pytest

from ued_ros.analysis import labels as L
from ued_ros.analysis import paper as P
from ued_ros.analysis import report as R
from ued_ros.analysis import runs as RU
from ued_ros.analysis import stats as ST
from ued_ros.analysis import study as S
from ued_ros.analysis import tables as T
from ued_test_helpers import write_csv

PAPER_TEXT = pathlib.Path('/work/shared/reference/paper-beyond-discrete-environments.txt')


# --------------------------------------------------------------------------- IQM over runs
def test_run_scores_and_their_iqm_by_hand():
    # Run scores (mean of each seed's rollouts): 1, 3, 3, 10, 0. Sorted 0 1 3 3 10; the 25 %
    # trim cuts int(0.25 * 5) = 1 from each end: IQM = (1 + 3 + 3) / 3 = 7/3.
    per_seed = [[1.0, 1.0], [2.0, 4.0], [3.0, 3.0], [10.0, 10.0], [0.0, 0.0]]
    np.testing.assert_allclose(ST.run_scores(per_seed), [1, 3, 3, 10, 0])
    s = ST.cell_stats(per_seed, n_resamples=500)
    assert s.run_scores == (1.0, 3.0, 3.0, 10.0, 0.0)
    assert s.run_iqm == pytest.approx(7 / 3)
    assert s.run_iqm_lo <= s.run_iqm <= s.run_iqm_hi
    # The pooled-rollout IQM is unchanged: the 10 rollouts sorted 0 0 1 1 2 3 3 4 10 10, cut 2
    # at each end -> (1 + 1 + 2 + 3 + 3 + 4) / 6.
    assert s.iqm == pytest.approx(14 / 6)
    # Scaling (normalisation) scales the run statistics too.
    half = s.scaled(0.5)
    assert half.run_scores == (0.5, 1.5, 1.5, 5.0, 0.0)
    assert half.run_iqm == pytest.approx(7 / 6) and half.run_iqm_hi == s.run_iqm_hi / 2
    # Several tasks: the IQM of the runs x tasks matrix flattened (rliable's aggregate_iqm):
    # 1..8 cut 2 at each end -> (3 + 4 + 5 + 6) / 4.
    assert ST.iqm_of_runs(np.array([1, 2, 3, 4.0]), np.array([5, 6, 7, 8.0])) == \
        pytest.approx(4.5)


# --------------------------------------------------------------------------- bootstrap
def test_stratified_bootstrap_ci_contains_the_point_and_collapses_for_identical_runs():
    rng = np.random.default_rng(0)
    x = rng.normal(1.0, 0.2, 8)
    lo, hi = ST.stratified_bootstrap_ci([x], ST.iqm_of_runs, n_resamples=2000)
    assert lo < ST.iqm(x) < hi
    assert ST.stratified_bootstrap_ci([x], ST.iqm_of_runs, n_resamples=2000) == (lo, hi)
    lo7, hi7 = ST.stratified_bootstrap_ci([np.full(5, 0.7)], ST.iqm_of_runs)
    assert lo7 == hi7 == pytest.approx(0.7)            # zero width: every resample the same
    lo1, hi1 = ST.stratified_bootstrap_ci([np.array([0.7])], ST.iqm_of_runs)
    assert np.isnan(lo1) and np.isnan(hi1)             # one seed: nothing to resample
    s = ST.cell_stats([[2.0, 2.0]] * 5, n_resamples=200)
    assert (s.run_iqm_lo, s.run_iqm, s.run_iqm_hi) == (2.0, 2.0, 2.0)


def test_the_bootstrap_resamples_within_each_stratum():
    # Task 1 runs: 0 0 0, task 2: 10 10 11. Every stratified resample keeps three zeros and
    # three draws from {10, 10, 11}: sorted 0 0 0 a b c, IQM (cut 1 each end) = (a + b) / 4
    # with a <= b the smaller two, so it lies in [5, 5.5]. Resampling the six runs pooled
    # would also draw six zeros (IQM 0) or no zero at all (IQM >= 10).
    lo, hi = ST.stratified_bootstrap_ci([np.zeros(3), np.array([10.0, 10.0, 11.0])],
                                       ST.iqm_of_runs, n_resamples=3000)
    assert 5.0 <= lo <= hi <= 5.5 and hi > lo


# --------------------------------------------------------------------------- P(X > Y)
def test_probability_of_improvement_by_hand():
    x, y = np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 0.0])
    # Pairs (x_i, y_j): x=1 beats 0 (1); x=2 ties 2, 2 and beats 0 (1 + 2 ties); x=3 beats all
    # (3). (5 + 2 / 2) / 9 = 6/9.
    assert ST.probability_of_improvement([x], [y]) == pytest.approx(6 / 9)
    assert ST.probability_of_improvement([y], [x]) == pytest.approx(3 / 9)   # 1 - 6/9
    assert ST.probability_of_improvement([x], [x]) == pytest.approx(0.5)
    # Two tasks: the second is lost outright (0), the mean over tasks is (6/9 + 0) / 2.
    assert ST.probability_of_improvement([x, np.zeros(2)], [y, np.ones(4)]) == \
        pytest.approx(3 / 9)
    from scipy.stats import mannwhitneyu

    u = mannwhitneyu(x, y, alternative='greater').statistic     # rliable's computation
    assert ST.probability_of_improvement([x], [y]) == pytest.approx(u / 9)
    p, lo, hi = ST.poi_ci([x], [y], n_resamples=2000)
    assert p == pytest.approx(6 / 9) and 0.0 <= lo <= p <= hi <= 1.0
    # Vectorised over resamples: a (2, 3) batch of X against one Y.
    np.testing.assert_allclose(ST.poi_statistic(np.stack([x, y]), y[None]), [6 / 9, 0.5])
    with pytest.raises(ValueError, match='same'):
        ST.probability_of_improvement([x], [y, y])


# --------------------------------------------------------------------------- paper numbers
def test_paper_numbers_hold_the_hopper_column_of_tables_4_to_6():
    hop = {(lv, a): v for (lv, e, a), v in P.PAPER_SCORES.items() if e == 'Hopper-v5'}
    assert set(hop) == {(lv, a) for lv in ('level1', 'level2', 'level3')
                        for a in L.PAPER_ALGOS}
    # Table 5, row "REPAIRED\t0.62\t0.81\t0.84\t0.73\t0.71\t0.58": Hop (4th column) 0.73.
    assert P.paper_score('level2', 'Hopper-v5', 'repaired') == 0.73
    # Table 6, row "CLUTR\t0.20\t0.23\t0.25\t0.21\t0.20\t0.14": Hop 0.21.
    assert P.paper_score('level3', 'Hopper-v5', 'clutr') == 0.21
    # Table 4, row "PLR\t0.92\t0.91\t0.92\t0.95\t0.92\t0.91": Hop 0.95.
    assert P.paper_score('level1', 'Hopper-v5', 'plr') == 0.95
    assert P.paper_score('default', 'Hopper-v5', 'dr') is None      # no such table
    assert P.paper_table_ref('level3') == 'Table 6' and P.paper_table_ref('default') == ''


@pytest.mark.skipif(not PAPER_TEXT.is_file(), reason='the paper text is not on this machine')
def test_paper_numbers_and_quotes_match_the_paper_text():
    text = PAPER_TEXT.read_text()
    labels = {'DR': 'dr', 'PLR': 'plr', 'PLR \\perp': 'plr_robust', 'ACCEL': 'accel',
              'PAIRED': 'paired', 'REPAIRED': 'repaired', 'CLUTR': 'clutr'}
    lines = text.splitlines()
    found = 0
    for level, (number, caption) in P.PAPER_TABLES.items():
        i = lines.index(f'Table {number}: {caption}')
        assert lines[i + 2].split('\t')[1:] == [L.env_label(e) for e in L.PAPER_ENVS]
        for row in lines[i + 3:i + 10]:
            name, *values = row.split('\t')
            for env, v in zip(L.PAPER_ENVS, values):
                assert P.paper_score(level, env, labels[name]) == float(v)
                found += 1
    assert found == len(P.PAPER_SCORES) == 126
    flat = re.sub(r'\s+', ' ', re.sub(r'-\n\s*\n', '', text))        # page-break hyphens
    for claim in P.PAPER_CLAIMS:
        assert re.sub(r'\s+', ' ', claim.quote.replace('⊥', '\\perp')) in flat, claim.key


# --------------------------------------------------------------------------- verdicts
def test_verdict_rule():
    assert S.verdict([(0.6, 0.9), (0.55, 1.0)], 0.5) == S.SUPPORTED
    assert S.verdict([(0.6, 0.9), (0.1, 0.4)], 0.5) == S.CONTRADICTED
    assert S.verdict([(0.6, 0.9), (0.3, 0.7)], 0.5) == S.UNRESOLVED
    assert S.verdict([(0.1, 0.4), (0.0, 0.2)], 0.5, higher=False) == S.SUPPORTED
    assert S.verdict([(0.1, 0.4), (0.6, 0.8)], 0.5, higher=False) == S.CONTRADICTED
    assert S.verdict([(float('nan'), float('nan'))], 0.5) == S.UNRESOLVED
    assert S.verdict([], 0.5) == S.UNRESOLVED


def _tables(level_means, spread=None, seeds=5, noise=1.0, env='Hopper-v5'):
    """Score tables: algo -> score on levels 2-3 (default 100 for every algorithm)."""
    rng = np.random.default_rng(7)
    samples = {}
    for algo in L.PAPER_ALGOS:
        for level in L.TABLE_LEVELS:
            mean = level_means.get(algo, 100.0) if level in ('level2', 'level3') else 100.0
            sd = (spread or {}).get(algo, noise) if level == 'default' else noise
            samples[(level, env, algo)] = [np.full(10, rng.normal(mean, sd))
                                           for _ in range(seeds)]
    return T.score_tables(samples, n_resamples=200)


def _claim(key):
    return next(c for c in P.PAPER_CLAIMS if c.key == key)


@pytest.mark.parametrize('accel,expected', [(200.0, S.SUPPORTED), (50.0, S.CONTRADICTED),
                                            (100.0, S.UNRESOLVED)])
def test_best_claim_verdicts_on_synthetic_runs(accel, expected):
    (res,) = S.check_claims(_tables({'accel': accel}, noise=20.0 if accel == 100 else 1.0),
                            [_claim('accel_best_levels_2_3')], n_resamples=500)
    assert res.verdict == expected
    assert res.env == 'Hopper-v5' and len(res.details) == 6
    assert 'P(ACCEL > Y)' in res.numbers and 'IQM rank' in res.numbers
    assert res.paper.startswith('Table 5: ACCEL 0.72 (rank 2 of 7; top REPAIRED 0.73)')


@pytest.mark.parametrize('clutr,expected', [(10.0, S.SUPPORTED), (300.0, S.CONTRADICTED)])
def test_lowest_claim_verdicts(clutr, expected):
    (res,) = S.check_claims(_tables({'clutr': clutr}), [_claim('clutr_lowest')],
                            n_resamples=500)
    assert res.verdict == expected


@pytest.mark.parametrize('spread,expected', [
    ({'plr_robust': 0.01, 'dr': 30.0, 'plr': 30.0, 'paired': 30.0, 'clutr': 30.0},
     S.SUPPORTED),
    ({'plr_robust': 30.0, 'dr': 0.01}, S.CONTRADICTED)])
def test_narrowest_claim_verdicts(spread, expected):
    (res,) = S.check_claims(_tables({}, spread, seeds=8), [_claim('plr_robust_narrowest')],
                            n_resamples=1000)
    assert res.verdict == expected
    assert [d['rival'] for d in res.details] == ['dr', 'plr', 'paired', 'clutr']


def test_claims_without_enough_runs_are_not_resolvable():
    one_seed = _tables({'accel': 500.0}, seeds=1)
    (res,) = S.check_claims(one_seed, [_claim('accel_best_levels_2_3')], n_resamples=100)
    assert res.verdict == S.UNRESOLVED and 'fewer than 2 seeds' in res.numbers
    # REPAIRED-on-Hopper applies to Hopper only; no REPAIRED runs -> not resolvable.
    t = T.score_tables({(lv, 'Hopper-v5', 'dr'): [np.ones(3)] * 3 for lv in L.TABLE_LEVELS},
                       n_resamples=50)
    (res,) = S.check_claims(t, [_claim('repaired_best_hopper')], n_resamples=50)
    assert res.verdict == S.UNRESOLVED and res.numbers == 'no runs of REPAIRED'
    w = T.score_tables({(lv, 'Walker2d-v5', 'dr'): [np.ones(3)] * 3 for lv in L.TABLE_LEVELS},
                       n_resamples=50)
    assert S.check_claims(w, [_claim('repaired_best_hopper')]) == []


# --------------------------------------------------------------------------- the report
def _run(root, algo, seed, rng, learn_share=1.0):
    from ued_ros.analysis.transfer import TRANSFER_FORMAT

    run = root / 'runs' / f'Hopper-v5_{algo}_s{seed}'
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'checkpoints' / 'policy_protagonist.pt').write_bytes(b'x')   # unreadable: fallback
    prov = {'git': {'commit': 'c' * 40, 'dirty': False}, 'packages': {'torch': '2.13.0'},
            'host': {'cpu': 'Test CPU', 'cpu_count': 2}}
    (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': algo, 'seed': seed,
                                              'steps': 4000, 'scale': 'cpu',
                                              'roles': ['protagonist'], 'provenance': prov}))
    (run / 'params.yaml').write_text(
        '/**/policy:\n  ros__parameters:\n    eval_interval: 1000\n    sac: {learning_starts: '
        '1000, update_interval: 1000, updates_per_interval: 1000, batch_size: 256, '
        'buffer_size: 1000000}\n/**/teacher:\n  ros__parameters:\n    algo_config: '
        '{capacity: 2000, min_fill_ratio: 0.025}\n')
    (run / 'status.json').write_text(json.dumps({'exit_code': 0, 'seconds': 100.0}))
    (run / 'command.txt').write_text(f'ued-ros train --algo {algo} --seed {seed}')
    write_csv(run / 'logs' / 'protagonist' / 'eval.csv', ['step', 'mean_return'],
               [[s, s / 10 + rng.normal()] for s in range(1000, 4001, 1000)])
    n_learn = int(40 * learn_share)
    write_csv(run / 'logs' / 'protagonist' / 'episodes.csv',
               ['step', 'slot', 'episode_index', 'learn', 'return', 'length'],
               [[100 * (i + 1), 0, i, int(i < n_learn), 1.0, 100] for i in range(40)])
    shift = {'accel': 40.0, 'clutr': -40.0}.get(algo, 0.0)
    levels = {k: {'returns': rng.normal(300 - 50 * j + shift * (j > 0), 5, 10).tolist()}
              for j, k in enumerate(L.TABLE_LEVELS)}
    (run / 'transfer.json').write_text(json.dumps({
        'format': TRANSFER_FORMAT, 'env': 'Hopper-v5', 'checkpoint_steps': 4000,
        'updates_run': 1000 * (n_learn // 10), 'seconds': 6.0, 'levels': levels}))
    return run


def test_report_writes_the_study_sections(tmp_path):
    rng = np.random.default_rng(0)
    for algo in ('dr', 'plr_robust', 'accel', 'clutr'):
        for seed in range(3):
            _run(tmp_path, algo, seed, rng, learn_share=0.5 if algo == 'plr_robust' else 1.0)
    (tmp_path / 'sweep.json').write_text(json.dumps({
        'started': '2026-01-02T00:00:00+0000', 'wall_s': 50.0, 'invocations': [
            {'started': '2026-01-01T00:00:00+0000', 'wall_s': 200.0,
             'load': {'start': [3, 2, 1], 'end': [5, 4, 3], 'samples': 4, 'min': 3.0,
                      'mean': 4.0, 'max': 5.0, 'cpus': 2}},
            {'started': '2026-01-02T00:00:00+0000', 'wall_s': 50.0, 'load': None}]}))
    runs = [RU.load_run(p) for p in RU.find_runs([tmp_path / 'runs'])]
    rep = R.build_report(runs, tmp_path / 'report', n_resamples=300)
    md = (tmp_path / 'report' / 'report.md').read_text()
    for heading in ('## Probability of improvement over DR', "## The paper's claims, checked",
                    '## Schedule and updates', '## Manifest (study)'):
        assert heading in md
    assert '| Hop | paper Hop |' in md and 'the paper has no table of this level' in md
    assert 'stratified bootstrap' in md and '`scipy.stats.bootstrap`' in md
    # Every claim appears with a verdict; REPAIRED has no runs here.
    for text in ('ACCEL best on levels 2-3', 'REPAIRED best on Hopper (levels 2-3)',
                 'CLUTR lowest (levels 2-3)', 'PLR⊥ the narrowest spread over seeds'):
        assert f'| {text} |' in md
    assert '| **not resolvable at this scale** | no runs of REPAIRED |' in md
    with open(tmp_path / 'report' / 'poi.csv') as f:
        poi = list(csv.DictReader(f))
    assert {(r['algo'], r['task']) for r in poi} == {
        (a, t) for a in ('plr_robust', 'accel', 'clutr') for t in (*S.POI_LEVELS, 'all')}
    accel_l2 = next(r for r in poi if (r['algo'], r['task']) == ('accel', 'level2'))
    assert float(accel_l2['poi']) == 1.0                 # +40 on 3 seeds, rollout sd 5
    with open(tmp_path / 'report' / 'updates.csv') as f:
        counts = {r['run']: r for r in csv.DictReader(f)}
    dr, plr = counts['Hopper-v5_dr_s0'], counts['Hopper-v5_plr_robust_s0']
    # Schedule 1000 / 1000 from 1000 stored steps: DR stored 4000 -> 4 phases, PLR⊥ (half its
    # episodes on new levels, not stored) 2000 -> 2 phases.
    assert (dr['env_steps'], dr['updates'], dr['learn_steps']) == ('4000', '4000', '4000')
    assert (plr['updates'], plr['learn_steps'], plr['source']) == ('2000', '2000',
                                                                   'transfer.json')
    assert plr['learn_steps_approx'] == 'True' and plr['expected_updates'] == '2000'
    assert '| update_interval | 1000 | 1000 | 1000 | 1000 | 16000 |' in md
    manifest = json.loads((tmp_path / 'report' / 'manifest.json').read_text())
    study = manifest['study']
    assert study['train_seconds_sum'] == pytest.approx(1200.0)
    assert study['sweep_wall_s_sum'] == pytest.approx(250.0)
    assert study['commands']['Hopper-v5_dr_s0'] == 'ued-ros train --algo dr --seed 0'
    assert 'mean 4.0 / max 5.0 over 4 samples' in md
    assert '2 invocation(s), wall time 0.07 h\n' in md
    assert rep.tables.cell('level2', 'Hopper-v5', 'accel').run_iqm > \
        rep.tables.cell('level2', 'Hopper-v5', 'dr').run_iqm


def test_sweep_json_keeps_every_invocation(tmp_path):
    path = tmp_path / 'sweep.json'
    path.write_text(json.dumps({'started': 'A', 'wall_s': 10.0}))          # before the list
    assert S.read_sweep_invocations(path) == [{'started': 'A', 'wall_s': 10.0, 'load': None,
                                               'note': ''}]
    path.write_text(json.dumps({'started': 'B', 'invocations': [{'started': 'A',
                                                                 'wall_s': 10.0}]}))
    assert [(i['started'], i.get('note')) for i in S.read_sweep_invocations(path)] == \
        [('A', None), ('B', 'no end recorded')]                            # B was killed
    from ued_ros.cli.sweep import _load_summary

    load = _load_summary([[1.0, 1, 1], None, [3.0, 2, 2]], 30.0)
    assert (load['min'], load['mean'], load['max'], load['samples']) == (1.0, 2.0, 3.0, 2)
    assert load['start'] == [1.0, 1, 1] and load['end'] == [3.0, 2, 2]
    assert _load_summary([None], 30.0) is None


def test_seeds_can_separate_by_hand():
    # Exact chance of a complete separation: 1 / C(n_x + n_y, n_x); 95 % two-sided needs < 2.5 %.
    assert not ST.seeds_can_separate(2, 3)  # 1 / 10
    assert not ST.seeds_can_separate(3, 3)  # 1 / 20
    assert not ST.seeds_can_separate(3, 4)  # 1 / 35 = 2.9 %
    assert ST.seeds_can_separate(4, 4)      # 1 / 70
    assert ST.seeds_can_separate(3, 5)      # 1 / 56
    assert ST.seeds_can_separate(5, 5)      # 1 / 252
    assert not ST.seeds_can_separate(0, 5)


def test_a_complete_separation_of_two_and_three_seeds_is_not_a_verdict():
    # REPAIRED's 2 seeds below all 3 of DR's on levels 2-3: P = 0 with CI [0, 0], yet 1 in 10
    # orderings of 5 seeds is such a separation by chance.
    samples = {}
    for lv in L.TABLE_LEVELS:
        samples[(lv, 'Hopper-v5', 'dr')] = [np.full(10, v) for v in (500.0, 600.0, 700.0)]
        samples[(lv, 'Hopper-v5', 'repaired')] = [np.full(10, v) for v in (100.0, 200.0)]
    t = T.score_tables(samples, n_resamples=200)
    (res,) = S.check_claims(t, [_claim('repaired_best_hopper')], n_resamples=200)
    assert res.details[0]['lo'] == res.details[0]['hi'] == 0.0
    assert res.verdict == S.UNRESOLVED
    assert 'contradicted by the CIs alone' in res.numbers
    assert '2 seed(s) of REPAIRED' in res.numbers
    # With 4 + 4 seeds the same separation is a verdict.
    for lv in L.TABLE_LEVELS:
        samples[(lv, 'Hopper-v5', 'dr')] = [np.full(10, v) for v in (500.0, 600.0, 700.0, 800.0)]
        samples[(lv, 'Hopper-v5', 'repaired')] = [np.full(10, v) for v in (100.0, 200.0, 300.0,
                                                                           400.0)]
    t = T.score_tables(samples, n_resamples=200)
    (res,) = S.check_claims(t, [_claim('repaired_best_hopper')], n_resamples=200)
    assert res.verdict == S.CONTRADICTED


def test_unreadable_episode_lengths_are_counted_and_warned(tmp_path):
    """The episodes.csv fallback of the learning-step count says what it left out."""
    logs = tmp_path / 'logs' / 'protagonist'
    logs.mkdir(parents=True)
    write_csv(logs / 'episodes.csv', ['learn', 'length'],
              [[1, 100], [1, 'x'], [0, 50], [1, 20]])
    with pytest.warns(UserWarning, match=r'1 learn = 1 episode row\(s\) with an unreadable'):
        assert S._episodes_learn_steps(tmp_path, 'protagonist') == (120, 1)
    assert S._episodes_learn_steps(tmp_path, 'antagonist') == (None, 0)


def test_manifest_never_sums_unrecorded_sweep_walls_to_zero():
    """A sweep stopped from outside records no end: its wall time is unknown, not 0 h."""
    base = {'train_seconds_sum': 3600.0, 'train_seconds_runs': 1, 'runs': 1,
            'transfer_eval_seconds_sum': 60.0, 'commits': ['abc'], 'packages': {},
            'commands': {}, 'report_load': {'loadavg': None, 'cpus': 2}}
    killed = {'started': 'A', 'note': 'no end recorded'}
    md = '\n'.join(S._manifest_markdown({**base, 'sweeps': {'s.json': [killed, killed]}}))
    assert '2 invocation(s), wall time not recorded (no invocation recorded its end)' in md
    md = '\n'.join(S._manifest_markdown({**base, 'sweeps': {'s.json': [
        killed, {'started': 'B', 'wall_s': 7200.0}]}}))
    assert '2 invocation(s), wall time 2.00 h over the 1 that recorded a wall time' in md
    # One recorded up to its last progress summary (interrupted None): counted, and said.
    stopped = {'started': 'C', 'wall_s': 1800.0, 'interrupted': None, 'note': 'to its last'}
    md = '\n'.join(S._manifest_markdown({**base, 'sweeps': {'s.json': [
        {'started': 'B', 'wall_s': 7200.0, 'interrupted': False}, stopped]}}))
    assert ('2 invocation(s), wall time 2.50 h (1 of them to their last progress summary: '
            'stopped from outside)') in md
