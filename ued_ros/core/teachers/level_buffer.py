"""The PLR level buffer as pure functions: state in, state out (numpy only).

The buffer holds up to ``capacity`` levels as fixed-length float vectors (the teachers store
the level's varied parameters in the unit cube, :meth:`LevelSpace.to_unit`), each with a score
S_i, the episode count C_i at which it was last played and the best return seen on it.

Replay distribution (Jiang et al. 2021a, eq. 6-7 of the paper in dcd's normalised form)::

    P(i) = (1 - rho) P_S(i) + rho P_C(i)

- ``rho`` is :attr:`LevelBufferConfig.staleness_coef` (the paper's beta in eq. 7).
- P_S(i) = h_i^(1/beta) / sum_j h_j^(1/beta), beta = :attr:`LevelBufferConfig.temperature`;
  for the 'rank' transform h_i = 1 / rank(S_i). Ranks are 1 for the highest score; ties are
  broken deterministically by level id, the lower (older) id ranking first (a stable sort by
  descending score, then ascending level id).
- P_C(i) = (c - C_i) / sum_j (c - C_j) for the 'power' staleness transform with staleness
  temperature 1, where c = :attr:`LevelBufferState.episode_count`. c counts the episodes
  reported to the buffer: +1 for every :func:`sample_replay` and every :func:`insert` call
  (accepted or not); a level's C_i is set to the new c when it is replayed or inserted.
- Distributions that are all zero (e.g. every level just played) fall back to uniform over the
  stored levels.

Which rule follows which reference:

- Replay decision (:func:`should_replay`, :attr:`LevelBufferConfig.replay_schedule`):
  'fixed' is jaxued ``LevelSampler.sample_replay_decision`` (src/jaxued/level_sampler.py):
  replay with probability ``replay_prob`` once size / capacity >= ``min_fill_ratio``.
  'proportionate' is dcd ``LevelSampler.sample_replay_decision`` (level_replay/level_sampler.py,
  the ``sample_full_distribution`` branch that dcd's UED runs take): replay with probability
  min(size / capacity, ``replay_prob``) once size / capacity >= ``rho``. dcd's ``rho``
  (``--level_replay_rho``) is this buffer's ``min_fill_ratio``, the *minimum* fill before any
  replay, not the replay probability.
- Eviction (:func:`insert` on a full buffer, :attr:`LevelBufferConfig.eviction`): 'weight'
  (default) offers the row of the lowest replay weight P(i), staleness included: jaxued
  ``LevelSampler._get_next_idx`` (``level_weights(sampler).argmin()``) and dcd
  ``LevelSampler._next_buffer_index`` with ``seed_buffer_priority='replay_support'``
  (``sample_weights().argmin()``, dcd's default). 'score' offers the row of the lowest score S_i
  (dcd's other ``seed_buffer_priority``, ``seed_scores.argmin()``). Ties go to the lowest row
  index, as ``argmin`` does in both references. The newcomer replaces that row only if its
  score is strictly higher than the row's score (jaxued ``_insert_new``: ``scores[idx] < score``).

Every function returns a new state and never modifies its input (state arrays are read-only).
Randomness comes only from the ``np.random.Generator`` passed in, so a seed fixes everything.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ued_ros.core.errors import CheckpointError, ConfigError
from ued_ros.core.validation import is_int, is_number

__all__ = [
    'SCORE_TRANSFORMS',
    'EVICTION_RULES',
    'REPLAY_SCHEDULES',
    'LevelBufferConfig',
    'LevelBufferState',
    'BufferEvent',
    'init',
    'size',
    'find',
    'min_fill_count',
    'score_weights',
    'staleness_weights',
    'sample_probs',
    'replay_probability',
    'should_replay',
    'sample_replay',
    'insert',
    'update_score',
    'state_to_dict',
    'state_from_dict',
    'buffer_stats',
]

SCORE_TRANSFORMS: tuple[str, ...] = ('rank', 'power', 'proportional', 'softmax')
"""h_i: 'rank' 1/rank, 'power' max(x, 0), 'proportional' max(x, 0) ignoring the temperature,
'softmax' exp(x / T); rank and power weights are h^(1/T)."""

EVICTION_RULES: tuple[str, ...] = ('weight', 'score')
"""Which entry a full buffer offers for replacement: lowest replay weight or lowest score."""

REPLAY_SCHEDULES: tuple[str, ...] = ('fixed', 'proportionate')
"""Replay probability once warm: ``replay_prob`` (jaxued) or min(fill ratio, replay_prob) (dcd)."""


@dataclass
class LevelBufferConfig:
    """Hyperparameters of the PLR level buffer (defaults and their sources in the field docs)."""

    capacity: int = 10_000
    """Maximum number of stored levels (paper Table 2, 'Level Buffer Size')."""
    score_transform: str = 'rank'
    """Score prioritisation: rank, power, proportional or softmax (PLR paper and dcd: rank)."""
    temperature: float = 0.3
    """Score temperature beta, P_S ~ h^(1/beta); small = greedy (jaxued maze_plr default)."""
    staleness_coef: float = 0.3
    """Staleness mixing weight rho in P = (1 - rho) P_S + rho P_C (dcd staleness_coef)."""
    staleness_transform: str = 'power'
    """Staleness prioritisation of c - C_i (power with temperature 1: proportional; dcd)."""
    staleness_temperature: float = 1.0
    """Temperature of the staleness transform (dcd staleness_temperature default)."""
    replay_prob: float = 0.5
    """Probability of a replay decision once the buffer is warm (dcd level_replay_prob)."""
    replay_schedule: str = 'fixed'
    """Replay chance once warm: fixed replay_prob (jaxued) or proportionate min(fill, it) (dcd)."""
    min_fill_ratio: float = 0.5
    """Replay only once size >= ratio x capacity (dcd level_replay_rho in its PLR configs)."""
    duplicate_tolerance: float = 0.0
    """A new level within this L-inf distance of a stored one updates it instead; 0 disables."""
    score_alpha: float = 1.0
    """Score update S <- (1 - a) S + a s of a stored level; 1 replaces (dcd level_replay_alpha)."""
    eviction: str = 'weight'
    """Row a full buffer replaces: lowest replay weight (weight; jaxued, dcd) or lowest score."""

    def validate(self) -> 'LevelBufferConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and the allowed range."""
        def bad(name: str, allowed: str) -> ConfigError:
            return ConfigError(
                f'{type(self).__name__}.{name} = {getattr(self, name)!r} is not allowed; '
                f'allowed: {allowed}')

        if not is_int(self.capacity) or self.capacity < 1:
            raise bad('capacity', 'an integer >= 1')
        for name, transforms in (('score_transform', SCORE_TRANSFORMS),
                                 ('staleness_transform', SCORE_TRANSFORMS),
                                 ('eviction', EVICTION_RULES),
                                 ('replay_schedule', REPLAY_SCHEDULES)):
            if getattr(self, name) not in transforms:
                raise bad(name, ', '.join(transforms))
        for name in ('temperature', 'staleness_temperature'):
            value = getattr(self, name)
            if not is_number(value) or not math.isfinite(value) or value <= 0.0:
                raise bad(name, 'a finite number > 0')
        for name in ('staleness_coef', 'replay_prob', 'min_fill_ratio'):
            value = getattr(self, name)
            if not is_number(value) or not 0.0 <= value <= 1.0:
                raise bad(name, 'a number in [0, 1]')
        if (not is_number(self.duplicate_tolerance)
                or not 0.0 <= self.duplicate_tolerance < 1.0):
            raise bad('duplicate_tolerance', 'a number in [0, 1) (0 disables the check)')
        if not is_number(self.score_alpha) or not 0.0 < self.score_alpha <= 1.0:
            raise bad('score_alpha', 'a number in (0, 1]')
        return self


@dataclass(frozen=True, eq=False)
class LevelBufferState:
    """Contents of the buffer; every array has ``capacity`` rows, valid rows hold levels.

    Compared by identity (``eq=False``): compare :func:`state_to_dict` outputs instead.
    """

    levels: np.ndarray
    """(capacity, n_params) float64 level vectors."""
    level_ids: np.ndarray
    """(capacity,) int64 level ids (0 in empty rows)."""
    scores: np.ndarray
    """(capacity,) float64 scores S_i."""
    last_sampled: np.ndarray
    """(capacity,) int64 episode count C_i at which the level was last replayed or inserted."""
    valid: np.ndarray
    """(capacity,) bool: the row holds a level."""
    max_returns: np.ndarray
    """(capacity,) float64 best undiscounted return seen on the level (nan if none; MaxMC)."""
    episode_count: int = 0
    """Episodes reported to the buffer so far (c): replays sampled plus insertion attempts."""

    @property
    def capacity(self) -> int:
        """Number of rows."""
        return int(self.valid.shape[0])

    @property
    def n_params(self) -> int:
        """Length of a level vector."""
        return int(self.levels.shape[1])


@dataclass(frozen=True)
class BufferEvent:
    """What :func:`insert` did."""

    kind: str
    """'insert' (free row), 'replace' (evicted an entry), 'reject' or 'duplicate'."""
    index: int
    """Row that now holds (or, for 'duplicate', already held) the level; -1 for 'reject'."""
    evicted_level_id: int = 0
    """Id of the level removed by a 'replace' (0 otherwise)."""
    evicted_score: float = float('nan')
    """Score of the removed level (nan unless 'replace')."""


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _make(levels: np.ndarray, level_ids: np.ndarray, scores: np.ndarray,
          last_sampled: np.ndarray, valid: np.ndarray, max_returns: np.ndarray,
          episode_count: int) -> LevelBufferState:
    return LevelBufferState(
        levels=_frozen(levels), level_ids=_frozen(level_ids), scores=_frozen(scores),
        last_sampled=_frozen(last_sampled), valid=_frozen(valid),
        max_returns=_frozen(max_returns), episode_count=int(episode_count))


def _replace(state: LevelBufferState, **arrays: Any) -> LevelBufferState:
    fields = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)}
    fields.update(arrays)
    return _make(**fields)


def init(config: LevelBufferConfig, n_params: int) -> LevelBufferState:
    """Empty buffer of ``config.capacity`` rows for level vectors of length ``n_params``."""
    config.validate()
    if not is_int(n_params) or n_params < 1:
        raise ValueError(f'n_params must be an integer >= 1; got {n_params!r}')
    n = config.capacity
    return _make(
        levels=np.zeros((n, int(n_params)), dtype=np.float64),
        level_ids=np.zeros(n, dtype=np.int64),
        scores=np.zeros(n, dtype=np.float64),
        last_sampled=np.zeros(n, dtype=np.int64),
        valid=np.zeros(n, dtype=bool),
        max_returns=np.full(n, np.nan, dtype=np.float64),
        episode_count=0)


def size(state: LevelBufferState) -> int:
    """Number of stored levels."""
    return int(np.count_nonzero(state.valid))


def find(state: LevelBufferState, level_id: int) -> int:
    """Row of ``level_id``, or -1 if it is not stored."""
    rows = np.flatnonzero(state.valid & (state.level_ids == int(level_id)))
    return int(rows[0]) if rows.size else -1


def min_fill_count(config: LevelBufferConfig) -> int:
    """Stored levels needed before a replay decision is possible (at least 1)."""
    return max(1, math.ceil(config.min_fill_ratio * config.capacity - 1e-9))


def _ranks(state: LevelBufferState, values: np.ndarray) -> np.ndarray:
    """1-based rank of every row by descending value, ties by ascending level id (valid only)."""
    rows = np.flatnonzero(state.valid)
    order = rows[np.lexsort((state.level_ids[rows], -values[rows]))]
    ranks = np.zeros(state.capacity, dtype=np.float64)
    ranks[order] = np.arange(1, order.size + 1, dtype=np.float64)
    return ranks


def _transform(state: LevelBufferState, values: np.ndarray, transform: str,
               temperature: float) -> np.ndarray:
    """Normalised weights over valid rows (zeros elsewhere); uniform if all weights are 0."""
    valid = state.valid
    out = np.zeros(state.capacity, dtype=np.float64)
    if not valid.any():
        return out
    with np.errstate(divide='ignore'):
        if transform == 'rank':
            log_h = -np.log(_ranks(state, values)[valid]) / temperature
        elif transform == 'power':
            log_h = np.log(np.maximum(values[valid], 0.0)) / temperature
        elif transform == 'proportional':
            log_h = np.log(np.maximum(values[valid], 0.0))
        elif transform == 'softmax':
            log_h = values[valid] / temperature
        else:
            raise ConfigError(
                f'score transform {transform!r} is not allowed; allowed: '
                f'{", ".join(SCORE_TRANSFORMS)}')
    top = np.max(log_h)
    if not np.isfinite(top):
        out[valid] = 1.0 / np.count_nonzero(valid)
        return out
    w = np.exp(log_h - top)
    out[valid] = w / w.sum()
    return out


def score_weights(state: LevelBufferState, config: LevelBufferConfig) -> np.ndarray:
    """P_S over all rows (zeros in empty rows)."""
    return _transform(state, state.scores, config.score_transform, config.temperature)


def staleness_weights(state: LevelBufferState, config: LevelBufferConfig) -> np.ndarray:
    """P_C over all rows from staleness c - C_i (zeros in empty rows)."""
    staleness = (state.episode_count - state.last_sampled).astype(np.float64)
    return _transform(state, staleness, config.staleness_transform, config.staleness_temperature)


def sample_probs(state: LevelBufferState, config: LevelBufferConfig) -> np.ndarray:
    """Replay distribution (1 - rho) P_S + rho P_C over all rows; all zeros if empty."""
    rho = float(config.staleness_coef)
    p = (1.0 - rho) * score_weights(state, config)
    if rho > 0.0:
        p = p + rho * staleness_weights(state, config)
    total = p.sum()
    return p / total if total > 0.0 else p


def replay_probability(state: LevelBufferState, config: LevelBufferConfig) -> float:
    """Probability that the next decision is a replay (0 until :func:`min_fill_count` levels).

    - 'fixed' (jaxued ``LevelSampler.sample_replay_decision``): ``replay_prob``.
    - 'proportionate' (dcd ``LevelSampler.sample_replay_decision``, ``sample_full_distribution``
      branch): min(size / capacity, ``replay_prob``); with ``replay_prob`` = 1 it is dcd's
      finite-seed rule, the fill ratio itself.
    """
    n = size(state)
    if n < min_fill_count(config):
        return 0.0
    if config.replay_schedule == 'proportionate':
        return min(n / state.capacity, float(config.replay_prob))
    return float(config.replay_prob)


def should_replay(state: LevelBufferState, config: LevelBufferConfig,
                  rng: np.random.Generator) -> bool:
    """False until :func:`min_fill_count` levels are stored, then a Bernoulli draw.

    The draw succeeds with probability :func:`replay_probability`; it is made only once the
    buffer is warm, so a cold buffer consumes no randomness.
    """
    if size(state) < min_fill_count(config):
        return False
    return bool(rng.random() < replay_probability(state, config))


def sample_replay(state: LevelBufferState, config: LevelBufferConfig,
                  rng: np.random.Generator) -> tuple[LevelBufferState, int]:
    """Draw a row from :func:`sample_probs`; c += 1 and that row's C_i = c.

    Raises:
        ValueError: the buffer is empty.
    """
    if size(state) == 0:
        raise ValueError('cannot sample a replay level from an empty level buffer')
    p = sample_probs(state, config)
    index = int(rng.choice(state.capacity, p=p))
    count = state.episode_count + 1
    last = state.last_sampled.copy()
    last[index] = count
    return _replace(state, last_sampled=last, episode_count=count), index


def _check_score(score: float) -> float:
    s = float(score)
    if not math.isfinite(s):
        raise ValueError(f'a level score must be a finite number; got {score!r}')
    return s


def _eviction_row(state: LevelBufferState, config: LevelBufferConfig) -> int:
    """Row a full buffer offers for replacement: argmin of the eviction key, lowest row on ties.

    'weight': the replay distribution :func:`sample_probs` (jaxued ``_get_next_idx``, dcd
    ``_next_buffer_index`` with ``replay_support``); 'score': S_i (dcd ``seed_scores.argmin()``).
    """
    key = sample_probs(state, config) if config.eviction == 'weight' else state.scores
    rows = np.flatnonzero(state.valid)
    return int(rows[np.argmin(key[rows])])


def insert_events(ev: BufferEvent, state: LevelBufferState, config: LevelBufferConfig,
                  level_id: int, score: float, detail: str,
                  counts: 'dict[str, int]') -> list:
    """The teacher events of one :func:`insert` that returned ``(state, ev)``, counted in
    ``counts`` (``insert`` / ``reject`` / ``duplicate``, and ``evict`` for a replace).

    One translation for every buffered teacher (PLR, PLR⊥, ACCEL, REPAIRED): 'reject', a
    'duplicate' naming the kept level, or 'insert' followed by the 'evict' of a replaced level.
    ``detail`` (the level's origin and so on) goes into each event's text.
    """
    from ued_ros.core.teachers.base import TeacherEvent

    counts['insert' if ev.kind == 'replace' else ev.kind] += 1
    if ev.kind == 'reject':
        return [TeacherEvent('reject', level_id, score, detail)]
    if ev.kind == 'duplicate':
        kept = int(state.level_ids[ev.index])
        return [TeacherEvent('duplicate', kept, float(state.scores[ev.index]),
                             f'level {level_id} ({detail}) is within '
                             f'{config.duplicate_tolerance:g} of level {kept}')]
    events = [TeacherEvent('insert', level_id, score, detail)]
    if ev.kind == 'replace':
        counts['evict'] += 1
        events.append(TeacherEvent('evict', ev.evicted_level_id, ev.evicted_score,
                                   f'replaced by level {level_id} ({detail})'))
    return events


def insert(state: LevelBufferState, config: LevelBufferConfig, level_vector: np.ndarray,
           level_id: int, score: float,
           max_return: float = float('nan')) -> tuple[LevelBufferState, BufferEvent]:
    """Offer a newly played level; c += 1 whatever happens.

    - Duplicate (``duplicate_tolerance`` > 0 and a stored level within that L-inf distance;
      the nearest, ties by lower row): that entry's score is updated as in
      :func:`update_score`, its best return raised to ``max_return`` and its C_i set to c.
    - Not full: stored in the lowest free row with C_i = c.
    - Full: replaces the :attr:`LevelBufferConfig.eviction` candidate (lowest replay weight or
      lowest score, ties the lowest row) only if ``score`` is strictly higher than that entry's
      score (jaxued ``_insert_new``), else rejected.

    Raises:
        ValueError: wrong vector length, a non-finite score, ``level_id`` < 1 or already stored.
    """
    s = _check_score(score)
    v = np.asarray(level_vector, dtype=np.float64).ravel()
    if v.shape != (state.n_params,):
        raise ValueError(
            f'a level vector of this buffer has {state.n_params} entries; got shape {v.shape}')
    if not is_int(level_id) or level_id < 1:
        raise ValueError(f'level_id must be an integer >= 1; got {level_id!r}')
    if find(state, level_id) >= 0:
        raise ValueError(f'level id {level_id} is already stored in the level buffer')
    count = state.episode_count + 1
    valid = state.valid
    if config.duplicate_tolerance > 0.0 and valid.any():
        rows = np.flatnonzero(valid)
        dist = np.max(np.abs(state.levels[rows] - v), axis=1)
        nearest = int(np.argmin(dist))
        if dist[nearest] <= config.duplicate_tolerance:
            row = int(rows[nearest])
            state = update_score(state, config, row, s, max_return)
            last = state.last_sampled.copy()
            last[row] = count
            return (_replace(state, last_sampled=last, episode_count=count),
                    BufferEvent('duplicate', row))
    free = np.flatnonzero(~valid)
    evicted_id, evicted_score = 0, float('nan')
    if free.size:
        row, kind = int(free[0]), 'insert'
    else:
        row = _eviction_row(state, config)
        if not s > state.scores[row]:
            return _replace(state, episode_count=count), BufferEvent('reject', -1)
        kind = 'replace'
        evicted_id, evicted_score = int(state.level_ids[row]), float(state.scores[row])
    levels, ids, scores = state.levels.copy(), state.level_ids.copy(), state.scores.copy()
    last, flags, best = state.last_sampled.copy(), valid.copy(), state.max_returns.copy()
    levels[row], ids[row], scores[row], last[row], flags[row] = v, level_id, s, count, True
    best[row] = float(max_return)
    new = _make(levels, ids, scores, last, flags, best, count)
    return new, BufferEvent(kind, row, evicted_id, evicted_score)


def update_score(state: LevelBufferState, config: LevelBufferConfig, index: int, score: float,
                 max_return: float = float('nan')) -> LevelBufferState:
    """Set row ``index``'s score to (1 - score_alpha) S + score_alpha ``score``.

    Its best return becomes max(stored, ``max_return``) (nan is ignored). Staleness and c are
    not changed (:func:`sample_replay` already marked the replay).

    Raises:
        ValueError: the row is empty or out of range, or the score is not finite.
    """
    s = _check_score(score)
    if not 0 <= index < state.capacity or not state.valid[index]:
        raise ValueError(f'row {index} of the level buffer holds no level')
    a = float(config.score_alpha)
    scores, best = state.scores.copy(), state.max_returns.copy()
    scores[index] = s if a == 1.0 else (1.0 - a) * scores[index] + a * s
    best[index] = np.fmax(best[index], float(max_return))
    return _replace(state, scores=scores, max_returns=best)


_ARRAY_FIELDS = {
    'levels': np.float64,
    'level_ids': np.int64,
    'scores': np.float64,
    'last_sampled': np.int64,
    'valid': np.bool_,
    'max_returns': np.float64,
}


def state_to_dict(state: LevelBufferState) -> dict[str, Any]:
    """Plain dict of numpy arrays (copies) and a python int, for checkpoints."""
    out: dict[str, Any] = {name: np.array(getattr(state, name)) for name in _ARRAY_FIELDS}
    out['episode_count'] = int(state.episode_count)
    return out


def state_from_dict(data: Mapping[str, Any]) -> LevelBufferState:
    """Inverse of :func:`state_to_dict` (accepts anything ``np.asarray`` reads, e.g. tensors).

    Raises:
        CheckpointError: a key is missing or the arrays have inconsistent shapes.
    """
    missing = [k for k in (*_ARRAY_FIELDS, 'episode_count') if k not in data]
    if missing:
        raise CheckpointError(f'level buffer checkpoint lacks {", ".join(missing)}')
    arrays = {k: np.array(np.asarray(data[k]), dtype=dt) for k, dt in _ARRAY_FIELDS.items()}
    n = arrays['valid'].shape[0] if arrays['valid'].ndim == 1 else -1
    if arrays['levels'].ndim != 2 or arrays['levels'].shape[0] != n or any(
            arrays[k].shape != (n,) for k in _ARRAY_FIELDS if k != 'levels'):
        shapes = {k: tuple(a.shape) for k, a in arrays.items()}
        raise CheckpointError(f'level buffer checkpoint has inconsistent shapes: {shapes}')
    return _make(**arrays, episode_count=int(data['episode_count']))


def buffer_stats(state: LevelBufferState) -> dict[str, float]:
    """Size, fill ratio, score mean / max / min and mean staleness (nan where empty)."""
    valid = state.valid
    n = int(np.count_nonzero(valid))
    nan = float('nan')
    s = state.scores[valid]
    staleness = (state.episode_count - state.last_sampled[valid]).astype(np.float64)
    return {
        'size': float(n),
        'fill_ratio': n / state.capacity,
        'score_mean': float(s.mean()) if n else nan,
        'score_max': float(s.max()) if n else nan,
        'score_min': float(s.min()) if n else nan,
        'staleness_mean': float(staleness.mean()) if n else nan,
        'episode_count': float(state.episode_count),
    }
