"""The ``deploy`` node: a trained policy driving a robot through standard ROS interfaces.

A thin shell around :class:`ued_ros.robot.deploy.DeployController` (policy, watchdog and
statistics live there, pure and unit-tested)::

    deploy --ros-args -p checkpoint:=runs/Hopper-v5_dr_s0/checkpoints/policy_protagonist.pt

Topics (relative names, remappable):

- subscribes ``joint_states`` (sensor_msgs/JointState; matched by joint name, any order, extra
  joints ignored) and, for floating-base envs (Ant, Humanoid), ``odom`` (nav_msgs/Odometry:
  pose in the world frame, orientation x, y, z, w; twist in the child/body frame). Both use
  the sensor-data QoS (best effort, keep last 1, volatile): a best-effort subscription matches
  a robot publishing with the default reliable QoS as well as a best-effort one, and depth 1
  hands the controller only the newest state;
- publishes ``effort_controller/commands`` (std_msgs/Float64MultiArray, reliable, depth 10 as
  ros2_control's forward_command_controller subscribes; empty layout, ``data`` = one effort
  per name of the ``joints`` parameter, in joint units: N m for hinges, N for slides);
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, absolute name): one status
  ``'<fully qualified node name>: controller'``, hardware_id = env, level OK (commanding from
  fresh states), WARN (state older than ``max_state_age_s``, or safe commands in the last
  diagnostics period), ERROR (no state for longer than ``max_state_age_s`` after start, or the
  newest state lacks joints or is non-finite / malformed). Values: ``achieved_rate_hz``,
  ``period_p50_ms``, ``period_p99_ms``, ``period_max_ms``, ``state_age_ms``, ``commands``,
  ``policy_commands``, ``safe_commands``, ``safe_<reason>`` for each reason of
  :data:`ued_ros.robot.deploy.SAFE_REASONS`, ``trigger``, ``rate_hz``. Published every
  ``diagnostics_period_s`` and at once when the level changes (checked at every control
  tick), so a dead robot shows WARN/ERROR within ``max_state_age_s`` plus one control period.

Times (state receive times, control ticks, state age) are this process's monotonic clock, so
the watchdog neither trusts the robot's header stamps nor jumps with the wall clock.

Exit codes (``run_node``): 2 with one ``error:`` line for bad input (a missing or corrupt
checkpoint, another env or obs_mode than the checkpoint's, an env that cannot be deployed,
unknown/missing/repeated joints, a negative rate), 0 on a clean stop.
"""

from __future__ import annotations

import functools
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ued_ros.robot.deploy import (LEVEL_OK, LEVEL_WARN, SAFE_COMMANDS, TRIGGERS, DeployController,
                                 load_deploy_policy)
from ued_ros.core.errors import ConfigError, UnknownNameError
from ued_ros.core.procs import set_realtime_priority
from ued_ros.ros.common import CONTROL_QOS, EVENT_QOS, declare_param, now_msg, run_node

__all__ = ['DeployNode', 'SENSOR_QOS', 'COMMAND_QOS', 'main']

SENSOR_QOS = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.BEST_EFFORT,
                        history=QoSHistoryPolicy.KEEP_LAST,
                        durability=QoSDurabilityPolicy.VOLATILE)
"""Robot state subscriptions: best effort (matches reliable and best-effort publishers)."""
COMMAND_QOS = CONTROL_QOS
"""Effort commands: reliable (ros2_control's command subscription is reliable)."""
_MAX_RATE_HZ = 10_000.0
_LOG_THROTTLE_S = 2.0


def _check_positive(name: str, value: float, default: str) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f'parameter {name} = {value!r}; allowed: a finite value > 0 '
                          f'(default: {default})')


class DeployNode(Node):
    """Drive a robot with a policy checkpoint (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('deploy', **kwargs)
        declare = functools.partial(declare_param, self)
        checkpoint = declare('checkpoint', '', 'policy checkpoint file (checkpoints/'
                             'policy_<role>.pt of a run); required')
        env = declare('env', '', "environment id; '' = the checkpoint's, otherwise it must be "
                      "the checkpoint's")
        obs_mode = declare('obs_mode', '', "observation mode (full, proprioceptive); '' = the "
                           "checkpoint's")
        joints = declare('joints', Parameter.Type.STRING_ARRAY,
                         'command order of effort_controller/commands: each actuated joint '
                         "once; empty = the env's actuated joints in actuator order",
                         kind=ParameterType.PARAMETER_STRING_ARRAY)
        joints = list(joints or [])
        safe = declare('safe_command', 'zero', "command without a good state: 'zero' efforts "
                       "or 'hold' the last policy command")
        trigger = declare('trigger', 'timer', "'timer': act on the newest state at each "
                          "control tick; 'state': act when a new joint_states arrives (the "
                          'timer then only runs the watchdog)')
        rt = declare('realtime_priority', 0, 'SCHED_FIFO priority of the control loop (1-99, '
                     'as ros2_control uses 50; needs CAP_SYS_NICE), 0: normal scheduling',
                     ints=(0, 99))
        self.rt_note = set_realtime_priority(rt)
        if self.rt_note:
            self.get_logger().warning(self.rt_note)
        autostart = declare('autostart', True, 'true: command as soon as a state arrives (the '
                            'only mode of this node, which is not a lifecycle node; '
                            'deploy.launch.py passes its autostart argument here)')
        if not autostart:
            raise ConfigError('parameter autostart is false; allowed: true (this deploy node '
                              'is not a lifecycle node: it commands as soon as it has a state)')
        diag_period = declare('diagnostics_period_s', 1.0, 'seconds between /diagnostics '
                              'messages (also sent at once on a level change)',
                              floats=(0.01, 3600.0))
        if not checkpoint:
            raise ConfigError("parameter checkpoint is '' (required); allowed: the path of a "
                              'checkpoints/policy_<role>.pt file')
        if safe not in SAFE_COMMANDS:
            raise UnknownNameError('safe_command', safe, SAFE_COMMANDS)
        if trigger not in TRIGGERS:
            raise UnknownNameError('trigger', trigger, TRIGGERS)

        self.policy = load_deploy_policy(checkpoint, env or None, obs_mode or None)
        iface = self.policy.interface
        self.env_id = self.policy.env_id
        self.trigger = trigger
        # Declared once the env is known, so that `ros2 param describe` shows its own defaults.
        self.rate_hz = declare('rate_hz', iface.rate_hz, "control rate (Hz); default: the env's "
                               'control rate 1/dt (Hopper 125, HalfCheetah 20)',
                               floats=(0.0, _MAX_RATE_HZ))
        _check_positive('rate_hz', self.rate_hz, f'{iface.rate_hz:g} Hz')
        max_age = declare('max_state_age_s', 3.0 / self.rate_hz, 'a state older than this (s) '
                          'gives safe commands; default: three control periods',
                          floats=(0.0, 3600.0))
        _check_positive('max_state_age_s', max_age, 'three control periods')
        self.diag_period = float(diag_period)
        self.start = time.monotonic()
        self.controller = DeployController(
            self.policy, joints or None, safe, max_age, window=max(20, int(self.rate_hz * 5)),
            warn_window_s=self.diag_period, start_time=self.start)
        self.status_name = f'{self.get_fully_qualified_name()}: controller'

        self.cmd_pub = self.create_publisher(Float64MultiArray, 'effort_controller/commands',
                                             COMMAND_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', EVENT_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, SENSOR_QOS)
        if self.controller.floating:
            self.create_subscription(Odometry, 'odom', self._on_odom, SENSOR_QOS)
        self.last_level: 'int | None' = None
        self.last_logged = ''
        self.create_timer(1.0 / self.rate_hz, self._on_timer)
        self.create_timer(self.diag_period, self._publish_diagnostics)
        self.get_logger().info(
            f'deploying {self.policy.checkpoint} ({self.env_id}, {self.policy.obs_mode}, '
            f'{self.policy.role}, {self.policy.steps} steps) at {self.rate_hz:g} Hz, trigger '
            f'{trigger}, commands for {", ".join(self.controller.joints)}, safe command {safe}, '
            f'max state age {self.controller.max_state_age_s * 1e3:g} ms')

    # -- callbacks -------------------------------------------------------------------------
    def _on_joint_state(self, msg: JointState) -> None:
        now = time.monotonic()
        self.controller.joint_state(msg.name, msg.position, msg.velocity, now)
        if self.trigger == 'state':
            self._send(self.controller.tick(now), now)

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        self.controller.odom((p.x, p.y, p.z), (q.w, q.x, q.y, q.z), (lin.x, lin.y, lin.z),
                             (ang.x, ang.y, ang.z), time.monotonic())

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self.trigger == 'timer':
            self._send(self.controller.tick(now), now)
        else:
            command = self.controller.watchdog(now)
            if command is not None:
                self._send(command, now)
            else:
                self._check_level(now)

    def _send(self, command, now: float) -> None:
        msg = Float64MultiArray()
        msg.data = command.effort.tolist()
        self.cmd_pub.publish(msg)
        if command.reason in ('missing_joints', 'non_finite', 'malformed',
                              'non_finite_command'):
            text = f'safe command ({command.reason}): {self.controller.last_error}'
            self.get_logger().error(text, throttle_duration_sec=_LOG_THROTTLE_S)
        self._check_level(now)

    def _check_level(self, now: float) -> None:
        if self.controller.level(now)[0] != self.last_level:
            self._publish(self.controller.health(now))

    # -- diagnostics -----------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        self._publish(self.controller.health(time.monotonic()))

    def _publish(self, health) -> None:
        if self.last_level is not None and health.level != self.last_level:
            text = f'controller {health.level_name}: {health.message}'
            # rclpy refuses one call site logging at changing severities: one call per level.
            if health.level == LEVEL_OK:
                self.get_logger().info(text)
            elif health.level == LEVEL_WARN:
                self.get_logger().warning(text)
            else:
                self.get_logger().error(text)
        self.last_level = health.level
        values = dict(health.values, trigger=self.trigger, rate_hz=f'{self.rate_hz:g}',
                      env=self.env_id, obs_mode=self.policy.obs_mode)
        status = DiagnosticStatus(
            level=bytes([health.level]), name=self.status_name, message=health.message,
            hardware_id=self.env_id,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        self.diag_pub.publish(DiagnosticArray(header=_header(self), status=[status]))


def _header(node: Node):
    from std_msgs.msg import Header

    return Header(stamp=now_msg(node))


def main(args: 'list[str] | None' = None) -> int:
    """Console script ``deploy``."""
    return run_node(DeployNode, args)


if __name__ == '__main__':
    sys.exit(main())
