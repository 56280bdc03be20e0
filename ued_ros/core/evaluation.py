"""Policy evaluation on fixed levels: the unmodified env, the transfer levels of Table 3 and the
sim-to-real test levels, and the level names and ``name=value`` texts that pick them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from ued_ros.core.envs import LevelEnv
from ued_ros.core.errors import LevelError, UnknownNameError
from ued_ros.core.levels import (SIM2REAL_LEVELS, Level, LevelSpace, level_space, sim2real_level,
                                 transfer_level)

__all__ = ['DEFAULT_SEED', 'EvalResult', 'evaluate', 'evaluation_levels', 'named_levels',
           'parse_assignments', 'parse_level_spec', 'resolve_levels', 'sim2real_levels']

ActFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class EvalResult:
    """Returns and lengths of deterministic rollouts on one level."""

    level_name: str
    level: Level
    returns: tuple[float, ...]
    lengths: tuple[int, ...]

    @property
    def mean(self) -> float:
        """Mean episode return."""
        return float(np.mean(self.returns))


def evaluation_levels(space: LevelSpace, swimmer_fluid: str = 'viscosity') -> dict[str, Level]:
    """'default' plus 'level1'..'level3' of Table 3 (and density variants where they exist)."""
    levels = {'default': space.default_level()}
    for k in (1, 2, 3):
        levels[f'level{k}'] = transfer_level(space, k, swimmer_fluid)
    if 'gravity' not in space.names and 'density' in space.names and swimmer_fluid != 'density':
        for k in (1, 2, 3):
            levels[f'level{k}_density'] = transfer_level(space, k, 'density')
    return levels


def evaluate(act: ActFn, env_id: str, level: 'Level | None' = None, episodes: int = 10,
             seed: int = 10_000, max_episode_steps: 'int | None' = None,
             level_name: str = 'custom', env: 'LevelEnv | None' = None,
             env_options: tuple = ()) -> EvalResult:
    """Run ``episodes`` rollouts of ``act`` (obs -> action, deterministic) on ``level``.

    Episode j is seeded ``seed + j`` so that every policy sees the same initial states.
    Without ``env`` one is built for ``env_id`` with ``env_options`` (the model).
    """
    space = env.space if env is not None else level_space(env_id, env_options=env_options)
    level = level if level is not None else space.default_level()
    own = env is None
    env = env or LevelEnv(env_id, space, max_episode_steps)
    returns, lengths = [], []
    try:
        for j in range(episodes):
            obs = env.reset(level, seed=seed + j)
            total, n, done = 0.0, 0, False
            while not done:
                obs, r, te, tr, _ = env.step(act(obs))
                total += r
                n += 1
                done = te or tr
            returns.append(total)
            lengths.append(n)
    finally:
        if own:
            env.close()
    return EvalResult(level_name, level, tuple(returns), tuple(lengths))


DEFAULT_SEED = 10_000
"""Seed of evaluation episode 0 (episode j uses seed + j); same as the periodic evaluation."""


def named_levels(space: LevelSpace, sim2real: bool = False) -> dict[str, Level]:
    """'default', 'level1'..'level3' of Table 3 and, for Swimmer, 'level1_density'..

    ``sim2real`` adds the sim-to-real test levels 'sim2real1'..'sim2real3'.
    """
    levels = evaluation_levels(space, 'viscosity')
    if sim2real:
        levels.update(sim2real_levels(space))
    return levels


def sim2real_levels(space: LevelSpace) -> dict[str, Level]:
    """'sim2real1'..'sim2real3' (:func:`ued_ros.core.levels.sim2real_level`)."""
    return {f'sim2real{k}': sim2real_level(space, k) for k in sorted(SIM2REAL_LEVELS)}


SIM2REAL_GROUP = 'sim2real'
"""Level name that stands for all three sim-to-real test levels (``--level sim2real``)."""


def _expand_names(names: Sequence[str]) -> list[str]:
    out: list[str] = []
    for name in names:
        out += ([f'sim2real{k}' for k in sorted(SIM2REAL_LEVELS)] if name == SIM2REAL_GROUP
                else [name])
    return out


def parse_assignments(texts: Sequence[str], space: LevelSpace) -> dict[str, float]:
    """Parse ``['gravity=12.0', 'gear_scale=0.6']`` into checked ``{name: value}``.

    Raises :class:`LevelError` for malformed text, a value outside the allowed range or a name
    given twice, and :class:`UnknownNameError` for a name the level space does not have.
    """
    out: dict[str, float] = {}
    for text in texts:
        name, sep, value = str(text).partition('=')
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise LevelError(
                f'level assignment {text!r} must look like name=value, e.g. '
                f'{space.names[0]}={space.params[0].default:g}; allowed names: '
                f'{", ".join(space.names)}')
        spec = space.spec(name)
        if name in out:
            raise LevelError(f'level parameter {name!r} is set twice ({out[name]:g} and '
                             f'{value}); allowed: each name once')
        out[name] = spec.check(value)
    return out


def resolve_levels(space: LevelSpace, names: 'Sequence[str] | None' = None,
                   assignments: 'Mapping[str, float] | None' = None) -> dict[str, Level]:
    """The levels to evaluate.

    - neither given: every named level of Table 3 (:func:`named_levels`);
    - ``names`` only: those named levels (Table 3's, 'sim2real1'..'sim2real3', or 'sim2real'
      for all three);
    - ``assignments`` only: one level 'custom' (defaults plus the assignments);
    - both: each named level with the assignments applied on top ('level2+gravity=12').
    """
    assignments = dict(assignments or {})
    if not names and not assignments:
        return named_levels(space)
    if not names:
        return {'custom': space.make(assignments)}
    known = named_levels(space, sim2real=True)
    names = _expand_names(names)
    out: dict[str, Level] = {}
    suffix = ','.join(f'{k}={v:g}' for k, v in assignments.items())
    for name in names:
        if name not in known:
            raise UnknownNameError(f'evaluation level of {space.env_id}', name, list(known))
        if assignments:
            out[f'{name}+{suffix}'] = space.make({**known[name].as_dict(), **assignments})
        else:
            out[name] = known[name]
    return out


def parse_level_spec(space: LevelSpace, text: str) -> tuple[str, Level]:
    """One level from text: ``(name, level)``.

    Accepted: a named level ('default', 'level1'..'level3', '1'..'3' for 'level<k>', Swimmer's
    'level1_density'.., 'sim2real1'..'sim2real3'), assignments ('gravity=12.0,gear_scale=0.6':
    named by them, 'gravity=12,gear_scale=0.6'), or a named level first and assignments on top ('level2,gravity=12':
    'level2+gravity=12').
    Raises :class:`LevelError` for malformed text or a value outside the schema's allowed range,
    :class:`UnknownNameError` for an unknown level or parameter name.
    """
    known = named_levels(space, sim2real=True)
    parts = [p.strip() for p in str(text).split(',')]
    if not str(text).strip() or not all(parts):
        raise LevelError(
            f'level {text!r} has an empty item; allowed: a level name ({", ".join(known)}, or '
            f'1-3), name=value assignments of {", ".join(space.names)}, or a name then '
            'assignments, comma-separated')
    names = [p for p in parts if '=' not in p]
    if len(names) > 1 or (names and parts[0] != names[0]):
        what = f'names {len(names)} levels' if len(names) > 1 else \
            f'puts level {names[0]!r} after an assignment'
        raise LevelError(
            f'level {text!r} {what}; allowed: at most one level name ({", ".join(known)}), '
            'first, then name=value assignments')
    name = names[0] if names else None
    if name is not None and f'level{name}' in known:
        name = f'level{name}'
    assignments = parse_assignments([p for p in parts if '=' in p], space)
    ((key, level),) = resolve_levels(space, [name] if name else None, assignments).items()
    if name is None:  # named by its assignments, so two user levels never share a name
        key = ','.join(f'{k}={v:g}' for k, v in assignments.items())
    return key, level
