"""Sampling For Learnability (SFL; Rutherford et al. 2024, "No Regrets"), for continuous control.

The procedure of SFL's code (amacrutherford/sampling-for-learnability, ``get_learnability_set``
and the training step of ``sfl/train/*_sfl.py``):

1. Score ``num_levels`` (N) levels drawn uniformly from the training box with rollouts of the
   current policy (actions sampled from it): ``episodes_per_level`` episodes each.
2. Learnability of a level: p (1 - p), p its success rate over its finished scoring episodes.
3. Keep the ``buffer_size`` (K) levels of highest learnability: a hard top-K buffer, not a
   rank distribution (SFL: ``argsort(learnability)[-NUM_TO_SAVE:]``).
4. Each new training episode plays a buffer level (uniform, with replacement) with probability
   ``buffer_prob`` (rho; SFL: NUM_ENVS_FROM_SAMPLED / NUM_ENVS = 0.5), else a fresh uniform
   level.
5. Rebuild the buffer after every ``rebuild_every`` (T) training steps.

Scoring rollouts are real episodes of the graph: the teacher hands them to whichever slot asks
next, with ``learn=False`` (no gradient, not stored: the policy node treats them like PLR⊥'s
new levels) and origin ``'scoring'``. Their env steps count in the run's budget like every
other step (SFL's code does not count them; here they are reported per run: the teacher's
``scoring_steps`` statistic and the ``origin = scoring`` rows of ``episodes.csv``). The
simulator may cut them short: ``scoring_max_steps`` (simulator parameter) truncates episodes
of origin 'scoring' after that many steps, the scoring rollout length.

T counts training steps (env steps of ``learn=True`` episodes, from the episode lengths the
teacher observes), not episodes: SFL rebuilds every T *updates* of a fixed number of env steps
each, and the SAC update schedule here is driven by the stored (learn) steps, so T training
steps is T x (updates per step) gradient updates at every scale. Counting episodes would tie
the cadence to episode lengths, which grow 10-50x over a Hopper run. The teacher cannot see
the updates themselves (they live in the policy node). The first buffer is built after the
first T training steps (SFL builds one from the initial policy; the levels before it are
uniform, as SFL's random-policy buffer would be, and a scoring round during SAC's random
warm-up would score random actions).

Outcome rules (:data:`OUTCOMES`; ``outcome: auto`` picks by env, :func:`auto_outcome`):

- ``survival``: success = the episode ended without termination (it reached the time limit or
  the scoring rollout length). The default where the env terminates (Hopper, Walker2d, Ant,
  Humanoid, the inverted pendulums).
- ``threshold``: success = return >= a threshold: ``threshold`` itself (``threshold_kind:
  absolute``) or relative to the policy's current return R on the default level, played in the
  same round with the same rollout length: R - (1 - f) |R| with f = ``threshold`` (= f R for
  R > 0). The default for HalfCheetah and Swimmer, which never terminate.
- ``variance``: the variance of the level's returns after min-max normalising every return of
  the round to [0, 1] (population variance, in [0, 0.25]); it equals p (1 - p) when the
  returns take two values, so it is learnability without a success threshold (SFL's
  section 9 suggestion for continuous tasks).

A level with no finished scoring episode gets no score (NaN) and is never selected: SFL's and
jaxued's ``argsort`` sort NaN to the top, i.e. into the buffer.

Lost episodes: an episode of a slot's later proposal arriving before a scoring episode of that
slot means the scoring episode never ran or never came back (a late assignment, a simulator
restart); it is counted as lost. A round whose last scoring episodes never come back closes
after another T training steps with what it has.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from ued_ros.core.errors import CheckpointError, ConfigError, UnknownNameError
from ued_ros.core.levels import LevelSpace
from ued_ros.core.teachers.base import EpisodeOutcome, Proposal, Teacher, TeacherEvent, register
from ued_ros.core.validation import is_int, is_number

__all__ = [
    'OUTCOMES',
    'THRESHOLD_KINDS',
    'SCORING_ORIGIN',
    'TERMINATING_ENVS',
    'NEVER_TERMINATING_ENVS',
    'SFLConfig',
    'ScoringEpisode',
    'auto_outcome',
    'learnability',
    'success_rate',
    'relative_threshold',
    'level_successes',
    'normalised_variances',
    'level_learnability',
    'top_k',
    'SFL',
]

OUTCOMES = ('auto', 'survival', 'threshold', 'variance')
"""Outcome rules of :attr:`SFLConfig.outcome` ('auto': by env, :func:`auto_outcome`)."""
THRESHOLD_KINDS = ('relative', 'absolute')
"""How :attr:`SFLConfig.threshold` is read."""
SCORING_ORIGIN = 'scoring'
"""Origin of a scoring rollout's level (``levels.TEACHER_ORIGINS``)."""
TERMINATING_ENVS = ('Hopper', 'Walker2d', 'Ant', 'Humanoid', 'HumanoidStandup',
                    'InvertedPendulum', 'InvertedDoublePendulum')
"""Env families whose episodes end in a terminal state (fall, pole down): survival outcome."""
NEVER_TERMINATING_ENVS = ('HalfCheetah', 'Swimmer', 'Reacher', 'Pusher')
"""Env families that never terminate: under the survival rule every episode would succeed."""


@dataclass
class SFLConfig:
    """SFL hyperparameters (SFL's code: jaxnav-sfl.yaml, minigrid-sfl.yaml, xland sfl)."""

    num_levels: int = 64
    """N: uniform levels scored per rebuild (SFL: BATCH_SIZE x NUM_BATCHES = 5000 JaxNav)."""
    episodes_per_level: int = 2
    """Scoring episodes per level (SFL rolls out 2x the time limit: >= 2 episodes per level)."""
    buffer_size: int = 16
    """K: levels kept, the top K by learnability (SFL: NUM_TO_SAVE = 100 of 5000 JaxNav)."""
    buffer_prob: float = 0.5
    """rho: probability a training episode plays a buffer level (SFL: 128 of 256 envs)."""
    rebuild_every: int = 125000
    """T: training (learn=True) env steps between rebuilds; the first buffer after T steps."""
    outcome: str = 'auto'
    """Success rule: auto (survival where the env terminates, else threshold), survival,
    threshold or variance."""
    threshold_kind: str = 'relative'
    """threshold outcome: relative (a fraction of the default level's return) or absolute."""
    threshold: float = 0.5
    """threshold outcome: the fraction f (relative: R - (1 - f) abs(R)) or the return (absolute)."""

    def validate(self) -> 'SFLConfig':
        """Check every field; raise :class:`ConfigError` naming the value and what is allowed."""
        def bad(name: str, allowed: str) -> ConfigError:
            return ConfigError(f'{type(self).__name__}.{name} = {getattr(self, name)!r} is not '
                               f'allowed; allowed: {allowed}')

        for name in ('num_levels', 'episodes_per_level', 'buffer_size', 'rebuild_every'):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                raise bad(name, 'an integer >= 1')
        if not is_number(self.buffer_prob) or not 0.0 <= self.buffer_prob <= 1.0:
            raise bad('buffer_prob', 'a number in [0, 1]')
        if self.outcome not in OUTCOMES:
            raise bad('outcome', ', '.join(OUTCOMES))
        if self.threshold_kind not in THRESHOLD_KINDS:
            raise bad('threshold_kind', ', '.join(THRESHOLD_KINDS))
        if not is_number(self.threshold) or not math.isfinite(self.threshold):
            raise bad('threshold', 'a finite number')
        if self.threshold_kind == 'relative' and not 0.0 <= self.threshold <= 1.0:
            raise bad('threshold', 'a fraction in [0, 1] with threshold_kind relative')
        return self


@dataclass(frozen=True)
class ScoringEpisode:
    """One finished scoring episode of a level."""

    episode_return: float
    """Undiscounted return."""
    terminated: bool
    """Ended in a terminal state (fell), not by the time limit or the scoring length."""
    length: int = 0
    """Env steps."""


# -- learnability: pure functions ---------------------------------------------------------------
def auto_outcome(env_id: str) -> str:
    """'survival' for env families that terminate (:data:`TERMINATING_ENVS`), else 'threshold'."""
    family = env_id.split('-', 1)[0]
    return 'survival' if family in TERMINATING_ENVS else 'threshold'


def success_rate(successes: 'Sequence[bool] | np.ndarray') -> float:
    """Fraction of successes; NaN for no episode (a level without a finished episode)."""
    s = np.asarray(successes, dtype=bool).ravel()
    return float(s.mean()) if s.size else float('nan')


def learnability(p: float) -> float:
    """p (1 - p) for a success rate p in [0, 1]; NaN stays NaN (no score)."""
    if not math.isfinite(p):
        return float('nan')
    if not 0.0 <= p <= 1.0:
        raise ValueError(f'success rate {p!r} is not allowed; allowed: a number in [0, 1]')
    return p * (1.0 - p)


def relative_threshold(reference_return: float, fraction: float) -> float:
    """R - (1 - f) |R|: f R for a positive reference return R, below R for a negative one."""
    return float(reference_return) - (1.0 - float(fraction)) * abs(float(reference_return))


def level_successes(episodes: Iterable[ScoringEpisode], outcome: str,
                    threshold: float = float('nan')) -> np.ndarray:
    """Success of each episode under ``outcome`` ('survival' or 'threshold')."""
    eps = list(episodes)
    if outcome == 'survival':
        return np.array([not e.terminated for e in eps], dtype=bool)
    if outcome == 'threshold':
        if not math.isfinite(threshold):
            raise ValueError(f'threshold {threshold!r}; allowed: a finite number')
        return np.array([e.episode_return >= threshold for e in eps], dtype=bool)
    raise UnknownNameError('success outcome', outcome, ('survival', 'threshold'))


def normalised_variances(returns_by_level: Sequence[Sequence[float]]) -> np.ndarray:
    """Per level: population variance of its returns, min-max normalised over all levels.

    Every return of the round is mapped to (R - min) / (max - min) in [0, 1] (all 0 where every
    return is the same), so a level's value lies in [0, 0.25] like p (1 - p), which it equals
    for two-valued returns. A level with no return gets NaN.
    """
    finite = [np.asarray([r for r in rs if math.isfinite(r)], dtype=np.float64)
              for rs in returns_by_level]
    pooled = np.concatenate([f for f in finite if f.size] or [np.zeros(0)])
    out = np.full(len(finite), np.nan)
    if not pooled.size:
        return out
    lo, span = float(pooled.min()), float(pooled.max() - pooled.min())
    for i, f in enumerate(finite):
        if f.size:
            out[i] = float(np.var((f - lo) / span)) if span > 0 else 0.0
    return out


def level_learnability(episodes_by_level: Sequence[Sequence[ScoringEpisode]], outcome: str,
                       threshold: float = float('nan')) -> tuple[np.ndarray, np.ndarray]:
    """(learnability, success rate) of each level; NaN where a level has no finished episode.

    ``outcome`` is 'survival', 'threshold' (with the absolute ``threshold``) or 'variance'
    (the success rate is then NaN: there is none).
    """
    n = len(episodes_by_level)
    if outcome == 'variance':
        rets = [[e.episode_return for e in eps] for eps in episodes_by_level]
        return normalised_variances(rets), np.full(n, np.nan)
    p = np.array([success_rate(level_successes(eps, outcome, threshold))
                  for eps in episodes_by_level], dtype=np.float64).reshape(n)
    return np.array([learnability(x) for x in p], dtype=np.float64).reshape(n), p


def top_k(scores: 'Sequence[float] | np.ndarray', k: int,
          rng: 'np.random.Generator | None' = None) -> np.ndarray:
    """Indices of the ``k`` highest finite scores, highest first (a hard top-K).

    NaN (unscored) never enters. Ties are broken by a random permutation from ``rng`` (many
    levels share learnability 0 or 0.25), by index without one.
    """
    s = np.asarray(scores, dtype=np.float64).ravel()
    if k < 0:
        raise ValueError(f'k = {k}; allowed: an integer >= 0')
    idx = np.flatnonzero(np.isfinite(s))
    tie = rng.permutation(idx.size) if rng is not None else np.arange(idx.size)
    order = np.lexsort((tie, -s[idx]))
    return idx[order[:k]]


# -- the teacher ---------------------------------------------------------------------------
@dataclass
class _Round:
    """One scoring round: the candidate levels, their queue and the episodes back so far."""

    number: int
    level_ids: list[int]
    units: list[np.ndarray]
    reference_id: int = 0
    """Level id of the default level (relative threshold only; 0: none)."""
    queue: deque = field(default_factory=deque)
    """(level_id, unit or None for the reference) still to hand out."""
    episodes: dict[int, list[ScoringEpisode]] = field(default_factory=dict)
    outstanding: int = 0
    """Handed out, neither back nor lost."""
    lost: int = 0
    handed_at_learn_steps: int = -1
    """Training steps when the last scoring episode was handed out (-1: not yet)."""

    def is_member(self, level_id: int) -> bool:
        return level_id in self.episodes


@register
class SFL(Teacher):
    """Sampling For Learnability: a hard top-K buffer of levels solved about half the time."""

    name = 'sfl'
    config_cls = SFLConfig
    needs_value_scores = False
    max_tracked_per_slot = 32
    """Proposals remembered per slot to tell lost scoring episodes apart."""

    def __init__(self, space: LevelSpace, config: 'SFLConfig | None' = None, seed: int = 0):
        """Create the teacher over the training box of ``space``."""
        if config is not None and not isinstance(config, SFLConfig):
            raise ConfigError(f'algorithm {self.name!r} needs a SFLConfig; got '
                              f'{type(config).__name__}')
        super().__init__(space, config, seed)
        cfg = self.config
        self.outcome = auto_outcome(space.env_id) if cfg.outcome == 'auto' else cfg.outcome
        if self.outcome == 'survival' and space.env_id.split('-', 1)[0] in NEVER_TERMINATING_ENVS:
            raise ConfigError(f'{type(cfg).__name__}.outcome = {cfg.outcome!r} is not allowed '
                              f'on {space.env_id}, which never terminates (every episode would '
                              'survive: learnability 0 everywhere); allowed: auto, threshold, '
                              'variance')
        self.buffer_ids = np.zeros(0, dtype=np.int64)
        self.buffer_units = np.zeros((0, space.dim))
        self.buffer_scores = np.zeros(0)
        self.buffer_success = np.zeros(0)
        self.learn_steps = 0
        self.rebuilt_at = 0
        self.rounds = 0
        self.round: '_Round | None' = None
        self._seq = 0
        # slot -> deque of [seq, level_id, round number (0: not a scoring episode), resolved]
        self._slots: dict[int, deque] = {}
        self.counts = dict(new=0, replay=0, scoring=0, scoring_back=0, scoring_lost=0,
                           scoring_late=0, scoring_steps=0, unscored_levels=0, ignored=0)
        self.last_round: dict[str, float] = {}

    # -- proposing ------------------------------------------------------------------------
    def propose(self, role: str, slot: int) -> Proposal:
        """A scoring episode while a round hands them out, else a buffer or a fresh level."""
        if role not in self.roles:
            raise UnknownNameError(f'role of {self.name}', role, self.roles)
        if self.round is None and self.learn_steps - self.rebuilt_at >= self.config.rebuild_every:
            self._start_round()
        r = self.round
        if r is not None and r.queue:
            level_id, unit = r.queue.popleft()
            r.outstanding += 1
            if not r.queue:
                r.handed_at_learn_steps = self.learn_steps
            self.counts['scoring'] += 1
            level = self.space.default_level() if unit is None else self.space.from_unit(unit)
            self._track(int(slot), level_id, r.number)
            return Proposal(level_id=level_id, level=level, learn=False, origin=SCORING_ORIGIN)
        if self.buffer_ids.size and self.rng.random() < self.config.buffer_prob:
            row = int(self.rng.integers(self.buffer_ids.size))
            level_id = int(self.buffer_ids[row])
            self.counts['replay'] += 1
            self._track(int(slot), level_id, 0)
            return Proposal(level_id=level_id, level=self.space.from_unit(self.buffer_units[row]),
                            learn=True, origin='replay', score=float(self.buffer_scores[row]))
        unit = self.rng.random(self.space.dim)
        level_id = self.new_level_id()
        self.counts['new'] += 1
        self._track(int(slot), level_id, 0)
        return Proposal(level_id=level_id, level=self.space.from_unit(unit), learn=True,
                        origin='new')

    def _track(self, slot: int, level_id: int, round_number: int) -> None:
        self._seq += 1
        q = self._slots.setdefault(slot, deque())
        q.append([self._seq, int(level_id), int(round_number), False])
        while len(q) > self.max_tracked_per_slot:
            old = q.popleft()
            if old[2] and not old[3]:
                self._lose(old[2])

    def _start_round(self) -> None:
        cfg = self.config
        self.rounds += 1
        units = [self.rng.random(self.space.dim) for _ in range(cfg.num_levels)]
        ids = [self.new_level_id() for _ in units]
        r = _Round(self.rounds, ids, units)
        r.episodes = {i: [] for i in ids}
        entries: list[tuple[int, 'np.ndarray | None']] = []
        if self.outcome == 'threshold' and cfg.threshold_kind == 'relative':
            r.reference_id = self.new_level_id()
            r.episodes[r.reference_id] = []
            entries += [(r.reference_id, None)] * cfg.episodes_per_level
        # Level by level, each level's episodes in a row: the slots that ask next play
        # different levels in parallel, and a round's levels finish in order.
        for i, u in zip(ids, units):
            entries += [(i, u)] * cfg.episodes_per_level
        r.queue = deque(entries)
        self.round = r

    # -- observing ------------------------------------------------------------------------
    def observe(self, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Count training steps, collect scoring episodes, rebuild the buffer when a round ends."""
        self.episodes_observed += 1
        events: list[TeacherEvent] = []
        if outcome.role not in self.roles:
            self.counts['ignored'] += 1
            return [TeacherEvent('ignored', int(outcome.level_id), float('nan'),
                                 f'role {outcome.role!r} is not used by {self.name}')]
        level_id, slot = int(outcome.level_id), int(outcome.slot)
        r = self.round
        scoring = r is not None and r.is_member(level_id) and not outcome.learn
        if outcome.learn:
            self.learn_steps += int(outcome.length)
        seq = self._resolve(slot, level_id)
        if seq is not None:
            events += self._lost_before(slot, seq)
        if scoring:
            self.counts['scoring_steps'] += int(outcome.length)
            ret = float(outcome.episode_return)
            if math.isfinite(ret):
                r.episodes[level_id].append(
                    ScoringEpisode(ret, bool(outcome.terminated), int(outcome.length)))
                self.counts['scoring_back'] += 1
            if seq is not None:
                r.outstanding -= 1
        elif not outcome.learn:
            # SFL proposes learn=False only for scoring: one of a closed round (or of a round
            # open at a checkpoint this teacher resumed from).
            self.counts['scoring_late'] += 1
            self.counts['scoring_steps'] += int(outcome.length)
        if r is not None and not r.queue and (
                r.outstanding <= 0 or
                self.learn_steps - r.handed_at_learn_steps >= self.config.rebuild_every):
            events += self._close_round()
        return events

    def _resolve(self, slot: int, level_id: int) -> 'int | None':
        """Mark the earliest unresolved proposal of ``level_id`` on ``slot``; its seq or None."""
        for entry in self._slots.get(slot, ()):
            if entry[1] == level_id and not entry[3]:
                entry[3] = True
                return entry[0]
        return None

    def _lost_before(self, slot: int, seq: int) -> list[TeacherEvent]:
        events = []
        q = self._slots.get(slot, deque())
        for entry in q:
            if entry[0] < seq and entry[2] and not entry[3]:
                entry[3] = True
                if self._lose(entry[2]):
                    events.append(TeacherEvent('scoring_lost', entry[1], float('nan'),
                                               f'slot {slot}: a later episode came back first'))
        while q and q[0][3]:
            q.popleft()
        return events

    def _lose(self, round_number: int) -> bool:
        """Count a lost scoring episode; True if it was one of the open round's."""
        self.counts['scoring_lost'] += 1
        if self.round is not None and self.round.number == round_number:
            self.round.outstanding -= 1
            self.round.lost += 1
            return True
        return False

    def _close_round(self) -> list[TeacherEvent]:
        r, cfg = self.round, self.config
        self.round = None
        self.rebuilt_at = self.learn_steps
        episodes = [r.episodes[i] for i in r.level_ids]
        threshold = float('nan')
        rule = self.outcome
        detail = ''
        if rule == 'threshold':
            if cfg.threshold_kind == 'relative':
                ref = [e.episode_return for e in r.episodes[r.reference_id]]
                if ref:
                    mean_ref = float(np.mean(ref))
                    threshold = relative_threshold(mean_ref, cfg.threshold)
                    detail = f'; threshold {threshold:.4g} (default-level return {mean_ref:.4g})'
            else:
                threshold = float(cfg.threshold)
            if not math.isfinite(threshold):
                self.counts['unscored_levels'] += len(episodes)
                self.last_round = {'round': float(r.number), 'scored': 0.0}
                return [TeacherEvent('rebuild', 0, float('nan'),
                                     f'round {r.number}: no default-level episode came back, '
                                     'no threshold: buffer kept')]
        scores, success = level_learnability(episodes, rule, threshold)
        unscored = int(np.sum(~np.isfinite(scores)))
        self.counts['unscored_levels'] += unscored
        keep = top_k(scores, cfg.buffer_size, self.rng)
        events = [TeacherEvent('unscored', r.level_ids[i], float('nan'),
                               f'round {r.number}: no finished scoring episode')
                  for i in np.flatnonzero(~np.isfinite(scores))]
        abandoned = max(r.outstanding, 0)
        self.counts['scoring_lost'] += abandoned
        if not keep.size:
            events.append(TeacherEvent(
                'rebuild', 0, float('nan'), f'round {r.number}: no level scored ({r.lost} '
                f'scoring episodes lost, {abandoned} never came back): buffer kept'))
            self.last_round = {'round': float(r.number), 'scored': 0.0}
            return events
        for old in self.buffer_ids:
            events.append(TeacherEvent('evict', int(old), float('nan'),
                                       f'round {r.number} rebuilds the buffer'))
        self.buffer_ids = np.array([r.level_ids[i] for i in keep], dtype=np.int64)
        self.buffer_units = np.stack([r.units[i] for i in keep])
        self.buffer_scores = scores[keep].copy()
        self.buffer_success = success[keep].copy()
        for j, i in enumerate(keep):
            events.append(TeacherEvent('insert', r.level_ids[i], float(scores[i]),
                                       f'round {r.number} rank {j + 1}'))
        finite = scores[np.isfinite(scores)]
        self.last_round = {
            'round': float(r.number), 'scored': float(finite.size),
            'positive': float(np.sum(finite > 0)), 'lost': float(r.lost + abandoned),
            'learnability_mean': float(finite.mean()) if finite.size else float('nan'),
            'success_mean': float(np.nanmean(success)) if np.isfinite(success).any()
            else float('nan'), 'threshold': threshold}
        mean_kept = float(scores[keep].mean()) if keep.size else float('nan')
        events.append(TeacherEvent(
            'rebuild', 0, mean_kept,
            f'round {r.number} ({rule}): {finite.size} of {len(episodes)} levels scored, '
            f'{int(np.sum(finite > 0))} with learnability > 0, kept {keep.size}; '
            f'{r.lost + abandoned} scoring episodes lost{detail}'))
        return events

    # -- reporting and checkpoints ----------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """Buffer, round and cost numbers (``scoring_steps``: env steps of scoring rollouts)."""
        b = self.buffer_scores
        out = {**super().stats(), 'buffer_size': float(b.size),
               'buffer_learnability_mean': float(b.mean()) if b.size else 0.0,
               'buffer_learnability_min': float(b.min()) if b.size else 0.0,
               'learn_steps': float(self.learn_steps), 'rounds': float(self.rounds),
               'round_open': float(self.round is not None),
               'round_outstanding': float(self.round.outstanding + len(self.round.queue))
               if self.round is not None else 0.0}
        for key in ('new', 'replay', 'scoring'):
            out['proposals_' + key] = float(self.counts[key])
        for key in ('scoring_back', 'scoring_lost', 'scoring_late', 'scoring_steps',
                    'unscored_levels', 'ignored'):
            out[key] = float(self.counts[key])
        for key, value in self.last_round.items():
            if math.isfinite(value):
                out['last_round_' + key] = float(value)
        return out

    def state_dict(self) -> dict[str, Any]:
        """Base state, the buffer, the cadence and the counters (an open round is not kept)."""
        return {**super().state_dict(),
                'outcome': self.outcome,
                'buffer_ids': [int(i) for i in self.buffer_ids],
                'buffer_units': self.buffer_units.tolist(),
                'buffer_scores': [float(x) for x in self.buffer_scores],
                'buffer_success': [float(x) for x in self.buffer_success],
                'learn_steps': int(self.learn_steps), 'rebuilt_at': int(self.rebuilt_at),
                'rounds': int(self.rounds), 'counts': dict(self.counts)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; a round open at the checkpoint starts again."""
        super().load_state_dict(state)
        try:
            ids = np.asarray(state['buffer_ids'], dtype=np.int64).reshape(-1)
            units = np.asarray(state['buffer_units'], dtype=np.float64).reshape(
                ids.size, self.space.dim)
            scores = np.asarray(state['buffer_scores'], dtype=np.float64).reshape(ids.size)
            success = np.asarray(state['buffer_success'], dtype=np.float64).reshape(ids.size)
            learn, rebuilt = int(state['learn_steps']), int(state['rebuilt_at'])
            rounds = int(state['rounds'])
            counts = {k: int(v) for k, v in state['counts'].items()}
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f'{self.name} teacher checkpoint is malformed or was made '
                                  f'over another level space: {exc!r}') from None
        if state.get('outcome') != self.outcome:
            raise CheckpointError(f'{self.name} checkpoint scored levels by '
                                  f'{state.get("outcome")!r}; this run by {self.outcome!r}')
        self.buffer_ids, self.buffer_units = ids, units
        self.buffer_scores, self.buffer_success = scores, success
        self.learn_steps, self.rounds = learn, rounds
        # An open round is not in the checkpoint: the next proposal opens a new one.
        self.rebuilt_at = rebuilt
        self.round = None
        self._slots = {}
        self.counts = {**dict.fromkeys(self.counts, 0), **counts}
