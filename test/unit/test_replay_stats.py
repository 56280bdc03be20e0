"""Replay statistics of a run (analysis/replay_stats): expected values computed by hand."""

import json
import math

import pytest

from ued_ros.analysis.replay_stats import box_positions, buffer_trace, concentration


def _ep(level, length, learn=1, origin='replay', **values):
    return {'level_id': str(level), 'length': str(length), 'learn': str(learn),
            'origin': origin, **{f'level.{k}': str(v) for k, v in values.items()}}


def test_learn_step_shares_top_levels_and_effective_number():
    rows = [_ep(1, 40), _ep(1, 20), _ep(2, 30), _ep(3, 10), _ep(4, 100, learn=0)]
    c = concentration(rows)
    # learn steps 100: level 1 60 (0.6), level 2 30 (0.3), level 3 10 (0.1); level 4 unlearned
    assert c['learn_steps'] == 100 and c['distinct_learn_levels'] == 3
    assert c['top1_share'] == pytest.approx(0.6) and c['top10_share'] == pytest.approx(1.0)
    assert c['effective_levels'] == pytest.approx(1 / (0.36 + 0.09 + 0.01))


def test_equal_shares_give_that_many_effective_levels_and_nothing_learned_is_nan():
    assert concentration([_ep(k, 5) for k in range(4)])['effective_levels'] == pytest.approx(4)
    c = concentration([_ep(1, 5, learn=0)])
    assert c['learn_steps'] == 0 and math.isnan(c['top1_share'])


def test_buffer_fill_and_evictions_per_window():
    # Capacity 2; episodes end at steps 10, 20, 30, 40; inserts after episodes 1, 2, 3, and
    # the third insert evicts one level.
    events = [{'episodes': '1', 'kind': 'insert'}, {'episodes': '2', 'kind': 'insert'},
              {'episodes': '2', 'kind': 'replay'}, {'episodes': '3', 'kind': 'insert'},
              {'episodes': '3', 'kind': 'evict'}]
    trace, totals = buffer_trace(events, [10, 20, 30, 40], 2, 20)
    assert [(w['step'], w['size'], w['fill'], w['evictions']) for w in trace] == \
        [(20.0, 2.0, 1.0, 0.0), (40.0, 2.0, 1.0, 1.0)]
    assert totals == {'inserts': 3, 'evictions': 1, 'max_size': 2}  # never 3: same episode
    with pytest.raises(ValueError, match='window = 0'):
        buffer_trace(events, [10], 2, 0)


def test_positions_in_the_box_split_replayed_from_new_levels():
    rows = [_ep(1, 5, gravity=0.5), _ep(2, 5, gravity=9.5), _ep(3, 5, gravity=5.0),
            _ep(4, 5, origin='new', gravity=2.0), _ep(5, 5, origin='dr', gravity=4.0),
            _ep(6, 5, origin='manual', gravity=10.0)]
    p = box_positions(rows, {'gravity': 0.0}, {'gravity': 10.0})['gravity']
    # replay positions 0.05, 0.95, 0.5; new (new and dr, not manual) 0.2, 0.4
    assert p['replay']['n'] == 3 and p['replay']['q50'] == pytest.approx(0.5)
    assert p['replay']['at_low'] == pytest.approx(1 / 3)
    assert p['replay']['at_high'] == pytest.approx(1 / 3)
    assert p['new']['n'] == 2 and p['new']['q50'] == pytest.approx(0.3)
    assert p['new']['at_low'] == 0.0


def test_cli_on_a_run_directory(tmp_path, capsys):
    from ued_ros.cli.main import main

    run = tmp_path / 'run'
    (run / 'logs' / 'protagonist').mkdir(parents=True)
    (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': 'plr_robust',
                                              'seed': 0, 'steps': 40}))
    (run / 'params.yaml').write_text('/**/teacher:\n  ros__parameters:\n    algo_config:\n'
                                     '      capacity: 2\n')
    head = 'step,level_id,origin,learn,length,level.gravity,level.gear_scale\n'
    (run / 'logs' / 'protagonist' / 'episodes.csv').write_text(
        head + '10,1,new,0,10,9.81,1.0\n20,2,new,0,10,9.81,1.0\n30,1,replay,1,10,9.81,1.0\n')
    (run / 'logs' / 'teacher_events.csv').write_text(
        'time,episodes,kind,level_id,value,detail\n0,1,insert,1,0,\n0,2,insert,2,0,\n')
    assert main(['replay-stats', str(tmp_path), '--json', str(tmp_path / 's.json')]) == 0
    text = capsys.readouterr().out
    assert '| Hopper-v5_plr_robust_s0 | 30 | 3 | 0.33 | 10 | 1 | 1.00 | 1.00 | 1.0 | 2 | 2 | 0 |' \
        in text, text
    [s] = json.loads((tmp_path / 's.json').read_text())
    assert s['buffer'][-1]['fill'] == 1.0
    assert main(['replay-stats', str(tmp_path), '--window', '-5']) == 2
    assert '--window -5' in capsys.readouterr().err


def test_cli_names_runs_of_the_same_name_by_their_directory(tmp_path, capsys):
    from ued_ros.cli.main import main

    for variant in ('default', 'cap200'):
        run = tmp_path / variant / 'runs' / 'Hopper-v5_plr_robust_s0'
        (run / 'logs' / 'protagonist').mkdir(parents=True)
        (run / 'run.json').write_text(json.dumps({'env': 'Hopper-v5', 'algo': 'plr_robust',
                                                  'seed': 0, 'steps': 10}))
        (run / 'logs' / 'protagonist' / 'episodes.csv').write_text(
            'step,level_id,origin,learn,length\n10,1,replay,1,10\n')
    assert main(['replay-stats', str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert '| cap200/runs/Hopper-v5_plr_robust_s0 |' in text
    assert '| default/runs/Hopper-v5_plr_robust_s0 |' in text
