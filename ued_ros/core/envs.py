"""Level-parameterised Gymnasium MuJoCo environments and batched env slots (no rclpy).

:class:`LevelEnv` applies a :class:`~ued_ros.core.levels.Level` to one MuJoCo model, always
scaling from the defaults captured at construction (``reset()`` does not undo model changes, so
scaling cumulatively would drift), and runs the level's delay and noise
(:class:`~ued_ros.core.sim2real.SignalChain`) between the caller's actions and observations and
the model. :class:`EnvSlots` runs ``num_envs`` of them in lockstep: one
call to :meth:`EnvSlots.step` answers one batch of actions, resets finished slots with their
pending level, and reports every finished episode for the level it actually ran.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ued_ros.core.levels import Level, LevelSpace, level_space
from ued_ros.core.sim2real import SignalChain

__all__ = ['SlotLevel', 'EpisodeEnd', 'StepResult', 'LevelEnv', 'EnvSlots', 'make_gym_env',
           'flag_faults', 'split_slots']


def make_gym_env(env_id: str, max_episode_steps: 'int | None' = None, obs_mode: str = 'full',
                 env_options: tuple = ()):
    """``gymnasium.make`` with an optional shorter time limit; errors name the env id.

    ``obs_mode`` 'proprioceptive' passes Gymnasium's options that leave out what a robot cannot
    measure (:func:`ued_ros.core.obs_rules.gym_kwargs`); 'full' is the env's default.
    ``env_options`` (checked by :func:`ued_ros.core.env_options.parse_env_options`: the model's
    ``xml_file``, reward and termination options) go to the env's constructor; a model the
    env's code cannot run raises :class:`~ued_ros.core.errors.ConfigError` naming the file.
    """
    from ued_ros.core.env_options import check_env_id, make_env
    from ued_ros.core.obs_rules import gym_kwargs

    check_env_id(env_id)
    kwargs: dict = dict(gym_kwargs(env_id, obs_mode))
    if max_episode_steps:
        kwargs['max_episode_steps'] = int(max_episode_steps)
    return make_env(env_id, tuple(env_options), **kwargs)


class LevelEnv:
    """One Gymnasium MuJoCo env whose physics follow a level of its :class:`LevelSpace`."""

    def __init__(self, env_id: str, space: 'LevelSpace | None' = None,
                 max_episode_steps: 'int | None' = None, obs_mode: str = 'full',
                 noise_seed: int = 0, obs_noise: bool = True,
                 env_options: 'tuple | None' = None):
        """Create the env and capture the model's default physical parameters.

        ``noise_seed`` seeds the signal chain until a seeded :meth:`reset`; ``obs_noise``
        False leaves the returned observations unnoised (the robot stand-in noises its
        sensor readings itself, with the same std). ``env_options`` None: the space's
        (:attr:`LevelSpace.env_options`, the model the space was read from).
        """
        if env_options is None:
            env_options = space.env_options if space is not None else ()
        self.space = space or level_space(env_id, env_options=env_options)
        if tuple(env_options) != self.space.env_options:
            from ued_ros.core.errors import ConfigError

            raise ConfigError(f'{env_id}: env options {list(env_options)} differ from the level '
                              f'space\'s {list(self.space.env_options)}; allowed: the same')
        self.env_options = tuple(env_options)
        self.obs_mode = obs_mode
        self.env = make_gym_env(env_id, max_episode_steps, obs_mode, self.env_options)
        self.model = self.env.unwrapped.model
        self.data = self.env.unwrapped.data
        # A live view of the warning counters (the field lookup itself costs ~0.5 us a step).
        self._warning_numbers = self.data.warning.number
        self._gravity0 = self.model.opt.gravity.copy()
        self._gear0 = self.model.actuator_gear[:, 0].copy()
        self._viscosity0 = float(self.model.opt.viscosity)
        self._density0 = float(self.model.opt.density)
        self._friction0 = self.model.geom_friction[:, 0].copy()
        self._mass0 = self.model.body_mass.copy()
        self._inertia0 = self.model.body_inertia.copy()
        self._damping0 = self.model.dof_damping.copy()
        self._mass_scale = 1.0
        self.level = self.space.default_level()
        self.observation_space = self.env.observation_space
        self.action_space = self.env.action_space
        self.signals = SignalChain(int(np.prod(self.action_space.shape)),
                                   self.action_space.low, self.action_space.high, noise_seed)
        self._obs_noise = bool(obs_noise)
        self._signals_on = False
        self.applied_action: 'np.ndarray | None' = None
        """The action the model received at the last step (after delay and noise)."""

    def apply_level(self, level: Level) -> None:
        """Set the model's physics to ``level`` (scaled from the captured defaults)."""
        values = level.as_dict()
        if 'gravity' in values:
            g0 = float(np.linalg.norm(self._gravity0))
            self.model.opt.gravity[:] = self._gravity0 * (values['gravity'] / g0)
        if 'gear_scale' in values:
            self.model.actuator_gear[:, 0] = self._gear0 * values['gear_scale']
        if 'viscosity' in values:
            self.model.opt.viscosity = values['viscosity']
        if 'density' in values:
            self.model.opt.density = values['density']
        if 'friction_scale' in values:
            self.model.geom_friction[:, 0] = self._friction0 * values['friction_scale']
        if 'damping_scale' in values:
            self.model.dof_damping[:] = self._damping0 * values['damping_scale']
        if 'mass_scale' in values and values['mass_scale'] != self._mass_scale:
            import mujoco

            s = values['mass_scale']
            self.model.body_mass[:] = self._mass0 * s
            self.model.body_inertia[:] = self._inertia0 * s
            # Derived constants (subtree masses, inverse weights of the constraint solver).
            mujoco.mj_setConst(self.model, self.data)
            self._mass_scale = s
        self.signals.configure(values.get('action_delay', 0),
                               values.get('obs_noise_std', 0.0),
                               values.get('action_noise_std', 0.0))
        self.level = level

    def read_level(self) -> dict[str, float]:
        """The level parameters as currently set in the MuJoCo model (for verification)."""
        out = {}
        for name in self.space.names:
            if name == 'gravity':
                out[name] = float(np.linalg.norm(self.model.opt.gravity))
            elif name == 'gear_scale':
                out[name] = float(np.mean(self.model.actuator_gear[:, 0] / self._gear0))
            elif name == 'viscosity':
                out[name] = float(self.model.opt.viscosity)
            elif name == 'density':
                out[name] = float(self.model.opt.density)
            elif name == 'friction_scale':
                out[name] = _mean_ratio(self.model.geom_friction[:, 0], self._friction0)
            elif name == 'mass_scale':
                out[name] = _mean_ratio(self.model.body_mass, self._mass0)
            elif name == 'damping_scale':
                out[name] = _mean_ratio(self.model.dof_damping, self._damping0)
            elif name == 'action_delay':
                out[name] = float(self.signals.delay.periods)
            elif name == 'obs_noise_std':
                out[name] = float(self.signals.obs_noise_std)
            elif name == 'action_noise_std':
                out[name] = float(self.signals.action_noise_std)
        # Round away float noise of the scaling (a boundary value must stay in range).
        return {k: float(np.round(v, 10)) for k, v in out.items()}

    def reset(self, level: 'Level | None' = None, seed: 'int | None' = None) -> np.ndarray:
        """Apply ``level`` (if given) and reset; returns the first observation.

        The signal chain starts the episode too: delay line cleared, its noise streams
        restarted from ``seed`` when one is given.
        """
        if level is not None:
            self.apply_level(level)
        obs, _ = self.env.reset(seed=seed)
        self.signals.reset(seed)
        self._signals_on = self.signals.active
        self.applied_action = None
        self._warnings0 = self._warning_count()
        return self.signals.observation(obs) if self._obs_noise else obs

    def _warning_count(self) -> int:
        # Vectorised field of the warning list: ~5 us, against ~100-270 us for a Python loop
        # over the 7 MjWarningStat objects (measured by bench/perf.py: 45 % of a simulator).
        return int(self._warning_numbers.sum())

    def new_warning(self) -> bool:
        """Whether MuJoCo raised a warning (e.g. an unstable simulation) since the reset."""
        return self._warning_count() > self._warnings0

    def step_raw(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Step without fault detection; :class:`EnvSlots` checks all its slots at once.

        ``action`` goes through the level's delay and action noise; the returned observation
        carries the level's observation noise.
        """
        if not self._signals_on:
            self.applied_action = action
            obs, reward, terminated, truncated, _ = self.env.step(action)
            return obs, reward, terminated, truncated
        applied = self.signals.action(action)
        self.applied_action = applied
        obs, reward, terminated, truncated, _ = self.env.step(applied)
        if self._obs_noise:
            obs = self.signals.observation(obs)
        return obs, reward, terminated, truncated

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, bool]:
        """Step; returns (obs, reward, terminated, truncated, fault).

        A numerical fault (NaN/Inf in observation or reward, or a new MuJoCo warning such as an
        unstable simulation) ends the episode as truncated with ``fault=True``.
        """
        obs, reward, terminated, truncated = self.step_raw(action)
        obs, reward = np.array(obs)[None], np.array([reward], np.float64)
        term, trunc = np.array([terminated]), np.array([truncated])
        fault = flag_faults(obs, reward, term, trunc, np.array([self.new_warning()]))
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), bool(fault[0])

    def close(self) -> None:
        """Close the underlying env."""
        self.env.close()


def _mean_ratio(values: np.ndarray, defaults: np.ndarray) -> float:
    """Mean of values / defaults over the non-zero defaults (1.0 where every default is 0)."""
    nz = defaults != 0
    return float(np.mean(values[nz] / defaults[nz])) if nz.any() else 1.0


@dataclass(frozen=True)
class SlotLevel:
    """The level a slot runs (or will run at its next reset)."""

    level_id: int
    """Teacher's level id (0: the unmodified env, before any assignment)."""
    level: Level
    """Parameter values."""
    learn: bool = True
    """Whether students learn from episodes on it."""
    origin: str = 'fixed'
    """What produced it: one of ``levels.ORIGINS`` (a teacher's, or 'manual')."""
    episode_index: int = -1
    """The slot episode this level is meant for (-1: whichever episode starts next)."""


@dataclass(frozen=True)
class EpisodeEnd:
    """A finished episode of one slot."""

    slot: int
    episode_index: int
    level: SlotLevel
    episode_return: float
    length: int
    terminated: bool
    truncated: bool
    fault: bool
    model_values: dict[str, float] = field(default_factory=dict)
    """Level parameters read back from the MuJoCo model the episode ran in."""


@dataclass
class StepResult:
    """What one lockstep step produced for all slots."""

    obs: np.ndarray
    """Observations to act on [n, obs_dim] (reset observations where an episode ended)."""
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fault: np.ndarray
    episode_start: np.ndarray
    """True where ``obs`` is the first observation of an episode."""
    final_obs: np.ndarray
    """True next observation of the step [n, obs_dim]."""
    level_id: np.ndarray
    """Level id of the episode ``obs`` belongs to."""
    learn: np.ndarray
    ended: list[EpisodeEnd] = field(default_factory=list)


def flag_faults(obs: np.ndarray, reward: np.ndarray, terminated: np.ndarray,
                truncated: np.ndarray, warned: np.ndarray) -> np.ndarray:
    """Flag numerical faults of n env steps in place; return the fault mask (n,).

    A fault is NaN/Inf in a row of ``obs`` (n, obs_dim) or in ``reward``, or a new MuJoCo
    warning (``warned``, e.g. an unstable simulation). Its observation row becomes finite
    (nan_to_num to 0), a non-finite reward 0, and the episode ends as truncated, not terminated.
    """
    fault = ~(np.isfinite(obs).all(axis=1) & np.isfinite(reward)) | warned
    if fault.any():
        obs[fault] = np.nan_to_num(obs[fault], nan=0.0, posinf=0.0, neginf=0.0)
        reward[fault & ~np.isfinite(reward)] = 0.0
        terminated[fault], truncated[fault] = False, True
    return fault


def split_slots(num_envs: int, groups: int) -> list[range]:
    """Split slots 0..num_envs-1 into ``groups`` contiguous, non-empty ranges of near-equal size."""
    if not 1 <= groups <= num_envs:
        raise ValueError(f'groups = {groups}; allowed: 1 to num_envs = {num_envs}')
    bounds = [g * num_envs // groups for g in range(groups + 1)]
    return [range(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


class EnvSlots:
    """``num_envs`` level envs stepped in lockstep, each with a pending level for its reset."""

    def __init__(self, env_id: str, num_envs: int = 1, seed: int = 0,
                 space: 'LevelSpace | None' = None, max_episode_steps: 'int | None' = None,
                 obs_mode: str = 'full', env_options: 'tuple | None' = None):
        """Create the slots; every slot starts on the default level until one is set.

        ``env_options`` None: the space's (:attr:`LevelSpace.env_options`)."""
        if num_envs < 1:
            raise ValueError(f'num_envs must be >= 1; got {num_envs}')
        self.env_id = env_id
        if env_options is None:
            env_options = space.env_options if space is not None else ()
        self.space = space or level_space(env_id, env_options=env_options)
        self.envs = [LevelEnv(env_id, self.space, max_episode_steps, obs_mode,
                              noise_seed=seed + i)
                     for i in range(num_envs)]
        self.num_envs = num_envs
        self.seed = seed
        self.obs_dim = int(np.prod(self.envs[0].observation_space.shape))
        self.act_dim = int(np.prod(self.envs[0].action_space.shape))
        self.action_low = self.envs[0].action_space.low.astype(np.float64)
        self.action_high = self.envs[0].action_space.high.astype(np.float64)
        default = SlotLevel(0, self.space.default_level())
        self.pending: list[SlotLevel] = [default] * num_envs
        self.current: list[SlotLevel] = [default] * num_envs
        self.fresh_pending = [False] * num_envs
        self.level_repeats = 0
        self.episode_index = [0] * num_envs
        self.model_values: list[dict[str, float]] = [{} for _ in range(num_envs)]
        self._ret = np.zeros(num_envs)
        self._len = np.zeros(num_envs, dtype=np.int64)
        self._obs = np.zeros((num_envs, self.obs_dim), dtype=np.float32)
        self.steps = 0
        self.origin_max_steps: dict[str, int] = {}
        """Per origin, a step limit below the time limit (episodes of that origin end truncated
        after it: SFL's scoring rollout length, ``scoring_max_steps``); empty: none."""
        self._cap = np.zeros(num_envs, dtype=np.int64)

    def set_pending(self, slot: int, level: SlotLevel) -> None:
        """Level for the next reset of ``slot`` (never applied mid-episode)."""
        self.pending[slot] = level
        self.fresh_pending[slot] = True

    def _reset_slot(self, i: int, seed: 'int | None' = None) -> np.ndarray:
        pending = self.pending[i]
        meant_for = pending.episode_index
        usable = self.fresh_pending[i] and meant_for in (-1, self.episode_index[i])
        if usable:
            self.current[i] = pending
            self.fresh_pending[i] = False
        elif seed is None:
            # No level arrived for this episode in time: run the current one again.
            self.level_repeats += 1
        self._ret[i] = 0.0
        self._len[i] = 0
        self._cap[i] = self.origin_max_steps.get(self.current[i].origin, 0)
        obs = self.envs[i].reset(self.current[i].level, seed=seed)
        self.model_values[i] = self.envs[i].read_level()
        return obs

    def _levels(self) -> tuple[np.ndarray, np.ndarray]:
        ids = np.array([c.level_id for c in self.current], dtype=np.uint64)
        learn = np.array([c.learn for c in self.current], dtype=bool)
        return ids, learn

    def reset_all(self) -> StepResult:
        """Reset every slot with its pending level (seeded ``seed + slot``)."""
        for i in range(self.num_envs):
            self._obs[i] = self._reset_slot(i, seed=self.seed + i)
        n = self.num_envs
        ids, learn = self._levels()
        zeros = np.zeros(n, dtype=bool)
        return StepResult(self._obs.copy(), np.zeros(n, np.float32), zeros, zeros.copy(),
                          zeros.copy(), np.ones(n, dtype=bool), self._obs.copy(), ids, learn)

    def step(self, actions: np.ndarray, slots: 'range | None' = None) -> StepResult:
        """Step every slot (or the contiguous ``slots``) once; finished slots are reset.

        ``actions`` has one row per stepped slot; the result's arrays too (row k is slot
        ``slots[k]``), while :attr:`EpisodeEnd.slot` is the absolute slot index.
        """
        slots = range(self.num_envs) if slots is None else slots
        if not (isinstance(slots, range) and slots.step == 1 and len(slots)
                and 0 <= slots.start and slots.stop <= self.num_envs):
            raise ValueError(f'slots {slots!r}; allowed: a non-empty range(a, b) within '
                             f'0..{self.num_envs}')
        n = len(slots)
        actions = np.asarray(actions, dtype=np.float64).reshape(n, self.act_dim)
        reward = np.zeros(n, np.float32)
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        fault = np.zeros(n, bool)
        start = np.zeros(n, bool)
        final = np.empty((n, self.obs_dim), np.float32)
        ended = []
        # One clip and one finiteness check for all slots (per-slot numpy calls cost ~5 us each).
        bad = ~np.isfinite(actions).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FloatingPointError(
                f'slot {slots[k]}: action contains NaN/Inf: {actions[k]}')
        clipped = np.clip(actions, self.action_low, self.action_high)
        raw_reward = np.empty(n)
        for k, i in enumerate(slots):
            final[k], raw_reward[k], term[k], trunc[k] = self.envs[i].step_raw(clipped[k])
        fault[:] = flag_faults(final, raw_reward, term, trunc,
                               np.array([self.envs[i].new_warning() for i in slots]))
        reward[:] = raw_reward
        self._ret[slots.start:slots.stop] += raw_reward
        self._len[slots.start:slots.stop] += 1
        self._obs[slots.start:slots.stop] = final
        if self.origin_max_steps:
            cap = self._cap[slots.start:slots.stop]
            trunc |= (cap > 0) & (self._len[slots.start:slots.stop] >= cap) & ~term
        for k in np.flatnonzero(term | trunc):
            i = slots[k]
            te, tr, fa = bool(term[k]), bool(trunc[k]), bool(fault[k])
            ended.append(EpisodeEnd(i, self.episode_index[i], self.current[i],
                                    float(self._ret[i]), int(self._len[i]), te, tr, fa,
                                    self.model_values[i]))
            self.episode_index[i] += 1
            self._obs[i] = self._reset_slot(i)
            start[k] = True
        self.steps += 1
        ids, learn = self._levels()
        sel = slice(slots.start, slots.stop)
        return StepResult(self._obs[sel].copy(), reward, term, trunc, fault, start, final,
                          ids[sel], learn[sel], ended)

    def result_of(self, slots: range) -> StepResult:
        """The current observations of ``slots`` as a first-step result (after reset_all)."""
        sel = slice(slots.start, slots.stop)
        ids, learn = self._levels()
        n = len(slots)
        zeros = np.zeros(n, dtype=bool)
        return StepResult(self._obs[sel].copy(), np.zeros(n, np.float32), zeros, zeros.copy(),
                          zeros.copy(), np.ones(n, dtype=bool), self._obs[sel].copy(),
                          ids[sel], learn[sel])

    def close(self) -> None:
        """Close every env."""
        for env in self.envs:
            env.close()
