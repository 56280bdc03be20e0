"""LevelLog (teacher_levels.csv rows), episode keys and generations (pure)."""

import pytest

from ued_ros.core.episodes import episode_key, new_generation
from ued_ros.core.level_log import LevelLog, handed_out_ids
from ued_ros.core.levels import MANUAL_LEVEL_ID_BASE

G = 1_700_000_000_000
V = {'gravity': 9.81}


def _log():
    return LevelLog(clock=lambda: 0.0)


def test_ran_as_assigned_gives_assigned_then_ran():
    log = _log()
    [a] = log.assigned('protagonist', 0, G, 2, 70, 'new', True, 1.5, V)
    assert (a['status'], a['level_id'], a['episode_index'], a['generation']) == \
        ('assigned', 70, 2, G)
    rows = log.ran('protagonist', 0, G, 2, 70, 'new', True, {'gravity': 9.8}, 12.0)
    assert [(r['status'], r['level_id'], r['return']) for r in rows] == [('ran', 70, 12.0)]
    assert log.waiting == 0


def test_manual_level_displaces_the_assignment():
    log = _log()
    log.assigned('protagonist', 1, G, 5, 70, 'new', True, 0.0, V)
    manual = MANUAL_LEVEL_ID_BASE + 7
    rows = log.ran('protagonist', 1, G, 5, manual, 'manual', True, {'gravity': 11.0}, 3.0,
                   reason='manual level: not scored')
    assert [(r['status'], r['level_id']) for r in rows] == [('dropped', 70), ('ran', manual)]
    assert rows[0]['reason'] == f'displaced by manual level {manual} (set from outside the ' \
        'curriculum)'
    assert rows[0]['gravity'] == 9.81 and rows[1]['gravity'] == 11.0
    assert rows[1]['origin'] == 'manual' and rows[1]['reason'] == 'manual level: not scored'


def test_manual_level_run_again_names_the_late_assignment():
    """A slot runs a manual level again when the curriculum's next level came after the reset:
    only the first manual episode displaced its assignment."""
    log = _log()
    manual = MANUAL_LEVEL_ID_BASE + 3
    reasons = []
    for episode, teacher_level in ((5, 70), (6, 71), (7, 72)):
        log.assigned('protagonist', 1, G, episode, teacher_level, 'new', True, 0.0, V)
        rows = log.ran('protagonist', 1, G, episode, manual, 'manual', True, V, 3.0)
        assert [(r['status'], r['level_id']) for r in rows] == [
            ('dropped', teacher_level), ('ran', manual)]
        reasons.append(rows[0]['reason'])
    assert reasons[0] == f'displaced by manual level {manual} (set from outside the curriculum)'
    late = (f'not applied: the episode ran level {manual} (manual) (the assignment came too '
            'late or was not set; the slot repeated its level)')
    assert reasons[1:] == [late, late]
    # Another slot's first episode of the same manual level was displaced by it, and a slot of
    # a restarted simulator (new generation) starts afresh.
    log.assigned('protagonist', 0, G, 9, 80, 'new', True, 0.0, V)
    assert log.ran('protagonist', 0, G, 9, manual, 'manual', True, V, 1.0)[0]['reason'] == \
        reasons[0]
    log.assigned('protagonist', 1, G + 1, 0, 81, 'new', True, 0.0, V)
    assert log.ran('protagonist', 1, G + 1, 0, manual, 'manual', True, V, 1.0)[0][
        'reason'] == reasons[0]


def test_restored_log_knows_the_manual_level_that_ran_last():
    log = _log()
    manual = MANUAL_LEVEL_ID_BASE + 4
    rows = log.assigned('protagonist', 0, G, 1, 5, 'new', True, 0.0, V)
    rows += log.ran('protagonist', 0, G, 1, manual, 'manual', True, V, 1.0)
    again = _log()
    again.restore([{k: str(v) for k, v in r.items()} for r in rows])
    again.assigned('protagonist', 0, G, 2, 6, 'new', True, 0.0, V)
    out = again.ran('protagonist', 0, G, 2, manual, 'manual', True, V, 1.0)
    assert out[0]['reason'].startswith(f'not applied: the episode ran level {manual} (manual)')


def test_late_assignment_and_restart_are_dropped_with_reasons():
    log = _log()
    log.assigned('protagonist', 0, G, 3, 10, 'new', True, 0.0, V)
    rows = log.ran('protagonist', 0, G, 3, 9, 'replay', True, V, 1.0)  # the slot repeated 9
    assert rows[0]['status'] == 'dropped' and 'ran level 9 (replay)' in rows[0]['reason']
    log.assigned('protagonist', 0, G, 4, 11, 'new', True, 0.0, V)
    log.assigned('protagonist', 1, G, 4, 12, 'new', True, 0.0, V)  # another slot: kept
    rows = log.ran('protagonist', 0, G + 5000, 0, 13, 'new', True, V, 1.0)
    assert [(r['status'], r['level_id']) for r in rows] == [('dropped', 11), ('ran', 13)]
    assert f'generation {G} ended, now {G + 5000}' in rows[0]['reason']
    assert log.waiting == 1


def test_restore_rebuilds_the_waiting_assignments():
    log = _log()
    rows = log.assigned('protagonist', 0, G, 1, 5, 'new', True, 0.0, V)
    rows += log.assigned('protagonist', 0, G, 2, 6, 'new', True, 0.0, V)
    rows += log.ran('protagonist', 0, G, 1, 5, 'new', True, V, 1.0)
    as_csv = [{k: str(v) for k, v in r.items()} for r in rows]
    again = _log()
    assert again.restore(as_csv + [{'level_id': '3'}]) == 1  # an old-format row is skipped
    out = again.ran('protagonist', 0, G, 2, MANUAL_LEVEL_ID_BASE + 1, 'manual', True, V, 0.0)
    assert [r['status'] for r in out] == ['dropped', 'ran'] and out[0]['level_id'] == '6'
    assert handed_out_ids(as_csv + out) == [5, 6, 5, 6]  # not the manual id


def test_restored_assignment_of_a_dead_generation_is_not_called_dropped():
    log = _log()
    rows = log.assigned('protagonist', 2, G, 16, 41, 'new', True, 0.0, V)
    again = _log()  # the teacher restarted; the result of episode 16 came while it was down
    assert again.restore([{k: str(v) for k, v in r.items()} for r in rows]) == 1
    again.assigned('protagonist', 2, G, 17, 45, 'new', True, 0.0, V)  # after its restart
    out = again.ran('protagonist', 2, G + 9000, 0, 50, 'new', True, V, 1.0)
    # 17 was handed out by this teacher and never reported: dropped; 16 may have run: no row
    assert [(r['status'], r['level_id']) for r in out] == [('dropped', 45), ('ran', 50)]
    assert 'interrupted or never started' in out[0]['reason']
    assert again.waiting == 0


def test_generations_increase_and_keys_are_checked():
    assert new_generation(now_ns=5_000_000) == 5
    assert new_generation(previous=5, now_ns=5_000_000) == 6  # never equal to the previous
    assert new_generation() > G
    assert episode_key('3', '17', '0') == (3, 17, 0)
    with pytest.raises(ValueError, match="generation = 'x'"):
        episode_key(1, 'x', 2)
    with pytest.raises(ValueError, match='episode_index = -1'):
        episode_key(1, 2, -1)


def test_robot_reset_numbers_from_0_in_a_new_generation():
    from ued_ros.robot.robot_sim import RealTimeRobot

    r = RealTimeRobot('Hopper-v5', max_episode_steps=3)
    try:
        keys = []
        for _ in range(2):  # two numberings: start-up, then a reset mid-episode
            for k in range(7):  # episodes 0 and 1 end, episode 2 is interrupted
                ep = r.step(k * 0.008)
                if ep is not None:
                    keys.append((ep.generation, ep.episode_index))
            r.reset()
        assert [i for _, i in keys] == [0, 1, 0, 1]  # each numbering seeds seed + 0, 1, ...
        assert keys[0][0] == keys[1][0] < keys[2][0] == keys[3][0]
        assert len(set(keys)) == 4  # the episode key never repeats
    finally:
        r.close()


def test_a_request_read_after_its_episode_reported_is_stale():
    """A slot runs in order: its episode (G, 5) reported makes (G, <=5) stale, (G, 6) not."""
    log = _log()
    assert not log.reported('protagonist', 0, G, 0)
    log.ran('protagonist', 0, G, 5, 70, 'new', True, V, 1.0)
    assert log.reported('protagonist', 0, G, 5) and log.reported('protagonist', 0, G, 3)
    assert not log.reported('protagonist', 0, G, 6)
    assert not log.reported('protagonist', 1, G, 5)  # another slot
    assert not log.reported('antagonist', 0, G, 5)  # another role
    assert not log.reported('protagonist', 0, G + 1, 0)  # the slot's simulator restarted
    log.ran('protagonist', 0, G + 1, 0, 71, 'new', True, V, 1.0)
    assert log.reported('protagonist', 0, G, 9)  # an older generation ended


def test_restore_remembers_what_was_reported():
    rows = [{'role': 'protagonist', 'slot': '2', 'generation': str(G), 'episode_index': '4',
             'status': 'ran', 'level_id': '9'},
            {'role': 'protagonist', 'slot': '2', 'generation': str(G), 'episode_index': '5',
             'status': 'assigned', 'level_id': '10'}]
    log = _log()
    assert log.restore(rows) == 1
    assert log.reported('protagonist', 2, G, 4) and not log.reported('protagonist', 2, G, 5)


def test_a_burst_of_late_results_still_finds_every_assignment():
    """Results that lag 20 assignments behind (a loaded policy) still settle each one."""
    log = _log()
    for e in range(20):
        log.assigned('protagonist', 1, G, e, 100 + e, 'new', True, 0.0, V)
    assert log.waiting == 20
    rows = [r for e in range(20) for r in log.ran('protagonist', 1, G, e, 100, 'new', True, V,
                                                   1.0)]
    dropped = [r['episode_index'] for r in rows if r['status'] == 'dropped']
    assert dropped == list(range(1, 20)) and log.waiting == 0
