"""The robot node as a real process: rate, joint names, commands, reset, levels, episodes.

An in-test rclpy node talks to ``robot --ros-args ...`` (the installed console script) the way a
controller does: it reads ``joint_states``, sends ``effort_controller/commands``, calls the
``reset`` service, sets parameters and watches ``robot_episode`` and ``/diagnostics``.
"""

import math
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

from ued_ros.core.levels import level_space  # noqa: E402
from ued_test_helpers import start_node, stop_node  # noqa: E402

pytestmark = pytest.mark.graph

ROBOT = str(pathlib.Path(sys.executable).with_name('robot'))
JOINTS = ['rootx', 'rootz', 'rooty', 'thigh_joint', 'leg_joint', 'foot_joint']
MAX_STEPS = 150


@pytest.fixture
def robot_proc(ros_env, tmp_path):
    log_path = tmp_path / 'robot.log'
    proc = start_node('robot', ros_env, log_path, 'env:=Hopper-v5',
                      f'max_episode_steps:={MAX_STEPS}', ros_args=('-r', '__ns:=/hw'))
    yield proc, log_path
    stop_node(proc)


class Controller:
    """The test's side of the robot: subscriptions, a command publisher, clients."""

    def __init__(self, proc, log_path):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.parameter_client import AsyncParameterClient
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger

        from ued_ros.ros.common import EVENT_QOS

        self.proc, self.log_path = proc, log_path
        self.node = rclpy.create_node('controller', namespace='/hw')
        self.states: list = []
        self.episodes: list = []
        self.diag: dict = {}
        self.node.create_subscription(
            JointState, 'joint_states',
            lambda m: self.states.append((time.monotonic(), m)), 100)
        self.node.create_subscription(msgs.EpisodeResult, 'robot_episode',
                                      self.episodes.append, EVENT_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.Float64MultiArray = Float64MultiArray
        self.cmd_pub = self.node.create_publisher(Float64MultiArray,
                                                  'effort_controller/commands', 10)
        self.reset_client = self.node.create_client(Trigger, 'robot/reset')
        self.Trigger = Trigger
        self.params = AsyncParameterClient(self.node, 'robot')

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            if s.name == '/hw/robot: robot':
                self.diag = {'status_level': s.level, 'message': s.message, 'hardware_id':
                             s.hardware_id, **{kv.key: kv.value for kv in s.values}}

    def log(self) -> str:
        return self.log_path.read_text()[-3000:]

    def spin_until(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.02)
            assert self.proc.poll() is None, self.log()
            value = predicate()
            if value:
                return value
        pytest.fail(f'timed out after {timeout:g} s waiting for {what}\n{self.log()}')

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.02)

    def command(self, values) -> None:
        self.cmd_pub.publish(self.Float64MultiArray(data=[float(v) for v in values]))

    def call_reset(self):
        assert self.reset_client.wait_for_service(timeout_sec=10.0)
        fut = self.reset_client.call_async(self.Trigger.Request())
        return self.spin_until(lambda: fut.result() if fut.done() else None, 10, 'reset')

    def set_param(self, name: str, value):
        from rclpy.parameter import Parameter

        fut = self.params.set_parameters([Parameter(name, value=value)])
        return self.spin_until(lambda: fut.result().results[0] if fut.done() else None, 10,
                               f'set {name}')


def _state_rate(c, seconds: float) -> float:
    """joint_states messages per second, counted over ``seconds`` after the first one."""
    c.spin_until(lambda: c.states, 60, 'joint_states')
    c.states.clear()
    c.spin_for(seconds)
    times = [t for t, _ in c.states]
    return (len(times) - 1) / (times[-1] - times[0])


def test_robot_node(robot_proc):
    proc, log_path = robot_proc
    rclpy.init()
    c = Controller(proc, log_path)
    try:
        # joint_states at ~125 Hz with the model's joint names (rate measured over 3 s).
        rate = _state_rate(c, 3.0)
        assert rate == pytest.approx(125.0, rel=0.2), rate
        msg = c.states[-1][1]
        assert list(msg.name) == JOINTS
        assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 6
        c.spin_until(lambda: c.diag.get('steps'), 5, 'diagnostics')
        assert c.diag['hardware_id'] == 'Hopper-v5'
        assert float(c.diag['achieved_rate_hz']) == pytest.approx(125.0, rel=0.2)
        assert float(c.diag['period_p50_ms']) == pytest.approx(8.0, rel=0.2)

        # Zero effort: episodes end (falls or the short time limit) and are reported.
        first = c.spin_until(lambda: c.episodes, 10, 'an episode result')[0]
        assert first.role == 'robot' and not first.scored
        assert first.terminated or first.truncated
        assert 1 <= first.length <= MAX_STEPS and not first.fault
        assert math.isnan(first.mean_value) and math.isnan(first.l1_value_loss)
        assert dict(zip(first.level.names, first.level.values)) == pytest.approx(
            level_space('Hopper-v5').default_level().as_dict())

        # A command of the wrong length is rejected, counted and logged.
        c.command([1.0, 2.0])
        c.spin_until(lambda: c.diag.get('commands_rejected') == '1', 5, 'rejected count')
        assert 'rejected command' in c.log() and 'allowed: exactly 3' in c.log()
        from diagnostic_msgs.msg import DiagnosticStatus

        assert c.diag['status_level'] == DiagnosticStatus.WARN  # rejected in the window

        # A bad level is refused with the allowed range; a good one waits for the reset.
        result = c.set_param('level', 'gravity=100')
        assert not result.successful
        assert '100' in result.reason and '14.715' in result.reason, result.reason
        assert not c.set_param('drop_prob', 1.5).successful
        assert c.set_param('level', 'level3').successful

        # Reset: episode 0 again, now on level 3 (read back from the model).
        before_reset = len(c.episodes)  # the run's first episode 0 (default level) is older
        response = c.call_reset()
        assert response.success and 'episode 0' in response.message, response.message
        assert 'gear_scale=0.55' in response.message, response.message
        # After the reset the thigh hardly moves without effort...
        c.states.clear()
        c.spin_for(0.1)
        quiet = max(abs(m.velocity[3]) for _, m in c.states)
        # ... and a command is applied: the thigh effort is the command x the level's gear
        # (0.55) and the thigh accelerates.
        c.states.clear()

        def applied():
            c.command([150.0, 0.0, 0.0])
            return [m for _, m in c.states if m.effort[3] > 0.0]

        moving = c.spin_until(applied, 5, 'the command applied')
        assert moving[0].effort[3] == pytest.approx(150.0 * 0.55)
        assert moving[0].effort[:3].tolist() == [0.0, 0.0, 0.0]
        c.spin_for(0.15)
        after = max(abs(m.velocity[3]) for _, m in c.states)
        assert quiet < 0.1 < after, (quiet, after)
        c.command([0.0, 0.0, 0.0])
        ep = c.spin_until(lambda: [e for e in c.episodes[before_reset:]
                                   if e.episode_index == 0], 10, 'episode 0 after the reset')[0]
        assert dict(zip(ep.level.names, ep.level.values)) == pytest.approx(
            level_space('Hopper-v5').make({'gravity': 9.81 * 1.33, 'gear_scale': 0.55}).as_dict())

        # Paused: states keep coming at the rate, the physics stands still.
        assert c.set_param('paused', True).successful
        c.spin_for(0.1)
        c.states.clear()
        c.spin_for(0.5)
        assert len(c.states) >= 0.5 * 125 * 0.7
        positions = np.array([m.position for _, m in c.states])
        assert np.ptp(positions, axis=0).max() == 0.0
        assert c.set_param('paused', False).successful
    finally:
        c.node.destroy_node()
        rclpy.shutdown()
    assert proc.poll() is None, c.log()


@pytest.mark.parametrize('override, named', [
    ('env:=Nope-v5', "'Nope-v5'"),
    ('level:=gravity=100', '14.715'),
    ('joints:=[rootx]', 'not actuated: rootx'),
    ('rate_hz:=0.0', 'rate_hz = 0'),
])
def test_robot_bad_input_exits_2(ros_env, override, named):
    out = subprocess.run([ROBOT, '--ros-args', '-p', override], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    errors = [line for line in out.stderr.splitlines() if line.startswith('error:')]
    assert len(errors) == 1 and named in errors[0], out.stderr


def test_floating_base_odometry(ros_env, tmp_path):
    """Ant: odom in ROS order (x, y, z, w), body-frame twist; joint_states + odom map back to
    a full proprioceptive observation."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from ued_ros.robot.obs_mapping import JointStateMapper, robot_interface

    log_path = tmp_path / 'robot.log'
    with open(log_path, 'w') as log:
        proc = subprocess.Popen([ROBOT, '--ros-args', '-p', 'env:=Ant-v5',
                                 '-p', 'obs_mode:=proprioceptive'],
                                env=ros_env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
    rclpy.init()
    node = rclpy.create_node('odom_probe')
    got: dict = {}
    node.create_subscription(Odometry, 'odom', lambda m: got.setdefault('odom', m), 10)
    node.create_subscription(JointState, 'joint_states', lambda m: got.setdefault('js', m), 10)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(got) < 2:
            rclpy.spin_once(node, timeout_sec=0.05)
            assert proc.poll() is None, log_path.read_text()[-3000:]
        assert len(got) == 2, log_path.read_text()[-3000:]
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)
    odom, js = got['odom'], got['js']
    assert (odom.header.frame_id, odom.child_frame_id) == ('odom', 'base_link')
    q = odom.pose.pose.orientation
    assert q.w > 0.9 and max(abs(q.x), abs(q.y), abs(q.z)) < 0.2  # near upright, w last
    assert q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 == pytest.approx(1.0)
    assert 0.3 < odom.pose.pose.position.z < 1.5
    iface = robot_interface('Ant-v5', 'proprioceptive')
    p, lin, ang = odom.pose.pose.position, odom.twist.twist.linear, odom.twist.twist.angular
    obs = JointStateMapper(iface).observation(
        js.name, js.position, js.velocity, base_position=(p.x, p.y, p.z),
        base_orientation=(q.w, q.x, q.y, q.z), base_linear=(lin.x, lin.y, lin.z),
        base_angular=(ang.x, ang.y, ang.z))
    assert obs.shape == (iface.obs_dim,) and np.isfinite(obs).all()


def test_robot_on_the_users_model(ros_env, tmp_path):
    """``env_options:=[xml_file=...]``: the robot is that model (two-actuator hopper written by
    test_env_options): its joints on joint_states, 2-value commands applied with its gears (a
    3-value command is refused), its rate (frame_skip 4 x 4 ms = 62.5 Hz), its name and sha256
    in /diagnostics; and a bad option or missing file exits 2 naming it."""
    import hashlib

    from ued_test_helpers import write_hopper2

    xml = write_hopper2(tmp_path)
    log_path = tmp_path / 'robot.log'
    proc = start_node('robot', ros_env, log_path, 'env:=Hopper-v5',
                      f"env_options:=['xml_file={xml}']", ros_args=('-r', '__ns:=/hw'))
    rclpy.init()
    c = Controller(proc, log_path)
    try:
        rate = _state_rate(c, 2.0)
        assert rate == pytest.approx(62.5, rel=0.25), rate
        assert list(c.states[-1][1].name) == ['rootx', 'rootz', 'rooty', 'thigh', 'foot']
        c.spin_until(lambda: c.diag.get('model'), 5, 'diagnostics')
        assert c.diag['model'] == 'hopper2.xml'
        assert c.diag['model_sha256'] == hashlib.sha256(xml.read_bytes()).hexdigest()
        # effort = what the motors applied: ctrl x gear (150, 50): a command of 0.5 x range.
        c.command([75.0, -25.0])
        c.spin_until(lambda: c.states and list(c.states[-1][1].effort)[3:] == [75.0, -25.0],
                     5, 'the command applied')
        c.command([1.0, 2.0, 3.0])
        c.spin_until(lambda: c.diag.get('commands_rejected') == '1', 5, 'rejected command')
    finally:
        c.node.destroy_node()
        rclpy.shutdown()
        stop_node(proc)
    for override, named in ((f"env_options:=['xml_file={tmp_path}/none.xml']", 'no such file'),
                            ("env_options:=['healthy_z=1']", "'healthy_z'")):
        out = subprocess.run([ROBOT, '--ros-args', '-p', override], env=ros_env,
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        errors = [line for line in out.stderr.splitlines() if line.startswith('error:')]
        assert len(errors) == 1 and named in errors[0], out.stderr
