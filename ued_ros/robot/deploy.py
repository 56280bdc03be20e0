"""Deploying a trained student on a robot: the acting-only policy and the watchdog controller.

Pure Python (no rclpy); :mod:`ued_ros.ros.deploy_node` is the ROS shell around it.

- :func:`load_deploy_policy` reads a ``checkpoints/policy_<role>.pt`` and rebuilds only what
  acting needs: the actor (as a float32 :class:`~ued_ros.core.sac.networks.NumpyActor`) and the
  observation normaliser. Its :meth:`DeployPolicy.act` is the deterministic action
  ``tanh(mean)`` scaled to the action range, equal to ``SACAgent.act(obs, deterministic=True)``
  of the same checkpoint. Critics, optimisers and the replay buffer are never built.
- :class:`DeployController` turns the newest robot state into the effort command to publish:
  the policy's action as efforts (:meth:`RobotInterface.action_to_effort`, clipped to the
  actuator range) in the order of the robot's ``joints``, or a *safe command* (``zero``
  efforts, or ``hold`` the last policy command) when there is no state yet, the state is older
  than ``max_state_age_s``, it lacks joints, it holds NaN/inf, or it is malformed. Each reason
  is counted separately (:data:`SAFE_REASONS`). A command is never non-finite: a last check
  replaces one by zeros (reason ``non_finite_command``). Every time is an explicit argument
  (seconds of one monotonic clock), so the controller is tested without a clock.
"""

from __future__ import annotations

import collections
import math
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ued_ros.core.errors import CheckpointError, UnknownNameError
from ued_ros.robot.obs_mapping import (OBS_MODES, DeployError, JointStateMapper, MissingJointError,
                                      RobotInterface, robot_interface)

__all__ = [
    'SAFE_COMMANDS',
    'SAFE_REASONS',
    'TRIGGERS',
    'LEVEL_OK',
    'LEVEL_WARN',
    'LEVEL_ERROR',
    'Command',
    'DeployController',
    'DeployPolicy',
    'Health',
    'load_deploy_policy',
]

SAFE_COMMANDS = ('zero', 'hold')
"""Safe command modes: zero effort, or hold the last policy command (zero before the first)."""
TRIGGERS = ('timer', 'state')
"""When the deploy node acts: at each control timer tick, or when a new state arrives."""
SAFE_REASONS = ('no_state', 'stale', 'missing_joints', 'non_finite', 'malformed',
                'non_finite_command')
"""Why a safe command was sent (each counted separately).

``no_state``: no joint_states (or, for a floating base, no odom) received yet;
``stale``: the newest state is older than ``max_state_age_s``; ``missing_joints``: the
JointState lacks joints of the observation; ``non_finite``: a needed value is NaN or inf;
``malformed``: fewer positions/velocities than names; ``non_finite_command``: the policy's
command was not finite (the final check).
"""
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR = 0, 1, 2
"""Health levels, numerically those of diagnostic_msgs/DiagnosticStatus (OK, WARN, ERROR)."""
_LEVEL_NAMES = {LEVEL_OK: 'OK', LEVEL_WARN: 'WARN', LEVEL_ERROR: 'ERROR'}
_STATE_FAULTS = ('missing_joints', 'non_finite', 'malformed')


# -- the acting-only policy --------------------------------------------------------------------

@dataclass
class DeployPolicy:
    """The actor and observation normaliser of a policy checkpoint, acting deterministically."""

    env_id: str
    """Environment the checkpoint was trained on."""
    obs_mode: str
    """Observation mode it was trained with ('full' or 'proprioceptive')."""
    role: str
    """Student role of the checkpoint (protagonist or antagonist)."""
    steps: int
    """Env steps the student had taken when the checkpoint was written."""
    checkpoint: str
    """Absolute path of the checkpoint file."""
    interface: RobotInterface
    """The robot interface of ``env_id`` under ``obs_mode`` (joints, gears, control period)."""
    actor: Any
    """:class:`~ued_ros.core.sac.networks.NumpyActor` with the checkpoint's actor weights."""
    obs_norm: Any
    """:class:`~ued_ros.core.sac.normalize.ObsNormalizer` with the checkpoint's statistics."""

    @property
    def obs_dim(self) -> int:
        """Length of the observation the policy takes."""
        return self.interface.obs_dim

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic env action (float32, in the action range) for a raw observation.

        The same arithmetic as ``SACAgent.act(obs, deterministic=True)``: float32 observation,
        normalised and clipped, ``tanh(mean)`` scaled to [low, high].
        """
        batch = np.asarray(obs, np.float32)
        if batch.shape[-1:] != (self.obs_dim,) or batch.ndim > 2:
            raise DeployError(f'observation shape {batch.shape}; allowed: ({self.obs_dim},) or '
                              f'(n, {self.obs_dim})')
        single = batch.ndim == 1
        actions = self.actor.act(self.obs_norm.normalize(batch.reshape(-1, self.obs_dim)), True)
        return actions[0] if single else actions


def load_deploy_policy(path: 'str | os.PathLike[str]', env_id: 'str | None' = None,
                       obs_mode: 'str | None' = None) -> DeployPolicy:
    """Load the actor and observation normaliser of a ``checkpoints/policy_<role>.pt``.

    ``env_id`` / ``obs_mode`` (None or '': the checkpoint's) must match the checkpoint. Raises
    :class:`CheckpointError` for a missing, corrupt or non-policy file and :class:`DeployError`
    for another env or obs_mode than asked, an env a robot cannot run the observation of (Ant
    and Humanoid trained with obs_mode 'full'), or weights that do not fit the env.
    """
    import torch

    from ued_ros.core import checkpoint
    from ued_ros.core.sac.networks import Actor, NumpyActor
    from ued_ros.core.sac.normalize import ObsNormalizer

    path = os.path.abspath(os.fspath(path))
    state = checkpoint.load(path)
    try:
        agent = state['agent']
        meta = agent['meta']
        config = agent['config']
        actor_state = agent['actor']
        norm_state = agent['obs_norm']
        trained_env = str(state['env'])
        obs_dim, act_dim = int(meta['obs_dim']), int(meta['act_dim'])
        hidden = tuple(int(h) for h in meta['hidden_sizes'])
        low = np.asarray(meta['action_low'], np.float32)
        high = np.asarray(meta['action_high'], np.float32)
    except (KeyError, TypeError, ValueError):
        keys = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f'checkpoint {path!r} is not a policy checkpoint (keys {keys}); allowed: a '
            "checkpoints/policy_<role>.pt file with 'env' and 'agent' (actor, obs_norm, meta)"
        ) from None
    trained_mode = str(state.get('obs_mode') or 'full')
    if env_id and env_id != trained_env:
        raise DeployError(
            f'checkpoint {path!r} was trained on {trained_env!r}, not env {env_id!r}; allowed: '
            f"env {trained_env!r} or '' (the checkpoint's)")
    if obs_mode and obs_mode != trained_mode:
        if obs_mode not in OBS_MODES:
            raise UnknownNameError('obs_mode', obs_mode, OBS_MODES)
        raise DeployError(
            f'checkpoint {path!r} was trained with obs_mode {trained_mode!r}, not {obs_mode!r}; '
            f"allowed: obs_mode {trained_mode!r} or '' (the checkpoint's)")
    iface = robot_interface(trained_env, trained_mode)
    nu = int(iface.gear.size)
    if obs_dim != iface.obs_dim or act_dim != nu:
        raise DeployError(
            f'checkpoint {path!r}: policy of obs_dim {obs_dim}, act_dim {act_dim} does not fit '
            f'{trained_env} ({trained_mode}); allowed: obs_dim {iface.obs_dim}, act_dim {nu}')
    if not (np.allclose(low, iface.ctrl_low) and np.allclose(high, iface.ctrl_high)):
        raise DeployError(
            f'checkpoint {path!r}: action range [{low.tolist()}, {high.tolist()}] differs from '
            f"{trained_env}'s actuator control range [{iface.ctrl_low.tolist()}, "
            f'{iface.ctrl_high.tolist()}]; allowed: a policy of that env')
    try:
        with torch.random.fork_rng(devices=[]):  # weight init must not move the global RNG
            actor = Actor(obs_dim, act_dim, hidden, low, high)
        actor.load_state_dict(actor_state)
        norm = ObsNormalizer(obs_dim, float(config.get('obs_clip', 10.0)),
                             enabled=bool(config.get('normalize_obs', True)))
        norm.load_state_dict(norm_state)
    except (RuntimeError, KeyError, TypeError, ValueError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f'checkpoint {path!r}: actor or obs_norm does not load '
                              f'({reason[:160]}); allowed: SACAgent.state_dict() output') from None
    numpy_actor = NumpyActor(actor)
    if not all(np.all(np.isfinite(w)) for w in numpy_actor.weights + numpy_actor.biases) or \
            not (np.all(np.isfinite(norm.rms.mean)) and np.all(np.isfinite(norm.rms.var))):
        raise CheckpointError(f'checkpoint {path!r} has non-finite actor weights or observation '
                              'statistics; allowed: finite values')
    return DeployPolicy(env_id=trained_env, obs_mode=trained_mode,
                        role=str(state.get('role', 'protagonist')),
                        steps=int(state.get('steps', 0)), checkpoint=path, interface=iface,
                        actor=numpy_actor, obs_norm=norm)


# -- the controller ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    """One command to publish: efforts in the ``joints`` order and why it was chosen."""

    effort: np.ndarray
    """Float64 efforts (joint units), one per joint of the controller's ``joints``."""
    reason: 'str | None'
    """None for a policy command, else the :data:`SAFE_REASONS` entry of a safe command."""

    @property
    def safe(self) -> bool:
        """Whether this is a safe command (not the policy's)."""
        return self.reason is not None


@dataclass(frozen=True)
class Health:
    """The controller's health at one time (what the diagnostics publish)."""

    level: int
    """:data:`LEVEL_OK`, :data:`LEVEL_WARN` or :data:`LEVEL_ERROR`."""
    message: str
    """One line saying why."""
    values: dict[str, str] = field(default_factory=dict)
    """Key -> value strings (rates, periods, ages, counters)."""

    @property
    def level_name(self) -> str:
        """'OK', 'WARN' or 'ERROR'."""
        return _LEVEL_NAMES[self.level]


class _Joint:
    __slots__ = ('names', 'position', 'velocity', 'stamp', 'seq')

    def __init__(self, names, position, velocity, stamp, seq):
        self.names, self.position, self.velocity = names, position, velocity
        self.stamp, self.seq = stamp, seq


class DeployController:
    """The policy, a watchdog and control-period statistics between robot states and commands.

    Feed states with :meth:`joint_state` (and :meth:`odom` for a floating base); call
    :meth:`tick` at each control tick for the command to publish. ``joints``: the command order
    (default: the actuated joints in actuator order). ``max_state_age_s`` (0: three control
    periods): older states give safe commands. ``window``: control intervals kept for the
    period statistics. ``warn_window_s``: a safe command keeps the health at WARN for this long.
    """

    def __init__(self, policy: DeployPolicy, joints: 'Sequence[str] | None' = None,
                 safe_command: str = 'zero', max_state_age_s: float = 0.0,
                 window: int = 1000, warn_window_s: float = 1.0, start_time: float = 0.0):
        if safe_command not in SAFE_COMMANDS:
            raise UnknownNameError('safe_command', safe_command, SAFE_COMMANDS)
        max_state_age_s = float(max_state_age_s)
        if not math.isfinite(max_state_age_s) or max_state_age_s < 0.0:
            raise DeployError(f'max_state_age_s = {max_state_age_s!r}; allowed: a finite value '
                              '>= 0 (0: three control periods)')
        if int(window) < 2:
            raise DeployError(f'period statistics window = {window!r}; allowed: >= 2')
        self.policy = policy
        self.iface = policy.interface
        self.joints = tuple(joints) if joints else self.iface.actuated
        self.order = self.iface.command_order(self.joints)
        self.safe_command = safe_command
        self.max_state_age_s = max_state_age_s or 3.0 * self.iface.dt
        self.warn_window_s = float(warn_window_s)
        self.start_time = float(start_time)
        self.mapper = JointStateMapper(self.iface)
        self.floating = self.iface.free_joint is not None
        self._low = self.iface.effort_low[self.order]
        self._high = self.iface.effort_high[self.order]
        self._zero = np.zeros(len(self.joints), np.float64)
        self._joint: '_Joint | None' = None
        self._odom: 'tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, int] | None' \
            = None
        self._seq = 0
        self._cached_key: 'tuple[int, int] | None' = None
        self._cached: 'tuple[str | None, np.ndarray | str]' = ('no_state', '')
        self.last_good: 'np.ndarray | None' = None
        self.intervals: collections.deque[float] = collections.deque(maxlen=int(window))
        self.last_tick: 'float | None' = None
        self.commands = 0
        self.policy_commands = 0
        self.safe_counts = {reason: 0 for reason in SAFE_REASONS}
        self.states = 0
        self.odoms = 0
        self.last_safe_time: 'float | None' = None
        self.last_reason: 'str | None' = None
        self.last_error = ''
        """Message of the newest state's fault (missing joints, non-finite, malformed)."""

    # -- intake ----------------------------------------------------------------------------
    def joint_state(self, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], stamp: float) -> None:
        """Store the newest JointState (received at ``stamp`` seconds)."""
        self._seq += 1
        self.states += 1
        self._joint = _Joint(tuple(names), np.asarray(position, np.float64),
                             np.asarray(velocity, np.float64), float(stamp), self._seq)

    def odom(self, position: Sequence[float], orientation_wxyz: Sequence[float],
             linear: Sequence[float], angular: Sequence[float], stamp: float) -> None:
        """Store the newest base pose (quaternion w, x, y, z) and body-frame twist."""
        self._seq += 1
        self.odoms += 1
        self._odom = (np.asarray(position, np.float64), np.asarray(orientation_wxyz, np.float64),
                      np.asarray(linear, np.float64), np.asarray(angular, np.float64),
                      float(stamp), self._seq)

    # -- the newest state ------------------------------------------------------------------
    @property
    def has_state(self) -> bool:
        """Whether a complete state (joint states, plus odom for a floating base) arrived."""
        return self._joint is not None and (not self.floating or self._odom is not None)

    def state_stamp(self) -> 'float | None':
        """Receive time of the newest complete state (the older of joint_states and odom)."""
        if not self.has_state:
            return None
        stamp = self._joint.stamp
        return min(stamp, self._odom[4]) if self.floating else stamp

    def state_age(self, now: float) -> 'float | None':
        """Seconds since the newest complete state was received (None: none yet)."""
        stamp = self.state_stamp()
        return None if stamp is None else float(now) - stamp

    def _evaluate(self) -> 'tuple[str | None, np.ndarray | str]':
        """(None, efforts) for the newest state, or (reason, message); cached per state."""
        key = (self._joint.seq, self._odom[5] if self.floating else 0)
        if key == self._cached_key:
            return self._cached
        self._cached_key = key
        self._cached = self._compute()
        return self._cached

    def _compute(self) -> 'tuple[str | None, np.ndarray | str]':
        joint = self._joint
        base = {}
        if self.floating:
            p, q, lin, ang = self._odom[:4]
            if p.size != 3 or q.size != 4 or lin.size != 3 or ang.size != 3:
                return 'malformed', (f'odom has position {p.size}, orientation {q.size}, linear '
                                     f'{lin.size}, angular {ang.size} values; allowed: 3, 4, 3, 3')
            base = dict(base_position=p, base_orientation=q, base_linear=lin, base_angular=ang)
        try:
            qpos, qvel = self.mapper.qpos_qvel(joint.names, joint.position, joint.velocity,
                                               **base)
        except MissingJointError as exc:
            return 'missing_joints', str(exc)
        except DeployError as exc:
            return 'malformed', str(exc)
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
            # Checked before the observation: Hopper's velocity clip would turn inf into 10.
            bad = [n for n, v in zip(self.iface.joints, np.isfinite(qpos[self.iface.joint_qpos])
                                     & np.isfinite(qvel[self.iface.joint_dof])) if not v]
            if self.floating and not (np.all(np.isfinite(qpos[self.iface.free_qpos:][:7])) and
                                      np.all(np.isfinite(qvel[self.iface.free_dof:][:6]))):
                bad.append('odom')
            return 'non_finite', (f'state has non-finite values for {", ".join(bad)}; allowed: '
                                  'finite positions, velocities and base pose/twist')
        action = self.policy.act(self.iface.observation(qpos, qvel))
        effort = self.iface.action_to_effort(action)[self.order]
        if not np.all(np.isfinite(effort)):
            return 'non_finite_command', 'the policy returned a non-finite action'
        return None, np.clip(effort, self._low, self._high)

    # -- commands --------------------------------------------------------------------------
    def _safe(self, reason: str, now: float) -> Command:
        self.safe_counts[reason] += 1
        self.last_safe_time = now
        if self.safe_command == 'hold' and self.last_good is not None:
            effort = self.last_good.copy()
        else:
            effort = self._zero.copy()
        return Command(effort, reason)

    def _record_tick(self, now: float) -> None:
        if self.last_tick is not None:
            self.intervals.append(now - self.last_tick)
        self.last_tick = now
        self.commands += 1

    def tick(self, now: float) -> Command:
        """The command for the newest state at time ``now`` (a control tick; counted)."""
        now = float(now)
        self._record_tick(now)
        command = self._command(now)
        if not np.all(np.isfinite(command.effort)):  # final check: never a non-finite command
            command = self._safe('non_finite_command', now)
            if not np.all(np.isfinite(command.effort)):
                command = Command(self._zero.copy(), 'non_finite_command')
        if command.safe:
            self.last_reason = command.reason
        else:
            self.policy_commands += 1
            self.last_good = command.effort.copy()
            self.last_reason = None
        return command

    def _command(self, now: float) -> Command:
        if not self.has_state:
            return self._safe('no_state', now)
        if now - self.state_stamp() > self.max_state_age_s:
            return self._safe('stale', now)
        reason, value = self._evaluate()
        if reason is not None:
            self.last_error = str(value)
            return self._safe(reason, now)
        self.last_error = ''
        return Command(value.copy(), None)

    def watchdog(self, now: float) -> 'Command | None':
        """For ``trigger='state'``: a safe command when no fresh state arrived, else None."""
        now = float(now)
        if self.has_state and now - self.state_stamp() <= self.max_state_age_s:
            return None
        return self.tick(now)

    # -- statistics and health -------------------------------------------------------------
    def period_stats(self) -> dict[str, float]:
        """p50 / p99 / max of the control intervals (s) in the window and the achieved rate."""
        if not self.intervals:
            return {'p50': math.nan, 'p99': math.nan, 'max': math.nan, 'rate_hz': math.nan,
                    'n': 0}
        arr = np.fromiter(self.intervals, np.float64, len(self.intervals))
        total = float(arr.sum())
        return {'p50': float(np.percentile(arr, 50)), 'p99': float(np.percentile(arr, 99)),
                'max': float(arr.max()), 'rate_hz': arr.size / total if total > 0 else math.inf,
                'n': int(arr.size)}

    def level(self, now: float) -> tuple[int, str]:
        """The health level at ``now`` and a one-line reason (cheap: no statistics).

        ERROR: no state for longer than ``max_state_age_s`` since ``start_time``, or the newest
        state is malformed (missing joints, non-finite, malformed). WARN: the state is stale,
        or a safe command was sent in the last ``warn_window_s``. OK otherwise.
        """
        now = float(now)
        age = self.state_age(now)
        if age is None:
            waited = now - self.start_time
            if waited <= self.max_state_age_s:
                return LEVEL_WARN, 'waiting for the first state'
            what = 'joint_states and odom' if self.floating else 'joint_states'
            return LEVEL_ERROR, (f'no state received for {waited:.3f} s (no {what} yet: '
                                 f'{self.states} joint_states, {self.odoms} odom)')
        if age > self.max_state_age_s:
            return LEVEL_WARN, (f'state is stale: {age * 1e3:.1f} ms old (max_state_age_s '
                                f'{self.max_state_age_s:g}); sending {self.safe_command} '
                                'commands')
        reason, value = self._evaluate()
        if reason in _STATE_FAULTS:
            return LEVEL_ERROR, f'{reason}: {value}'
        if self.last_safe_time is not None and now - self.last_safe_time <= self.warn_window_s:
            message = f'safe commands sent in the last {self.warn_window_s:g} s'
            if self.last_reason:
                message += f' (newest: {self.last_reason})'
            return LEVEL_WARN, message
        return LEVEL_OK, 'commanding from fresh states'

    def health(self, now: float) -> Health:
        """:meth:`level` at ``now`` with the values the diagnostics publish."""
        level, message = self.level(now)
        age = self.state_age(now)
        stats = self.period_stats()
        values = {
            'achieved_rate_hz': f'{stats["rate_hz"]:.2f}',
            'period_p50_ms': f'{stats["p50"] * 1e3:.3f}',
            'period_p99_ms': f'{stats["p99"] * 1e3:.3f}',
            'period_max_ms': f'{stats["max"] * 1e3:.3f}',
            'state_age_ms': 'none' if age is None else f'{age * 1e3:.3f}',
            'max_state_age_ms': f'{self.max_state_age_s * 1e3:.3f}',
            'commands': str(self.commands),
            'policy_commands': str(self.policy_commands),
            'safe_commands': str(sum(self.safe_counts.values())),
            **{f'safe_{reason}': str(n) for reason, n in self.safe_counts.items()},
            'joint_states_received': str(self.states),
            'safe_command': self.safe_command,
        }
        if self.floating:
            values['odom_received'] = str(self.odoms)
        return Health(level, message, values)
