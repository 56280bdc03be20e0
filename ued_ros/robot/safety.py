"""Safety rules of the deploy controller that act on the command (pure Python, no rclpy).

:class:`~ued_ros.robot.deploy.DeployController` runs every policy command through
:class:`CommandLimiter` (in actuator order, after the actuator-range clip):

1. **effort limits** (``effort_limits``): ``|effort| <= limit`` per joint (default: the actuator
   range, ctrl range x gear);
2. **joint position soft limits** (``position_limits``, ``position_limit_margin``): a joint at or
   past its soft limit (the model's ``jnt_range`` shrunk by the margin at each end) gets no
   effort that pushes it further (that component is set to 0; effort back inside passes);
3. **soft start** (``soft_start_s``): after activation or a reset the policy efforts are scaled
   by ``min(1, t / soft_start_s)``, a ramp from 0;
4. **rate limit** (``max_effort_step``): each component moves at most ``max_effort_step`` x its
   effort span (high - low) from the previous command sent, per command.

Safe commands (zero / hold / latched zero) bypass 3 and 4: stopping is never slowed down.

:class:`EnvHealthRule` is the fall / attitude guard's test: the env's **own** health rule
(Gymnasium's ``is_healthy`` of Hopper, Walker2d, Ant, Humanoid, evaluated on the ``qpos`` /
``qvel`` the robot reports), so the guard honours the env's options (``healthy_z_range`` ...)
exactly as training did. Envs without one (HalfCheetah, Swimmer, InvertedPendulum) have no guard.

:class:`WatchdogConfig` holds the staged watchdog's limits (the controller applies them): a state
older than ``hold_after_s`` holds the last policy command, older than ``max_state_age_s`` gives
the safe command (WARN), an outage longer than ``state_timeout_s`` latches ERROR.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ued_ros.core.errors import ConfigError
from ued_ros.core.validation import is_int, is_number

__all__ = ['SafetyConfig', 'WatchdogConfig', 'CommandLimiter', 'EnvHealthRule', 'LIMIT_KINDS',
           'LATCHES', 'RANGES']

LIMIT_KINDS = ('effort', 'position', 'rate')
"""Rules that cut a policy command (each counted per command it changed)."""
LATCHES = ('estop', 'fall', 'timeout')
"""Latched safe modes: e-stop, fall guard, state outage past ``state_timeout_s``."""

RANGES: dict[str, tuple[float, float]] = {
    'max_effort_step': (0.0, 1.0),
    'position_limit_margin': (0.0, 0.45),
    'fall_confirm': (1, 1000),
    'soft_start_s': (0.0, 60.0),
    'hold_after_s': (0.0, 3600.0),
    'max_state_age_s': (0.0, 3600.0),
    'state_timeout_s': (0.0, 3600.0),
    'recover_states': (1, 1000),
}
"""Allowed (low, high) of each numeric field (the ROS parameter ranges come from here)."""


def _check_range(name: str, value: Any, integer: bool = False) -> None:
    low, high = RANGES[name]
    ok = is_int(value) if integer else is_number(value)
    if not ok or not (low <= value <= high) or (not integer and not math.isfinite(value)):
        kind = 'an integer' if integer else 'a number'
        raise ConfigError(f'{name} = {value!r}; allowed: {kind} in [{low:g}, {high:g}]')


@dataclass(frozen=True)
class SafetyConfig:
    """The command-limiting safety rules of the deploy node (each one a ROS parameter)."""

    effort_limits: tuple[float, ...] = ()
    """Largest |effort| per joint of ``joints`` (joint units, each > 0 and at most the
    actuator's own limit); empty: the actuator range (ctrl range x gear)."""
    max_effort_step: float = 0.0
    """Largest change of each effort per command, as a fraction of its effort span
    (high - low); 0: no rate limit."""
    position_limits: bool = True
    """Whether a joint at or past its soft position limit gets no effort pushing it further."""
    position_limit_margin: float = 0.0
    """Soft position limit: the model's joint range shrunk by this fraction of it at each end."""
    fall_guard: bool = True
    """Whether the env's own health rule (is_healthy) latches the safe mode when it fails."""
    fall_confirm: int = 1
    """Consecutive unhealthy states that latch the fall guard (1: the first one)."""
    soft_start_s: float = 0.5
    """Seconds over which policy efforts ramp from 0 after activation or a reset (0: none)."""

    def validate(self) -> 'SafetyConfig':
        """Return self, or raise :class:`ConfigError` naming the bad field and value."""
        limits = tuple(self.effort_limits)
        if not all(is_number(v) and math.isfinite(v) and v > 0 for v in limits):
            raise ConfigError(f'effort_limits = {list(limits)!r}; allowed: positive finite '
                              'numbers, one per joint, or [] (the actuator range)')
        _check_range('max_effort_step', self.max_effort_step)
        _check_range('position_limit_margin', self.position_limit_margin)
        _check_range('fall_confirm', self.fall_confirm, integer=True)
        _check_range('soft_start_s', self.soft_start_s)
        for name in ('position_limits', 'fall_guard'):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f'{name} = {getattr(self, name)!r}; allowed: true or false')
        return self


@dataclass(frozen=True)
class WatchdogConfig:
    """The staged watchdog's limits on the age of the newest robot state (0: the default)."""

    hold_after_s: float = 0.0
    """A state older than this (s) holds the last policy command (bounded by max_state_age_s);
    0: 3 control periods."""
    max_state_age_s: float = 0.0
    """A state older than this (s) gives the safe command and WARN; 0: 12 control periods."""
    state_timeout_s: float = 0.0
    """A state outage longer than this (s) latches ERROR and zero effort until a reset or
    re-activation; 0: 125 control periods (1 s at 125 Hz)."""
    recover_states: int = 2
    """After safe commands for a stale state: fresh states needed before the policy resumes."""

    HOLD_PERIODS = 3
    SAFE_PERIODS = 12
    TIMEOUT_PERIODS = 125

    def check_ranges(self) -> 'WatchdogConfig':
        """Return self, or raise :class:`ConfigError` for a field outside its range."""
        for name in ('hold_after_s', 'max_state_age_s', 'state_timeout_s'):
            _check_range(name, getattr(self, name))
        _check_range('recover_states', self.recover_states, integer=True)
        return self

    def resolve(self, dt: float) -> 'WatchdogConfig':
        """The limits with 0 replaced by their defaults for control period ``dt``; validated
        (``hold_after_s <= max_state_age_s < state_timeout_s``)."""
        self.check_ranges()
        out = WatchdogConfig(
            self.hold_after_s or self.HOLD_PERIODS * dt,
            self.max_state_age_s or self.SAFE_PERIODS * dt,
            self.state_timeout_s or self.TIMEOUT_PERIODS * dt, self.recover_states)
        if self.max_state_age_s and not self.hold_after_s:  # an explicit safe limit: hold below
            out = dataclasses.replace(out, hold_after_s=min(out.hold_after_s, out.max_state_age_s))
        if self.max_state_age_s and not self.state_timeout_s:
            out = dataclasses.replace(out, state_timeout_s=max(out.state_timeout_s,
                                                               10.0 * out.max_state_age_s))
        if not out.hold_after_s <= out.max_state_age_s < out.state_timeout_s:
            raise ConfigError(
                f'watchdog limits hold_after_s {out.hold_after_s:g}, max_state_age_s '
                f'{out.max_state_age_s:g}, state_timeout_s {out.state_timeout_s:g}; allowed: '
                'hold_after_s <= max_state_age_s < state_timeout_s')
        return out


class CommandLimiter:
    """Effort, position and rate limits plus the soft start on commands in actuator order.

    ``low``/``high``: the actuator effort range; ``limits``: the :class:`SafetyConfig`'s
    ``effort_limits`` already in actuator order (or None); ``joint_low``/``joint_high``: each
    actuator's joint position range (+-inf where the joint is unlimited).
    """

    def __init__(self, config: SafetyConfig, low: np.ndarray, high: np.ndarray,
                 joint_low: np.ndarray, joint_high: np.ndarray,
                 limits: 'np.ndarray | None' = None):
        self.config = config
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        if limits is not None:
            limits = np.asarray(limits, np.float64)
            too_big = limits > np.maximum(np.abs(low), np.abs(high)) + 1e-12
            if np.any(too_big):
                raise ConfigError(
                    f'effort_limits {limits.tolist()} exceed the actuator range '
                    f'[{low.tolist()}, {high.tolist()}] at index(es) '
                    f'{np.flatnonzero(too_big).tolist()}; allowed: at most the actuator limit')
            low, high = np.maximum(low, -limits), np.minimum(high, limits)
        self.low, self.high = low, high
        self.span = high - low
        jl, jh = np.asarray(joint_low, np.float64), np.asarray(joint_high, np.float64)
        width = np.where(np.isfinite(jh - jl), jh - jl, 0.0)
        m = config.position_limit_margin
        self.soft_low = np.where(np.isfinite(jl), jl + m * width, -np.inf)
        self.soft_high = np.where(np.isfinite(jh), jh - m * width, np.inf)
        self.counts = {kind: 0 for kind in LIMIT_KINDS}
        """Commands each rule changed."""
        self.last_kinds: tuple[str, ...] = ()
        """Rules that changed the newest command."""

    def ramp(self, since_start: float) -> float:
        """Soft-start scale ``since_start`` seconds after activation (1 once it is over)."""
        if self.config.soft_start_s <= 0.0:
            return 1.0
        return float(min(1.0, max(0.0, since_start / self.config.soft_start_s)))

    def apply(self, effort: np.ndarray, joint_position: 'np.ndarray | None',
              previous: np.ndarray, since_start: float) -> np.ndarray:
        """The limited command for policy ``effort`` (actuator order).

        ``joint_position``: the position of each actuator's joint (None: no position limits);
        ``previous``: the command sent last (actuator order); ``since_start``: seconds since
        activation (soft start).
        """
        kinds = []
        out = np.clip(np.asarray(effort, np.float64), self.low, self.high)
        if not np.array_equal(out, effort):
            kinds.append('effort')
        if self.config.position_limits and joint_position is not None:
            q = np.asarray(joint_position, np.float64)
            pushing = ((q >= self.soft_high) & (out > 0.0)) | ((q <= self.soft_low) & (out < 0.0))
            if np.any(pushing):
                out = np.where(pushing, 0.0, out)
                kinds.append('position')
        out = out * self.ramp(since_start)
        step = self.config.max_effort_step
        if step > 0.0:
            bound = step * self.span
            limited = np.clip(out, previous - bound, previous + bound)
            if not np.array_equal(limited, out):
                kinds.append('rate')
            out = limited
        for kind in kinds:
            self.counts[kind] += 1
        self.last_kinds = tuple(kinds)
        return out


class EnvHealthRule:
    """The env's own health rule (Gymnasium's ``is_healthy``) on a state a robot reports.

    ``EnvHealthRule(env_id, obs_mode, env_options)`` builds the env once (with the options the
    policy was trained with); :meth:`__call__` sets ``qpos``/``qvel`` and reads ``is_healthy``.
    :attr:`available` is False for envs without a health rule (the guard then never trips).
    """

    def __init__(self, env_id: str, obs_mode: str = 'full',
                 env_options: tuple = (),
                 make: 'Callable[..., Any] | None' = None):
        if make is None:
            from ued_ros.core.envs import make_gym_env as make
        self.env_id = env_id
        self.env = make(env_id, obs_mode=obs_mode, env_options=tuple(env_options or ()))
        self.unwrapped = self.env.unwrapped
        self.available = hasattr(type(self.unwrapped), 'is_healthy')
        self.options = {name[1:]: getattr(self.unwrapped, name) for name in
                        ('_healthy_z_range', '_healthy_angle_range', '_healthy_state_range',
                         '_healthy_reward') if hasattr(self.unwrapped, name)}
        self.options.pop('healthy_reward', None)

    def describe(self) -> str:
        """The rule's options, e.g. ``healthy_z_range (0.7, inf), healthy_angle_range ...``."""
        if not self.available:
            return f'{self.env_id} has no health rule'
        return ', '.join(f'{k} {tuple(float(x) for x in v)}' for k, v in self.options.items())

    def __call__(self, qpos: np.ndarray, qvel: np.ndarray) -> bool:
        """Whether the state is healthy by the env's rule (True without a rule)."""
        if not self.available:
            return True
        # Gymnasium's health rules read qpos / qvel only (state_vector, the torso height and
        # angle): set them without set_state's mj_forward (a third of the cost per state).
        data = self.unwrapped.data
        data.qpos[:] = qpos
        data.qvel[:] = qvel
        return bool(self.unwrapped.is_healthy)

    def close(self) -> None:
        """Close the env."""
        self.env.close()
