"""The teacher hands out a slot's first level only once its results can reach it.

A teacher process runs alone; this test plays the simulator (level requests for episode 0) and,
later, the policy (a publisher on ``protagonist/episode``). While no policy publishes episode
results the requests go unanswered: Hopper's first episodes end within a second of the start,
and results published before the policy's publisher has matched the teacher's subscription
would be lost on the volatile topic, their levels never scored. Once the publisher has been
there for ``DISCOVERY_SETTLE_S``, the next request is answered.
"""

import time

import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

pytestmark = pytest.mark.graph

from ued_test_helpers import spawn_module, stop_node  # noqa: E402


def test_first_level_waits_for_the_results_link(ros_env, tmp_path):
    from ued_ros.ros.common import DISCOVERY_SETTLE_S, EVENT_QOS

    log_path = tmp_path / 'teacher.log'
    with open(log_path, 'w') as log:
        proc = spawn_module('teacher_node', '/ued', ros_env, log, 'algo:=plr',
                            'env:=Hopper-v5', 'seed:=1')
        rclpy.init()
        node = rclpy.create_node('sim_and_policy', namespace='/ued')
        answers = []
        node.create_subscription(msgs.LevelAssignment, 'level_assignment', answers.append,
                                 EVENT_QOS)
        requests = node.create_publisher(msgs.LevelAssignment, 'protagonist/level_request',
                                         EVENT_QOS)

        def ask_for(seconds):
            """Request episode 0's level every 0.1 s (as a simulator does) for ``seconds``."""
            end = time.monotonic() + seconds
            while time.monotonic() < end and not answers:
                requests.publish(msgs.LevelAssignment(role='protagonist', slot=0,
                                                      episode_index=0, instance=7))
                for _ in range(2):
                    rclpy.spin_once(node, timeout_sec=0.05)
                assert proc.poll() is None, log_path.read_text()

        try:
            # The teacher is up and hears requests once it publishes its state.
            deadline = time.monotonic() + 60
            while (node.count_publishers('/ued/teacher_state') == 0
                   and time.monotonic() < deadline):
                rclpy.spin_once(node, timeout_sec=0.1)
            assert node.count_publishers('/ued/teacher_state') == 1, log_path.read_text()
            ask_for(4.0)
            assert answers == [], 'a first level handed out while no policy can report on it'
            node.create_publisher(msgs.EpisodeResult, 'protagonist/episode', EVENT_QOS)
            linked = time.monotonic()
            ask_for(20.0)
            assert answers, 'no first level after the results link came up\n' \
                + log_path.read_text()
            assert time.monotonic() - linked >= DISCOVERY_SETTLE_S
            first = answers[0]
            assert (first.role, first.slot, first.episode_index, first.instance) \
                == ('protagonist', 0, 0, 7)
            assert first.level.level_id >= 1 and first.level.origin == 'new'
        finally:
            node.destroy_node()
            rclpy.shutdown()
            stop_node(proc)
