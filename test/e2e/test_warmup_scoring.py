"""``policy.score_warmup_episodes: false``: warm-up episodes are reported unscored, and PLR
stores none of their levels (issue 24's third suspect of the PLR⊥ collapse).

During the warm-up (uniform random actions before ``sac.learning_starts`` stored steps) the
critic is untrained, so the value scores of the episodes it plays say nothing about the level.
With the option off, every episode with a step acted in the warm-up is published unscored; the
teacher ignores it (event ``ignored``, ``unscored``), so the buffer holds only levels scored by
a critic that has learned. Episodes wholly after the warm-up are scored as before.

PLR⊥ and ACCEL refuse the option: their students learn only on replays, so their warm-up is
made of replayed levels, and with no level stored it would never end.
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


def test_warmup_episodes_unscored_and_not_stored(ros_env, tmp_path):
    run = tmp_path / 'run'
    out = subprocess.run(
        [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', 'InvertedPendulum-v5',
         '--algo', 'plr', '--steps', '1400', '--scale', 'smoke', '--composed',
         '--no-record', '--num-envs', str(SLOTS), '--run-dir', str(run),
         '--set', f'policy.sac.learning_starts={LEARNING_STARTS}',
         '--set', 'policy.score_warmup_episodes=false'],
        env=ros_env, capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    rows = _rows(run / 'logs' / 'protagonist' / 'episodes.csv')
    assert not any(int(r['fault']) for r in rows)

    def scored(r):
        return math.isfinite(float(r['l1_value_loss']))

    # Ended within the warm-up: unscored. Begun after it (its first step at global step
    # step - length * slots, give or take one lockstep round): scored.
    warm = [r for r in rows if int(r['step']) <= LEARNING_STARTS]
    late = [r for r in rows
            if int(r['step']) - int(r['length']) * SLOTS > LEARNING_STARTS + 2 * SLOTS]
    assert len(warm) >= 10 and len(late) >= 10, (len(warm), len(late))
    assert not any(map(scored, warm)), [r['step'] for r in warm if scored(r)]
    assert all(map(scored, late)), [r['step'] for r in late if not scored(r)]

    # The teacher ignored them: none of their levels entered the buffer.
    events = _rows(run / 'logs' / 'teacher_events.csv')
    kinds = collections.Counter(e['kind'] for e in events)
    unscored_ids = {int(r['level_id']) for r in rows if not scored(r)}
    ignored = {int(e['level_id']) for e in events
               if e['kind'] == 'ignored' and 'unscored' in e['detail']}
    assert unscored_ids and unscored_ids <= ignored, (unscored_ids - ignored, kinds)
    inserted = {int(e['level_id']) for e in events if e['kind'] == 'insert'}
    assert inserted and not inserted & unscored_ids, kinds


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
    assert 'never end' in text and 'allowed: true' in text, text
    assert not (tmp_path / 'run' / 'logs').exists()
