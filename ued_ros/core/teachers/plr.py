"""Replay-based curricula: PLR, PLR-perp and ACCEL as one teacher with three settings.

- ``'plr'`` Prioritized Level Replay (Jiang et al. 2021a): new levels come from domain
  randomisation; each proposal is a replay (per :func:`level_buffer.should_replay`) or a new
  level; the score is the L1 value loss (mean |GAE|); the student learns on every episode.
- ``'plr_robust'`` PLR-perp / robust PLR (Jiang et al. 2021b): the score is a regret estimate
  (positive value loss by default, MaxMC selectable) and the student takes *no gradient updates
  on new levels*: their proposals carry ``learn=False`` and only their score is used, to decide
  whether they enter the buffer. Replayed levels have ``learn=True``.
- ``'accel'`` ACCEL (Parker-Holder et al. 2022): PLR-perp plus editing. When the episode of a
  replayed level has been scored, ``children_per_replay`` edited copies of it
  (:meth:`LevelSpace.perturb`: ``num_edits`` varied parameters moved by up to ``edit_step``
  of the box width) join a FIFO edit queue. Queued edits are served *before* any other
  decision, on whichever slot asks next, with ``learn=False`` and origin 'edit'; their scores
  decide their insertion like new levels. This is the per-episode analogue of dcd's ACCEL,
  which evaluates the mutated replay batch right after each replay step.

Level bookkeeping: each proposal is remembered per slot under its level id until the episode's
outcome arrives, so :meth:`observe` knows whether a result belongs to a new, replayed or edited
level. An outcome of a level that was never proposed (e.g. the default level played before any
assignment) is ignored with an 'ignored' event; an outcome of a stored level that is no longer
pending (the simulator played it once more before the next assignment arrived) just updates
its score ('rescored').
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ued_ros.core import scores as score_lib
from ued_ros.core.errors import CheckpointError, ConfigError, UnknownNameError
from ued_ros.core.levels import LevelSpace
from ued_ros.core.teachers import level_buffer as lb
from ued_ros.core.teachers.base import EpisodeOutcome, Proposal, Teacher, TeacherEvent, register
from ued_ros.core.teachers.level_buffer import LevelBufferConfig
from ued_ros.core.validation import is_int, is_number

__all__ = [
    'PLRConfig',
    'RobustPLRConfig',
    'ACCELConfig',
    'PLR',
    'RobustPLR',
    'ACCEL',
]

_COUNTERS = ('new', 'replay', 'edit', 'insert', 'evict', 'reject', 'duplicate',
             'replay_scored', 'rescored', 'ignored', 'dropped', 'edits_made',
             'stored_unscored')


@dataclass
class PLRConfig(LevelBufferConfig):
    """PLR hyperparameters: the level buffer's fields plus the score (flat, YAML-friendly)."""

    score_function: str = 'l1_value_loss'
    """Level score: l1_value_loss (PLR, Jiang et al. 2021a), positive_value_loss or max_mc."""
    unscored_new_levels: str = 'ignore'
    """A new level whose episode came back unscored (no value scores: the policy's
    ``score_warmup_episodes: false`` in the warm-up, or an episode joined mid-way): 'ignore'
    (not stored) or 'lowest' (stored while the buffer has a free row, at the lowest stored
    score, 0 when empty, and scored when it is replayed; PLR⊥ and ACCEL need it to leave the
    warm-up unscored, since their warm-up is made of replays)."""

    UNSCORED_NEW_LEVELS: ClassVar[tuple[str, ...]] = ('ignore', 'lowest')

    def validate(self) -> 'PLRConfig':
        """Check the buffer fields and the score name; raise :class:`ConfigError`."""
        super().validate()
        if self.score_function not in score_lib.SINGLE_STUDENT_SCORES:
            raise ConfigError(
                f'{type(self).__name__}.score_function = {self.score_function!r} is not '
                f'allowed; allowed: {", ".join(score_lib.SINGLE_STUDENT_SCORES)}')
        if self.unscored_new_levels not in self.UNSCORED_NEW_LEVELS:
            raise ConfigError(
                f'{type(self).__name__}.unscored_new_levels = {self.unscored_new_levels!r} is '
                f'not allowed; allowed: {", ".join(self.UNSCORED_NEW_LEVELS)}')
        return self


@dataclass
class RobustPLRConfig(PLRConfig):
    """PLR-perp hyperparameters (same fields as PLR, a regret-estimating default score)."""

    score_function: str = 'positive_value_loss'
    """Regret estimate: positive_value_loss (dcd robust PLR configs) or max_mc (jaxued)."""


@dataclass
class ACCELConfig(RobustPLRConfig):
    """ACCEL hyperparameters: PLR-perp plus the editing operator."""

    replay_prob: float = 0.9
    """Probability of a replay decision once warm (dcd bipedal_accel.json level_replay_prob)."""
    num_edits: int = 1
    """Varied parameters changed per edit (capped at the space's dimension; dcd bipedal: 3/8)."""
    edit_step: float = 0.1
    """Largest change of an edited parameter, as a fraction of its training-box width."""
    edit_prob: float = 1.0
    """Probability that a scored replay is edited (dcd bipedal_accel.json level_editor_prob)."""
    children_per_replay: int = 1
    """Edited children queued per edited replay (dcd edits each replayed level once)."""

    def validate(self) -> 'ACCELConfig':
        """Check the PLR fields and the editing fields; raise :class:`ConfigError`."""
        super().validate()

        def bad(name: str, allowed: str) -> ConfigError:
            return ConfigError(
                f'{type(self).__name__}.{name} = {getattr(self, name)!r} is not allowed; '
                f'allowed: {allowed}')

        for name in ('num_edits', 'children_per_replay'):
            value = getattr(self, name)
            if not is_int(value) or value < 1:
                raise bad(name, 'an integer >= 1')
        if not is_number(self.edit_step) or not 0.0 < self.edit_step <= 1.0:
            raise bad('edit_step', 'a number in (0, 1]')
        if not is_number(self.edit_prob) or not 0.0 <= self.edit_prob <= 1.0:
            raise bad('edit_prob', 'a number in [0, 1]')
        return self


@dataclass(eq=False)
class _Pending:
    """A proposed level waiting for its outcome (or an edit waiting to be proposed)."""

    level_id: int
    origin: str
    unit: np.ndarray
    parent_id: int = 0

    def to_dict(self, slot: int = -1) -> dict[str, Any]:
        return {'slot': slot, 'level_id': self.level_id, 'origin': self.origin,
                'unit': [float(x) for x in self.unit], 'parent_id': self.parent_id}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> '_Pending':
        return cls(int(d['level_id']), str(d['origin']),
                   np.asarray(d['unit'], dtype=np.float64), int(d.get('parent_id', 0)))


@register
class PLR(Teacher):
    """Prioritized Level Replay; subclasses change the score default and learning on new levels."""

    name = 'plr'
    needs_value_scores = True
    config_cls = PLRConfig
    train_on_new: ClassVar[bool] = True
    """Whether the student learns on newly generated levels (False = robust PLR)."""
    max_pending_per_slot: ClassVar[int] = 8
    """Pending proposals remembered per slot; older ones are dropped (counted in stats)."""

    def __init__(self, space: LevelSpace, config: 'PLRConfig | None' = None, seed: int = 0):
        """Create the teacher over the unit cube of ``space``'s varied parameters."""
        if config is not None and not isinstance(config, self.config_cls):
            raise ConfigError(
                f'algorithm {self.name!r} needs a {self.config_cls.__name__}; got '
                f'{type(config).__name__}')
        super().__init__(space, config, seed)
        self.buffer = lb.init(self.config, space.dim)
        self._score = score_lib.score_function(self.config.score_function)
        self._pending: dict[int, dict[int, _Pending]] = {}
        self._edit_queue: deque[_Pending] = deque()
        self.counts = dict.fromkeys(_COUNTERS, 0)

    # -- proposing ---------------------------------------------------------------------------
    def propose(self, role: str, slot: int) -> Proposal:
        """Next level for ``slot``: a queued edit, else a replay or a new level."""
        if role not in self.roles:
            raise UnknownNameError(f'role of {self.name}', role, self.roles)
        score = float('nan')
        if self._edit_queue:
            entry, learn = self._edit_queue.popleft(), False
        elif lb.should_replay(self.buffer, self.config, self.rng):
            self.buffer, row = lb.sample_replay(self.buffer, self.config, self.rng)
            entry = _Pending(int(self.buffer.level_ids[row]), 'replay',
                             np.array(self.buffer.levels[row]))
            score, learn = float(self.buffer.scores[row]), True
        else:
            unit = self.space.to_unit(self.space.sample(self.rng))
            entry = _Pending(self.new_level_id(), 'new', np.clip(unit, 0.0, 1.0))
            learn = self.train_on_new
        self.counts[entry.origin] += 1
        self._remember(int(slot), entry)
        return Proposal(level_id=entry.level_id, level=self.space.from_unit(entry.unit),
                        learn=learn, origin=entry.origin, score=score)

    def _remember(self, slot: int, entry: _Pending) -> None:
        waiting = self._pending.setdefault(slot, {})
        waiting.pop(entry.level_id, None)
        waiting[entry.level_id] = entry
        while len(waiting) > self.max_pending_per_slot:
            del waiting[next(iter(waiting))]
            self.counts['dropped'] += 1

    def _take_pending(self, slot: int, level_id: int) -> '_Pending | None':
        own = self._pending.get(slot, {})
        if level_id in own:
            return own.pop(level_id)
        for other in sorted(self._pending):
            if level_id in self._pending[other]:
                return self._pending[other].pop(level_id)
        return None

    # -- observing ---------------------------------------------------------------------------
    def observe(self, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Score the episode and update the buffer; return what happened."""
        self.episodes_observed += 1
        if outcome.role not in self.roles:
            return [self._ignored(outcome, f'role {outcome.role!r} is not used by {self.name}')]
        level_id = int(outcome.level_id)
        entry = self._take_pending(int(outcome.slot), level_id)
        row = lb.find(self.buffer, level_id) if level_id > 0 else -1
        if entry is None and row < 0:
            return [self._ignored(outcome, 'level was not proposed by this teacher')]
        score = self._score_outcome(outcome, row)
        if not math.isfinite(score):
            if row < 0 and self.config.unscored_new_levels == 'lowest':
                stored = self._store_unscored(entry, outcome)
                if stored is not None:
                    return stored
            return [self._ignored(
                outcome, f'{self.config.score_function} score is {score!r} (unscored)')]
        ret = float(outcome.episode_return)
        if row >= 0:
            self.buffer = lb.update_score(self.buffer, self.config, row, score, ret)
            score = float(self.buffer.scores[row])
            if entry is None or entry.origin != 'replay':
                self.counts['rescored'] += 1
                return [TeacherEvent('rescored', level_id, score, 'stored level played again')]
            self.counts['replay_scored'] += 1
            events = [TeacherEvent('replay_scored', level_id, score)]
            events += self._after_replay(entry)
            return events
        detail = f'origin={entry.origin}'
        if entry.parent_id:
            detail += f' parent={entry.parent_id}'
        if entry.origin == 'replay':
            detail += ' (evicted while being replayed; offered again)'
        return self._insert(entry, score, ret, detail)

    def _store_unscored(self, entry: _Pending,
                        outcome: EpisodeOutcome) -> 'list[TeacherEvent] | None':
        """``unscored_new_levels: lowest``: store a new level at the lowest stored score while
        a row is free and it duplicates no stored level; None: not stored (ignored)."""
        buf = self.buffer
        if lb.size(buf) >= buf.capacity:
            return None
        if self.config.duplicate_tolerance > 0.0 and lb.size(buf):
            dist = np.max(np.abs(buf.levels[buf.valid] - entry.unit), axis=1)
            if float(dist.min()) <= self.config.duplicate_tolerance:
                return None
        lowest = float(buf.scores[buf.valid].min()) if lb.size(buf) else 0.0
        self.counts['stored_unscored'] += 1
        return self._insert(entry, lowest, float(outcome.episode_return),
                            f'origin={entry.origin} unscored: stored at the lowest score')

    def _score_outcome(self, outcome: EpisodeOutcome, row: int) -> float:
        best = float(self.buffer.max_returns[row]) if row >= 0 else float('nan')
        ctx = score_lib.ScoreContext(max_return=best)
        # An exception of the score function propagates: only a nan *value* (an unscored
        # outcome) is ignored, never a failing score.
        return float(self._score(outcome, ctx))

    def _insert(self, entry: _Pending, score: float, ret: float,
                detail: str) -> list[TeacherEvent]:
        self.buffer, ev = lb.insert(self.buffer, self.config, entry.unit, entry.level_id, score,
                                    ret)
        return lb.insert_events(ev, self.buffer, self.config, entry.level_id, score, detail,
                                self.counts)

    def _after_replay(self, entry: _Pending) -> list[TeacherEvent]:
        """Hook run after a replayed level was scored (ACCEL edits here)."""
        return []

    def _ignored(self, outcome: EpisodeOutcome, why: str) -> TeacherEvent:
        self.counts['ignored'] += 1
        return TeacherEvent('ignored', int(outcome.level_id), float('nan'), why)

    # -- reporting and checkpoints -----------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """Buffer size and score statistics, decision counts and the replay fraction."""
        b = lb.buffer_stats(self.buffer)
        proposals = self.counts['new'] + self.counts['replay'] + self.counts['edit']
        out = {
            **super().stats(),
            'buffer_size': b['size'],
            'buffer_fill_ratio': b['fill_ratio'],
            'score_mean': b['score_mean'],
            'score_max': b['score_max'],
            'score_min': b['score_min'],
            'staleness_mean': b['staleness_mean'],
            'replay_fraction': self.counts['replay'] / proposals if proposals else 0.0,
            'pending': float(sum(len(p) for p in self._pending.values())),
            'edit_queue': float(len(self._edit_queue)),
        }
        for key in _COUNTERS[:3]:
            out['proposals_' + key] = float(self.counts[key])
        for key in _COUNTERS[3:]:
            out['events_' + key] = float(self.counts[key])
        return out

    def state_dict(self) -> dict[str, Any]:
        """Base state plus buffer arrays, pending proposals, the edit queue and counters."""
        pending = [e.to_dict(slot) for slot in sorted(self._pending)
                   for e in self._pending[slot].values()]
        return {
            **super().state_dict(),
            'buffer': lb.state_to_dict(self.buffer),
            'pending': pending,
            'edit_queue': [e.to_dict() for e in self._edit_queue],
            'counts': dict(self.counts),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; the buffer must match this config and space."""
        super().load_state_dict(state)
        try:
            buffer = lb.state_from_dict(state['buffer'])
            pending = [(int(d['slot']), _Pending.from_dict(d)) for d in state['pending']]
            queue = [_Pending.from_dict(d) for d in state['edit_queue']]
            counts = {k: int(v) for k, v in state['counts'].items()}
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f'{self.name} teacher checkpoint is malformed: {exc!r}') from None
        if buffer.capacity != self.config.capacity or buffer.n_params != self.space.dim:
            raise CheckpointError(
                f'{self.name} checkpoint buffer has {buffer.capacity} rows x {buffer.n_params} '
                f'parameters; this run needs {self.config.capacity} x {self.space.dim} '
                f'({", ".join(self.space.varied)})')
        self.buffer = buffer
        self._pending = {}
        for slot, entry in pending:
            self._pending.setdefault(slot, {})[entry.level_id] = entry
        self._edit_queue = deque(queue)
        self.counts = {**dict.fromkeys(_COUNTERS, 0), **counts}


@register
class RobustPLR(PLR):
    """PLR-perp: regret-based score and no gradient updates on newly generated levels."""

    name = 'plr_robust'
    config_cls = RobustPLRConfig
    train_on_new = False


@register
class ACCEL(RobustPLR):
    """ACCEL: PLR-perp whose scored replays spawn edited children evaluated without learning."""

    name = 'accel'
    config_cls = ACCELConfig

    def _after_replay(self, entry: _Pending) -> list[TeacherEvent]:
        """Queue edited children of the replayed level (with probability edit_prob)."""
        cfg = self.config
        if cfg.edit_prob < 1.0 and not (cfg.edit_prob > 0.0 and self.rng.random() < cfg.edit_prob):
            return []
        parent = self.space.from_unit(entry.unit)
        events = []
        for _ in range(cfg.children_per_replay):
            child = self.space.perturb(parent, self.rng, num_edits=cfg.num_edits,
                                       step=cfg.edit_step)
            unit = np.clip(self.space.to_unit(child), 0.0, 1.0)
            queued = _Pending(self.new_level_id(), 'edit', unit, parent_id=entry.level_id)
            self._edit_queue.append(queued)
            self.counts['edits_made'] += 1
            events.append(TeacherEvent('edit', queued.level_id, float('nan'),
                                       f'parent={entry.level_id}'))
        return events
