"""ued_ros.analysis.check: cross-checks of a run's records, on hand-made records (pure)."""

import copy

from ued_ros.analysis.check import RunRecords, check_records

G = '1700000000000'


def _episode(slot, ep, level, origin='new', ret='1.5', gen=G, fault='0'):
    return {'slot': str(slot), 'generation': gen, 'episode_index': str(ep),
            'level_id': str(level), 'origin': origin, 'return': ret, 'fault': fault}


def _level(status, slot, ep, level, origin='new', gen=G):
    return {'role': 'protagonist', 'slot': str(slot), 'generation': gen,
            'episode_index': str(ep), 'status': status, 'level_id': str(level),
            'origin': origin}


def _bag(row):
    return {k: row[k] for k in ('slot', 'generation', 'episode_index', 'level_id', 'origin',
                                'return')}


def _event(kind, level, detail):
    return {'kind': kind, 'level_id': str(level), 'detail': detail}


def _good():
    eps = [_episode(0, 0, 1), _episode(0, 1, 2), _episode(0, 2, 2**61 + 1, 'manual')]
    levels = [_level('assigned', 0, 0, 1), _level('ran', 0, 0, 1),
              _level('assigned', 0, 1, 2), _level('ran', 0, 1, 2),
              _level('assigned', 0, 2, 3), _level('dropped', 0, 2, 3),
              _level('ran', 0, 2, 2**61 + 1, 'manual')]
    events = [_event('new', 1, 'a'), _event('new', 2, 'b'), _event('new', 3, 'c'),
              _event('dropped', 3, 'd'), _event('manual_ignored', 2**61 + 1, 'e')]
    return RunRecords(episodes={'protagonist': eps}, teacher_levels=levels,
                      teacher_events=events, bag_episodes={'protagonist': [_bag(r) for r in eps]},
                      bag_events=copy.deepcopy(events), restarts={'teacher': 0})


def test_consistent_records_agree():
    report = check_records(_good())
    assert report.ok, report.text()
    assert report.counts['protagonist episodes.csv rows'] == 3
    assert report.counts['teacher_levels.csv rows'] == {'assigned': 3, 'dropped': 1, 'ran': 3}


def test_repeated_key_is_a_disagreement():
    rec = _good()
    rec.episodes['protagonist'].append(_episode(0, 0, 1))  # what a restart used to write
    report = check_records(rec)
    assert not report.ok
    assert any("episode keys (slot, generation, episode_index) repeat: ('0', '" + G + "', '0')"
               in p for p in report.problems), report.problems


def test_teacher_record_of_a_level_that_never_ran():
    rec = _good()
    # the old teacher_levels.csv: the displaced assignment looks like the episode's level
    rec.teacher_levels = [r for r in rec.teacher_levels if r['status'] != 'dropped']
    rec.teacher_events = [e for e in rec.teacher_events if e['kind'] != 'dropped']
    rec.bag_events = copy.deepcopy(rec.teacher_events)
    report = check_records(rec)
    assert any('not recorded as dropped' in p and 'assigned 3, ran ' + str(2**61 + 1) in p
               for p in report.problems), report.problems


def test_level_mismatch_and_event_missing_from_the_csv():
    rec = _good()
    rec.teacher_levels[1] = _level('ran', 0, 0, 9)
    rec.teacher_events = [e for e in rec.teacher_events if e['kind'] != 'manual_ignored']
    report = check_records(rec)
    text = '\n'.join(report.problems)
    assert 'episodes.csv 1 new vs teacher 9 new' in text
    assert "teacher events in the bag but not in teacher_events.csv: 1 (('manual_ignored'" in text
    assert 'manual episodes: 1 in episodes.csv, 0 manual_ignored events' in text


def test_bag_and_csv_counts():
    rec = _good()
    rec.bag_episodes['protagonist'].pop()
    rec.bag_episodes['protagonist'][0]['return'] = '2.5'
    report = check_records(rec)
    text = '\n'.join(report.problems)
    assert 'episodes in episodes.csv but not in the bag: 1' in text
    assert 'level or return differs between the bag and episodes.csv' in text


def test_gaps_explained_by_a_teacher_restart_are_notes():
    rec = _good()
    rec.teacher_levels = [r for r in rec.teacher_levels if r['episode_index'] != '1']
    rec.teacher_events = rec.teacher_events[:-1]  # cut back to the teacher's checkpoint
    rec.restarts = {'teacher': 1}
    report = check_records(rec)
    assert report.ok, report.text()
    assert any('without a "ran" row' in n and 'explained: the teacher was restarted' in n
               for n in report.notes), report.notes
    rec.restarts = {}
    assert not check_records(rec).ok


def test_restarts_seen_across_resumed_sessions(tmp_path):
    from ued_ros.analysis.check import load_run

    logs = tmp_path / 'logs' / 'protagonist'
    logs.mkdir(parents=True)
    rows = [_episode(0, 0, 1), _episode(0, 0, 1, gen='1700000009000'), _episode(2, 0, 1)]
    rows[2]['simulator'] = '1'
    for r in rows[:2]:
        r['simulator'] = '0'
    header = list(rows[0])
    (logs / 'episodes.csv').write_text(','.join(header) + '\n' + ''.join(
        ','.join(r[h] for h in header) + '\n' for r in rows))
    (tmp_path / 'proc').mkdir()
    (tmp_path / 'proc' / 'teacher.log').write_text('[INFO] resumed teacher from x\n' * 2)
    (tmp_path / 'proc' / 'protagonist_policy.log').write_text('[INFO] resumed from y at step 4\n')
    for d in ('bag', 'bag_1'):
        (tmp_path / d).mkdir()
    (tmp_path / 'status.json').write_text('{"restarts": {"teacher": 0, "recorder": 0}}')
    rec = load_run(tmp_path, bag=False)
    # status.json (the last session) says none; the directory shows them
    assert rec.restarts == {'teacher': 2, 'recorder': 1, 'protagonist/policy': 1,
                            'protagonist/simulator': 1}


def test_a_displaced_assignment_the_teacher_never_saw():
    # Episode 2 ran the manual level while the teacher was down: no "ran" row, no "dropped" row.
    rec = _good()
    rec.teacher_levels = [r for r in rec.teacher_levels
                          if not (r['episode_index'] == '2' and r['status'] != 'assigned')]
    rec.teacher_events = [e for e in rec.teacher_events if e['kind'] not in ('dropped',
                                                                             'manual_ignored')]
    rec.bag_events = copy.deepcopy(rec.teacher_events)
    rec.restarts = {'teacher': 1}
    report = check_records(rec)
    assert not any('not recorded as dropped' in p for p in report.problems), report.problems
    assert any('unseen by the teacher' in n and 'assigned 3, ran ' + str(2**61 + 1) in n
               and 'explained: the teacher was restarted' in n for n in report.notes), report.notes
    rec.restarts = {}  # with no teacher restart the same records disagree
    assert any('unseen by the teacher' in p for p in check_records(rec).problems)


def test_restarts_seen_in_a_composed_run(tmp_path):
    """A composed run (one process, --composed) logs every node to proc/composed.log."""
    from ued_ros.analysis.check import restarts_seen

    (tmp_path / 'proc').mkdir()
    (tmp_path / 'proc' / 'composed.log').write_text(
        '[INFO] [1.0] [ued.run_1.protagonist.policy]: resumed from /r/p.pt at step 400\n'
        '[INFO] [1.1] [ued.run_1.antagonist.policy]: SAC on Hopper-v5 (antagonist)\n'
        '[INFO] [1.2] [ued.run_1.teacher]: resumed teacher from /r/t.pt (9 episodes observed)\n'
        '[INFO] [2.0] [ued.run_1.protagonist.policy]: resumed from /r/p.pt at step 800\n')
    seen = restarts_seen(tmp_path, {'protagonist': [], 'antagonist': []})
    assert seen == {'teacher': 1, 'protagonist/policy': 2}
