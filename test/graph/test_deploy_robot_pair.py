"""The deploy node against the robot node, both real processes: faults of the robot side.

Phases: both running (policy commands, deploy diagnostics OK); the robot killed with SIGKILL
mid-episode (deploy sends zero efforts and /diagnostics goes to WARN or ERROR within
``max_state_age_s`` plus a scheduling margin, then ERROR latched past ``state_timeout_s``); a
new robot process (the latch holds: zero efforts although states flow again) and a call of
``/deploy/reset`` (control resumes without restarting deploy). No non-finite command may be
published at any time.
"""

import math
import os
import signal
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')

from ued_test_helpers import start_node, stop_node, write_policy_checkpoint  # noqa: E402

pytestmark = pytest.mark.graph

MAX_AGE = 0.1
"""max_state_age_s of the deploy node here (the default 3 periods is 24 ms: too tight on CI)."""
MARGIN = 0.4
"""Detection slack on a loaded 2-core machine."""
TIMEOUT = 1.0
"""state_timeout_s: an outage longer than this latches ERROR."""


class Observer:
    """In-test node: every effort command and every deploy diagnostics status, timestamped."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray
        from ued_ros_msgs.msg import EpisodeResult

        from ued_ros.ros.common import EVENT_QOS

        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx)
        self.node = rclpy.create_node('pair_observer', context=self.ctx)
        self.exe = SingleThreadedExecutor(context=self.ctx)
        self.exe.add_node(self.node)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.diag: list[tuple[float, int, str]] = []
        self.episodes = []
        self.node.create_subscription(
            Float64MultiArray, 'effort_controller/commands',
            lambda m: self.commands.append((time.monotonic(), np.array(m.data))), 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.node.create_subscription(EpisodeResult, 'robot_episode', self.episodes.append,
                                      EVENT_QOS)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.endswith(': controller'):
                self.diag.append((time.monotonic(), int.from_bytes(s.level, 'little')
                                  if isinstance(s.level, bytes) else int(s.level), s.message))

    def spin_until(self, cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, f'timed out waiting for {what}'
            self.exe.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exe.spin_once(timeout_sec=0.02)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _robot(ros_env, tmp_path, name):
    return start_node('robot', ros_env, tmp_path / f'{name}.log', 'env:=Hopper-v5',
                      'max_episode_steps:=150')


def test_robot_killed_and_restarted_under_a_running_deploy(ros_env, tmp_path):
    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt')
    deploy = start_node('deploy', ros_env, tmp_path / 'deploy.log', f'checkpoint:={ckpt}',
                        'autostart:=true', f'max_state_age_s:={MAX_AGE}',
                        f'state_timeout_s:={TIMEOUT}', 'trigger:=state')
    robot = _robot(ros_env, tmp_path, 'robot1')
    obs = Observer()
    try:
        moving = lambda since: [c for t, c in obs.commands if t > since and np.any(c != 0)]  # noqa
        t0 = time.monotonic()
        obs.spin_until(lambda: len(moving(t0)) > 100 and obs.diag and obs.diag[-1][1] == 0,
                       60.0, 'policy commands from fresh robot states and diagnostics OK')
        obs.spin_until(lambda: obs.episodes, 30.0, 'a robot episode result')
        # Mid-episode: the robot has stepped for a while since its last reset.
        os.killpg(robot.pid, signal.SIGKILL)
        robot.wait(10)
        t_kill = time.monotonic()
        obs.spin_until(lambda: any(t > t_kill and level >= 1 for t, level, _ in obs.diag),
                       MAX_AGE + MARGIN + 2.0, 'deploy diagnostics WARN/ERROR after the kill')
        t_warn = next(t for t, level, _ in obs.diag if t > t_kill and level >= 1)
        assert t_warn - t_kill <= MAX_AGE + MARGIN, f'{t_warn - t_kill:.3f} s to WARN/ERROR'
        # A window of 0.5 s after the detection limit (t_warn may come well before it).
        obs.spin_for(t_kill + MAX_AGE + MARGIN + 0.5 - time.monotonic())
        late = [c for t, c in obs.commands if t > t_kill + MAX_AGE + MARGIN]
        assert len(late) > 10, 'deploy must keep commanding (safe efforts) while blind'
        assert all(np.all(c == 0.0) for c in late), 'safe command is zero effort'

        obs.spin_until(lambda: any(t > t_kill and level == 2 and 'timeout latched' in message
                                   for t, level, message in obs.diag),
                       TIMEOUT + MARGIN + 2.0, 'ERROR latched past state_timeout_s')
        robot = _robot(ros_env, tmp_path, 'robot2')
        t_restart = time.monotonic()
        obs.spin_until(lambda: obs.node.count_publishers('joint_states') >= 1, 60.0,
                       'the new robot to publish joint_states')
        obs.spin_for(2.0)
        # The latch holds: states flow again, the efforts stay zero, the level stays ERROR.
        assert not moving(t_restart), 'a latched deploy node must not re-arm by itself'
        assert obs.diag[-1][1] == 2
        from std_srvs.srv import Trigger

        reset = obs.node.create_client(Trigger, '/deploy/reset')
        obs.spin_until(reset.service_is_ready, 10.0, 'the /deploy/reset service')
        future = reset.call_async(Trigger.Request())
        obs.spin_until(future.done, 10.0, 'the reset answer')
        assert future.result().success, future.result().message
        t_reset = time.monotonic()
        obs.spin_until(lambda: len(moving(t_reset)) > 100
                       and any(t > t_reset and level == 0 for t, level, _ in obs.diag),
                       60.0, 'control to resume on the new robot after the reset')
        assert deploy.poll() is None, 'deploy kept running through the robot restart'
        # Over the whole test: one value per actuated joint, always finite.
        assert all(c.shape == (3,) and np.all(np.isfinite(c)) for _, c in obs.commands)
        assert all(math.isfinite(float(m.episode_return)) for m in obs.episodes)
    finally:
        obs.close()
        stop_node(robot)
        stop_node(deploy)
