"""Runs trained on different level spaces get their own report rows (``algo@space``)."""

import json

from ued_ros.analysis import figures as F
from ued_ros.analysis import labels as L
from ued_ros.analysis import report as R
from ued_ros.analysis import runs as RU


def _run(root, name, varied=None):
    run = root / name
    run.mkdir()
    (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': 'dr', 'seed': 0,
                                              'steps': 100, 'roles': ['protagonist']}))
    teacher = '' if varied is None else \
        f'/**/teacher:\n  ros__parameters:\n    varied: {json.dumps(varied)}\n'
    (run / 'params.yaml').write_text('/**/policy:\n  ros__parameters:\n    eval_interval: 100\n'
                                     + teacher)
    return RU.load_run(run)


def test_training_space_names_the_preset_or_the_parameters(tmp_path):
    assert R.training_space(_run(tmp_path, 'none')) == ''
    assert R.training_space(_run(tmp_path, 'paper', ['paper'])) == ''
    assert R.training_space(_run(tmp_path, 'explicit', ['gear_scale', 'gravity'])) == ''
    assert R.training_space(_run(tmp_path, 's2r', ['sim2real'])) == 'sim2real'
    # The preset's own names in another order are still the preset.
    assert R.training_space(_run(tmp_path, 's2r_names', [
        'obs_noise_std', 'gear_scale', 'friction_scale', 'mass_scale', 'action_delay'])) == \
        'sim2real'
    assert R.training_space(_run(tmp_path, 'two', ['friction_scale', 'gravity'])) == \
        'friction_scale+gravity'


def test_space_rows_split_an_algorithm_by_level_space(tmp_path):
    runs = R.space_rows([_run(tmp_path, 'a'), _run(tmp_path, 'b', ['sim2real'])])
    assert [r.algo for r in runs] == ['dr', 'dr@sim2real']
    assert runs[1].name == 'Hopper-v5_dr@sim2real_s0'
    assert L.algo_label('dr@sim2real') == 'DR @sim2real'
    assert L.algo_label('plr_robust') == 'PLR⊥'
    # Rows of another space follow their algorithm, in the paper's order.
    assert L._order(['accel', 'dr@sim2real', 'accel@sim2real', 'dr', 'zzz'], L.PAPER_ALGOS) == (
        'dr', 'dr@sim2real', 'accel', 'accel@sim2real', 'zzz')
    assert F._color('dr') != F._color('dr@sim2real')
