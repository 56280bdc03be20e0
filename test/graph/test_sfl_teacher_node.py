"""``teacher --ros-args -p algo:=sfl`` (the console script ``ros2 run ued_ros teacher`` runs):
SFL's cadence over real topics.

The teacher runs alone as the installed console script, with params/algos/sfl.yaml and a tiny
N, K, T given by ``-p``; this test plays simulator and policy for one slot: it asks for each
episode's level on ``protagonist/level_request`` and answers with an ``EpisodeResult`` of that
level. Expected, from SFL's rules by hand: fresh levels (learn=true) until T = 60 training steps
have come back (2 episodes of 40 steps; later training episodes last 5 steps, so no second
round comes), then N x episodes = 3 x 2 scoring episodes (learn=false,
origin scoring, each level twice in a row); a level survives by this test's rule (the first
scoring level survives once of twice: p = 1/2, learnability 1/4; every other one always falls:
0), so the K = 1 buffer is that level and the next replays are it, with learn=true; the scoring
steps are counted apart from the training steps in ``teacher_state``.
"""

import os
import pathlib
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

pytestmark = pytest.mark.graph

from ued_test_helpers import stop_node  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[2]


def _console_script(name):
    path = pathlib.Path(sys.executable).parent / name
    if not path.is_file():
        pytest.skip(f'console script {name} is not installed next to {sys.executable}')
    return str(path)


def test_teacher_console_script_runs_sfl(ros_env, tmp_path):
    from ued_ros.ros.common import EVENT_QOS

    argv = [_console_script('teacher'), '--ros-args', '-r', '__ns:=/ued',
            '--params-file', str(REPO / 'params' / 'algos' / 'sfl.yaml'),
            '-p', 'env:=Hopper-v5', '-p', 'seed:=3', '-p', 'stats_period_s:=0.2',
            '-p', 'algo_config.rebuild_every:=60', '-p', 'algo_config.num_levels:=3',
            '-p', 'algo_config.buffer_size:=1', '-p', 'algo_config.episodes_per_level:=2',
            '-p', f'log_dir:={tmp_path}/logs']
    log_path = tmp_path / 'teacher.log'
    with open(log_path, 'w') as log:
        proc = subprocess.Popen(argv, env=ros_env, stdout=log, stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node('sim_and_policy', namespace='/ued')
    answers, states = {}, []
    node.create_subscription(msgs.LevelAssignment, 'level_assignment',
                             lambda m: answers.setdefault(m.episode_index, m), EVENT_QOS)
    node.create_subscription(msgs.Metrics, 'teacher_state', states.append, EVENT_QOS)
    requests = node.create_publisher(msgs.LevelAssignment, 'protagonist/level_request',
                                     EVENT_QOS)
    results = node.create_publisher(msgs.EpisodeResult, 'protagonist/episode', EVENT_QOS)

    def level_for(k, seconds=60.0):
        end = time.monotonic() + seconds
        while k not in answers and time.monotonic() < end:
            requests.publish(msgs.LevelAssignment(role='protagonist', slot=0, episode_index=k,
                                                  instance=5))
            for _ in range(2):
                rclpy.spin_once(node, timeout_sec=0.05)
            assert proc.poll() is None, log_path.read_text()
        assert k in answers, f'no level for episode {k}\n' + log_path.read_text()
        return answers[k].level

    def observed(n, seconds=30.0):
        end = time.monotonic() + seconds
        while not (states and states[-1].step >= n) and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert states and states[-1].step >= n, f'teacher saw < {n} episodes\n' + \
            log_path.read_text()

    try:
        played, first_scoring, seen = [], None, {}
        for k in range(16):
            level = level_for(k)
            played.append(level)
            if level.origin == 'scoring':
                first_scoring = first_scoring or level.level_id
                n = seen[level.level_id] = seen.get(level.level_id, 0) + 1
                falls = level.level_id != first_scoring or n == 1
            else:
                falls = False
            results.publish(msgs.EpisodeResult(
                role='protagonist', slot=0, episode_index=k, level=level,
                episode_return=10.0, length=(40 if k < 2 else 5) if level.learn else 25,
                terminated=falls, truncated=not falls))
            observed(k + 1)             # the teacher has seen episode k before request k + 1
        origins = [lv.origin for lv in played]
        assert origins[:2] == ['new', 'new'], origins
        assert origins[2:8] == ['scoring'] * 6, origins
        scoring = played[2:8]
        assert not any(lv.learn for lv in scoring) and all(lv.learn for lv in played[:2])
        ids = [lv.level_id for lv in scoring]
        assert ids[0::2] == ids[1::2] and len(set(ids)) == 3, ids
        replays = [lv for lv in played[8:] if lv.origin == 'replay']
        assert replays and all(lv.level_id == first_scoring and lv.learn for lv in replays), (
            origins, [lv.level_id for lv in played],
            (tmp_path / "logs" / "teacher_events.csv").read_text())
        assert {lv.origin for lv in played[8:]} <= {'replay', 'new'}
        # teacher_state: 6 x 25 scoring steps, counted apart from the training steps
        end = time.monotonic() + 10
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
            last = dict(zip(states[-1].names, states[-1].values)) if states else {}
            if last.get('rounds') == 1.0 and last.get('scoring_steps') == 150.0:
                break
        assert last.get('scoring_steps') == 150.0 and last.get('rounds') == 1.0, last
        assert last['learn_steps'] == 2 * 40 + (16 - 8) * 5    # 40 since the rebuild: < T
        assert last['buffer_learnability_mean'] == 0.25
        assert 'algo sfl on Hopper-v5' in log_path.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)
    assert os.path.getsize(tmp_path / 'logs' / 'teacher_events.csv') > 0
