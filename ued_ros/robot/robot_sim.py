"""A real-time MuJoCo stand-in for robot hardware: the physics of the ``robot`` node (no rclpy).

:class:`RealTimeRobot` runs one :class:`~ued_ros.core.envs.LevelEnv` the way a robot runs: it
takes effort commands whenever they come and advances one control period (``env.dt``, i.e.
``frame_skip`` physics steps) per :meth:`RealTimeRobot.step`, whatever arrived. What makes it
a *robot* rather than a lockstep simulator:

- **Zero-order hold.** The applied command is the newest one that has come through the delay
  line; without a new one the previous command stays (zeros before the first command of an
  episode).
- **Actuation latency** (``latency_ms``). A command received at time ``t`` becomes the applied
  command at the first control step whose time is ``>= t + latency_ms / 1000`` (a tolerance of
  :data:`TIME_EPS` absorbs float rounding). With steps every ``dt`` and ``latency = d * dt``
  a command is applied exactly ``d`` steps later than without latency; a latency that is not a
  multiple of ``dt`` rounds up to ``ceil(latency / dt)`` steps.
- **Command dropout** (``drop_prob``): each received, valid command is lost with that
  probability (one uniform draw per command from its own seeded stream).
- **Observation noise** (``obs_noise_std``): Gaussian, absolute, in joint units (rad, m,
  rad/s, m/s), added to the published joint positions and velocities and to the odometry
  position and twist (not the orientation) - never to the physics state.
- **The level's delay and noise** (``action_delay``, ``obs_noise_std``, ``action_noise_std``;
  :mod:`ued_ros.core.levels`) come on top, applied by the same
  :class:`~ued_ros.core.sim2real.SignalChain` as in the lockstep simulator (inside
  :class:`~ued_ros.core.envs.LevelEnv`): the env action of the held command passes a delay line
  of ``action_delay`` control periods (and the action noise) before MuJoCo gets it. With a
  command every period the total delay is ``ceil(latency_ms / dt) + action_delay`` periods.
  The level's observation noise and ``obs_noise_std`` of the settings are independent
  Gaussians on the same readings: one draw of std ``hypot(settings std, level std)``.
- **Actuator mismatch.** Commands are efforts in joint units; they become env actions with the
  model's *nominal* gear (:meth:`~ued_ros.robot.obs_mapping.RobotInterface.effort_to_action`),
  and MuJoCo multiplies by the level's gear, so ``gear_scale`` acts as motors that are weaker
  or stronger than the controller believes.

Episodes: episode ``j`` of a numbering starts from ``env.reset(seed=seed + j)`` (default seed
:data:`~ued_ros.analysis.transfer.DEFAULT_SEED`, the initial states of the lockstep evaluation
:func:`~ued_ros.analysis.transfer.evaluate_policy`). An episode ends when the robot falls
(``terminated``), at the time limit (``truncated``) or on a numerical fault; the step that ends
it returns a :class:`RobotEpisode` and resets at once with the pending level and settings, which
are applied only at a reset, so one episode never mixes levels or settings. Every reset clears
the delay line and the held command: no command crosses an episode boundary.
:meth:`RealTimeRobot.reset` interrupts the current episode (unreported) and restarts the run:
numbering at 0 and fresh noise and dropout streams, so a reset run is reproducible.

Randomness: one ``np.random.SeedSequence(seed)`` spawns two independent streams, one for the
observation noise and one for the dropout draws; the physics never depends on either.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ued_ros.core.envs import LevelEnv
from ued_ros.core.episodes import new_generation
from ued_ros.core.errors import ConfigError, UedError
from ued_ros.core.evaluation import DEFAULT_SEED
from ued_ros.core.levels import Level, LevelSpace, level_space
from ued_ros.core.sim2real import gaussian_noise
from ued_ros.robot.obs_mapping import RobotInterface, RobotState, robot_interface, robot_state

__all__ = [
    'TIME_EPS',
    'CommandError',
    'RobotSettings',
    'RobotEpisode',
    'RealTimeRobot',
]

TIME_EPS = 1e-9
"""Seconds of float tolerance when a command's due time is compared with a step's time."""


class CommandError(UedError):
    """An effort command the robot refuses (the previous command stays applied)."""

    def __init__(self, kind: str, message: str):
        self.kind = kind
        """'length' (wrong number of values) or 'non_finite' (NaN or Inf)."""
        super().__init__(message)


@dataclass(frozen=True)
class RobotSettings:
    """How far the robot is from an ideal actuator and sensor."""

    obs_noise_std: float = 0.0
    """Std of the absolute Gaussian noise on published positions and velocities (joint units)."""
    latency_ms: float = 0.0
    """Actuation latency: time from a command's arrival to its first control step (ms)."""
    drop_prob: float = 0.0
    """Probability that a received command is lost."""

    def validate(self) -> 'RobotSettings':
        """Return self, or raise :class:`ConfigError` naming the bad value and the range."""
        for name, low, high in (('obs_noise_std', 0.0, math.inf), ('latency_ms', 0.0, math.inf),
                                ('drop_prob', 0.0, 1.0)):
            value = getattr(self, name)
            try:
                ok = math.isfinite(float(value)) and low <= float(value) <= high
            except (TypeError, ValueError):
                ok = False
            if not ok:
                allowed = f'>= {low:g}' if high == math.inf else f'[{low:g}, {high:g}]'
                raise ConfigError(f'{name} = {value!r}; allowed: a finite number {allowed}')
        return self


@dataclass(frozen=True)
class RobotEpisode:
    """One finished episode of the robot."""

    episode_index: int
    """Index in the current numbering (its initial state is seeded ``seed + episode_index``)."""
    episode_return: float
    """Sum of the env rewards."""
    length: int
    """Control steps."""
    fell: bool
    """Ended by the env's termination rule (the robot fell): ``terminated``."""
    truncated: bool
    """Ended by the time limit (or by a fault)."""
    fault: bool
    """Ended by a numerical fault (NaN/Inf or a MuJoCo warning)."""
    level: Level
    """The level read back from the MuJoCo model the episode ran in."""
    settings: RobotSettings = field(default_factory=RobotSettings)
    """Latency, noise and dropout the episode ran with."""
    commands_applied: int = 0
    """Commands that came through the delay line during the episode."""
    commands_dropped: int = 0
    """Commands lost by dropout during the episode."""
    generation: int = 0
    """Numbering it belongs to (``core.episodes.new_generation`` at start-up and every reset):
    with ``episode_index`` its key, unique although every reset numbers from 0 again."""


class RealTimeRobot:
    """A MuJoCo robot that holds the newest effort command and advances one ``dt`` per step."""

    def __init__(self, env_id: str, obs_mode: str = 'full',
                 joints: 'Sequence[str] | None' = None, level: 'Level | None' = None,
                 seed: int = DEFAULT_SEED, max_episode_steps: 'int | None' = None,
                 settings: 'RobotSettings | None' = None, space: 'LevelSpace | None' = None,
                 env_options: 'tuple | None' = None):
        """Build the env and the interface, then start episode 0 (seed ``seed``) on ``level``.

        ``env_options`` (None: the space's, else ()) are the model and rules of the robot
        (:func:`ued_ros.core.env_options.parse_env_options`: the user's ``xml_file``): its
        joints, gears, limits and physics come from that model.
        ``joints`` is the order of the values of a command (default: the actuated joints in
        actuator order); it must name every actuated joint once
        (:meth:`~ued_ros.robot.obs_mapping.RobotInterface.command_order` raises otherwise).
        """
        if env_options is None:
            env_options = space.env_options if space is not None else ()
        self.env_options = tuple(env_options)
        self.iface: RobotInterface = robot_interface(env_id, obs_mode, self.env_options)
        self.env_id = env_id
        self.space = space or level_space(env_id, env_options=self.env_options)
        self.order = self.iface.command_order(joints)
        self.joints: tuple[str, ...] = tuple(joints) if joints else self.iface.actuated
        self.num_commands = len(self.order)
        self.seed = int(seed)
        # Observation noise is drawn here, on the sensor readings (observe), not by the env.
        self.env = LevelEnv(env_id, self.space, max_episode_steps, obs_mode, obs_noise=False)
        self.dt = self.iface.dt
        self._effort_index = np.array(
            [self.iface.joints.index(name) for name in self.iface.actuated], np.int64)
        self.pending_level = level if level is not None else self.space.default_level()
        self.pending_settings = (settings or RobotSettings()).validate()
        self.level = self.pending_level
        self.settings = self.pending_settings
        self.episode_index = 0
        self.generation = new_generation()
        self.episode_return = 0.0
        self.episode_length = 0
        self.total_steps = 0
        self.counters = dict(received=0, accepted=0, dropped=0, rejected_length=0,
                             rejected_non_finite=0, applied=0)
        self._delay: 'collections.deque[tuple[float, np.ndarray]]' = collections.deque()
        self._held = np.zeros(self.num_commands)
        self._ep_applied = 0
        self._ep_dropped = 0
        self.model_level: dict[str, float] = {}
        self.reset()

    # -- configuration (applied at the next reset) -----------------------------------------
    def set_pending_level(self, level: Level) -> None:
        """Level of the next episode (never applied mid-episode)."""
        if level.env_id != self.env_id:
            raise ConfigError(f'level of {level.env_id!r} for a {self.env_id!r} robot; '
                              f'allowed: a level of {self.env_id}')
        self.pending_level = level

    def set_pending_settings(self, settings: RobotSettings) -> None:
        """Latency, noise and dropout of the next episode (validated now)."""
        self.pending_settings = settings.validate()

    # -- commands --------------------------------------------------------------------------
    def check_command(self, command: Sequence[float]) -> np.ndarray:
        """The command as a float64 array, or :class:`CommandError` (wrong length, NaN/Inf)."""
        values = np.asarray(command, np.float64).ravel()
        if values.size != self.num_commands:
            raise CommandError(
                'length', f'effort command has {values.size} values; allowed: exactly '
                f'{self.num_commands}, one per joint of {", ".join(self.joints)}')
        if not np.isfinite(values).all():
            raise CommandError(
                'non_finite', f'effort command {values.tolist()} contains NaN or Inf; allowed: '
                f'finite efforts for {", ".join(self.joints)}')
        return values

    def submit(self, command: Sequence[float], now: float) -> bool:
        """Receive a command at time ``now`` (s); return False when dropout lost it.

        Raises :class:`CommandError` (counted as rejected) for a malformed command; the held
        command is unchanged then.
        """
        self.counters['received'] += 1
        try:
            values = self.check_command(command)
        except CommandError as exc:
            self.counters[f'rejected_{exc.kind}'] += 1
            raise
        if self._drop_rng.random() < self.settings.drop_prob:
            self.counters['dropped'] += 1
            self._ep_dropped += 1
            return False
        self.counters['accepted'] += 1
        due = float(now) + self.settings.latency_ms / 1000.0
        self._delay.append((due, values))
        # Latency is fixed within an episode, so due times increase along the line: of the
        # commands already due, only the newest can ever be applied (keeps the line short while
        # the robot is paused).
        while len(self._delay) >= 2 and self._delay[1][0] <= now + TIME_EPS:
            self._delay.popleft()
        return True

    @property
    def held_command(self) -> np.ndarray:
        """The command applied at the last step (in the order of :attr:`joints`)."""
        return self._held.copy()

    @property
    def in_flight(self) -> int:
        """Commands received but not yet applied (waiting out the latency)."""
        return len(self._delay)

    def _take_due(self, now: float) -> None:
        while self._delay and self._delay[0][0] <= now + TIME_EPS:
            self._held = self._delay.popleft()[1]
            self.counters['applied'] += 1
            self._ep_applied += 1

    def action(self) -> np.ndarray:
        """The env action of the held command (efforts / nominal gear, clipped to ctrl range)."""
        effort = np.zeros(len(self.iface.actuated))
        effort[self.order] = self._held
        return self.iface.effort_to_action(effort)

    # -- stepping --------------------------------------------------------------------------
    def step(self, now: float) -> 'RobotEpisode | None':
        """Advance one control period at time ``now`` (s) with the newest due command.

        Returns the finished episode when this step ended one (the robot has already been reset
        to the next episode then), else None.
        """
        self._take_due(now)
        action = self.action()
        _, reward, terminated, truncated, fault = self.env.step(action)
        self._ctrl = self.env.applied_action  # after the level's delay line and action noise
        self.episode_return += reward
        self.episode_length += 1
        self.total_steps += 1
        if not (terminated or truncated):
            return None
        result = RobotEpisode(
            episode_index=self.episode_index, episode_return=float(self.episode_return),
            length=self.episode_length, fell=bool(terminated), truncated=bool(truncated),
            fault=bool(fault), level=self.space.make(self.model_level), settings=self.settings,
            commands_applied=self._ep_applied, commands_dropped=self._ep_dropped,
            generation=self.generation)
        self.episode_index += 1
        self._start_episode()
        return result

    def reset(self) -> None:
        """Interrupt the episode (unreported) and restart the run at episode 0.

        A new ``generation`` starts, so the new episode 0 has a key of its own.
        Applies the pending level and settings, seeds episode 0 with ``seed`` and restarts the
        noise and dropout streams.
        """
        noise_seq, drop_seq = np.random.SeedSequence(self.seed).spawn(2)
        self._noise_rng = np.random.Generator(np.random.PCG64(noise_seq))
        self._drop_rng = np.random.Generator(np.random.PCG64(drop_seq))
        self.episode_index = 0
        self.generation = new_generation(self.generation)
        self._start_episode()

    def _start_episode(self) -> None:
        self.level = self.pending_level
        self.settings = self.pending_settings
        self.env.reset(self.level, seed=self.seed + self.episode_index)
        self.model_level = self.env.read_level()
        self.episode_return = 0.0
        self.episode_length = 0
        self._delay.clear()
        self._held = np.zeros(self.num_commands)
        self._ctrl = np.zeros(len(self.iface.actuated))
        self._ep_applied = 0
        self._ep_dropped = 0

    # -- what the robot measures -----------------------------------------------------------
    def true_state(self) -> RobotState:
        """The exact joint and base state of the physics (what the sensors would read unnoised)."""
        return robot_state(self.iface, self.env.data.qpos, self.env.data.qvel)

    def observe(self) -> RobotState:
        """The published state: :meth:`true_state` plus this episode's observation noise.

        Fresh noise on every call (each call is one sensor reading); orientation is never
        noised (it stays a unit quaternion). Its std is :attr:`obs_noise_std`.
        """
        state = self.true_state()
        std = self.obs_noise_std
        if std <= 0.0:
            return state
        rng = self._noise_rng
        n = len(state.names)
        position = state.position + gaussian_noise(rng, std, n)
        velocity = state.velocity + gaussian_noise(rng, std, n)
        if state.base_position is None:
            return RobotState(state.names, position, velocity)
        return RobotState(state.names, position, velocity,
                          state.base_position + gaussian_noise(rng, std, 3),
                          state.base_orientation,
                          state.base_linear + gaussian_noise(rng, std, 3),
                          state.base_angular + gaussian_noise(rng, std, 3))

    @property
    def obs_noise_std(self) -> float:
        """Std of this episode's sensor noise: the settings' and the level's, combined.

        Two independent Gaussians add to one of std ``hypot(settings, level)``.
        """
        return math.hypot(self.settings.obs_noise_std, self.env.signals.obs_noise_std)

    def joint_efforts(self) -> np.ndarray:
        """Effort per JointState joint applied at the last step (joint units; 0 if unactuated).

        The effort the motors really gave: control x the level's gear, so a weak-actuator level
        shows less effort than was commanded.
        """
        out = np.zeros(len(self.iface.joints))
        out[self._effort_index] = self._ctrl * self.env.model.actuator_gear[:, 0]
        return out

    def close(self) -> None:
        """Close the env."""
        self.env.close()
