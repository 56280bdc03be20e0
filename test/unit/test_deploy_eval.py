"""deploy-eval's grid, statistics, result file and report section (pure parts)."""

import math

import pytest

from ued_ros.core.deploy_eval import (DEPLOY_EVAL_FORMAT, load_result, parse_number_list,
                                      plan_cells, report_section, summarize_cell, write_result)
from ued_ros.core.errors import ConfigError
from ued_ros.core.levels import level_space
from ued_ros.core.transfer import named_levels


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
    assert any(line.startswith('| Hopper-v5 | dr | timer | default | 0 | 0 | 2 | 300.0')
               for line in lines)
    assert report_section([('Hopper-v5', 'dr', tmp_path / 'missing')]) == ([], [])
