"""PAIRED (Dennis et al. 2020): a PPO generator maximises the regret of a protagonist.

Two SAC students play the same levels: the k-th episode of slot i is the same level for the
protagonist and the antagonist. The first role that asks for episode k on slot i makes the
teacher decide a level (a *round*); the other role receives the same proposal. A round lasts
``episodes_per_round`` = N consecutive episodes of each role on the slot (episodes k with the
same k // N). When all N returns of both students have arrived, the regret

    regret = max(antagonist returns) - mean(protagonist returns), clipped at 0

(:func:`ued_ros.core.scores.paired_regret`; 'flexible' lets the better student play the
antagonist, :func:`ued_ros.core.scores.flexible_regret`) is the generator's reward, and the
generator takes a PPO update whenever ``rollout_size`` rewards are collected. Students learn on
every level (``learn=True``). With N = 1 the regret is a plain difference of two returns; dcd
(``envs/runners/adversarial_runner.py``: ``agent_rollout`` then ``_compute_env_return``) takes
the max / mean over every episode each student finishes in its ``num_steps`` rollout on the
level (a step budget, so N varies there: 2048 steps in bipedal_paired.json, 256 in
mg_25b_paired.json).

:class:`PairedTeacher` is also the base of REPAIRED (replay of generated levels) and CLUTR
(generation in a pretrained VAE latent space): they override the small hooks
:meth:`PairedTeacher._make_generator`, :meth:`PairedTeacher._action_to_level`,
:meth:`PairedTeacher._next_proposal` and :meth:`PairedTeacher._on_round_done`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np

from ued_ros.core.errors import ConfigError, UedError, UnknownNameError
from ued_ros.core.levels import Level, LevelSpace
from ued_ros.core.scores import flexible_regret, paired_regret
from ued_ros.core.teachers.base import (
    ANTAGONIST, PROTAGONIST, EpisodeOutcome, Proposal, Teacher, TeacherEvent, register)
from ued_ros.core.teachers.ppo import GeneratorSample, PPOConfig, PPOGenerator, config_error
from ued_ros.core.validation import is_int

__all__ = ['PairedConfig', 'PairedTeacher', 'Round', 'REGRET_ESTIMATORS']

RegretFn = Callable[[list[float], list[float]], float]

REGRET_ESTIMATORS: dict[str, RegretFn] = {
    'paired': lambda protagonist, antagonist: paired_regret(antagonist, protagonist),
    'flexible': lambda protagonist, antagonist: flexible_regret(protagonist, antagonist),
}
"""Regret of a level from (protagonist returns, antagonist returns)."""


@dataclass
class PairedConfig(PPOConfig):
    """PAIRED: the PPO generator's hyperparameters plus how regret is estimated."""

    regret: str = 'paired'
    """'paired': max antagonist - mean protagonist (Dennis et al.); 'flexible': dcd's variant."""
    stats_window: int = 100
    """Number of recent levels behind the regret and level statistics."""
    episodes_per_round: int = 1
    """Episodes each student plays on a round's level before the regret (dcd: one rollout's)."""

    def validate(self) -> 'PairedConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        super().validate()
        if self.regret not in REGRET_ESTIMATORS:
            raise config_error(self, 'regret', ' or '.join(map(repr, REGRET_ESTIMATORS)))
        if not is_int(self.stats_window) or self.stats_window < 1:
            raise config_error(self, 'stats_window', 'an integer >= 1')
        if not is_int(self.episodes_per_round) or self.episodes_per_round < 1:
            raise config_error(self, 'episodes_per_round', 'an integer >= 1')
        return self


@dataclass
class Round:
    """A level decided for one episode index of one slot, shared by every role."""

    level_id: int
    slot: int
    proposal: Proposal
    sample: GeneratorSample | None
    """The generator's sample if the round's level is newly generated (None for replays)."""
    returns: dict[str, list[float]]
    taken: set[str] = field(default_factory=set)
    """Roles that already received the proposal."""
    episodes: int = 1
    """Returns each role owes the round (``episodes_per_round``)."""
    role_proposals: dict[str, Proposal] = field(default_factory=dict)
    """Per-role levels where the roles play different ones (REPAIRED's per-student replays)."""

    def proposal_for(self, role: str) -> Proposal:
        """The level ``role`` plays in this round."""
        return self.role_proposals.get(role, self.proposal)

    def shared_level(self) -> bool:
        """Whether every role plays the same level (the regret compares like with like)."""
        return len({self.proposal_for(role).level_id for role in self.returns}) == 1

    def complete(self) -> bool:
        return all(len(r) >= self.episodes for r in self.returns.values())

    def to_dict(self, k: int) -> dict[str, Any]:
        p = self.proposal
        return {'k': k, 'level_id': self.level_id, 'slot': self.slot,
                'values': list(p.level.values), 'learn': p.learn, 'origin': p.origin,
                'score': p.score,
                'sample': self.sample.to_dict() if self.sample is not None else None,
                'returns': {role: list(r) for role, r in self.returns.items()},
                'taken': sorted(self.taken), 'episodes': self.episodes,
                'role_proposals': {role: _proposal_to_dict(q)
                                   for role, q in self.role_proposals.items()}}


def _proposal_to_dict(p: Proposal) -> dict[str, Any]:
    return {'level_id': p.level_id, 'values': list(p.level.values), 'learn': p.learn,
            'origin': p.origin, 'score': p.score}


@register
class PairedTeacher(Teacher):
    """PAIRED: levels from a one-step PPO generator rewarded with regret."""

    name = 'paired'
    roles = (PROTAGONIST, ANTAGONIST)
    config_cls = PairedConfig
    config: PairedConfig
    origin: ClassVar[str] = 'generator'
    """Origin of the generator's proposals."""
    max_rounds: ClassVar[int] = 4096
    """Rounds kept waiting for returns; the oldest is dropped beyond this (lost episodes)."""

    def __init__(self, space: LevelSpace, config: Any = None, seed: int = 0):
        """Create the generator over ``space`` (unit cube of its varied parameters)."""
        if config is not None and not isinstance(config, self.config_cls):
            raise ConfigError(f'algorithm {self.name!r} needs a {self.config_cls.__name__}; '
                              f'got {type(config).__name__}')
        super().__init__(space, config, seed)
        self.generator = self._make_generator()
        self._next_episode: dict[str, dict[int, int]] = {role: {} for role in self.roles}
        self._rounds: dict[tuple[int, int], Round] = {}
        """(slot, k) -> round, in creation order, until every role has played it."""
        self._recent_regrets: deque[float] = deque(maxlen=self.config.stats_window)
        self._recent_units: deque[np.ndarray] = deque(maxlen=self.config.stats_window)
        self.levels_scored = 0
        self.rounds_dropped = 0

    # -- hooks for REPAIRED and CLUTR -------------------------------------------------------
    def _make_generator(self) -> PPOGenerator:
        """The PPO generator; PAIRED acts directly in the unit cube of the varied parameters."""
        return PPOGenerator(self.space.dim, self.config, self.seed, low=0.0, high=1.0)

    def _action_to_level(self, action: np.ndarray) -> Level:
        """Level for a generator action."""
        return self.space.from_unit(action)

    def _next_proposal(self, slot: int) -> tuple[Proposal, GeneratorSample | None]:
        """Decide the level of a new round on ``slot`` (PAIRED: always a generated level)."""
        return self._generate(learn=True, origin=self.origin)

    def _on_round_done(self, entry: Round, regret: float) -> list[TeacherEvent]:
        """Use a round's regret (PAIRED: reward the generator)."""
        return self._reward_generator(entry, regret)

    # -- proposals --------------------------------------------------------------------------
    def propose(self, role: str, slot: int) -> Proposal:
        """Level of the next episode of ``role`` on ``slot`` (the same for every role)."""
        if role not in self.roles:
            raise UnknownNameError(f'role of {self.name}', role, self.roles)
        if not is_int(slot) or slot < 0:
            raise UedError(f'slot must be an integer >= 0; got {slot!r}')
        slot = int(slot)
        k = self._next_episode[role].get(slot, 0)
        self._next_episode[role][slot] = k + 1
        index = k // self.config.episodes_per_round
        entry = self._rounds.get((slot, index))
        if entry is None:
            entry = self._new_round(slot, index)
        entry.taken.add(role)
        return entry.proposal_for(role)

    def _new_round(self, slot: int, k: int) -> Round:
        """Round ``k`` of ``slot`` (it covers episodes k N .. k N + N - 1 of each role)."""
        proposal, sample = self._next_proposal(slot)
        entry = Round(proposal.level_id, slot, proposal, sample,
                      {role: [] for role in self.roles}, episodes=self.config.episodes_per_round)
        self._rounds[(slot, k)] = entry
        if len(self._rounds) > self.max_rounds:
            del self._rounds[next(iter(self._rounds))]
            self.rounds_dropped += 1
        return entry

    def _generate(self, learn: bool, origin: str) -> tuple[Proposal, GeneratorSample]:
        """A new level from the generator, with the sample that waits for its regret."""
        sample = self.generator.act()
        level = self._action_to_level(sample.action)
        self._recent_units.append(np.clip(self.space.to_unit(level), 0.0, 1.0))
        return Proposal(self.new_level_id(), level, learn, origin), sample

    # -- outcomes ---------------------------------------------------------------------------
    def observe(self, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Collect a student's return; score the round once every student has played it."""
        self.episodes_observed += 1
        if outcome.role not in self.roles:
            return [_ignored(outcome, f'role {outcome.role!r} is not one of {self.roles}')]
        key = self._find_round(outcome)
        if key is None:
            return [_ignored(outcome, 'no round of this level is waiting for this role')]
        if not math.isfinite(outcome.episode_return):
            return [_ignored(outcome, f'non-finite return {outcome.episode_return!r}')]
        entry = self._rounds[key]
        entry.returns[outcome.role].append(float(outcome.episode_return))
        events = self._on_episode(entry, outcome)
        if not entry.complete():
            return events
        del self._rounds[key]
        if not entry.shared_level():
            return events + self._on_round_done(entry, math.nan)
        regret = self.regret(entry.returns[PROTAGONIST], entry.returns[ANTAGONIST])
        self._recent_regrets.append(regret)
        self.levels_scored += 1
        detail = (f'{entry.proposal.origin}: protagonist '
                  f'{np.mean(entry.returns[PROTAGONIST]):.6g}, antagonist '
                  f'{np.max(entry.returns[ANTAGONIST]):.6g}')
        events.append(TeacherEvent('regret', entry.level_id, regret, detail))
        return events + self._on_round_done(entry, regret)

    def _on_episode(self, entry: Round, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Use one student's episode as it arrives (PAIRED: only the round's regret counts)."""
        return []

    def _find_round(self, outcome: EpisodeOutcome) -> tuple[int, int] | None:
        """Oldest round of the outcome's level still owed a return of this role (same slot first).

        A replayed level can be in several rounds at once; each role plays its episodes of a
        slot in order, so the oldest round still missing this role's returns is the one it
        finished an episode of.
        """
        role = outcome.role
        candidates = [key for key, r in self._rounds.items()
                      if r.proposal_for(role).level_id == outcome.level_id
                      and len(r.returns[role]) < r.episodes]
        same_slot = [key for key in candidates if key[0] == outcome.slot]
        return (same_slot or candidates or [None])[0]

    def regret(self, protagonist: list[float], antagonist: list[float]) -> float:
        """Regret estimate of one level from both students' returns (config.regret)."""
        return REGRET_ESTIMATORS[self.config.regret](protagonist, antagonist)

    def _reward_generator(self, entry: Round, regret: float) -> list[TeacherEvent]:
        if entry.sample is None:
            return []
        metrics = self.generator.record(entry.sample, regret)
        if metrics is None:
            return []
        detail = ', '.join(f'{k} {v:.4g}' for k, v in metrics.items())
        return [TeacherEvent('generator_update', 0, metrics['loss'], detail)]

    # -- statistics -------------------------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """Generator updates, recent regret, generator and recent-level distributions."""
        out = super().stats()
        regrets = list(self._recent_regrets)
        out.update({
            'generator_updates': float(self.generator.updates),
            'generator_rollout': float(self.generator.pending),
            'generator_std': float(np.mean(self.generator.std())),
            'rounds_pending': float(len(self._rounds)),
            'rounds_dropped': float(self.rounds_dropped),
            'levels_scored': float(self.levels_scored),
            'regret_mean': float(np.mean(regrets)) if regrets else math.nan,
            'regret_last': regrets[-1] if regrets else math.nan,
        })
        mean_level = self._action_to_level(self.generator.mean_action())
        for name in self.space.varied:
            out[f'generator_mean.{name}'] = float(mean_level[name])
        if self._recent_units:
            units = np.stack(self._recent_units)
            for i, name in enumerate(self.space.varied):
                out[f'level_mean_unit.{name}'] = float(units[:, i].mean())
                out[f'level_std_unit.{name}'] = float(units[:, i].std())
        return out

    # -- checkpoints ------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Generator, rounds in flight and counters (tensors and plain python values only)."""
        state = super().state_dict()
        state.update({
            'generator': self.generator.state_dict(),
            'next_episode': {role: [[s, k] for s, k in per_slot.items()]
                             for role, per_slot in self._next_episode.items()},
            'rounds': [entry.to_dict(k) for (_, k), entry in self._rounds.items()],
            'recent_regrets': list(self._recent_regrets),
            'recent_units': [u.tolist() for u in self._recent_units],
            'levels_scored': self.levels_scored,
            'rounds_dropped': self.rounds_dropped,
        })
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output."""
        super().load_state_dict(state)
        self.generator.load_state_dict(state['generator'])
        self._next_episode = {role: {int(s): int(k) for s, k in state['next_episode'][role]}
                              for role in self.roles}
        self._rounds = {}
        for d in state['rounds']:
            entry = self._round_from_dict(d)
            self._rounds[(entry.slot, int(d['k']))] = entry
        self._recent_regrets = deque((float(x) for x in state['recent_regrets']),
                                     maxlen=self.config.stats_window)
        self._recent_units = deque((np.asarray(u, dtype=np.float64)
                                    for u in state['recent_units']),
                                   maxlen=self.config.stats_window)
        self.levels_scored = int(state['levels_scored'])
        self.rounds_dropped = int(state['rounds_dropped'])

    def _round_from_dict(self, d: dict[str, Any]) -> Round:
        level = self.space.make(d['values'])
        proposal = Proposal(int(d['level_id']), level, bool(d['learn']), str(d['origin']),
                            float(d['score']))
        sample = GeneratorSample.from_dict(d['sample']) if d['sample'] is not None else None
        returns = {role: [float(x) for x in d['returns'][role]] for role in self.roles}
        role_proposals = {role: self._proposal_from_dict(q)
                          for role, q in d.get('role_proposals', {}).items()}
        return Round(proposal.level_id, int(d['slot']), proposal, sample, returns,
                     set(d['taken']), int(d.get('episodes', 1)), role_proposals)

    def _proposal_from_dict(self, d: dict[str, Any]) -> Proposal:
        return Proposal(int(d['level_id']), self.space.make(d['values']), bool(d['learn']),
                        str(d['origin']), float(d['score']))


def _ignored(outcome: EpisodeOutcome, why: str) -> TeacherEvent:
    return TeacherEvent('ignored', int(outcome.level_id), math.nan, why)
