"""robot node: a real-time MuJoCo stand-in for robot hardware (sim-to-real handoff).

The node runs :class:`~ued_ros.robot.robot_sim.RealTimeRobot` on the wall clock, free-running:
a timer at ``rate_hz`` (default 1/dt: Hopper-v5 125 Hz) steps the physics one control period
per tick with the newest effort command that came through the delay line, whatever the
controller did, and publishes what the robot measures. It speaks what a ros2_control robot
with a forward effort controller speaks, so a controller written against this node talks to
hardware unchanged.

Topics (relative, remappable; only ``/diagnostics`` is absolute):
  joint_states                  sensor_msgs/JointState       published every tick (reliable,
                                depth 10): every non-free joint, position and velocity (plus
                                noise), effort = what the motors applied (ctrl x the level's
                                gear; 0 for unactuated joints)
  odom                          nav_msgs/Odometry            floating bases only (Ant,
                                Humanoid): frame 'odom', child 'base_link', base position and
                                orientation (x, y, z, w), twist in the child (body) frame
  effort_controller/commands    std_msgs/Float64MultiArray   subscribed (reliable, depth 10,
                                as ros2_control's forward command controller): one effort per
                                joint of ``joints``, joint units
  robot_episode                 ued_ros_msgs/EpisodeResult   published at every episode end
  /diagnostics                  diagnostic_msgs/DiagnosticArray   every second
Service ``~/reset`` (std_srvs/Trigger, node-private: ``/robot/reset``): interrupt the episode
and restart at episode 0 (of a new ``EpisodeResult.generation``: episode keys never repeat).

Level, latency, noise and dropout set at run time are applied at the next reset (episode end
or ``reset``), so an episode never mixes settings.
"""

from __future__ import annotations

import functools
import math
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ued_ros.core.checkpoint import load as load_checkpoint
from ued_ros.core.env_options import describe_model, model_record, parse_env_options
from ued_ros.core.errors import UedError
from ued_ros.core.evaluation import DEFAULT_SEED, parse_level_spec
from ued_ros.core.levels import level_space
from ued_ros.core.procs import set_realtime_priority
from ued_ros.robot.deploy import checkpoint_env
from ued_ros.robot.obs_mapping import OBS_MODES
from ued_ros.robot.robot_sim import CommandError, RealTimeRobot, RobotEpisode, RobotSettings
from ued_ros.ros.common import (CONTROL_QOS, ENV_OPTIONS_DOC, EVENT_PUB_QOS, declare_empty_array,
                                declare_param, level_to_msg, now_msg, run_node)

__all__ = ['RobotNode', 'main']

ROBOT_QOS = CONTROL_QOS
"""joint_states, odom and commands: :data:`~ued_ros.ros.common.CONTROL_QOS`."""

DIAGNOSTICS_PERIOD_S = 1.0
REJECT_LOG_PERIOD_S = 10.0
"""A rejected command is logged the first time of its kind, then at most this often."""
SETTINGS = ('obs_noise_std', 'latency_ms', 'drop_prob')


class RobotNode(Node):
    """Free-running MuJoCo robot: effort commands in, joint states (and odometry) out."""

    def __init__(self, **kwargs):
        """Declare parameters, build the robot, start the control timer."""
        super().__init__('robot', **kwargs)
        declare = functools.partial(declare_param, self)
        checkpoint = declare(
            'checkpoint', '', "a policy checkpoint (checkpoints/policy_<role>.pt): the robot is "
            'the model it was trained on (its env, obs_mode and env_options, the model file '
            'checked against the sha256 it recorded); env / obs_mode / env_options given '
            "besides must be the checkpoint's (refused naming both models); '' = none")
        state = load_checkpoint(checkpoint) if checkpoint else {}
        state = state if isinstance(state, dict) else {}  # checkpoint_env refuses it by name
        self.env_id = declare(
            'env', str(state.get('env', 'Hopper-v5')), 'Gymnasium MuJoCo v5 environment the '
            'robot is (Hopper-v5, Walker2d-v5, HalfCheetah-v5, Swimmer-v5, Ant-v5, Humanoid-v5, '
            "InvertedPendulum-v5; with checkpoint: the checkpoint's)")
        obs_mode = declare(
            'obs_mode', str(state.get('obs_mode') or 'full') if checkpoint else 'full',
            f'observation mode of the env ({", ".join(OBS_MODES)}); Ant-v5 and Humanoid-v5 '
            "need proprioceptive (only joints and odometry; with checkpoint: the checkpoint's)")
        option_texts = declare_empty_array(
            self, 'env_options', Parameter.Type.STRING_ARRAY, ENV_OPTIONS_DOC + ' (with '
            "checkpoint: [] = the checkpoint's; otherwise the same model and options)")
        if checkpoint:
            self.env_id, obs_mode, options, model = checkpoint_env(
                checkpoint, self.env_id, obs_mode, option_texts,
                'this robot node was started with', state)
        else:
            options = parse_env_options(self.env_id, [o for o in option_texts if o])
            model = model_record(self.env_id, options)
        self.model = model
        joints = declare_empty_array(
            self, 'joints', Parameter.Type.STRING_ARRAY, 'order of the values of '
            'effort_controller/commands: each actuated joint once; [] = the actuated joints in '
            'actuator order')
        self.seed = declare(
            'seed', DEFAULT_SEED, 'episode j of a run starts from the env reset seeded seed + j '
            '(10000: the initial states of ued-ros evaluate)', ints=(0, 2**62))
        max_steps = declare(
            'max_episode_steps', 0, 'time limit per episode in control steps (0: the env '
            'default, 1000)', ints=(0, 10**9))
        self.level_text = declare(
            'level', 'default', "level of the next episode: default, level1..level3 (or 1..3), "
            "sim2real1..sim2real3, 'gravity=12.0,gear_scale=0.6' or 'level2,gravity=12' (any "
            'level parameter: its action_delay and obs_noise_std act here as in training, on '
            'top of latency_ms and obs_noise_std); applied at the next reset',
            read_only=False)
        settings = RobotSettings(
            obs_noise_std=declare(
                'obs_noise_std', 0.0, 'std of the absolute Gaussian noise on published joint '
                'positions and velocities (rad, m, rad/s, m/s) and odometry position and twist; '
                'never on the physics; with a level obs_noise_std s the std is hypot(this, s); '
                'applied at the next reset', floats=(0.0, 100.0),
                read_only=False),
            latency_ms=declare(
                'latency_ms', 0.0, 'actuation latency (ms): a command received at t is applied '
                'from the first tick at or after t + latency, then the level\'s action_delay '
                'periods more; applied at the next reset',
                floats=(0.0, 60000.0), read_only=False),
            drop_prob=declare(
                'drop_prob', 0.0, 'probability that a received command is lost (seeded); '
                'applied at the next reset', floats=(0.0, 1.0), read_only=False))
        rt = declare('realtime_priority', 0, 'SCHED_FIFO priority of the physics loop (1-99; '
                     'needs CAP_SYS_NICE), 0: normal scheduling', ints=(0, 99))
        rt_note = set_realtime_priority(rt)
        if rt_note:
            self.get_logger().warning(rt_note)
        self.paused = declare(
            'paused', False, 'while true the robot keeps publishing its state at the rate but '
            'does not advance the physics (takes effect at once)', read_only=False)
        self.space = level_space(self.env_id, env_options=options)
        self.level_name, level = parse_level_spec(self.space, self.level_text)
        self.robot = RealTimeRobot(self.env_id, obs_mode, list(joints or []) or None, level,
                                   self.seed, max_steps or None, settings.validate(),
                                   self.space)
        self.iface = self.robot.iface
        self.target_hz = declare(
            'rate_hz', self.iface.rate_hz, 'wall-clock tick rate (Hz); every tick advances one '
            "env dt. The default is the env's control rate 1/dt (Hopper-v5 125 Hz): real time; "
            'another value runs slower or faster than real time', floats=(0.0, 10000.0))
        if not self.target_hz > 0.0:
            raise UedError(f'rate_hz = {self.target_hz:g}; allowed: > 0 Hz (default: the '
                           f"env's control rate, {self.iface.rate_hz:g} Hz for {self.env_id})")
        self.period = 1.0 / self.target_hz
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._apply_params)

        from ued_ros_msgs.msg import EpisodeResult

        self._EpisodeResult = EpisodeResult
        self.joint_pub = self.create_publisher(JointState, 'joint_states', ROBOT_QOS)
        self.odom_pub = (self.create_publisher(Odometry, 'odom', ROBOT_QOS)
                         if self.iface.free_joint is not None else None)
        self.episode_pub = self.create_publisher(EpisodeResult, 'robot_episode', EVENT_PUB_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', EVENT_PUB_QOS)
        self.create_subscription(Float64MultiArray, 'effort_controller/commands',
                                 self._on_command, ROBOT_QOS)
        self.create_service(Trigger, '~/reset', self._on_reset)

        self._joint_msg = JointState(name=list(self.iface.joints))
        self._odom_msg = Odometry()
        self._odom_msg.header.frame_id = 'odom'
        self._odom_msg.child_frame_id = 'base_link'
        self._reject_log: dict[str, float] = {}
        self.steps = 0
        self.episodes = 0
        self.overruns = 0
        self.faults = 0
        self._last_tick: 'float | None' = None
        self._intervals: deque[float] = deque(maxlen=max(100, int(10 * self.target_hz)))
        self._window = dict(t=time.monotonic(), ticks=0, steps=0, overruns=0, rejected=0,
                            faults=0, intervals=[])
        self.create_timer(self.period, self._tick)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.get_logger().info(
            f'{self.env_id} ({obs_mode}) at {self.target_hz:g} Hz (dt {self.iface.dt * 1e3:g} '
            f'ms{"" if abs(self.target_hz * self.iface.dt - 1.0) < 1e-9 else ", not real time"}); '
            f'commands: '
            f'{", ".join(self.robot.joints)}; level {self.level_name}; model '
            f'{describe_model(self.model)}')

    # -- parameters ------------------------------------------------------------------------
    def _settings(self, params) -> RobotSettings:
        new = {p.name: p.value for p in params if p.name in SETTINGS}
        values = {n: new.get(n, self.get_parameter(n).value) for n in SETTINGS}
        return RobotSettings(**values).validate()

    def _validate_params(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'level':
                try:
                    parse_level_spec(self.space, p.value)
                except UedError as exc:
                    return SetParametersResult(successful=False, reason=f'level: {exc}')
        try:
            self._settings(params)
        except UedError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_params(self, params) -> None:
        names = {p.name for p in params}
        for p in params:
            if p.name == 'level':
                self.level_name, level = parse_level_spec(self.space, p.value)
                self.robot.set_pending_level(level)
                self.get_logger().info(f'level {self.level_name} from the next reset')
            elif p.name == 'paused':
                self.paused = bool(p.value)
        if names & set(SETTINGS):
            self.robot.set_pending_settings(self._settings(params))

    # -- commands and the reset service ----------------------------------------------------
    def _on_command(self, msg: Float64MultiArray) -> None:
        now = time.monotonic()
        try:
            self.robot.submit(msg.data, now)
        except CommandError as exc:
            self._window['rejected'] += 1
            last = self._reject_log.get(exc.kind)
            if last is None or now - last >= REJECT_LOG_PERIOD_S:
                self._reject_log[exc.kind] = now
                count = self.robot.counters[f'rejected_{exc.kind}']
                self.get_logger().warning(
                    f'rejected command ({count} of this kind so far; the previous command '
                    f'stays): {exc}')

    def _on_reset(self, request, response):
        self.robot.reset()
        self._last_tick = None
        # The controller sees the first state before the first step, as after an episode end.
        self._publish_state()
        level = ', '.join(f'{k}={v:g}' for k, v in self.robot.model_level.items())
        response.success = True
        response.message = (f'reset: episode 0 (seed {self.seed}) on level {self.level_name} '
                            f'({level})')
        self.get_logger().info(response.message)
        return response

    # -- the control loop ------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        w = self._window
        if self._last_tick is not None:
            interval = now - self._last_tick
            self._intervals.append(interval)
            w['intervals'].append(interval)
            if interval > 2.0 * self.period:  # started more than one period late
                self.overruns += 1
                w['overruns'] += 1
        self._last_tick = now
        w['ticks'] += 1
        if not self.paused:
            result = self.robot.step(now)
            self.steps += 1
            w['steps'] += 1
            if result is not None:
                self._publish_episode(result)
        self._publish_state()

    def _publish_state(self) -> None:
        state = self.robot.observe()
        stamp = now_msg(self)
        msg = self._joint_msg
        msg.header.stamp = stamp
        msg.position = state.position.tolist()
        msg.velocity = state.velocity.tolist()
        msg.effort = self.robot.joint_efforts().tolist()
        self.joint_pub.publish(msg)
        if self.odom_pub is None:
            return
        odom = self._odom_msg
        odom.header.stamp = stamp
        pose, twist = odom.pose.pose, odom.twist.twist
        pose.position.x, pose.position.y, pose.position.z = state.base_position.tolist()
        w, x, y, z = state.base_orientation.tolist()  # MuJoCo order w, x, y, z
        pose.orientation.x, pose.orientation.y, pose.orientation.z = x, y, z
        pose.orientation.w = w
        twist.linear.x, twist.linear.y, twist.linear.z = state.base_linear.tolist()
        twist.angular.x, twist.angular.y, twist.angular.z = state.base_angular.tolist()
        var = self.robot.obs_noise_std ** 2  # the settings' and the level's noise combined
        cov = np.zeros(36)
        cov[[0, 7, 14]] = var
        odom.pose.covariance = cov.tolist()
        cov[[21, 28, 35]] = var
        odom.twist.covariance = cov.tolist()
        self.odom_pub.publish(odom)

    def _publish_episode(self, result: RobotEpisode) -> None:
        self.episodes += 1
        if result.fault:
            self.faults += 1
            self._window['faults'] += 1
        nan = math.nan
        self.episode_pub.publish(self._EpisodeResult(
            stamp=now_msg(self), role='robot', slot=0, episode_index=result.episode_index,
            generation=result.generation,
            end_seq=self.robot.total_steps, level=level_to_msg(result.level, 0, False, 'robot'),
            episode_return=result.episode_return, length=result.length,
            terminated=result.fell, truncated=result.truncated, fault=result.fault,
            scored=False, l1_value_loss=nan, positive_value_loss=nan, mean_value=nan))

    # -- health ----------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        w = self._window
        elapsed = max(now - w['t'], 1e-9)
        rate = w['ticks'] / elapsed
        window = np.asarray(w['intervals']) * 1e3
        recent = np.asarray(self._intervals) * 1e3

        def pct(values: np.ndarray, q: float) -> str:
            return f'{np.percentile(values, q):.3f}' if values.size else 'nan'

        problems = []
        if w['overruns']:
            problems.append(f'{w["overruns"]} overrun(s)')
        if rate < 0.8 * self.target_hz:
            problems.append(f'rate {rate:.1f} Hz < 80 % of {self.target_hz:g} Hz')
        if w['rejected']:
            problems.append(f'{w["rejected"]} rejected command(s)')
        if w['faults']:
            problems.append(f'{w["faults"]} episode(s) ended by a numerical fault')
        counters = self.robot.counters
        settings = self.robot.settings
        values = {
            'target_rate_hz': f'{self.target_hz:g}',
            'model': str(self.model['name']),
            'model_sha256': str(self.model['sha256']),
            'achieved_rate_hz': f'{rate:.2f}',
            'period_p50_ms': pct(window, 50),
            'period_p99_ms': pct(window, 99),
            'period_max_ms': f'{window.max():.3f}' if window.size else 'nan',
            'period_p50_ms_10s': pct(recent, 50),
            'period_p99_ms_10s': pct(recent, 99),
            'overruns': str(self.overruns),
            'overruns_window': str(w['overruns']),
            'steps': str(self.steps),
            'paused': str(self.paused).lower(),
            'commands_received': str(counters['received']),
            'commands_applied': str(counters['applied']),
            'commands_dropped': str(counters['dropped']),
            'commands_rejected': str(counters['rejected_length']
                                     + counters['rejected_non_finite']),
            'commands_in_flight': str(self.robot.in_flight),
            'latency_ms': f'{settings.latency_ms:g}',
            'obs_noise_std': f'{settings.obs_noise_std:g}',
            'drop_prob': f'{settings.drop_prob:g}',
            'episode_index': str(self.robot.episode_index),
            'episode_length': str(self.robot.episode_length),
            'episodes': str(self.episodes),
            'level': ','.join(f'{k}={v:g}' for k, v in self.robot.model_level.items()),
            'pending_level': self.level_name,
        }
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
            name=f'{self.get_fully_qualified_name()}: robot', hardware_id=self.env_id,
            message='; '.join(problems) or ('paused' if self.paused else 'running'),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = now_msg(self)
        self.diag_pub.publish(array)
        self._window = dict(t=now, ticks=0, steps=0, overruns=0, rejected=0, faults=0,
                            intervals=[])

    def close(self) -> None:
        """Close the env (run_node calls this before destroying the node)."""
        self.robot.close()


def main(args: 'list[str] | None' = None) -> int:
    """Console script ``robot``: ``robot --ros-args -p env:=Hopper-v5``."""
    return run_node(RobotNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
