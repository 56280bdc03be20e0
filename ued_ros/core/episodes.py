"""Per-slot episode bookkeeping of the policy node (pure: numpy only, no rclpy, no torch).

The policy node sees every episode twice: step by step in the lockstep state batches (it
records what the value scores need: observations, rewards, log pi of the actions taken) and
once more as the simulator's raw ``EpisodeResult`` (return, level, length). The two arrive in
either order, keyed by ``(slot, end_seq)``: :class:`EpisodeBook` keeps the unpaired half of
each and hands back a :class:`Paired` result when the second half arrives.
:func:`score_episode` turns a finished :class:`Episode` into the value scores of
:func:`ued_ros.core.scores.episode_scores`, in raw reward units.

Restarts. :meth:`EpisodeBook.restart` (the simulator's state seq went back) discards every
episode in flight and every half not yet paired of the restarted simulator's slots (all slots,
or only ``slots`` when several simulator processes serve disjoint slot ranges):
``(slot, end_seq)`` keys repeat in the new simulator, so a stale half must never pair with a
new episode, and an interrupted episode is never scored or reported. The other simulators'
episodes and halves are kept. Episodes begun mid-way (this node joined after their start, or after
lost states) are ``partial``: reported with the simulator's return but unscored.

Episode keys. An episode of a run is named by :func:`episode_key` ``(slot, generation,
episode_index)``: ``episode_index`` counts a slot's episodes from 0 in each simulator process
(or robot numbering), ``generation`` is that process's restart generation
(:func:`new_generation`: its start time in ms, larger after every restart), so a key never
repeats within a run however often a simulator (one of K, or the robot stand-in) restarts.
``EpisodeResult`` and ``LevelAssignment`` carry it; ``episodes.csv`` and
``teacher_levels.csv`` have the columns :data:`KEY_COLUMNS`, and every join uses them.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Hashable, Iterable, NamedTuple

import numpy as np

from ued_ros.core.scores import TD_FORMS, episode_scores, gae

__all__ = ['KEY_COLUMNS', 'SCORE_KEYS', 'Episode', 'EpisodeBook', 'Paired', 'episode_key',
           'new_generation', 'score_episode', 'td_errors']

KEY_COLUMNS = ('slot', 'generation', 'episode_index')
"""CSV columns of an episode's key (per role), in :func:`episode_key` order."""

SCORE_KEYS = ('l1_value_loss', 'positive_value_loss', 'mean_value')
"""Keys of the dict :func:`score_episode` returns."""


def new_generation(previous: int = 0, now_ns: 'int | None' = None) -> int:
    """A restart generation: ms since the Unix epoch (``now_ns``: default now), > ``previous``.

    Simulators take one at start-up, the robot stand-in at every ``reset``; a process restarted
    by a supervisor takes well over a millisecond to start, so generations of one slot increase.
    """
    ms = (time.time_ns() if now_ns is None else int(now_ns)) // 1_000_000
    return max(ms, int(previous) + 1)


def episode_key(slot, generation, episode_index) -> tuple[int, int, int]:
    """The key of an episode within a role of a run (from a message or a CSV row's strings).

    Raises:
        ValueError: a part is not a whole number >= 0.
    """
    parts = []
    for name, v in zip(KEY_COLUMNS, (slot, generation, episode_index)):
        try:
            n = int(v)
        except (TypeError, ValueError):
            n = -1
        if n < 0 or (isinstance(v, float) and v != n):
            raise ValueError(f'episode key {name} = {v!r}; allowed: a whole number >= 0')
        parts.append(n)
    return tuple(parts)  # type: ignore[return-value]


@dataclass
class Episode:
    """Record of one slot's running episode: s_0..s_{T-1}, log pi(a_t|s_t) and r_0..r_{T-1}."""

    partial: bool = False
    """True when the record did not start at the episode's first state (scores would be wrong)."""
    obs: list[np.ndarray] = field(default_factory=list)
    """Observations the actions were taken in, one per step."""
    log_probs: list[float] = field(default_factory=list)
    """log pi(a_t|s_t) of the actions taken, appended when they were sampled (may be empty)."""
    rewards: list[float] = field(default_factory=list)
    """Raw env rewards, one per completed step."""


class Paired(NamedTuple):
    """A simulator result with its value scores (None: unscored) and the episode's end step."""

    result: Any
    scores: 'dict[str, float] | None'
    step: int


def score_episode(ep: Episode, final_obs: np.ndarray, terminated: bool,
                  value: Callable[[np.ndarray], np.ndarray], *, reward_scale: float,
                  alpha: float, gamma: float, lam: float, td: str = 'soft',
                  reward_clip: float = math.inf) -> dict[str, float]:
    """Value scores of a finished episode, in raw reward units.

    The critic's values are in the normalised reward scale, so the TD errors are formed
    there: rewards ``clip(r / reward_scale, +-reward_clip)`` (as the critic learned them),
    ``V(s_t) = value(obs)``, and for ``td='soft'`` the entropy bonus ``-alpha log pi(a_t|s_t)``
    (same scale as V, which contains ``-alpha log pi`` too). The scores are multiplied back
    by ``reward_scale``. A terminated episode does not bootstrap (V(s_T) = 0); a truncated one
    bootstraps with ``value(final_obs)``.

    Args:
        ep: the finished episode (not partial; ``log_probs`` complete for ``td='soft'``).
        final_obs: the true last observation s_T.
        terminated: whether s_T is terminal.
        value: maps observations ``(n, obs_dim)`` to V ``(n,)`` (normalised scale).
        reward_scale: divisor of the rewards (``SACAgent.reward_scale()``).
        alpha: SAC entropy coefficient of ``value``.
        gamma: discount factor.
        lam: GAE lambda.
        td: ``'soft'`` (default, zero-mean under the policy) or ``'plain'`` (no entropy bonus;
            mean -alpha H(pi(.|s)) per step).
        reward_clip: clip of the normalised rewards (inf: none).

    Returns:
        ``l1_value_loss``, ``positive_value_loss`` and ``mean_value``.

    Raises:
        ValueError: ``td`` is unknown, the episode is partial or empty, or (soft) its
            ``log_probs`` do not cover every step.
    """
    rewards, values, last, log_probs = _prepare(ep, final_obs, terminated, value, reward_scale,
                                                td, reward_clip)
    s = episode_scores(rewards, values, last, terminated, gamma=gamma, lam=lam,
                       log_probs=log_probs, alpha=alpha)
    return {k: float(s[k]) * reward_scale for k in SCORE_KEYS}


def td_errors(ep: Episode, final_obs: np.ndarray, terminated: bool,
              value: Callable[[np.ndarray], np.ndarray], *, reward_scale: float, alpha: float,
              gamma: float, td: str = 'soft', reward_clip: float = math.inf) -> np.ndarray:
    """The TD errors delta_0..delta_{T-1} :func:`score_episode` builds on, normalised scale.

    Same arguments as :func:`score_episode` (``lam`` is 0 here). Soft: ``r_t - alpha log
    pi(a_t|s_t) + gamma V(s_{t+1}) - V(s_t)``; plain: without the ``alpha log pi`` term.
    """
    rewards, values, last, log_probs = _prepare(ep, final_obs, terminated, value, reward_scale,
                                                td, reward_clip)
    return gae(rewards, values, last, terminated, gamma=gamma, lam=0.0, log_probs=log_probs,
               alpha=alpha)


def _prepare(ep: Episode, final_obs: np.ndarray, terminated: bool,
             value: Callable[[np.ndarray], np.ndarray], reward_scale: float, td: str,
             reward_clip: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray | None]:
    """Check ``ep``; return normalised rewards, V(s_t), V(s_T) (0 if terminal), log_probs."""
    if td not in TD_FORMS:
        raise ValueError(f'td = {td!r} is not allowed; allowed: one of {", ".join(TD_FORMS)}')
    if ep.partial:
        raise ValueError('a partial episode (joined mid-way) cannot be scored; allowed: an '
                         'episode recorded from its first state')
    n = len(ep.rewards)
    if n == 0 or len(ep.obs) != n:
        raise ValueError(f'an episode needs one observation per reward and at least one step; '
                         f'got {len(ep.obs)} observations and {n} rewards')
    log_probs = None
    if td == 'soft':
        if len(ep.log_probs) != n:
            raise ValueError(f'the soft TD error needs log pi of every action; got '
                             f'{len(ep.log_probs)} log_probs for {n} steps')
        log_probs = np.asarray(ep.log_probs, np.float64)
    if not reward_scale > 0:
        raise ValueError(f'reward_scale = {reward_scale!r}; allowed: > 0')
    values = np.asarray(value(np.stack(ep.obs)), np.float64).reshape(n)
    last = 0.0
    if not terminated:
        last = float(np.asarray(value(np.asarray(final_obs)[None]), np.float64).ravel()[0])
    rewards = np.clip(np.asarray(ep.rewards, np.float64) / reward_scale,
                      -reward_clip, reward_clip)
    return rewards, values, last, log_probs


class EpisodeBook:
    """Episodes in flight per slot, and the pairing of their scores with simulator results.

    ``keep`` bounds each of the two waiting maps (scores without a result, results without
    scores); the oldest entry goes first.
    """

    def __init__(self, num_slots: int, keep: int = 256):
        if num_slots < 1:
            raise ValueError(f'EpisodeBook num_slots = {num_slots!r}; allowed: >= 1')
        if keep < 1:
            raise ValueError(f'EpisodeBook keep = {keep!r}; allowed: >= 1')
        self.num_slots = int(num_slots)
        self.keep = int(keep)
        self.episodes: list[Episode | None] = [None] * self.num_slots
        """Running episode per slot (None: none in flight, e.g. after a restart)."""
        self._scores: OrderedDict[Hashable, tuple[dict | None, int]] = OrderedDict()
        self._results: OrderedDict[Hashable, Any] = OrderedDict()

    # -- episodes ---------------------------------------------------------------------------
    def begin(self, slot: int, obs: np.ndarray, partial: bool = False) -> None:
        """Start a new record for ``slot`` at ``obs`` (dropping any record in flight)."""
        self.episodes[slot] = Episode(partial=bool(partial), obs=[np.asarray(obs)])

    def record_log_probs(self, first_slot: int, log_probs: np.ndarray) -> None:
        """Append log pi of the actions just sampled for slots first_slot, first_slot + 1, ..."""
        for k, lp in enumerate(np.asarray(log_probs, np.float64).reshape(-1)):
            ep = self.episodes[first_slot + k]
            if ep is not None:
                ep.log_probs.append(float(lp))

    def step(self, slot: int, reward: float, obs: np.ndarray, ended: bool) -> Episode | None:
        """Add one completed step of ``slot``; return the finished episode if ``ended``.

        ``obs`` is the slot's next observation to act on: the next state of the episode, or the
        first state of the next episode when it ``ended`` (a new record starts there). A step
        for a slot with no record in flight begins a partial one.
        """
        ep = self.episodes[slot]
        if ep is None:
            ep = self.episodes[slot] = Episode(partial=True)
        ep.rewards.append(float(reward))
        if ended:
            self.begin(slot, obs)
            return ep
        ep.obs.append(np.asarray(obs))
        return None

    # -- pairing ----------------------------------------------------------------------------
    def add_scores(self, key: Hashable, scores: 'dict[str, float] | None',
                   step: int) -> Paired | None:
        """Scores (None: unscored) of the episode ``key`` ended at ``step``; pair if possible."""
        result = self._results.pop(key, None)
        if result is not None:
            return Paired(result, scores, int(step))
        self._scores[key] = (scores, int(step))
        self._trim(self._scores)
        return None

    def add_result(self, key: Hashable, result: Any) -> Paired | None:
        """The simulator's result of episode ``key``; pair with its scores if they are here."""
        if key in self._scores:
            scores, step = self._scores.pop(key)
            return Paired(result, scores, step)
        self._results[key] = result
        self._trim(self._results)
        return None

    @property
    def waiting(self) -> tuple[int, int]:
        """Number of (scores waiting for a result, results waiting for scores)."""
        return len(self._scores), len(self._results)

    def restart(self, slots: 'Iterable[int] | None' = None) -> int:
        """A simulator restarted: forget its interrupted episodes and its unpaired halves.

        ``slots``: the slots that simulator serves (None: every slot, one simulator). Keys
        are ``(slot, ...)`` tuples; halves of other slots are kept. Returns the number of
        interrupted episodes dropped.
        """
        if slots is None:
            chosen = set(range(self.num_slots))
        else:
            chosen = {int(s) for s in slots}
            bad = sorted(s for s in chosen if not 0 <= s < self.num_slots)
            if bad:
                raise ValueError(f'EpisodeBook.restart slots {bad}; allowed: 0 to '
                                 f'{self.num_slots - 1}')
        for d in (self._scores, self._results):
            if slots is None:
                d.clear()
                continue
            for key in [k for k in d if k[0] in chosen]:
                del d[key]
        dropped = 0
        for s in chosen:
            dropped += self.episodes[s] is not None
            self.episodes[s] = None
        return dropped

    def _trim(self, d: OrderedDict) -> None:
        while len(d) > self.keep:
            d.popitem(last=False)
