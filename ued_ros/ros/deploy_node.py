"""The ``deploy`` node: a trained policy driving a robot, as a managed (lifecycle) node.

A thin shell around :class:`ued_ros.robot.deploy.DeployController` (policy, safety rules,
watchdog and statistics live there and in :mod:`ued_ros.robot.safety`, pure and unit-tested)::

    deploy --ros-args -p checkpoint:=runs/Hopper-v5_dr_s0/checkpoints/policy_protagonist.pt
    ros2 lifecycle set /deploy configure     # loads and checks checkpoint, joints, limits
    ros2 lifecycle set /deploy activate      # commands, efforts ramped over soft_start_s
    ros2 lifecycle set /deploy deactivate    # one safe (zero) command, then silence

    deploy --ros-args -p checkpoint:=... -p autostart:=true   # configure + activate at start

Lifecycle (``rclpy.lifecycle``; services ``~/change_state``, ``~/get_state``, ... and
``~/transition_event``, as every managed ROS 2 node): ``unconfigured`` (the default start:
nothing is commanded) -> ``configure`` (reads the parameters, loads and checks the checkpoint,
joints and limits; bad input fails the transition with one ``error:`` line in the log and in
/diagnostics, and the node stays unconfigured) -> ``inactive`` (nothing commanded) ->
``activate`` (commands start; policy efforts ramp from 0 over ``soft_start_s``; latches are
cleared) -> ``active`` -> ``deactivate`` (one safe zero command, then no more) -> ``cleanup``
(releases the policy, subscriptions and publishers) / ``shutdown``. With ``autostart:=true``
the node configures and activates itself at start, and bad input ends the process with exit
code 2 and one ``error:`` line.

Topics (relative names, remappable):

- subscribes ``joint_states`` (sensor_msgs/JointState; matched by joint name, any order, extra
  joints ignored) and, for floating-base envs (Ant, Humanoid), ``odom`` (nav_msgs/Odometry).
  Both use the sensor-data QoS (best effort, keep last 1, volatile), which matches reliable and
  best-effort publishers and hands the controller only the newest state;
- subscribes ``estop`` (std_msgs/Bool, reliable): true latches the e-stop (zero effort);
- publishes ``effort_controller/commands`` (std_msgs/Float64MultiArray, a lifecycle publisher:
  only while active; reliable, depth 10 as ros2_control's forward_command_controller; one
  effort per name of ``joints``, in joint units);
- publishes ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, absolute name) in every state:
  one status ``'<node>: controller'`` with the lifecycle state (value ``lifecycle_state``), the
  controller's level and reason, every safety counter and the latch. Published every
  ``diagnostics_period_s`` and at once when the level changes.

Services: ``~/estop`` (std_srvs/Trigger): latch the e-stop; ``~/reset`` (std_srvs/Trigger):
release a latch (e-stop, fall guard, state timeout) and re-arm with a soft start (refused while
the ``estop`` input is true). Re-activation releases latches too.

Times are this process's monotonic clock, so the watchdog neither trusts the robot's header
stamps nor jumps with the wall clock.
"""

from __future__ import annotations

import functools
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger

from ued_ros.core.config_io import field_docs
from ued_ros.core.errors import ConfigError, UedError, UnknownNameError
from ued_ros.core.procs import set_realtime_priority
from ued_ros.robot.deploy import (LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, SAFE_COMMANDS, TRIGGERS,
                                  Command, DeployController, Health, load_deploy_policy)
from ued_ros.robot.safety import RANGES, SafetyConfig, WatchdogConfig
from ued_ros.ros.common import (CONTROL_QOS, EVENT_PUB_QOS, declare_empty_array, declare_param,
                                now_msg, run_node)

__all__ = ['DeployNode', 'SENSOR_QOS', 'COMMAND_QOS', 'CONFIGURE_PARAMS', 'main']

SENSOR_QOS = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.BEST_EFFORT,
                        history=QoSHistoryPolicy.KEEP_LAST,
                        durability=QoSDurabilityPolicy.VOLATILE)
"""Robot state subscriptions: best effort (matches reliable and best-effort publishers)."""
COMMAND_QOS = CONTROL_QOS
"""Effort commands: reliable (ros2_control's command subscription is reliable)."""
_MAX_RATE_HZ = 10_000.0
_LOG_THROTTLE_S = 2.0
_WATCHDOG_FIELDS = ('hold_after_s', 'max_state_age_s', 'state_timeout_s', 'recover_states')
_SAFETY_FIELDS = tuple(f for f in SafetyConfig.__dataclass_fields__)
CONFIGURE_PARAMS = ('checkpoint', 'env', 'obs_mode', 'env_options', 'joints', 'safe_command',
                    'trigger',
                    'rate_hz', *_WATCHDOG_FIELDS, *_SAFETY_FIELDS)
"""Parameters read at ``configure``: settable only while the node is unconfigured."""


class DeployNode(LifecycleNode):
    """Drive a robot with a policy checkpoint (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('deploy', **kwargs)
        declare = functools.partial(declare_param, self, read_only=False)
        declare('checkpoint', '', 'policy checkpoint file (checkpoints/policy_<role>.pt of a '
                'run); required at configure')
        declare('env', '', "environment id; '' = the checkpoint's, otherwise it must be the "
                "checkpoint's")
        declare('obs_mode', '', "observation mode (full, proprioceptive); '' = the "
                "checkpoint's")
        declare_empty_array(self, 'env_options', Parameter.Type.STRING_ARRAY, 'options of '
                            "the env's constructor the checkpoint was trained with, NAME=VALUE "
                            "each (the model xml_file=PATH, reward / termination options); [] = "
                            "the checkpoint's (its recorded model); otherwise they must load "
                            'the same model (compared by sha256) with the same options',
                            read_only=False)
        declare_empty_array(self, 'joints', Parameter.Type.STRING_ARRAY, 'command order of '
                            "effort_controller/commands: each actuated joint once; [] = the "
                            "env's actuated joints in actuator order", read_only=False)
        declare('safe_command', 'zero', "command over a stale or faulty state: 'zero' efforts "
                "or 'hold' the last policy command (latched modes always send zero)")
        declare('trigger', 'timer', "'timer': act on the newest state at each control tick; "
                "'state': act when a new joint_states arrives (the timer then only runs the "
                'watchdog)')
        declare('rate_hz', 0.0, "control rate (Hz); 0 = the env's control rate 1/dt (Hopper "
                '125, HalfCheetah 20)', floats=(0.0, _MAX_RATE_HZ))
        wd_docs, safety_docs = field_docs(WatchdogConfig), field_docs(SafetyConfig)
        wd_default, safety_default = WatchdogConfig(), SafetyConfig()
        for name in _WATCHDOG_FIELDS:
            self._declare_field(name, getattr(wd_default, name), wd_docs[name])
        for name in _SAFETY_FIELDS:
            self._declare_field(name, getattr(safety_default, name), safety_docs[name])
        self.autostart = declare_param(
            self, 'autostart', False, 'configure and activate at start (one-command use); '
            'false (the default for a robot): wait for `ros2 lifecycle set <node> configure` '
            'and `activate`')
        rt = declare_param(self, 'realtime_priority', 0, 'SCHED_FIFO priority of the control '
                           'loop (1-99, as ros2_control uses 50; needs CAP_SYS_NICE), 0: normal '
                           'scheduling', ints=(0, 99))
        self.diag_period = float(declare_param(
            self, 'diagnostics_period_s', 1.0, 'seconds between /diagnostics messages (also '
            'sent at once on a level change)', floats=(0.01, 3600.0)))
        self.add_on_set_parameters_callback(self._validate_params)
        self.rt_note = set_realtime_priority(rt)
        if self.rt_note:
            self.get_logger().warning(self.rt_note)

        self.controller: 'DeployController | None' = None
        self.policy = None
        self.env_id = ''
        self.trigger = 'timer'
        self.rate_hz = 0.0
        self.active = False
        self.configure_error = ''
        self.cmd_pub = None
        self._subs: list = []
        self._timer = None
        self._estop_pending = False
        self._estop_input = False
        self.status_name = f'{self.get_fully_qualified_name()}: controller'
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', EVENT_PUB_QOS)
        self.create_subscription(Bool, 'estop', self._on_estop_topic, 10)
        self.create_service(Trigger, '~/estop', self._on_estop_service)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.last_level: 'int | None' = None
        self.create_timer(self.diag_period, self._publish_diagnostics)
        if self.autostart:
            self.trigger_configure()
            if self._state() != 'inactive':
                raise ConfigError(self.configure_error or 'configure failed')
            self.trigger_activate()
            if self._state() != 'active':
                raise ConfigError(self.configure_error or 'activate failed')
        else:
            self.get_logger().info(
                'unconfigured: waiting for `ros2 lifecycle set '
                f'{self.get_fully_qualified_name()} configure` and `activate` (or start with '
                '-p autostart:=true)')

    # -- parameters ------------------------------------------------------------------------
    def _declare_field(self, name: str, default, doc: str) -> None:
        if isinstance(default, tuple):  # effort_limits: a double[] with [] as its value
            declare_empty_array(self, name, Parameter.Type.DOUBLE_ARRAY, doc, read_only=False)
            return
        low_high = RANGES.get(name)
        if isinstance(default, bool) or low_high is None:
            declare_param(self, name, default, doc, read_only=False)
        elif isinstance(default, int):
            declare_param(self, name, default, doc, read_only=False,
                          ints=(int(low_high[0]), int(low_high[1])))
        else:
            declare_param(self, name, float(default), doc, read_only=False,
                          floats=(float(low_high[0]), float(low_high[1])))

    def _value(self, name: str):
        return self.get_parameter(name).value

    def _configs(self, overrides: 'dict | None' = None) -> tuple[SafetyConfig, WatchdogConfig]:
        values = {n: self._value(n) for n in (*_SAFETY_FIELDS, *_WATCHDOG_FIELDS)}
        values.update(overrides or {})
        values['effort_limits'] = tuple(float(v) for v in values['effort_limits'] or ())
        safety = SafetyConfig(**{n: values[n] for n in _SAFETY_FIELDS})
        watchdog = WatchdogConfig(**{n: values[n] for n in _WATCHDOG_FIELDS})
        watchdog.check_ranges()
        return safety.validate(), watchdog

    def _validate_params(self, params) -> SetParametersResult:
        names = [p.name for p in params if p.name in CONFIGURE_PARAMS]
        if names and self._state() not in ('unconfigured', 'configuring'):
            return SetParametersResult(successful=False, reason=(
                f'{", ".join(names)} read at configure: set while the node is unconfigured (it '
                f'is {self._state()}); allowed: `ros2 lifecycle set '
                f'{self.get_fully_qualified_name()} deactivate` then `cleanup` first'))
        given = {p.name: p.value for p in params}
        try:
            self._configs({k: v for k, v in given.items()
                           if k in _SAFETY_FIELDS or k in _WATCHDOG_FIELDS})
            if 'safe_command' in given and given['safe_command'] not in SAFE_COMMANDS:
                raise UnknownNameError('safe_command', given['safe_command'], SAFE_COMMANDS)
            if 'trigger' in given and given['trigger'] not in TRIGGERS:
                raise UnknownNameError('trigger', given['trigger'], TRIGGERS)
        except UedError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # -- lifecycle -------------------------------------------------------------------------
    def _state(self) -> str:
        return self._state_machine.current_state[1]

    def on_configure(self, state) -> TransitionCallbackReturn:
        """Load and check the checkpoint, joints and limits; build the controller."""
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001 - a failed transition, never a dead node
            self.configure_error = (str(exc) if isinstance(exc, (UedError, OSError))
                                    else f'{type(exc).__name__}: {exc}')
            self.get_logger().error(f'configure failed: {exc}')
            self._release()
            self._publish_diagnostics()
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ''
        return super().on_configure(state)

    def _configure(self) -> None:
        checkpoint, env, obs_mode = (self._value(n) for n in ('checkpoint', 'env', 'obs_mode'))
        safe, trigger = self._value('safe_command'), self._value('trigger')
        if not checkpoint:
            raise ConfigError("parameter checkpoint is '' (required); allowed: the path of a "
                              'checkpoints/policy_<role>.pt file')
        if safe not in SAFE_COMMANDS:
            raise UnknownNameError('safe_command', safe, SAFE_COMMANDS)
        if trigger not in TRIGGERS:
            raise UnknownNameError('trigger', trigger, TRIGGERS)
        rate = float(self._value('rate_hz'))
        if not (math.isfinite(rate) and rate >= 0.0):
            raise ConfigError(f'parameter rate_hz = {rate!r}; allowed: a finite value > 0, or 0 '
                              "(the env's control rate)")
        policy = load_deploy_policy(checkpoint, env or None, obs_mode or None,
                                    list(self._value('env_options') or []),
                                    'this deploy node was started with')
        iface = policy.interface
        safety, watchdog = self._configs()
        now = time.monotonic()
        controller = DeployController(
            policy, list(self._value('joints') or []) or None, safe,
            window=max(20, int((rate or iface.rate_hz) * 5)), warn_window_s=self.diag_period,
            start_time=now, safety=safety, watchdog=watchdog)
        self.policy, self.controller = policy, controller
        self.env_id, self.trigger, self.rate_hz = policy.env_id, trigger, rate or iface.rate_hz
        if self._estop_pending or self._estop_input:
            controller.estop('before configure')
            controller.estop_asserted = self._estop_input
        self.cmd_pub = self.create_lifecycle_publisher(
            Float64MultiArray, 'effort_controller/commands', COMMAND_QOS)
        self._subs = [self.create_subscription(JointState, 'joint_states', self._on_joint_state,
                                               SENSOR_QOS)]
        if controller.floating:
            self._subs.append(self.create_subscription(Odometry, 'odom', self._on_odom,
                                                       SENSOR_QOS))
        c = controller
        self.get_logger().info(
            f'configured: {policy.checkpoint} ({self.env_id}, {policy.obs_mode}, {policy.role}, '
            f'{policy.steps} steps) at {self.rate_hz:g} Hz, trigger {trigger}, commands for '
            f'{", ".join(c.joints)}, safe command {safe}; watchdog hold {c.hold_after_s * 1e3:g}'
            f' ms, safe {c.max_state_age_s * 1e3:g} ms, latch {c.state_timeout_s * 1e3:g} ms; '
            f'soft start {safety.soft_start_s:g} s, fall guard '
            f'{c.health(now).values["fall_guard"]}')

    def on_activate(self, state) -> TransitionCallbackReturn:
        """Start commanding (soft start); release latches."""
        ret = super().on_activate(state)
        if ret != TransitionCallbackReturn.SUCCESS:
            return ret
        now = time.monotonic()
        self.controller.activate(now)
        self._timer = self.create_timer(1.0 / self.rate_hz, self._on_timer)
        self.active = True
        self.get_logger().info(f'active: commanding, soft start over '
                               f'{self.controller.safety.soft_start_s:g} s')
        self._publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        """Send the safe (zero) command once and stop commanding."""
        self._stop_commanding()
        self.get_logger().info('inactive: sent a zero command, commanding stopped')
        ret = super().on_deactivate(state)
        self._publish_diagnostics()
        return ret

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        """Release the policy, the subscriptions and the command publisher."""
        self._release()
        self._publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Zero command if active, then release everything."""
        self._stop_commanding()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        """Zero command if active, release, back to unconfigured."""
        self._stop_commanding()
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _stop_commanding(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if self.active and self.cmd_pub is not None and self.controller is not None:
            self.cmd_pub.publish(Float64MultiArray(data=[0.0] * len(self.controller.joints)))
        self.active = False

    def _release(self) -> None:
        self._stop_commanding()
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        if self.cmd_pub is not None:
            self.destroy_lifecycle_publisher(self.cmd_pub)
            self.cmd_pub = None
        rule = getattr(self.controller, 'health_rule', None)
        if rule is not None and hasattr(rule, 'close'):
            rule.close()
        self.controller = None
        self.policy = None

    def close(self) -> None:
        """run_node's teardown: a last zero command if active."""
        try:
            self._stop_commanding()
        except Exception:  # noqa: BLE001 - the context may already be shut down
            pass

    # -- e-stop and reset ------------------------------------------------------------------
    def _on_estop_topic(self, msg: Bool) -> None:
        self._estop_input = bool(msg.data)
        if self.controller is not None:
            was = self.controller.latch
            self.controller.estop_input(msg.data)
            if self.controller.latch == 'estop' and was != 'estop':
                self._after_latch('estop topic')

    def _on_estop_service(self, request, response):
        if self.controller is None:
            self._estop_pending = True
            response.success = True
            response.message = 'e-stop latched (unconfigured: nothing is commanded yet)'
            return response
        self.controller.estop('service ~/estop')
        self._after_latch('service')
        response.success = True
        response.message = 'e-stop latched: zero effort until ~/reset or re-activation'
        return response

    def _after_latch(self, source: str) -> None:
        now = time.monotonic()
        self.get_logger().error(f'e-stop latched ({source}): zero effort')
        if self.active:
            self._send(self.controller.tick(now), now)
        else:
            self._publish_diagnostics()

    def _on_reset(self, request, response):
        self._estop_pending = False
        if self.controller is None:
            response.success = False
            response.message = f'the node is {self._state()}: nothing to reset (configure first)'
            return response
        ok, message = self.controller.reset(time.monotonic())
        response.success, response.message = ok, message
        # rclpy refuses one call site logging at changing severities: one call per severity.
        if ok:
            self.get_logger().info(f'reset: {message}')
        else:
            self.get_logger().warning(f'reset refused: {message}')
        self._publish_diagnostics()
        return response

    # -- callbacks -------------------------------------------------------------------------
    def _on_joint_state(self, msg: JointState) -> None:
        if self.controller is None:
            return
        now = time.monotonic()
        self.controller.joint_state(msg.name, msg.position, msg.velocity, now)
        if self.active and self.trigger == 'state':
            self._send(self.controller.tick(now), now)

    def _on_odom(self, msg: Odometry) -> None:
        if self.controller is None:
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        self.controller.odom((p.x, p.y, p.z), (q.w, q.x, q.y, q.z), (lin.x, lin.y, lin.z),
                             (ang.x, ang.y, ang.z), time.monotonic())

    def _on_timer(self) -> None:
        if not self.active:
            return
        now = time.monotonic()
        if self.trigger == 'timer':
            self._send(self.controller.tick(now), now)
        else:
            command = self.controller.watchdog(now)
            if command is not None:
                self._send(command, now)
            else:
                self._check_level(now)

    def _send(self, command: Command, now: float) -> None:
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
            self._publish(self._health(now))

    # -- diagnostics -----------------------------------------------------------------------
    def _health(self, now: float) -> Health:
        state = self._state()
        if self.controller is None:
            if self.configure_error:
                return Health(LEVEL_ERROR, f'{state}: configure failed: {self.configure_error}')
            return Health(LEVEL_WARN, f'{state}: not commanding (configure, then activate)')
        health = self.controller.health(now)
        if not self.active:
            return Health(LEVEL_WARN, f'{state}: configured, not commanding (activate)',
                          health.values)
        return health

    def _publish_diagnostics(self) -> None:
        self._publish(self._health(time.monotonic()))

    def _publish(self, health: Health) -> None:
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
        values = dict(health.values, lifecycle_state=self._state(), trigger=self.trigger,
                      rate_hz=f'{self.rate_hz:g}', env=self.env_id or self._value('env'),
                      obs_mode=self.policy.obs_mode if self.policy else self._value('obs_mode'))
        model = self.policy.model if self.policy is not None else None
        if model:
            values.update(model=model['name'], model_sha256=model['sha256'])
        status = DiagnosticStatus(
            level=bytes([health.level]), name=self.status_name, message=health.message,
            hardware_id=self.env_id or self._value('env'),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = now_msg(self)
        self.diag_pub.publish(array)


def main(args: 'list[str] | None' = None) -> int:
    """Console script ``deploy``."""
    return run_node(DeployNode, args)


if __name__ == '__main__':
    sys.exit(main())
