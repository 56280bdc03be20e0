"""Control latency and signal noise of a level: one implementation for simulator and robot.

The level parameters ``action_delay``, ``obs_noise_std`` and ``action_noise_std``
(:mod:`ued_ros.core.levels`) are not physics of the MuJoCo model but of the signals between
the policy and the model. :class:`SignalChain` applies them; :class:`ued_ros.core.envs.LevelEnv`
owns one, so the lockstep simulator (:class:`~ued_ros.core.envs.EnvSlots`), the evaluation
(:mod:`ued_ros.core.evaluation`) and the ``robot`` stand-in
(:class:`~ued_ros.robot.robot_sim.RealTimeRobot`) all run this code. No rclpy.

- **Delay** (``action_delay`` = d, whole control periods): a FIFO of d actions. The action
  applied at step t of an episode is the one given at step t - d; during the first d steps it
  is the env's zero action (nothing has come through yet). Cleared at every reset: no action
  crosses an episode boundary.
- **Action noise** (``action_noise_std``): Gaussian, absolute, in action units, added to the
  action that comes out of the delay line (the actuator's error at the time it acts), then
  clipped to the action bounds.
- **Observation noise** (``obs_noise_std``): Gaussian, absolute, in the unit of each entry,
  added to a copy of the observation; the physics state is never touched.

Randomness: the chain's seed spawns two streams, one for the observation noise and one for the
action noise (turning one on does not change the other's draws). :meth:`SignalChain.reset`
with a seed restarts both (``np.random.SeedSequence([seed, SEED_SALT])``), without one they
continue, so a slot seeded once draws a fresh sequence every episode and an evaluation episode
seeded ``seed + j`` is reproducible.
"""

from __future__ import annotations

import math

import numpy as np

from ued_ros.core.errors import LevelError

__all__ = ['SEED_SALT', 'ActionDelay', 'SignalChain', 'gaussian_noise']

SEED_SALT = 0x51D2E
"""Mixed into the chain's seed so its streams differ from the env's own seeded RNG."""


def gaussian_noise(rng: np.random.Generator, std: float, shape: 'int | tuple[int, ...]'
                   ) -> np.ndarray:
    """Zero-mean Gaussian noise of standard deviation ``std`` (zeros, no draw, for std 0)."""
    if std <= 0.0:
        return np.zeros(shape)
    return rng.normal(0.0, std, shape)


class ActionDelay:
    """A delay line of ``periods`` control periods over actions of ``act_dim`` values."""

    def __init__(self, act_dim: int, periods: int = 0):
        """Empty line (zero actions in flight); ``periods`` must be a whole number >= 0."""
        self.act_dim = int(act_dim)
        self.reset(periods)

    def reset(self, periods: 'int | None' = None) -> None:
        """Clear the line (zeros in flight), optionally with another number of periods."""
        if periods is not None:
            d = float(periods)
            if not (math.isfinite(d) and d >= 0 and d.is_integer()):
                raise LevelError(f'action delay {periods!r}; allowed: a whole number of '
                                 'control periods >= 0')
            self.periods = int(d)
        self._line = np.zeros((self.periods, self.act_dim))
        self._head = 0

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """Push ``action``; return the one due now (given ``periods`` calls ago, else zeros)."""
        if self.periods == 0:
            return action
        out = self._line[self._head].copy()
        self._line[self._head] = action
        self._head = (self._head + 1) % self.periods
        return out


class SignalChain:
    """Delay and noise between a policy and one MuJoCo env (see the module docstring)."""

    def __init__(self, act_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 seed: int = 0):
        """A chain with no delay and no noise until :meth:`configure`."""
        self.delay = ActionDelay(act_dim)
        self.action_low = np.asarray(action_low, np.float64)
        self.action_high = np.asarray(action_high, np.float64)
        self.obs_noise_std = 0.0
        self.action_noise_std = 0.0
        self.seed(seed)

    def seed(self, seed: int) -> None:
        """Restart both noise streams from ``seed``."""
        obs_seq, act_seq = np.random.SeedSequence([int(seed), SEED_SALT]).spawn(2)
        self._obs_rng = np.random.Generator(np.random.PCG64(obs_seq))
        self._act_rng = np.random.Generator(np.random.PCG64(act_seq))

    def configure(self, action_delay: float = 0, obs_noise_std: float = 0.0,
                  action_noise_std: float = 0.0) -> None:
        """Set the level's delay and noise (take effect at the next :meth:`reset`)."""
        for name, value in (('obs_noise_std', obs_noise_std),
                            ('action_noise_std', action_noise_std)):
            if not (math.isfinite(float(value)) and float(value) >= 0.0):
                raise LevelError(f'{name} = {value!r}; allowed: a finite std >= 0')
        self._pending = (action_delay, float(obs_noise_std), float(action_noise_std))

    @property
    def active(self) -> bool:
        """Whether the chain changes anything (a delay or some noise)."""
        return bool(self.delay.periods or self.obs_noise_std > 0.0
                    or self.action_noise_std > 0.0)

    def reset(self, seed: 'int | None' = None) -> None:
        """Start an episode: apply the configured settings, clear the line, maybe reseed."""
        pending = getattr(self, '_pending', None)
        if pending is not None:
            delay, self.obs_noise_std, self.action_noise_std = pending
            self.delay.reset(delay)
        else:
            self.delay.reset()
        if seed is not None:
            self.seed(seed)

    def action(self, action: np.ndarray) -> np.ndarray:
        """The action applied now for the policy's ``action`` (delayed, noised, clipped)."""
        applied = self.delay(np.asarray(action, np.float64))
        if self.action_noise_std > 0.0:
            noise = gaussian_noise(self._act_rng, self.action_noise_std, applied.shape)
            applied = np.clip(applied + noise, self.action_low, self.action_high)
        return applied

    def observation(self, obs: np.ndarray) -> np.ndarray:
        """``obs`` plus this episode's observation noise (a new array; ``obs`` is unchanged)."""
        if self.obs_noise_std <= 0.0:
            return obs
        obs = np.asarray(obs)
        return (obs + gaussian_noise(self._obs_rng, self.obs_noise_std, obs.shape)).astype(
            obs.dtype)
