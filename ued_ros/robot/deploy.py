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
- With a :class:`~ued_ros.robot.safety.WatchdogConfig` the watchdog is staged (hold the last
  command, then the safe command, then a latched ERROR), and with a
  :class:`~ued_ros.robot.safety.SafetyConfig` the effort / position / rate limits, the soft
  start and the fall guard act on every policy command (:mod:`ued_ros.robot.safety`). The
  e-stop (:meth:`DeployController.estop`, :meth:`DeployController.estop_input`) latches zero
  effort; :meth:`DeployController.reset` and :meth:`DeployController.activate` release latches.
"""

from __future__ import annotations

import collections
import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ued_ros.core.errors import CheckpointError, ConfigError, UedError, UnknownNameError
from ued_ros.robot.obs_mapping import (OBS_MODES, DeployError, JointStateMapper, MissingJointError,
                                      RobotInterface, robot_interface)
from ued_ros.robot.safety import (LATCHES, CommandLimiter, EnvHealthRule, SafetyConfig,
                                  WatchdogConfig)

__all__ = [
    'SAFE_COMMANDS',
    'SAFE_REASONS',
    'HELD',
    'TRIGGERS',
    'LEVEL_OK',
    'LEVEL_WARN',
    'LEVEL_ERROR',
    'Command',
    'DeployController',
    'DeployPolicy',
    'Health',
    'checkpoint_env',
    'load_deploy_policy',
    'trained_model',
]

SAFE_COMMANDS = ('zero', 'hold')
"""Safe command modes: zero effort, or hold the last policy command (zero before the first)."""
TRIGGERS = ('timer', 'state')
"""When the deploy node acts: at each control timer tick, or when a new state arrives."""
SAFE_REASONS = ('no_state', 'stale', 'missing_joints', 'non_finite', 'malformed',
                'non_finite_command', 'recovering', 'estop', 'fall', 'timeout')
"""Why a safe command was sent (each counted separately).

``no_state``: no joint_states (or, for a floating base, no odom) received yet;
``stale``: the newest state is older than ``max_state_age_s``; ``missing_joints``: the
JointState lacks joints of the observation; ``non_finite``: a needed value is NaN or inf;
``malformed``: fewer positions/velocities than names; ``non_finite_command``: the policy's
command was not finite (the final check); ``recovering``: fresh states again after a stale
one, fewer than ``recover_states`` so far (zero effort); ``estop``, ``fall``, ``timeout``: a
latched safe mode (zero effort).
"""
HELD = 'held'
"""Reason of a command that holds the last policy command over a briefly stale state."""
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
    env_options: tuple = ()
    """The env options the checkpoint was trained with (its model ``xml_file``; () = the
    env's default model)."""
    model: 'dict[str, Any] | None' = None
    """The record of the trained model (:func:`ued_ros.core.env_options.model_record`) as
    loaded now; None only for a checkpoint from before models were recorded."""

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
                       obs_mode: 'str | None' = None,
                       env_options: 'Sequence[str] | None' = None,
                       who: str = 'this deploy node was started with') -> DeployPolicy:
    """Load the actor and observation normaliser of a ``checkpoints/policy_<role>.pt``.

    ``env_id`` / ``obs_mode`` (None or '': the checkpoint's) must match the checkpoint; so must
    ``env_options`` (None or []: the checkpoint's), and the trained model file must still
    have the content the checkpoint recorded (:func:`trained_model`: refused naming both
    models, ``who`` saying where the other came from). Raises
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
    options, model = trained_model(state, path, trained_env, env_options, who)
    iface = robot_interface(trained_env, trained_mode, options)
    nu = int(iface.gear.size)
    if obs_dim != iface.obs_dim or act_dim != nu:
        from ued_ros.core.env_options import describe_model

        raise DeployError(
            f'checkpoint {path!r}: policy of obs_dim {obs_dim}, act_dim {act_dim} does not fit '
            f'{trained_env} ({trained_mode}) with model {describe_model(model)} ({nu} '
            f'actuators); allowed: obs_dim {iface.obs_dim}, act_dim {nu}')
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
                        actor=numpy_actor, obs_norm=norm, env_options=options, model=model)


def checkpoint_env(path: 'str | os.PathLike[str]', env_id: 'str | None' = None,
                   obs_mode: 'str | None' = None, env_options: 'Sequence[str] | None' = None,
                   who: str = 'this robot node was started with',
                   state: 'dict | None' = None) -> tuple[str, str, tuple, dict]:
    """``(env_id, obs_mode, env_options, model record)`` a checkpoint was trained on.

    ``env_id`` / ``obs_mode`` (None: the checkpoint's) must be the checkpoint's and
    ``env_options`` (None or []: the checkpoint's) must load the same model with the same
    options (:func:`trained_model`); otherwise :class:`DeployError` names both. ``state``:
    the checkpoint already loaded (else it is read from ``path``).
    """
    from ued_ros.core import checkpoint

    path = os.path.abspath(os.fspath(path))
    state = checkpoint.load(path) if state is None else state
    if not isinstance(state, dict) or 'env' not in state:
        raise CheckpointError(f'checkpoint {path!r} is not a policy checkpoint; allowed: a '
                              "checkpoints/policy_<role>.pt file with 'env'")
    trained_env, trained_mode = str(state['env']), str(state.get('obs_mode') or 'full')
    if env_id and env_id != trained_env:
        raise DeployError(f'checkpoint {path!r} was trained on {trained_env!r}; {who} env '
                          f'{env_id!r}; allowed: env {trained_env!r} (or leave it out)')
    if obs_mode and obs_mode != trained_mode:
        raise DeployError(f'checkpoint {path!r} was trained with obs_mode {trained_mode!r}; '
                          f'{who} obs_mode {obs_mode!r}; allowed: {trained_mode!r} (or leave it '
                          'out)')
    options, model = trained_model(state, path, trained_env, env_options, who)
    return trained_env, trained_mode, options, model


def trained_model(state: dict, path: str, env_id: str,
                  env_options: 'Sequence[str] | None' = None,
                  who: str = 'this node was started with') -> tuple[tuple, dict]:
    """:func:`ued_ros.core.env_options.checkpoint_model` with its refusals as
    :class:`DeployError` (the node's configure / start-up error)."""
    from ued_ros.core.env_options import checkpoint_model

    try:
        return checkpoint_model(state, path, env_id, env_options, who)
    except UedError as exc:
        raise DeployError(str(exc)) from None


@dataclass(frozen=True)
class Command:
    """One command to publish: efforts in the ``joints`` order and why it was chosen."""

    effort: np.ndarray
    """Float64 efforts (joint units), one per joint of the controller's ``joints``."""
    reason: 'str | None'
    """None for a policy command, ``'held'`` for the last policy command held over a briefly
    stale state, else the :data:`SAFE_REASONS` entry of a safe command."""

    @property
    def safe(self) -> bool:
        """Whether this is a safe command (neither the policy's nor a held one)."""
        return self.reason is not None and self.reason != HELD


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


class _Eval:
    """The policy's (unlimited) command for one state, or why there is none."""

    __slots__ = ('reason', 'message', 'effort', 'position', 'healthy')

    def __init__(self, reason=None, message='', effort=None, position=None, healthy=True):
        self.reason, self.message, self.effort = reason, message, effort
        self.position, self.healthy = position, healthy


class DeployController:
    """The policy, safety rules, a staged watchdog and statistics between states and commands.

    Feed states with :meth:`joint_state` (and :meth:`odom` for a floating base); call
    :meth:`tick` at each control tick for the command to publish. ``joints``: the command order
    (default: the actuated joints in actuator order). ``window``: control intervals kept for
    the period statistics. ``warn_window_s``: a safe command keeps the health at WARN this long.

    Watchdog: ``watchdog`` (a :class:`~ued_ros.robot.safety.WatchdogConfig`, resolved against
    the control period) gives the three stages: a state older than ``hold_after_s`` holds the
    last policy command (reason ``held``), older than ``max_state_age_s`` gives the safe
    command (``stale``; the policy resumes after ``recover_states`` fresh states), an outage
    longer than ``state_timeout_s`` latches ``timeout`` (ERROR, zero effort) until
    :meth:`reset` or :meth:`activate`. Without ``watchdog``, ``max_state_age_s`` (0: three
    control periods) alone applies: no hold stage, no latch (a bare controller).

    Safety: ``safety`` (a :class:`~ued_ros.robot.safety.SafetyConfig`) turns on the effort,
    position and rate limits, the soft start and the fall guard (``health_rule``: a callable
    ``(qpos, qvel) -> bool``; default the env's own :class:`~ued_ros.robot.safety.EnvHealthRule`
    when ``fall_guard`` is on). None: only the actuator-range clip. :meth:`estop` and
    :meth:`estop_input` latch ``estop`` (zero effort) in any case.
    """

    def __init__(self, policy: DeployPolicy, joints: 'Sequence[str] | None' = None,
                 safe_command: str = 'zero', max_state_age_s: float = 0.0,
                 window: int = 1000, warn_window_s: float = 1.0, start_time: float = 0.0,
                 safety: 'SafetyConfig | None' = None, watchdog: 'WatchdogConfig | None' = None,
                 health_rule: 'Callable[[np.ndarray, np.ndarray], bool] | None' = None):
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
        if watchdog is not None:
            wd = watchdog.resolve(self.iface.dt)
            self.hold_after_s, self.max_state_age_s = wd.hold_after_s, wd.max_state_age_s
            self.state_timeout_s, self.recover_states = wd.state_timeout_s, wd.recover_states
        else:
            self.max_state_age_s = max_state_age_s or 3.0 * self.iface.dt
            self.hold_after_s = self.max_state_age_s
            self.state_timeout_s, self.recover_states = math.inf, 1
        self.warn_window_s = float(warn_window_s)
        self.start_time = float(start_time)
        self.mapper = JointStateMapper(self.iface)
        self.floating = self.iface.free_joint is not None
        self._low = self.iface.effort_low[self.order]
        self._high = self.iface.effort_high[self.order]
        self._zero = np.zeros(len(self.joints), np.float64)
        self.safety = safety.validate() if safety is not None else None
        self.limiter: 'CommandLimiter | None' = None
        self.health_rule = None
        if self.safety is not None:
            limits = None
            if self.safety.effort_limits:
                given = np.asarray(self.safety.effort_limits, np.float64)
                if given.size != len(self.joints):
                    raise ConfigError(
                        f'effort_limits has {given.size} values for {len(self.joints)} joints '
                        f'({", ".join(self.joints)}); allowed: one per joint, in that order, '
                        'or [] (the actuator range)')
                limits = np.empty_like(given)
                limits[self.order] = given
            self.limiter = CommandLimiter(self.safety, self.iface.effort_low,
                                          self.iface.effort_high, self.iface.actuated_low,
                                          self.iface.actuated_high, limits)
            if self.safety.fall_guard:
                self.health_rule = health_rule or EnvHealthRule(self.iface.env_id,
                                                                self.iface.obs_mode,
                                                                self.iface.env_options)
        self._joint: '_Joint | None' = None
        self._odom: 'tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, int] | None' \
            = None
        self._seq = 0
        self._cached_key: 'tuple[int, int] | None' = None
        self._cached = _Eval('no_state')
        self.last_good: 'np.ndarray | None' = None
        """The newest policy command sent (``joints`` order)."""
        self._prev_act = np.zeros(self.iface.gear.size, np.float64)
        self.intervals: collections.deque[float] = collections.deque(maxlen=int(window))
        self.last_tick: 'float | None' = None
        self.commands = 0
        self.policy_commands = 0
        self.held_commands = 0
        self.safe_counts = {reason: 0 for reason in SAFE_REASONS}
        self.states = 0
        self.odoms = 0
        self.last_safe_time: 'float | None' = None
        self.last_reason: 'str | None' = None
        self.last_error = ''
        """Message of the newest state's fault (missing joints, non-finite, malformed)."""
        self.latch: 'str | None' = None
        """The latched safe mode (:data:`~ued_ros.robot.safety.LATCHES`), or None."""
        self.latch_message = ''
        self.latch_counts = {kind: 0 for kind in LATCHES}
        self.estop_asserted = False
        """The newest value of the e-stop input (std_msgs/Bool topic)."""
        self.unhealthy_states = 0
        self._unhealthy_run = 0
        self._recovering = False
        self._recover_keys: set = set()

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

    # -- latches, e-stop, activation -------------------------------------------------------
    def _latch(self, kind: str, message: str) -> None:
        if self.latch is None:
            self.latch_counts[kind] += 1
            self.latch, self.latch_message = kind, message

    def estop(self, source: str = 'service') -> None:
        """Latch the e-stop (zero effort) until :meth:`reset` or :meth:`activate`."""
        self._latch('estop', f'e-stop ({source}): zero effort until reset or re-activation')

    def estop_input(self, asserted: bool) -> None:
        """The e-stop input's newest value: True latches the e-stop; False alone releases
        nothing (a :meth:`reset` is refused while it is True)."""
        self.estop_asserted = bool(asserted)
        if self.estop_asserted:
            self.estop('estop topic')

    def reset(self, now: float) -> tuple[bool, str]:
        """Release a latch and re-arm (soft start again, waiting for a fresh state).

        Refused while the e-stop input is asserted. Returns (success, message).
        """
        if self.estop_asserted:
            return False, ('the e-stop input is still true: release it (publish false on '
                           'estop) before the reset')
        was = self.latch
        self._rearm(now)
        return True, (f'released the {was} latch' if was else 'nothing was latched') + \
            '; waiting for a fresh state, then soft start'

    def activate(self, now: float) -> None:
        """(Re-)activation: clear every latch, forget old states, restart the soft start."""
        self._rearm(now)
        if self.estop_asserted:
            self.estop('estop topic')

    def _rearm(self, now: float) -> None:
        self.latch, self.latch_message = None, ''
        self._joint = self._odom = None
        self._cached_key = None
        self._unhealthy_run = 0
        self._recovering = False
        self.last_good = None
        self._prev_act = np.zeros_like(self._prev_act)
        self.start_time = float(now)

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

    def _key(self) -> tuple[int, int]:
        return (self._joint.seq, self._odom[5] if self.floating else 0)

    def _evaluate(self) -> _Eval:
        """The evaluation of the newest state (cached per state)."""
        key = self._key()
        if key == self._cached_key:
            return self._cached
        self._cached_key = key
        self._cached = result = self._compute()
        if result.reason is None:
            if result.healthy:
                self._unhealthy_run = 0
            else:
                self._unhealthy_run += 1
                self.unhealthy_states += 1
        return result

    def _compute(self) -> _Eval:
        joint = self._joint
        base = {}
        if self.floating:
            p, q, lin, ang = self._odom[:4]
            if p.size != 3 or q.size != 4 or lin.size != 3 or ang.size != 3:
                return _Eval('malformed', f'odom has position {p.size}, orientation {q.size}, '
                             f'linear {lin.size}, angular {ang.size} values; allowed: 3, 4, 3, 3')
            base = dict(base_position=p, base_orientation=q, base_linear=lin, base_angular=ang)
        try:
            qpos, qvel = self.mapper.qpos_qvel(joint.names, joint.position, joint.velocity,
                                               **base)
        except MissingJointError as exc:
            return _Eval('missing_joints', str(exc))
        except DeployError as exc:
            return _Eval('malformed', str(exc))
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
            # Checked before the observation: Hopper's velocity clip would turn inf into 10.
            bad = [n for n, v in zip(self.iface.joints, np.isfinite(qpos[self.iface.joint_qpos])
                                     & np.isfinite(qvel[self.iface.joint_dof])) if not v]
            if self.floating and not (np.all(np.isfinite(qpos[self.iface.free_qpos:][:7])) and
                                      np.all(np.isfinite(qvel[self.iface.free_dof:][:6]))):
                bad.append('odom')
            return _Eval('non_finite', f'state has non-finite values for {", ".join(bad)}; '
                         'allowed: finite positions, velocities and base pose/twist')
        action = self.policy.act(self.iface.observation(qpos, qvel))
        effort = self.iface.action_to_effort(action)
        if not np.all(np.isfinite(effort)):
            return _Eval('non_finite_command', 'the policy returned a non-finite action')
        effort = np.clip(effort, self.iface.effort_low, self.iface.effort_high)
        healthy = True if self.health_rule is None else bool(self.health_rule(qpos, qvel))
        position = qpos[self.iface.actuated_qpos] if self.iface.actuated_qpos is not None \
            else None
        return _Eval(effort=effort, position=position, healthy=healthy)

    # -- commands --------------------------------------------------------------------------
    def _safe(self, reason: str, now: float) -> Command:
        self.safe_counts[reason] += 1
        self.last_safe_time = now
        if reason in LATCHES or reason == 'recovering' or self.safe_command == 'zero' \
                or self.last_good is None:
            effort = self._zero.copy()
        else:
            effort = self.last_good.copy()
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
        if command.reason is None:
            self.policy_commands += 1
            self.last_good = command.effort.copy()
            self.last_reason = None
        elif command.reason == HELD:
            self.held_commands += 1
        else:
            self.last_reason = command.reason
        self._prev_act[self.order] = command.effort
        return command

    def _command(self, now: float) -> Command:
        if self.latch is None and self.estop_asserted:
            self.estop('estop topic')
        if self.latch is not None:
            return self._safe(self.latch, now)
        if not self.has_state:
            return self._safe('no_state', now)
        age = now - self.state_stamp()
        if age > self.state_timeout_s:
            self._latch('timeout', f'no fresh state for {age:.3f} s (state_timeout_s '
                        f'{self.state_timeout_s:g}): zero effort until reset or re-activation')
            return self._safe('timeout', now)
        if age > self.max_state_age_s:
            if self.recover_states > 1:
                self._recovering = True
                self._recover_keys = set()
            return self._safe('stale', now)
        result = self._evaluate()
        if result.reason is not None:
            self.last_error = result.message
            return self._safe(result.reason, now)
        self.last_error = ''
        if self.safety is not None and self.safety.fall_guard and \
                self._unhealthy_run >= self.safety.fall_confirm:
            self._latch('fall', f'{self.iface.env_id} health rule failed for '
                        f'{self._unhealthy_run} state(s) ({self._rule_text()}): zero effort '
                        'until reset or re-activation')
            return self._safe('fall', now)
        if age > self.hold_after_s and self.last_good is not None and not self._recovering:
            return Command(self.last_good.copy(), HELD)
        if self._recovering:
            self._recover_keys.add(self._key())
            if len(self._recover_keys) < self.recover_states:
                return self._safe('recovering', now)
            self._recovering = False
        effort = result.effort
        if self.limiter is not None:
            effort = self.limiter.apply(effort, result.position, self._prev_act,
                                        now - self.start_time)
        return Command(effort[self.order].copy(), None)

    def _rule_text(self) -> str:
        describe = getattr(self.health_rule, 'describe', None)
        return describe() if describe is not None else 'the given health rule'

    def watchdog(self, now: float) -> 'Command | None':
        """For ``trigger='state'``: a command when the state is older than ``max_state_age_s``
        or a latch holds (safe or latched), else None.

        The hold stage sends nothing here: with commands sent per state the robot's last
        command already stands (a robot publishing slower than the control rate is no fault).
        """
        now = float(now)
        if self.latch is None and not self.estop_asserted and self.has_state and \
                now - self.state_stamp() <= self.max_state_age_s:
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

        ERROR: a latch (e-stop, fall, state timeout), no state for longer than
        ``max_state_age_s`` since the start / activation, or the newest state is malformed
        (missing joints, non-finite, malformed). WARN: the state is older than
        ``max_state_age_s``, the policy waits for fresh states after one, or a safe command was
        sent in the last ``warn_window_s`` (the hysteresis: one late state does not flap the
        level). OK otherwise, including while a briefly stale state holds the last command.
        """
        now = float(now)
        if self.latch is not None:
            return LEVEL_ERROR, f'{self.latch} latched: {self.latch_message}'
        if self.estop_asserted:
            return LEVEL_ERROR, 'e-stop input asserted'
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
        result = self._evaluate()
        if result.reason in _STATE_FAULTS:
            return LEVEL_ERROR, f'{result.reason}: {result.message}'
        if self._recovering:
            return LEVEL_WARN, (f'recovering: waiting for {self.recover_states} fresh states '
                                'before the policy resumes')
        if self.last_safe_time is not None and now - self.last_safe_time <= self.warn_window_s:
            message = f'safe commands sent in the last {self.warn_window_s:g} s'
            if self.last_reason:
                message += f' (newest: {self.last_reason})'
            return LEVEL_WARN, message
        if age > self.hold_after_s:
            return LEVEL_OK, (f'holding the last command: state {age * 1e3:.1f} ms old '
                              f'(hold_after_s {self.hold_after_s:g})')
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
            'hold_after_ms': f'{self.hold_after_s * 1e3:.3f}',
            'max_state_age_ms': f'{self.max_state_age_s * 1e3:.3f}',
            'state_timeout_ms': f'{self.state_timeout_s * 1e3:.3f}',
            'commands': str(self.commands),
            'policy_commands': str(self.policy_commands),
            'held_commands': str(self.held_commands),
            'safe_commands': str(sum(self.safe_counts.values())),
            **{f'safe_{reason}': str(n) for reason, n in self.safe_counts.items()},
            'latch': self.latch or 'none',
            **{f'latches_{kind}': str(n) for kind, n in self.latch_counts.items()},
            'estop_input': str(self.estop_asserted).lower(),
            'joint_states_received': str(self.states),
            'safe_command': self.safe_command,
        }
        if self.limiter is not None:
            values.update({f'limited_{kind}': str(n) for kind, n in self.limiter.counts.items()})
            values['soft_start_scale'] = f'{self.limiter.ramp(now - self.start_time):.3f}'
        values['fall_guard'] = ('off' if self.health_rule is None else
                                self._rule_text() if getattr(self.health_rule, 'available', True)
                                else 'none (the env has no health rule)')
        values['unhealthy_states'] = str(self.unhealthy_states)
        if self.floating:
            values['odom_received'] = str(self.odoms)
        return Health(level, message, values)
