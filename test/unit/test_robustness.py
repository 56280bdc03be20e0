"""Robustness over the level box: grid planning, CVaR, summary, report section, CLI."""

import json
import math

import numpy as np
import pytest

from ued_ros.analysis import robustness as R
from ued_ros.core.errors import ConfigError, UnknownNameError
from ued_ros.core.levels import level_space


# --------------------------------------------------------------------------- the grid
def test_default_grid_spans_the_allowed_range_of_the_paper_parameters():
    space = level_space('Hopper-v5')
    grid = R.plan_grid(space)
    assert grid.params == ('gravity', 'gear_scale') and grid.shape == (7, 7)
    assert grid.size == 49 and len(grid.levels(space)) == 49
    g, gear = grid.axes
    assert g[0] == pytest.approx(9.81 * 0.5) and g[-1] == pytest.approx(9.81 * 1.5)
    assert gear[0] == pytest.approx(0.5) and gear[-1] == pytest.approx(1.5)
    assert np.allclose(np.diff(g), 9.81 / 6) and np.allclose(np.diff(gear), 1.0 / 6)
    # The middle point (odd count) is exactly the default: the unmodified env is a grid level.
    assert g[3] == 9.81 and gear[3] == 1.0
    levels = grid.levels(space)
    assert space.default_level() in levels.values()
    corner = levels['gravity=14.715,gear_scale=0.5']
    assert corner['gravity'] == pytest.approx(14.715) and corner['gear_scale'] == 0.5
    assert corner['friction_scale'] == 1.0 and corner['action_delay'] == 0.0  # defaults
    assert R.plan_grid(level_space('Swimmer-v5')).params == ('viscosity', 'gear_scale')


def test_integer_axis_takes_whole_values_and_the_grid_names_any_schema_parameter():
    space = level_space('Hopper-v5')
    grid = R.plan_grid(space, 'friction_scale,action_delay', points=7)
    assert grid.axes[1] == (0.0, 1.0, 2.0, 3.0, 4.0)  # allowed 0..4 periods, 7 points
    assert grid.shape == (7, 5)
    assert R.plan_grid(space, ['action_delay'], points=3).axes == ((0.0, 2.0, 4.0),)
    assert R.plan_grid(space, 'gravity', points=2).axes == ((4.905, 14.715),)


@pytest.mark.parametrize('params, points, error, fragment', [
    ('gravty,gear_scale', 7, UnknownNameError, "'gravty'; allowed: action_delay"),
    ('viscosity', 7, UnknownNameError, "'viscosity'; allowed:"),  # Hopper has no fluid
    ('gravity,gear_scale', 1, ConfigError, '--points 1; allowed: an integer >= 2'),
    ('gravity,gear_scale,mass_scale', 7, ConfigError, 'allowed: one or two'),
    ('gravity,gravity', 7, ConfigError, 'twice'),
    ('gravity,', 7, ConfigError, 'empty name'),
])
def test_bad_grids_name_the_value_and_what_is_allowed(params, points, error, fragment):
    with pytest.raises(error, match=fragment.replace('(', r'\(')):
        R.plan_grid(level_space('Hopper-v5'), params, points)


# --------------------------------------------------------------------------- statistics
def test_cvar_is_the_mean_of_the_worst_ceil_ten_percent_by_hand():
    # 49 levels: ceil(4.9) = 5 worst. Values 1..49 shuffled: worst five 1..5, mean 3.
    values = np.random.default_rng(3).permutation(np.arange(1.0, 50.0))
    assert R.cvar_count(49) == 5
    assert R.cvar(values) == 3.0
    # 12 levels: ceil(1.2) = 2 worst: -4 and 0 -> -2.
    assert R.cvar([5, 0, 7, 9, 3, 8, -4, 6, 1, 2, 10, 11]) == -2.0
    # 30 levels: exactly 3 (the float 0.1 * 30 is 3.0000000000000004, not 4).
    assert R.cvar_count(30) == 3 and R.cvar_count(10) == 1 and R.cvar_count(4) == 1
    assert R.cvar([4.0, 2.0, 8.0, 6.0]) == 2.0  # 4 levels: the single worst
    assert R.cvar([1.0, 2.0, 3.0, 4.0], fraction=0.5) == 1.5


def _synthetic(env='Hopper-v5', means=None, points=3, episodes=2, offset=0.0):
    """A robustness.json body whose level means are ``means`` (row-major over the grid)."""
    space = level_space(env)
    grid = R.plan_grid(space, points=points)
    means = np.arange(grid.size, dtype=float) if means is None else np.asarray(means, float)
    levels = {}
    for (index, name, _), m in zip(grid.cells(), means + offset):
        lv = grid.levels(space)[name]
        levels[name] = {'params': lv.as_dict(), 'index': list(index),
                        'returns': [m - 1.0, m + 1.0][:episodes], 'mean': m}
    default = next(n for n, lv in grid.levels(space).items() if lv == space.default_level())
    return {'format': R.ROBUSTNESS_FORMAT, 'env': env, 'episodes': episodes, 'eval_seed': 10_000,
            'max_episode_steps': None, 'created': 0.0, 'checkpoint_steps': 1,
            'grid': grid.as_dict(space), 'levels': levels,
            'summary': R.summarize(levels, grid.params, levels[default]['mean'])}


def test_summary_of_a_synthetic_grid_by_hand():
    # 3 x 3 grid, gravity outer: means 10, 20, 30 | 40, 50, 60 | 70, 80, 90. Default = centre.
    data = _synthetic(means=[10, 20, 30, 40, 50, 60, 70, 80, 90])
    s = data['summary']
    assert s['levels'] == 9 and s['mean'] == 50.0
    assert s['worst']['mean'] == 10.0
    assert s['worst']['params'] == {'gravity': pytest.approx(4.905), 'gear_scale': 0.5}
    assert s['best']['params'] == {'gravity': pytest.approx(14.715), 'gear_scale': 1.5}
    assert s['cvar_levels'] == 1 and s['cvar'] == 10.0  # ceil(0.9) = 1
    assert s['default_mean'] == 50.0
    assert s['relative_mean'] == 1.0 and s['relative_worst'] == 0.2  # 10 / 50
    nodef = R.summarize(data['levels'], ('gravity', 'gear_scale'), default_mean=0.0)
    assert nodef['relative_mean'] is None


def test_a_current_result_is_recognised_and_a_changed_one_is_not(tmp_path):
    ckpt = tmp_path / 'policy_protagonist.pt'
    ckpt.write_bytes(b'x')
    data = _synthetic()
    data['created'] = ckpt.stat().st_mtime + 1.0
    path = R.write_robustness(tmp_path / 'robustness.json', data)
    grid = R.plan_grid(level_space('Hopper-v5'), points=3)
    assert R.robustness_is_current(path, grid, 2, ckpt)
    assert not R.robustness_is_current(path, grid, 3, ckpt)  # other episodes
    assert not R.robustness_is_current(path, R.plan_grid(level_space('Hopper-v5'), points=5),
                                       2, ckpt)
    assert not R.robustness_is_current(path, grid, 2, ckpt, seed=1)
    assert not R.robustness_is_current(path, grid, 2, ckpt, max_episode_steps=100)
    path.write_text('{broken')
    assert not R.robustness_is_current(path, grid, 2, ckpt)
    with pytest.raises(ValueError, match='not valid JSON'):
        R.load_robustness(path)


# --------------------------------------------------------------------------- report
def test_report_section_tables_and_heatmaps(tmp_path):
    runs = []
    per_seed = {('dr', 0): 0.0, ('dr', 1): 20.0, ('plr', 0): 100.0}
    for (algo, seed), offset in per_seed.items():
        run = tmp_path / f'Hopper-v5_{algo}_s{seed}'
        run.mkdir()
        R.write_robustness(run / 'robustness.json', _synthetic(offset=offset))
        runs.append(('Hopper-v5', algo, run))
    runs.append(('Hopper-v5', 'accel', tmp_path / 'no_result'))
    (tmp_path / 'broken').mkdir()
    (tmp_path / 'broken' / 'robustness.json').write_text('{broken')
    runs.append(('Hopper-v5', 'accel', tmp_path / 'broken'))
    # A result from a checkpoint that was trained on since: said, and left out.
    from ued_ros.core import checkpoint

    stale = tmp_path / 'stale'
    (stale / 'checkpoints').mkdir(parents=True)
    checkpoint.save(stale / 'checkpoints' / 'policy_protagonist.pt', {'steps': 900})
    old = dict(_synthetic(offset=50.0), checkpoint_steps=500,
               created=(stale / 'checkpoints' / 'policy_protagonist.pt').stat().st_mtime - 10)
    R.write_robustness(stale / 'robustness.json', old)
    runs.append(('Hopper-v5', 'accel', stale))
    out = tmp_path / 'report'
    out.mkdir()
    lines, rows, files = R.report_section(runs, out, normalisers={'Hopper-v5': 10.0},
                                         n_resamples=500)
    assert files == [out / 'robustness_Hopper-v5.png']
    assert files[0].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and files[0].stat().st_size > 5000
    by = {r['algo']: r for r in rows}
    assert set(by) == {'dr', 'plr'}
    dr = by['dr']
    # Seed means over levels 0..8: 4 and 24 -> mean 14, / 10 = 1.4; worst 0 and 20 -> 1.0.
    assert dr['seeds'] == 2 and dr['units'] == 'normalised'
    assert dr['mean'] == pytest.approx(1.4) and dr['worst'] == pytest.approx(1.0)
    assert dr['cvar'] == pytest.approx(1.0) and dr['cvar_levels'] == 1
    assert dr['mean_lo'] == pytest.approx(0.4) and dr['mean_hi'] == pytest.approx(2.4)
    assert dr['ci_over'] == 'models'
    assert dr['worst_level'] == 'gravity=4.905,gear_scale=0.5'
    assert by['plr']['seeds'] == 1 and math.isnan(by['plr']['mean_lo'])
    text = '\n'.join(lines)
    assert '## Robustness over the level box' in text and 'ceil(10 % of the levels)' in text
    assert '| DR | 2 | 1.40 [0.40, 2.40] | 1.00 [' in text
    assert '![robustness Hopper-v5](robustness_Hopper-v5.png)' in text
    assert '- left out: `broken`: robustness file' in text  # said, not silently dropped
    assert '- left out: `stale`: robustness.json is stale (computed from the checkpoint at ' \
        '500 steps' in text
    # No normaliser: raw returns.
    _, raw, _ = R.report_section(runs[:1], out)
    assert raw[0]['units'] == 'raw' and raw[0]['mean'] == pytest.approx(4.0)
    assert R.report_section([('Hopper-v5', 'dr', tmp_path / 'no_result')], out) == ([], [], [])


def test_sfl_claim_verdicts_by_the_claims_rule_computed_by_hand():
    # 4 + 4 seeds can separate (1 / C(8, 4) = 1/70 < 2.5 %). SFL's CVaRs all above PLR⊥'s:
    # P(SFL > PLR⊥) = 16/16 = 1, and every bootstrap resample of a complete separation is 1 too.
    sfl = {'cvar': [5.0, 6.0, 7.0, 8.0], 'worst': [0.0, 1.0, 2.0, 3.0]}
    plr = {'cvar': [1.0, 2.0, 3.0, 4.0], 'worst': [4.0, 5.0, 6.0, 7.0]}
    dr = {'cvar': [9.0, 9.0, 9.0, 9.0], 'worst': [9.0, 9.0, 9.0, 9.0]}  # not a rival
    lines, rows = R.sfl_claim('Hopper-v5', {'sfl': sfl, 'plr_robust': plr, 'dr': dr},
                              n_resamples=300)
    by = {(r['statistic'], r['rival']): r for r in rows}
    assert set(by) == {('cvar', 'plr_robust'), ('worst', 'plr_robust')}  # DR is no rival
    assert by['cvar', 'plr_robust']['poi'] == 1.0 and by['cvar', 'plr_robust']['poi_lo'] == 1.0
    assert by['cvar', 'plr_robust']['verdict'] == 'supported'
    # Worst level: SFL's seeds all below (P = 0): contradicted.
    assert by['worst', 'plr_robust']['poi'] == 0.0
    assert by['worst', 'plr_robust']['verdict'] == 'contradicted'
    text = '\n'.join(lines)
    assert '| CVaR@10 % | supported | PLR⊥ 1.00 [1.00, 1.00] |' in text
    assert '| worst level | contradicted | PLR⊥ 0.00 [0.00, 0.00] |' in text
    # 3 + 3 seeds cannot separate at 95 % (1/20 = 5 %): not resolvable, and it says why.
    lines, rows = R.sfl_claim('Hopper-v5', {'sfl': {k: v[:3] for k, v in sfl.items()},
                                            'accel': {k: v[:3] for k, v in plr.items()}},
                              n_resamples=300)
    assert {r['verdict'] for r in rows} == {'not resolvable at this scale'}
    assert '(3 seeds of SFL against 3 of ACCEL)' in '\n'.join(lines)
    # Without SFL there is no claim; without a rival it is not resolvable.
    assert R.sfl_claim('Hopper-v5', {'dr': dr}) == ([], [])
    lines, rows = R.sfl_claim('Hopper-v5', {'sfl': sfl, 'dr': dr})
    assert rows == [] and 'no regret-based curriculum in these runs' in '\n'.join(lines)


def test_report_section_writes_sfl_claim_csv(tmp_path):
    runs = []
    for algo, offsets in (('sfl', (50, 60, 70, 80)), ('plr_robust', (0, 10, 20, 30))):
        for seed, offset in enumerate(offsets):
            run = tmp_path / f'Hopper-v5_{algo}_s{seed}'
            run.mkdir()
            R.write_robustness(run / 'robustness.json', _synthetic(offset=float(offset)))
            runs.append(('Hopper-v5', algo, run))
    out = tmp_path / 'report'
    out.mkdir()
    lines, rows, files = R.report_section(runs, out, n_resamples=300)
    assert out / 'sfl_claim.csv' in files
    text = (out / 'sfl_claim.csv').read_text().splitlines()
    assert text[0].startswith('env,statistic,rival,seeds_sfl,seeds_rival,poi,poi_lo,poi_hi')
    assert len(text) == 3 and all(',supported' in ln for ln in text[1:])
    assert "**SFL's claim on Hopper-v5**" in '\n'.join(lines)


def test_build_report_adds_the_section_and_robustness_csv(tmp_path):
    from ued_ros.analysis.report import build_report
    from ued_ros.analysis.runs import load_run

    run = tmp_path / 'runs' / 'Hopper-v5_dr_s0'
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'checkpoints' / 'policy_protagonist.pt').write_bytes(b'x')
    (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0,
                                              'steps': 10, 'roles': ['protagonist']}))
    (run / 'status.json').write_text(json.dumps({'exit_code': 0}))
    made = (run / 'checkpoints' / 'policy_protagonist.pt').stat().st_mtime
    R.write_robustness(run / 'robustness.json', dict(_synthetic(), created=made + 1.0))
    rep = build_report([load_run(run)], tmp_path / 'report', n_resamples=200)
    assert (tmp_path / 'report' / 'robustness.csv').is_file()
    assert tmp_path / 'report' / 'robustness_Hopper-v5.png' in rep.files
    assert '## Robustness over the level box' in (tmp_path / 'report' / 'report.md').read_text()


# --------------------------------------------------------------------------- real rollouts
def _tiny_run(tmp_path):
    from ued_test_helpers import write_policy_checkpoint

    run = tmp_path / 'InvertedPendulum-v5_dr_s0'
    (run / 'checkpoints').mkdir(parents=True)
    (run / 'run.json').write_text(json.dumps({'env': 'InvertedPendulum-v5', 'algo': 'dr',
                                              'seed': 0, 'steps': 10,
                                              'roles': ['protagonist']}))
    write_policy_checkpoint(run / 'checkpoints' / 'policy_protagonist.pt',
                            env_id='InvertedPendulum-v5')
    return run


def test_cli_writes_robustness_json_and_skips_a_current_one(tmp_path, capsys):
    pytest.importorskip('mujoco')
    from ued_ros.cli.main import main

    run = _tiny_run(tmp_path)
    argv = ['robustness', str(run), '--points', '2', '--episodes', '1',
            '--max-episode-steps', '20']
    assert main(argv) == 0
    assert 'wrote' in capsys.readouterr().out
    data = json.loads((run / 'robustness.json').read_text())
    assert data['format'] == R.ROBUSTNESS_FORMAT and data['env'] == 'InvertedPendulum-v5'
    assert data['grid']['params'] == ['gravity', 'gear_scale'] and data['grid']['shape'] == [2, 2]
    assert len(data['levels']) == 4 and data['algo'] == 'dr'
    for lv in data['levels'].values():
        assert len(lv['returns']) == 1 and 0 < lv['lengths'][0] <= 20
    # 2 points: the default is not on the grid, so it was rolled out on its own.
    assert data['default_level'] == 'default' and data['default_result']['mean'] > 0
    assert data['summary']['levels'] == 4 and data['summary']['cvar_levels'] == 1
    assert data['summary']['cvar'] == min(lv['mean'] for lv in data['levels'].values())
    created = data['created']
    assert main(argv) == 0
    assert 'kept' in capsys.readouterr().out
    assert json.loads((run / 'robustness.json').read_text())['created'] == created


@pytest.mark.parametrize('extra, fragment', [
    (['--points', '1'], '--points 1; allowed: an integer >= 2'),
    (['--episodes', '0'], '--episodes 0; allowed: an integer >= 1'),
    (['--params', 'gravity,viscosity'], "'viscosity'; allowed: action_delay"),
    (['--params', 'gravity,gear_scale,mass_scale'], 'allowed: one or two'),
    (['--jobs', '0'], '--jobs 0; allowed: an integer >= 1'),
])
def test_bad_cli_input_is_one_error_line_and_exit_2(tmp_path, capsys, extra, fragment):
    from ued_ros.cli.main import main

    run = _tiny_run(tmp_path)
    assert main(['robustness', str(run), *extra]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith('error:')]
    assert len(errors) == 1 and fragment in errors[0], err
    assert 'Traceback' not in err
    assert not (run / 'robustness.json').exists()
    assert main(['robustness', str(tmp_path / 'missing')]) == 2
    assert 'does not exist; allowed: a run directory' in capsys.readouterr().err


def test_sweep_worker_evaluates_once_and_then_keeps_the_result(tmp_path, capsys):
    pytest.importorskip('mujoco')
    from ued_ros.cli.robustness import ensure_robustness, evaluate_quiet
    from ued_ros.analysis.runs import load_run

    run = _tiny_run(tmp_path)
    ok, text = evaluate_quiet(str(run), 'protagonist', 2, 1)
    assert ok and text.startswith('robustness: InvertedPendulum-v5 gravity x gear_scale 2 x 2')
    assert R.load_robustness(run)['episodes'] == 1
    assert ensure_robustness([load_run(run)], 'protagonist', 2, 1) == []
    assert 'robustness evaluation of' not in capsys.readouterr().out  # current: nothing to do


def test_sweep_robustness_options():
    from ued_ros.cli.main import build_parser
    from ued_ros.cli.sweep import resolve_scale

    def scale(*argv):
        return resolve_scale(build_parser().parse_args(['sweep', *argv]))

    assert scale('--scale', 'smoke').robustness_points == 0  # off: results stay as they were
    assert scale('--scale', 'cpu').robustness_points == 0
    assert scale('--scale', 'paper').robustness_points == 7
    s = scale('--robustness', '7', '--robustness-episodes', '5')
    assert (s.robustness_points, s.robustness_episodes) == (7, 5)
    with pytest.raises(ConfigError, match='--robustness 1, .*allowed: --robustness 0 .off. or '
                                          '>= 2'):
        scale('--robustness', '1')


def test_a_result_is_current_only_for_the_checkpoint_it_was_computed_from(tmp_path):
    import os

    from ued_ros.core import checkpoint
    from ued_ros.analysis.transfer import computed_from

    ckpt = tmp_path / 'policy_protagonist.pt'
    checkpoint.save(ckpt, {'steps': 500})
    made = ckpt.stat().st_mtime
    result = {'created': made + 1.0, 'checkpoint_steps': 500}
    assert computed_from(result, ckpt)  # the checkpoint is older than the result
    os.utime(ckpt, (made + 5.0, made + 5.0))
    assert computed_from(result, ckpt)  # newer, same policy (copied or re-saved)
    checkpoint.save(ckpt, {'steps': 900})  # trained on: the result is stale
    os.utime(ckpt, (made + 5.0, made + 5.0))
    assert not computed_from(result, ckpt)
    assert computed_from({'created': made + 10.0, 'checkpoint_steps': 500}, ckpt)
    ckpt.write_bytes(b'not a checkpoint')
    os.utime(ckpt, (made + 5.0, made + 5.0))
    assert not computed_from(result, ckpt)
    # nor for a result that recorded no step (-1, the unreadable reading)
    assert not computed_from({'created': made + 1.0, 'checkpoint_steps': -1}, ckpt)
