"""deploy-eval's grid, statistics, result file and report section (pure parts)."""

import math

import pytest

from ued_ros.analysis.deploy_eval import (DEPLOY_EVAL_FORMAT, load_result, parse_number_list,
                                      plan_cells, report_section, summarize_cell, write_result)
from ued_ros.analysis.transfer import named_levels
from ued_ros.core.errors import ConfigError
from ued_ros.core.levels import level_space


def test_grid_is_level_x_latency_x_noise_levels_outermost():
    levels = named_levels(level_space('Hopper-v5'))
    cells = plan_cells(levels, [0.0, 10.0, 20.0], [0.0, 0.01])
    assert len(cells) == 4 * 3 * 2
    assert [c.level_name for c in cells[:6]] == ['default'] * 6
    assert cells[1].key == 'default|latency=0|noise=0.01'
    assert cells[-1].key == 'level3|latency=20|noise=0.01'


def test_number_lists_name_the_bad_item():
    assert parse_number_list('0, 10,20', '--latency-ms') == [0.0, 10.0, 20.0]
    with pytest.raises(ConfigError, match="--latency-ms 'ten' is not a number"):
        parse_number_list('0,ten', '--latency-ms')
    with pytest.raises(ConfigError, match=r'--noise -0.1 is outside \[0, inf\]'):
        parse_number_list('-0.1', '--noise')
    with pytest.raises(ConfigError, match='nan'):
        parse_number_list('nan', '--noise')


def test_cell_summary_ratio_by_hand(tmp_path):
    cell = plan_cells(named_levels(level_space('Hopper-v5')), [10.0], [0.0])[2]  # level2
    row = summarize_cell(cell, [900.0, 1100.0], [1000, 1000], [False, False],
                         [1000.0, 1000.0, 1000.0, 1000.0], {'safe_commands': 3})
    assert row['mean'] == 1000.0 and row['lockstep_mean'] == 1000.0
    assert row['ratio'] == 1.0  # 1000 / 1000
    assert 900.0 <= row['ci_low'] <= row['mean'] <= row['ci_high'] <= 1100.0
    assert row['params'] == pytest.approx(level_space('Hopper-v5').make(
        {'gravity': 9.81 * 1.11, 'gear_scale': 0.55}).as_dict())  # the rest at default
    assert row['safe_commands'] == 3
    zero = summarize_cell(cell, [5.0], [3], [True], [0.0])
    assert math.isnan(zero['ratio'])  # undefined against a zero lockstep mean

    result = {'format': DEPLOY_EVAL_FORMAT, 'env': 'Hopper-v5', 'algo': 'dr', 'role':
              'protagonist', 'episodes': 2, 'trigger': 'timer', 'rate_hz': 125.0,
              'cells': [row, zero]}
    write_result(tmp_path / 'deploy_eval.json', result)
    back = load_result(tmp_path)
    assert back['cells'][1]['ratio'] is None  # NaN is written as null
    table = (tmp_path / 'deploy_eval.md').read_text()
    assert '| level2 | 10 | 0 | 1000.0 [' in table and '| 1.00 |' in table


def test_report_section_pools_seeds(tmp_path):
    cell = plan_cells({'default': level_space('Hopper-v5').default_level()}, [0.0], [0.0])[0]
    for seed, (a, b) in enumerate([(100.0, 200.0), (300.0, 400.0)]):
        run = tmp_path / f's{seed}'
        run.mkdir()
        write_result(run / 'deploy_eval.json', {
            'format': DEPLOY_EVAL_FORMAT, 'trigger': 'timer',
            'cells': [summarize_cell(cell, [a, b], [1, 1], [True, False], [250.0])]})
    # A second file of run s1 (e.g. --out deploy_eval_default.json): its episodes join s1's.
    write_result(tmp_path / 's1' / 'deploy_eval_default.json', {
        'format': DEPLOY_EVAL_FORMAT, 'trigger': 'timer',
        'cells': [summarize_cell(cell, [500.0], [1], [False], [250.0])]})
    lines, rows = report_section([('Hopper-v5', 'dr', tmp_path / 's0'),
                                  ('Hopper-v5', 'dr', tmp_path / 's1'),
                                  ('Hopper-v5', 'plr', tmp_path / 'missing')])
    assert len(rows) == 1
    r = rows[0]
    assert r['seeds'] == 2 and r['episodes'] == 5 and r['fell'] == 2
    assert r['mean'] == 300.0  # (100 + 200 + 300 + 400 + 500) / 5
    assert r['lockstep_mean'] == 250.0 and r['ratio'] == 1.2  # 300 / 250
    assert r['ci_over'] == 'models'
    assert any(line.startswith('| Hopper-v5 | DR | timer | default | 0 | 0 | 2 | 300.0')
               for line in lines)
    assert report_section([('Hopper-v5', 'dr', tmp_path / 'missing')]) == ([], [])


def _gap_run(root, name, cells):
    """A run dir whose deploy_eval.json has ``cells``: {(level, latency, noise): returns}."""
    run = root / name
    run.mkdir()
    space = level_space('Hopper-v5')
    out = []
    for (level, lat, noise), returns in cells.items():
        cell = plan_cells({level: space.default_level()}, [lat], [noise])[0]
        out.append(summarize_cell(cell, returns, [1] * len(returns), [False] * len(returns),
                                  [1.0]))
    write_result(run / 'deploy_eval.json', {'format': DEPLOY_EVAL_FORMAT, 'trigger': 'state',
                                            'cells': out})
    return run


def test_gap_section_ratios_by_hand(tmp_path):
    from ued_ros.analysis.deploy_eval import gap_section

    nom, a, b = ('default', 0.0, 0.0), ('default', 8.0, 0.0), ('friction_scale=0.5', 0.0, 0.0)
    # Seed 0: nominal 100, A 50 (ratio 0.5), B 100 (1.0); seed 1: nominal 200 (mean of
    # 150 and 250), A 200 (1.0), B 100 (0.5). Per seed, mean cell = 0.75, worst cell = 0.5.
    s0 = _gap_run(tmp_path, 'dr_s0', {nom: [100.0], a: [50.0], b: [100.0]})
    s1 = _gap_run(tmp_path, 'dr_s1', {nom: [150.0, 250.0], a: [200.0], b: [100.0]})
    # A second row that keeps the nominal return everywhere (ratio 1 in every cell and seed),
    # and a run without the nominal cell, which cannot enter.
    t0 = _gap_run(tmp_path, 'x_s0', {nom: [80.0], a: [80.0], b: [80.0]})
    t1 = _gap_run(tmp_path, 'x_s1', {nom: [90.0], a: [90.0], b: [90.0]})
    lost = _gap_run(tmp_path, 'x_s2', {a: [90.0]})
    lines, rows = gap_section([('Hopper-v5', 'dr', s0), ('Hopper-v5', 'dr', s1),
                               ('Hopper-v5', 'plr@sim2real', t0),
                               ('Hopper-v5', 'plr@sim2real', t1),
                               ('Hopper-v5', 'plr@sim2real', lost)])
    by = {(r['algo'], r['cell']): r for r in rows}
    assert by[('dr', 'default|latency=8|noise=0')]['ratio'] == 0.75  # (0.5 + 1.0) / 2
    assert by[('dr', 'default|latency=0|noise=0')]['return'] == 150.0  # (100 + 200) / 2
    assert by[('dr', 'mean')]['ratio'] == 0.75
    assert by[('dr', 'mean')]['ratio_lo'] == by[('dr', 'mean')]['ratio_hi'] == 0.75
    assert by[('dr', 'worst')]['ratio'] == 0.5
    assert by[('plr@sim2real', 'mean')]['ratio'] == 1.0
    assert by[('plr@sim2real', 'mean')]['seeds'] == 2  # x_s2 has no nominal cell
    assert any(line.startswith('| Hopper-v5 | DR | state | 2 | 2 | 150.0 [') and
               '| 0.75 [0.75, 0.75] | 0.50 [0.50, 0.50] |' in line for line in lines)
    verdict = [line for line in lines if line.startswith('- Hopper-v5')]
    assert verdict and 'PLR⊥' not in verdict[0] and 'PLR @sim2real' in verdict[0]
    assert 'resolved' in verdict[0]  # CI [1, 1] lies above DR's [0.75, 0.75]
    assert 'worst-cell ratio is PLR @sim2real (1.00' in verdict[1] and 'resolved' in verdict[1]
    assert gap_section([('Hopper-v5', 'dr', lost)]) == ([], [])


def test_gap_verdict_says_when_the_scale_cannot_tell(tmp_path):
    from ued_ros.analysis.deploy_eval import gap_section

    nom, a = ('default', 0.0, 0.0), ('default', 16.0, 0.02)
    runs = []
    for algo, ratios in (('dr', (0.2, 0.9)), ('accel', (0.5, 0.8))):
        for seed, r in enumerate(ratios):
            runs.append(('Hopper-v5', algo, _gap_run(tmp_path, f'{algo}_s{seed}',
                                                     {nom: [100.0], a: [100.0 * r]})))
    lines, _ = gap_section(runs)
    verdict = [line for line in lines if line.startswith('- Hopper-v5')][0]
    # ACCEL 0.65 vs DR 0.55 on the mean, but the seed CIs overlap.
    assert 'ACCEL (0.65 [' in verdict and 'cannot tell' in verdict
