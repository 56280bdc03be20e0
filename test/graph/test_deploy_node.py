"""The ``deploy`` node as a real process, driven by JointStates from an in-test rclpy node.

The test node publishes Hopper joint states with the default reliable QoS (as a robot would)
and records every effort command and every /diagnostics status. Phases: normal (policy
commands at ~125 Hz, equal to the pure controller's), robot silent (zero commands and
WARN/ERROR within ``max_state_age_s`` plus a margin), resumed, NaN state, missing joint
(ERROR naming it), reordered names (the same command). No non-finite command is accepted at
any time. Bad input makes the process exit with code 2 and one ``error:`` line.
"""

import math
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

pytestmark = pytest.mark.graph

from ued_test_helpers import start_node, stop_node, write_policy_checkpoint  # noqa: E402

DEPLOY = str(pathlib.Path(sys.executable).with_name('deploy'))
MAX_AGE = 0.1
"""max_state_age_s of the test (3 control periods, 24 ms, is too tight on a shared 2-core CI)."""
MARGIN = 0.4
"""Slack on top of MAX_AGE for detection (scheduling on a loaded machine)."""
START_TIMEOUT = 60.0


def start_deploy(env, tmp_path, name, *params):
    """The deploy node with autostart (configure + activate at start) and the soft start off,
    so that its commands equal the pure controller's from the first one."""
    return start_node('deploy', env, tmp_path / f'{name}.log', 'autostart:=true',
                      'soft_start_s:=0.0', *params)


class Robot:
    """In-test stand-in for a robot's state publisher, plus recorders of commands/diagnostics."""

    def __init__(self, rate_hz: float):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, QoSReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from ued_ros.ros.common import EVENT_QOS

        self.node = rclpy.create_node('fake_robot')
        self.JointState = JointState
        self.pub = self.node.create_publisher(JointState, 'joint_states', 10)  # reliable
        self.commands: list[tuple[float, tuple[float, ...]]] = []
        self.diags: list[tuple[float, int, str, dict, str, str]] = []
        reliable = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE)
        self.node.create_subscription(
            Float64MultiArray, 'effort_controller/commands',
            lambda m: self.commands.append((time.monotonic(), tuple(m.data))), reliable)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, EVENT_QOS)
        self.state: 'tuple[list[str], list[float], list[float]] | None' = None
        self.sent = 0
        self.node.create_timer(1.0 / rate_hz, self._publish)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.endswith(': controller'):
                self.diags.append((time.monotonic(), s.level[0], s.message,
                                   {kv.key: kv.value for kv in s.values}, s.name,
                                   s.hardware_id))

    def _publish(self):
        if self.state is None:
            return
        names, pos, vel = self.state
        msg = self.JointState(name=names, position=pos, velocity=vel)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
        self.sent += 1

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)

    def spin_until(self, predicate, timeout: float, what: str, proc=None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)
            if predicate():
                return time.monotonic()
            if proc is not None and proc.poll() is not None:
                pytest.fail(f'deploy exited with {proc.returncode} while waiting for {what}:\n'
                            f'{proc.log.read_text()[-3000:]}')
        pytest.fail(f'timed out after {timeout:g} s waiting for {what}; last commands '
                    f'{self.commands[-3:]}, last diagnostics {self.diags[-2:]}')

    def commands_since(self, t: float):
        return [c for tc, c in self.commands if tc >= t]

    def close(self):
        self.node.destroy_node()


def expected_command(ckpt, names, pos, vel):
    """The pure controller's command for one state (what the node must send), with the node's
    default safety rules (soft start off, as start_deploy passes)."""
    from ued_ros.robot.deploy import DeployController, load_deploy_policy
    from ued_ros.robot.safety import SafetyConfig, WatchdogConfig

    controller = DeployController(load_deploy_policy(ckpt), safety=SafetyConfig(soft_start_s=0.0),
                                  watchdog=WatchdogConfig())
    controller.joint_state(names, pos, vel, 0.0)
    command = controller.tick(0.0)
    assert command.reason is None
    return np.array(command.effort)


@pytest.fixture
def hopper_ckpt(tmp_path):
    return write_policy_checkpoint(tmp_path / 'checkpoints' / 'policy_protagonist.pt')


def test_deploy_node_commands_watchdog_and_diagnostics(ros_env, tmp_path, hopper_ckpt):
    from ued_ros.robot.obs_mapping import robot_interface

    iface = robot_interface('Hopper-v5')
    names = list(iface.joints)
    rng = np.random.default_rng(0)
    pos = (rng.normal(0.0, 0.3, 6) + [0, 1.25, 0, 0, 0, 0]).tolist()
    pos[3] = -abs(pos[3])  # the thigh inside its range [-150 deg, 0]: no position limit acts
    vel = rng.normal(0.0, 1.0, 6).tolist()
    expected = expected_command(hopper_ckpt, names, pos, vel)
    assert np.all(expected != 0.0)
    zero = np.zeros(3)

    proc = start_deploy(ros_env, tmp_path, 'deploy', f'checkpoint:={hopper_ckpt}',
                        'env:=Hopper-v5', f'max_state_age_s:={MAX_AGE}', 'state_timeout_s:=30.0',
                        'diagnostics_period_s:=0.5')
    rclpy.init()
    robot = Robot(125.0)
    try:
        def is_policy(c):
            return np.allclose(c, expected, rtol=0, atol=1e-9)

        def is_zero(c):
            return np.array_equal(c, zero)

        # Before any state: zero commands and, after max_state_age_s, ERROR.
        robot.spin_until(lambda: robot.commands and robot.diags and robot.diags[-1][1] == 2,
                         START_TIMEOUT, 'zero commands and ERROR before the first state', proc)
        assert all(is_zero(c) for _, c in robot.commands)
        assert 'no state received' in robot.diags[-1][2]
        assert robot.diags[-1][4] == '/deploy: controller'
        assert robot.diags[-1][5] == 'Hopper-v5'

        # 1. Normal: policy commands at ~125 Hz, diagnostics OK.
        robot.state = (names, pos, vel)
        t0 = robot.spin_until(lambda: robot.commands and is_policy(robot.commands[-1][1]), 10.0,
                              'the first policy command', proc)
        robot.spin_until(lambda: robot.diags[-1][1] == 0, 5.0, 'diagnostics OK', proc)
        robot.spin(3.0)
        normal = [(tc, c) for tc, c in robot.commands if tc >= t0]
        assert all(len(c) == 3 for _, c in normal)
        policy_share = sum(is_policy(c) for _, c in normal) / len(normal)
        assert policy_share > 0.9, policy_share
        span = normal[-1][0] - normal[0][0]
        received_hz = (len(normal) - 1) / span
        assert 80.0 < received_hz < 170.0, received_hz
        ok = [d for d in robot.diags if d[1] == 0 and d[0] > t0 + 1.0]
        assert ok, robot.diags[-3:]
        values = ok[-1][3]
        rate, p50, p99 = (float(values[k]) for k in ('achieved_rate_hz', 'period_p50_ms',
                                                     'period_p99_ms'))
        assert 80.0 < rate < 170.0 and 6.0 < p50 < 10.0 and p99 < 60.0, values
        assert values['trigger'] == 'timer' and values['rate_hz'] == '125'
        print(f'\ndeploy at 125 Hz: achieved {rate:.1f} Hz (diagnostics), received '
              f'{received_hz:.1f} Hz, period p50 {p50:.3f} ms, p99 {p99:.3f} ms')

        # 2. The robot goes silent: zero commands and WARN/ERROR within max_state_age_s.
        robot.state = None
        t_stop = time.monotonic()
        t_zero = robot.spin_until(lambda: is_zero(robot.commands[-1][1]), 5.0,
                                  'zero commands after the robot stopped', proc)
        t_warn = robot.spin_until(lambda: robot.diags[-1][0] > t_stop and robot.diags[-1][1] >= 1,
                                  5.0, 'WARN/ERROR after the robot stopped', proc)
        assert t_zero - t_stop < MAX_AGE + MARGIN, t_zero - t_stop
        assert t_warn - t_stop < MAX_AGE + MARGIN, t_warn - t_stop
        assert 'stale' in robot.diags[-1][2]
        robot.spin(0.5)
        assert all(is_zero(c) for c in robot.commands_since(t_zero))

        # 3. Resumed: policy commands again.
        robot.state = (names, pos, vel)
        robot.spin_until(lambda: is_policy(robot.commands[-1][1]), 5.0,
                         'policy commands after resuming', proc)

        # 4. A NaN state: safe (zero) commands, ERROR.
        bad = list(pos)
        bad[4] = math.nan
        robot.state = (names, bad, vel)
        t_nan = robot.spin_until(lambda: is_zero(robot.commands[-1][1]), 5.0,
                                 'zero commands for a NaN state', proc)
        robot.spin_until(lambda: robot.diags[-1][1] == 2 and 'non_finite' in robot.diags[-1][2],
                         5.0, 'ERROR diagnostics for a NaN state', proc)
        robot.spin(0.3)
        assert all(is_zero(c) for c in robot.commands_since(t_nan))

        # 5. A missing joint: zero commands and ERROR naming it.
        robot.state = (names[:5], pos[:5], vel[:5])
        robot.spin_until(lambda: is_zero(robot.commands[-1][1]) and robot.diags[-1][1] == 2
                         and 'foot_joint' in robot.diags[-1][2], 5.0,
                         'ERROR diagnostics naming the missing joint', proc)
        t_missing = time.monotonic()
        robot.spin(0.3)
        assert all(is_zero(c) for c in robot.commands_since(t_missing))
        # The count is of safe commands sent: a periodic message published between the state's
        # arrival and the next command names the joint with a count of 0 (seen in CI), the next
        # one (diagnostics_period_s 0.5 here) counts them.
        robot.spin_until(lambda: int(robot.diags[-1][3]['safe_missing_joints']) > 0, 3.0,
                         'diagnostics counting the missing-joint safe commands', proc)

        # 6. Reordered names (and an extra joint): the same command as in model order.
        order = [5, 2, 0, 4, 1, 3]
        robot.state = ([names[i] for i in order] + ['camera_tilt'],
                       [pos[i] for i in order] + [0.5], [vel[i] for i in order] + [0.0])
        t_re = robot.spin_until(lambda: is_policy(robot.commands[-1][1]), 5.0,
                                'the policy command for reordered names', proc)
        robot.spin(0.5)
        after = robot.commands_since(t_re)
        assert sum(is_policy(c) for c in after) / len(after) > 0.9
        robot.spin_until(lambda: robot.diags[-1][1] == 0, 5.0, 'diagnostics OK again', proc)
        final = robot.diags[-1][3]
        assert int(final['safe_stale']) > 0 and int(final['safe_non_finite']) > 0

        # Over the whole test: every command finite, of the right length, within limits.
        all_commands = np.array([c for _, c in robot.commands])
        assert all_commands.shape[1] == 3
        assert np.all(np.isfinite(all_commands))
        assert np.all(np.abs(all_commands) <= 200.0 + 1e-9)    # Hopper gear 200, ctrl +-1
        assert proc.poll() is None, proc.log.read_text()[-3000:]
    finally:
        robot.close()
        rclpy.shutdown()
        stop_node(proc)
    assert proc.returncode in (0, 130, -15), proc.log.read_text()[-3000:]


def test_deploy_node_state_trigger(ros_env, tmp_path, hopper_ckpt):
    """trigger:=state acts on each arriving state; the timer alone sends safe commands."""
    from ued_ros.robot.obs_mapping import robot_interface

    names = list(robot_interface('Hopper-v5').joints)
    pos, vel = [0.0, 1.25, 0.0, -0.1, -0.1, 0.2], [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    expected = expected_command(hopper_ckpt, names, pos, vel)
    proc = start_deploy(ros_env, tmp_path, 'deploy_state', f'checkpoint:={hopper_ckpt}',
                        'trigger:=state', f'max_state_age_s:={MAX_AGE}', 'safe_command:=hold',
                        'state_timeout_s:=30.0',
                        'joints:=[foot_joint, leg_joint, thigh_joint]')
    rclpy.init()
    robot = Robot(40.0)
    try:
        robot.spin_until(lambda: robot.commands, START_TIMEOUT, 'the first (safe) command', proc)
        robot.state = (names, pos, vel)
        t0 = robot.spin_until(
            lambda: np.allclose(robot.commands[-1][1], expected[::-1], rtol=0, atol=1e-9),
            10.0, 'the policy command in foot, leg, thigh order', proc)
        sent0 = robot.sent
        robot.spin(2.0)
        got = len(robot.commands_since(t0))
        # One command per state: at the robot's 40 Hz, not the control timer's 125 Hz.
        assert 0.7 * (robot.sent - sent0) <= got <= 1.3 * (robot.sent - sent0) + 2, \
            (got, robot.sent - sent0)
        robot.state = None
        t_stop = time.monotonic()
        robot.spin_until(lambda: robot.diags and robot.diags[-1][0] > t_stop
                         and robot.diags[-1][1] >= 1, 5.0, 'WARN after the robot stopped', proc)
        robot.spin(max(0.0, t_stop + MAX_AGE + MARGIN + 1.0 - time.monotonic()))
        held = robot.commands_since(t_stop + MAX_AGE + MARGIN)
        assert len(held) > 40, len(held)   # the watchdog commands at the timer's 125 Hz
        assert all(np.allclose(c, expected[::-1], rtol=0, atol=1e-9) for c in held)  # hold
        assert robot.diags[-1][3]['trigger'] == 'state'
    finally:
        robot.close()
        rclpy.shutdown()
        stop_node(proc)


def test_deploy_node_bad_input_is_one_clear_error(ros_env, tmp_path, hopper_ckpt):
    corrupt = tmp_path / 'corrupt.pt'
    corrupt.write_bytes(b'PK\x03\x04 truncated')
    from ued_test_helpers import write_hopper2

    other = write_hopper2(tmp_path)
    cases = {
        # Another model than the checkpoint's (Gymnasium's hopper.xml: recorded by none here).
        'other_model': ([f'checkpoint:={hopper_ckpt}', f"env_options:=['xml_file={other}']"],
                        'this deploy node was started with hopper2.xml sha256'),
        'bad_env_option': ([f'checkpoint:={hopper_ckpt}', "env_options:=['healthy_z=1']"],
                           "'healthy_z'"),
        'unknown_env': ([f'checkpoint:={hopper_ckpt}', 'env:=Nope-v5'], "'Nope-v5'"),
        'other_env': ([f'checkpoint:={hopper_ckpt}', 'env:=Walker2d-v5'], "'Walker2d-v5'"),
        'corrupt': ([f'checkpoint:={corrupt}'], str(corrupt)),
        'missing': ([f'checkpoint:={tmp_path / "nope.pt"}'], 'nope.pt'),
        'negative_rate': ([f'checkpoint:={hopper_ckpt}', 'rate_hz:=-1.0'], '-1.0'),
        'watchdog_order': ([f'checkpoint:={hopper_ckpt}', 'hold_after_s:=0.5',
                            'max_state_age_s:=0.1'], 'hold_after_s'),
        'effort_limit_too_big': ([f'checkpoint:={hopper_ckpt}',
                                  'effort_limits:=[500.0, 10.0, 10.0]'], 'effort_limits'),
        'effort_limit_count': ([f'checkpoint:={hopper_ckpt}', 'effort_limits:=[10.0, 10.0]'],
                               'effort_limits has 2 values'),
        'bad_margin': ([f'checkpoint:={hopper_ckpt}', 'position_limit_margin:=0.9'], '0.9'),
        'bad_joint': ([f'checkpoint:={hopper_ckpt}', 'joints:=[thigh_joint, knee]'], 'knee'),
        'no_checkpoint': ([], 'checkpoint'),
    }
    procs = {name: start_deploy(ros_env, tmp_path, name, *params)
             for name, (params, _) in cases.items()}
    failures = []
    for name, proc in procs.items():
        try:
            code = proc.wait(120)
        except subprocess.TimeoutExpired:
            stop_node(proc)
            code = 'timeout'
        text = proc.log.read_text()
        errors = [line for line in text.splitlines() if line.startswith('error:')]
        fragment = cases[name][1]
        if code != 2 or len(errors) != 1 or fragment not in errors[0] or 'Traceback' in text:
            failures.append(f'{name}: exit {code}, output:\n{text[-2000:]}')
    assert not failures, '\n'.join(failures)
