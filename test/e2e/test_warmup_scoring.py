"""``policy.score_warmup_episodes: false``: warm-up episodes are reported unscored, and PLR
stores none of their levels (issue 24's third suspect of the PLR⊥ collapse).

During the warm-up (uniform random actions before ``sac.learning_starts`` stored steps) the
critic is untrained, so the value scores of the episodes it plays say nothing about the level.
With the option off, every episode with a step acted in the warm-up is published unscored; the
teacher ignores it (event ``ignored``, ``unscored``), so the buffer holds only levels scored by
a critic that has learned. Episodes wholly after the warm-up are scored as before.

PLR⊥ and ACCEL learn only on replays, so their warm-up is made of replayed levels: they refuse
the option unless the teacher stores the unscored new levels
(``teacher.algo_config.unscored_new_levels: lowest``, at the lowest score, scored when
replayed); then the warm-up ends on those replays and the later episodes are scored.
"""

import collections
import csv
import math
import subprocess
import sys

import pytest

pytest.importorskip('ued_ros_msgs.msg')
pytestmark = [pytest.mark.e2e, pytest.mark.slow]

LEARNING_STARTS = 400
SLOTS = 2


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _train(ros_env, run, algo, steps, *extra):
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'InvertedPendulum-v5',
         '--algo', algo, '--steps', str(steps), '--scale', 'smoke', '--composed',
         '--no-record', '--num-envs', str(SLOTS), '--run-dir', str(run),
         '--set', f'policy.sac.learning_starts={LEARNING_STARTS}',
         '--set', 'policy.score_warmup_episodes=false', *extra],
        env=ros_env, capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    rows = _rows(run / 'logs' / 'protagonist' / 'episodes.csv')
    assert not any(int(r['fault']) for r in rows)
    return rows, _rows(run / 'logs' / 'teacher_events.csv')


def scored(r):
    return math.isfinite(float(r['l1_value_loss']))


def test_warmup_episodes_unscored_and_not_stored(ros_env, tmp_path):
    rows, events = _train(ros_env, tmp_path / 'run', 'plr', 1400)

    # Ended within the warm-up: unscored. Begun after it (its first step at global step
    # step - length * slots, give or take one lockstep round): scored.
    warm = [r for r in rows if int(r['step']) <= LEARNING_STARTS]
    late = [r for r in rows
            if int(r['step']) - int(r['length']) * SLOTS > LEARNING_STARTS + 2 * SLOTS]
    assert len(warm) >= 10 and len(late) >= 10, (len(warm), len(late))
    assert not any(map(scored, warm)), [r['step'] for r in warm if scored(r)]
    assert all(map(scored, late)), [r['step'] for r in late if not scored(r)]

    # The teacher ignored them: none of their levels entered the buffer.
    kinds = collections.Counter(e['kind'] for e in events)
    unscored_ids = {int(r['level_id']) for r in rows if not scored(r)}
    ignored = {int(e['level_id']) for e in events
               if e['kind'] == 'ignored' and 'unscored' in e['detail']}
    assert unscored_ids and unscored_ids <= ignored, (unscored_ids - ignored, kinds)
    inserted = {int(e['level_id']) for e in events if e['kind'] == 'insert'}
    assert inserted and not inserted & unscored_ids, kinds


def test_plr_robust_stores_unscored_levels_at_the_lowest_score(ros_env, tmp_path):
    rows, events = _train(ros_env, tmp_path / 'run', 'plr_robust', 2400,
                          '--set', 'teacher.algo_config.unscored_new_levels=lowest')
    # The warm-up (uniform actions) ended on replays of the unscored levels: the first
    # episodes are unscored, the last ones scored.
    assert not any(map(scored, rows[:20])), [r['step'] for r in rows[:20] if scored(r)]
    assert all(map(scored, rows[-10:])), [r['step'] for r in rows[-10:] if not scored(r)]
    stored = {int(e['level_id']) for e in events
              if e['kind'] == 'insert' and 'unscored: stored at the lowest score' in e['detail']}
    replayed = {int(r['level_id']) for r in rows if r['origin'] == 'replay'}
    assert stored and stored & replayed, (len(stored), len(replayed))
    # A replay of a stored unscored level, once scored, replaces the placeholder score.
    rescored = [e for e in events if e['kind'] == 'replay_scored' and int(e['level_id']) in stored
                and float(e['value']) > 0.0]
    assert rescored, collections.Counter(e['kind'] for e in events)


@pytest.mark.parametrize('algo', ['plr_robust', 'accel'])
def test_refused_where_the_warmup_is_made_of_replays(ros_env, tmp_path, algo):
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'InvertedPendulum-v5',
         '--algo', algo, '--steps', '400', '--scale', 'smoke', '--run-dir',
         str(tmp_path / 'run'), '--set', 'policy.score_warmup_episodes=false'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stdout[-2000:] + out.stderr[-2000:]
    text = out.stdout + out.stderr
    assert 'policy.score_warmup_episodes = false' in text and f'--algo {algo}' in text
    assert "unscored_new_levels = 'ignore'" in text and 'never end' in text, text
    assert 'allowed: true, or unscored_new_levels = lowest' in text, text
    assert not (tmp_path / 'run' / 'logs').exists()
