"""REPAIRED (Jiang et al. 2021b): PAIRED's generator feeds robust-PLR level buffers.

Every round (``episodes_per_round`` episodes of a slot, for protagonist and antagonist) is
either

- a *replay* (:func:`level_buffer.should_replay` on the protagonist's buffer): stored levels
  drawn from the replay distribution; both students learn on them (``learn=True``, origin
  'replay'); or
- a *new* level from the PPO generator, the same for both students: they only evaluate it
  (``learn=False``, origin 'new', robust PLR's "no gradient updates on new levels"); its PAIRED
  regret is the generator's reward.

What scores the buffer (:attr:`RepairedConfig.score_function`):

- per-student scores (default ``max_mc``; also ``positive_value_loss``, ``l1_value_loss``),
  dcd's rule: ``envs/runners/adversarial_runner.py`` (``AdversarialRunner.__init__``) gives
  PAIRED with PLR two level samplers, one per student ('agent', 'adversary_agent'). Both
  observe every generated level; each is updated only from its own student's rollouts
  (``agent_rollout(update_level_sampler=...)`` -> ``LevelSampler.update_with_rollouts``) with the
  sampler's score (``level_replay/level_sampler.py``). The replay decision is the first
  sampler's (``_sample_replay_decision`` uses ``_default_level_sampler``, the protagonist's),
  and on a replay each student plays a level drawn from its *own* sampler ("Use a separate PLR
  curriculum for the antagonist" in ``AdversarialRunner.run``). Here: one buffer per role;
  every episode of a role is scored with that role's value estimates and updates (replay) or
  is offered to (new level) that role's buffer. A replay round draws the protagonist's level
  from the protagonist's buffer and the antagonist's from the antagonist's (the protagonist's
  level while the antagonist's buffer is still empty). dcd's REPAIRED configs score with
  ``grounded_signed_value_loss`` (``train_scripts/grid_configs/minigrid/25_blocks/
  mg_25b_repaired.json``) or ``grounded_positive_value_loss`` (``car_racing/cr_repaired.json``):
  mean_t (G - V(s_t)) and mean_t max(G - V(s_t), 0), G the best return this student reached on
  the level (``_average_grounded_signed_value_loss`` / ``_average_grounded_positive_value_loss``,
  ``grounded_values`` per sampler). ``max_mc`` (G - mean_t V(s_t), G per role buffer) is the
  signed rule exactly and the positive one wherever V(s_t) <= G on every step (the clip only
  acts where a state's value exceeds the best return ever reached, rare with MuJoCo's dense
  positive rewards); the per-step clip itself needs every V(s_t), which an EpisodeResult does
  not carry. dcd resamples a replay level after every finished episode; here a role keeps its
  replay level for the round (identical at ``episodes_per_round`` 1).
- ``round_regret``: the previous rule of this package, one shared buffer scored with the
  round's PAIRED regret (both students play the same replayed level too).

The generator is rewarded only for its own levels (dcd also runs an adversary update after
replay rounds, on the stale storage of its last generation; that is not reproduced here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ued_ros.core import scores as score_lib
from ued_ros.core.errors import CheckpointError
from ued_ros.core.levels import LevelSpace
from ued_ros.core.teachers import level_buffer as lb
from ued_ros.core.teachers.base import (
    ANTAGONIST, PROTAGONIST, EpisodeOutcome, Proposal, TeacherEvent, register)
from ued_ros.core.teachers.level_buffer import LevelBufferConfig
from ued_ros.core.teachers.paired import PairedConfig, PairedTeacher, Round
from ued_ros.core.teachers.ppo import GeneratorSample, config_error

__all__ = ['RepairedConfig', 'RepairedTeacher', 'REPAIRED_SCORES']

_COUNTERS = ('new', 'replay', 'insert', 'evict', 'reject', 'duplicate', 'replay_scored',
             'rescored', 'unscored')

REPAIRED_SCORES: tuple[str, ...] = (*score_lib.SINGLE_STUDENT_SCORES, 'round_regret')
"""Per-student level scores (one buffer per student, dcd) or the round's PAIRED regret."""


@dataclass
class RepairedConfig(PairedConfig, LevelBufferConfig):
    """REPAIRED: PAIRED's generator and regret fields plus the level buffer's fields (flat)."""

    score_function: str = 'max_mc'
    """Buffer score: per student max_mc (dcd grounded), positive/l1_value_loss; or round_regret."""

    def validate(self) -> 'RepairedConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        PairedConfig.validate(self)
        LevelBufferConfig.validate(self)
        if self.score_function not in REPAIRED_SCORES:
            raise config_error(self, 'score_function', ', '.join(REPAIRED_SCORES))
        return self


@register
class RepairedTeacher(PairedTeacher):
    """REPAIRED: students learn only on replayed generator levels."""

    name = 'repaired'
    config_cls = RepairedConfig
    config: RepairedConfig
    origin = 'new'
    needs_value_scores = True

    def __init__(self, space: LevelSpace, config: RepairedConfig | None = None, seed: int = 0):
        """Create the generator over the unit cube of ``space`` and empty level buffers."""
        super().__init__(space, config, seed)
        self.per_student = self.config.score_function != 'round_regret'
        roles = self.roles if self.per_student else (PROTAGONIST,)
        self.buffers = {role: lb.init(self.config, space.dim) for role in roles}
        self._score = (score_lib.score_function(self.config.score_function)
                       if self.per_student else None)
        self.counts = dict.fromkeys(_COUNTERS, 0)

    @property
    def buffer(self) -> lb.LevelBufferState:
        """The protagonist's buffer (the shared one under ``round_regret``)."""
        return self.buffers[PROTAGONIST]

    def _buffer_role(self, role: str) -> str:
        return role if self.per_student else PROTAGONIST

    # -- hooks ------------------------------------------------------------------------------
    def _next_proposal(self, slot: int) -> tuple[Proposal, GeneratorSample | None]:
        """A replay once the protagonist's buffer is warm (with replay_prob), else a new level."""
        if lb.should_replay(self.buffers[PROTAGONIST], self.config, self.rng):
            self.counts['replay'] += 1
            return self._replay(PROTAGONIST), None
        self.counts['new'] += 1
        return self._generate(learn=False, origin='new')

    def _replay(self, role: str) -> Proposal:
        self.buffers[role], row = lb.sample_replay(self.buffers[role], self.config, self.rng)
        buf = self.buffers[role]
        return Proposal(int(buf.level_ids[row]), self.space.from_unit(buf.levels[row]), True,
                        'replay', float(buf.scores[row]))

    def _new_round(self, slot: int, k: int) -> Round:
        """Per-student replays: the antagonist draws its own level from its own buffer."""
        entry = super()._new_round(slot, k)
        if (self.per_student and entry.proposal.origin == 'replay'
                and lb.size(self.buffers[ANTAGONIST]) > 0):
            entry.role_proposals = {PROTAGONIST: entry.proposal,
                                    ANTAGONIST: self._replay(ANTAGONIST)}
        return entry

    def _on_episode(self, entry: Round, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Per-student scores: score this episode into the buffer of the role that played it."""
        if not self.per_student:
            return []
        role = outcome.role
        proposal = entry.proposal_for(role)
        buf = self.buffers[role]
        row = lb.find(buf, proposal.level_id)
        best = float(buf.max_returns[row]) if row >= 0 else math.nan
        # A failing score function raises; only a nan value (an unscored episode) is skipped.
        score = float(self._score(outcome, score_lib.ScoreContext(max_return=best)))
        if not math.isfinite(score):
            self.counts['unscored'] += 1
            return [TeacherEvent('unscored', proposal.level_id, math.nan,
                                 f'{role}: {self.config.score_function} is {score!r}')]
        ret = float(outcome.episode_return)
        if row >= 0:
            self.buffers[role] = lb.update_score(buf, self.config, row, score, ret)
            kind = 'replay_scored' if proposal.origin == 'replay' else 'rescored'
            self.counts[kind] += 1
            return [TeacherEvent(kind, proposal.level_id,
                                 float(self.buffers[role].scores[row]), role)]
        # A new level, or a replayed one evicted while it was being played: offer it.
        return self._insert(role, proposal, score, ret)

    def _on_round_done(self, entry: Round, regret: float) -> list[TeacherEvent]:
        """Reward the generator for its level; under round_regret also score the buffer."""
        if self.per_student:
            return self._reward_generator(entry, regret)
        max_return = max(max(r) for r in entry.returns.values())
        row = lb.find(self.buffers[PROTAGONIST], entry.level_id)
        if entry.proposal.origin == 'replay' and row >= 0:
            self.buffers[PROTAGONIST] = lb.update_score(self.buffers[PROTAGONIST], self.config,
                                                        row, regret, max_return)
            self.counts['replay_scored'] += 1
            return [TeacherEvent('replay_scored', entry.level_id,
                                 float(self.buffers[PROTAGONIST].scores[row]))]
        # A new level, or a replayed one evicted while it was being played: offer it.
        return (self._reward_generator(entry, regret)
                + self._insert(PROTAGONIST, entry.proposal, regret, max_return))

    def _insert(self, role: str, proposal: Proposal, score: float,
                max_return: float) -> list[TeacherEvent]:
        unit = np.clip(self.space.to_unit(proposal.level), 0.0, 1.0)
        self.buffers[role], ev = lb.insert(self.buffers[role], self.config, unit,
                                           proposal.level_id, score, max_return)
        detail = f'origin={proposal.origin}'
        if self.per_student:
            detail += f' buffer={role}'
        return lb.insert_events(ev, self.buffers[role], self.config, proposal.level_id, score,
                                detail, self.counts)

    # -- statistics and checkpoints ---------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """PAIRED statistics plus the buffers' (``buffer_*``: protagonist) and the decisions'."""
        out = super().stats()
        for role, buf in self.buffers.items():
            prefix = 'buffer_' if role == PROTAGONIST else f'{role}_buffer_'
            for key, value in lb.buffer_stats(buf).items():
                out[prefix + key] = value
        decisions = self.counts['new'] + self.counts['replay']
        out['replay_fraction'] = self.counts['replay'] / decisions if decisions else 0.0
        for key in _COUNTERS[:2]:
            out[f'proposals_{key}'] = float(self.counts[key])
        for key in _COUNTERS[2:]:
            out[f'events_{key}'] = float(self.counts[key])
        return out

    def state_dict(self) -> dict[str, Any]:
        """PAIRED state plus the buffers (as tensors) and the decision counters."""
        state = super().state_dict()
        state['buffers'] = {
            role: {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v
                   for k, v in lb.state_to_dict(buf).items()}
            for role, buf in self.buffers.items()}
        state['counts'] = dict(self.counts)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; the buffers must match this config and space."""
        super().load_state_dict(state)
        saved = state.get('buffers', {})
        if set(saved) != set(self.buffers):
            raise CheckpointError(
                f'{self.name} checkpoint has level buffers for {sorted(saved)}; this run '
                f'(score_function {self.config.score_function}) needs {sorted(self.buffers)}')
        buffers = {}
        for role, data in saved.items():
            buffer = lb.state_from_dict({k: v.numpy() if isinstance(v, torch.Tensor) else v
                                         for k, v in data.items()})
            if buffer.capacity != self.config.capacity or buffer.n_params != self.space.dim:
                raise CheckpointError(
                    f'{self.name} checkpoint {role} buffer has {buffer.capacity} rows x '
                    f'{buffer.n_params} parameters; this run needs {self.config.capacity} x '
                    f'{self.space.dim}')
            buffers[role] = buffer
        self.buffers = buffers
        self.counts = {**dict.fromkeys(_COUNTERS, 0),
                       **{k: int(v) for k, v in state['counts'].items()}}
