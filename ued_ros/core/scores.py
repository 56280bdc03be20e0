"""Level scores: tiny pure functions of one episode (numpy only, no rclpy, no torch).

Two layers:

- Trajectory functions (:func:`gae`, :func:`l1_value_loss`, :func:`positive_value_loss`,
  :func:`max_mc`, :func:`episode_scores`) run where the per-step data lives: the policy node
  calls :func:`episode_scores` at every episode end with the SAC value estimate
  V(s) = E[min Q - alpha log pi] and publishes the result with the EpisodeResult.
- Level-score functions in :data:`SCORE_FUNCTIONS` map an :class:`EpisodeOutcome` (those
  per-episode numbers) plus per-level running information (:class:`ScoreContext`, e.g. the best
  return ever seen on the level for MaxMC) to the scalar a curriculum ranks levels by, so an
  algorithm selects its score by name from its config.

Conventions for one episode of T steps: ``rewards[t]`` is r_t, ``values[t]`` is V(s_t) for
t = 0..T-1 and ``last_value`` is V(s_T). If the episode *terminated* s_T is terminal and
V(s_T) = 0 (``last_value`` is ignored); if it was *truncated* (time limit) the tail is
bootstrapped with ``last_value``.

Soft TD error. With SAC's V(s) = E_pi[Q(s, a) - alpha log pi(a|s)] and Q(s, a) =
r + gamma E[V(s')], the plain TD error r + gamma V(s') - V(s) has mean -alpha H(pi(.|s))
under the policy, not 0: positive value loss would be biased down while the entropy is high
and up (by about alpha act_dim per step) once it falls towards -act_dim. Given ``log_probs``
(log pi(a_t|s_t) of the actions taken, recorded when they were sampled) and ``alpha``, the
TD errors are the zero-mean soft ones, delta_t = r_t - alpha log pi(a_t|s_t) + gamma V(s_{t+1})
- V(s_t): the entropy bonus of the action taken, as in the soft Bellman target. The return
stays the sum of the env rewards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from numpy.typing import ArrayLike

from ued_ros.core.errors import UnknownNameError

if TYPE_CHECKING:
    from ued_ros.core.teachers.base import EpisodeOutcome

__all__ = [
    'TD_FORMS',
    'gae',
    'soft_rewards',
    'l1_value_loss',
    'positive_value_loss',
    'max_mc',
    'paired_regret',
    'flexible_regret',
    'episode_scores',
    'ScoreContext',
    'ScoreFunction',
    'SCORE_FUNCTIONS',
    'SINGLE_STUDENT_SCORES',
    'score_function',
    'score_names',
]


TD_FORMS = ('soft', 'plain')
"""TD errors of the value scores: soft (entropy bonus of the action taken, mean 0) or plain."""


def soft_rewards(rewards: ArrayLike, log_probs: ArrayLike | None, alpha: float) -> np.ndarray:
    """r_t - alpha log pi(a_t|s_t): the rewards of the soft TD error (``rewards`` if None).

    Raises:
        ValueError: ``log_probs`` has not one entry per reward, or is not finite.
    """
    r = np.asarray(rewards, dtype=np.float64).ravel()
    if log_probs is None:
        return r
    lp = np.asarray(log_probs, dtype=np.float64).ravel()
    if lp.shape != r.shape:
        raise ValueError(
            f'log_probs must have one entry per step; got {lp.size} log_probs and '
            f'{r.size} rewards')
    if not np.all(np.isfinite(lp)):
        raise ValueError(f'log_probs must be finite; got {lp[~np.isfinite(lp)][:3].tolist()}')
    return r - float(alpha) * lp


def _episode_arrays(rewards: ArrayLike, values: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(rewards, dtype=np.float64).ravel()
    v = np.asarray(values, dtype=np.float64).ravel()
    if r.shape != v.shape:
        raise ValueError(
            f'rewards and values must have one entry per step; got {r.size} rewards and '
            f'{v.size} values')
    if r.size == 0:
        raise ValueError('an episode has at least one step; got 0 rewards')
    return r, v


def gae(rewards: ArrayLike, values: ArrayLike, last_value: float, terminated: bool,
        gamma: float = 0.99, lam: float = 0.95, log_probs: ArrayLike | None = None,
        alpha: float = 0.0) -> np.ndarray:
    """Generalised advantage estimates A_0..A_{T-1} of one episode (Schulman et al. 2016).

    delta_t = r_t + gamma V(s_{t+1}) - V(s_t) and A_t = delta_t + gamma lam A_{t+1}, with
    V(s_T) = 0 if ``terminated`` else ``last_value``. ``lam`` = 0 gives the TD errors,
    ``lam`` = 1 the Monte-Carlo advantages (discounted return-to-go minus V(s_t)). With
    ``log_probs`` r_t is replaced by r_t - alpha log pi(a_t|s_t) (the soft TD error).

    Args:
        rewards: r_0..r_{T-1}.
        values: V(s_0)..V(s_{T-1}).
        last_value: V(s_T), used only if the episode was truncated.
        terminated: whether s_T is a terminal state.
        gamma: discount factor in [0, 1].
        lam: GAE lambda in [0, 1].
        log_probs: log pi(a_t|s_t) of the actions taken, or None for the plain TD error.
        alpha: entropy coefficient of the soft TD error (ignored without ``log_probs``).

    Returns:
        float64 array of T advantages.

    Raises:
        ValueError: lengths differ, the episode is empty or gamma / lam is outside [0, 1].
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f'gamma must be in [0, 1]; got {gamma!r}')
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f'lam must be in [0, 1]; got {lam!r}')
    r, v = _episode_arrays(rewards, values)
    r = soft_rewards(r, log_probs, alpha)
    bootstrap = 0.0 if terminated else float(last_value)
    next_v = np.append(v[1:], bootstrap)
    delta = r + gamma * next_v - v
    adv = np.empty_like(delta)
    acc = 0.0
    decay = gamma * lam
    for t in range(delta.size - 1, -1, -1):
        acc = delta[t] + decay * acc
        adv[t] = acc
    return adv


def l1_value_loss(advantages: ArrayLike) -> float:
    """mean_t |A_t|: PLR's score (Jiang et al. 2021a; eq. 5 of the paper with GAE terms)."""
    a = np.asarray(advantages, dtype=np.float64)
    return float(np.mean(np.abs(a)))


def positive_value_loss(advantages: ArrayLike) -> float:
    """mean_t max(A_t, 0): the regret estimate of PLR-perp / ACCEL (Jiang et al. 2021b)."""
    a = np.asarray(advantages, dtype=np.float64)
    return float(np.mean(np.maximum(a, 0.0)))


def max_mc(max_return: float, values: ArrayLike) -> float:
    """mean_t (R_max - V(s_t)): Maximum Monte-Carlo regret estimate (Jiang et al. 2021b).

    ``max_return`` is the highest return the student ever achieved on the level; ``values``
    are V(s_t) over an episode (or their mean: the expression is linear in V).
    """
    v = np.asarray(values, dtype=np.float64)
    return float(max_return - np.mean(v))


def paired_regret(antagonist_returns: ArrayLike, protagonist_returns: ArrayLike) -> float:
    """PAIRED regret (Dennis et al. 2020): max(antagonist) - mean(protagonist), clipped at 0."""
    a = np.asarray(antagonist_returns, dtype=np.float64).ravel()
    p = np.asarray(protagonist_returns, dtype=np.float64).ravel()
    if a.size == 0 or p.size == 0:
        raise ValueError(
            f'paired_regret needs at least one return per student; got {a.size} antagonist '
            f'and {p.size} protagonist returns')
    return float(max(a.max() - p.mean(), 0.0))


def flexible_regret(returns_a: ArrayLike, returns_b: ArrayLike) -> float:
    """Flexible PAIRED regret (dcd ``flexible_paired``), symmetric in the two students.

    On each level the student with the higher *best* return plays the antagonist: the regret is
    max(max(a), max(b)) minus the *mean* return of the other student, clipped at 0. On a tie of
    the best returns ``a`` is the antagonist, so ``flexible_regret(protagonist, antagonist)``
    follows dcd (the antagonist's maximum is used only when it is strictly larger).
    """
    a = np.asarray(returns_a, dtype=np.float64).ravel()
    b = np.asarray(returns_b, dtype=np.float64).ravel()
    if a.size == 0 or b.size == 0:
        raise ValueError(
            f'flexible_regret needs at least one return per student; got {a.size} and '
            f'{b.size} returns')
    if b.max() > a.max():
        return float(max(b.max() - a.mean(), 0.0))
    return float(max(a.max() - b.mean(), 0.0))


def episode_scores(rewards: ArrayLike, values: ArrayLike, last_value: float, terminated: bool,
                   gamma: float = 0.99, lam: float = 0.95, log_probs: ArrayLike | None = None,
                   alpha: float = 0.0) -> dict[str, float]:
    """Everything a curriculum needs from one finished episode.

    ``log_probs`` and ``alpha`` select the soft TD error (see :func:`gae`).

    Returns:
        ``l1_value_loss`` (mean |GAE|), ``positive_value_loss`` (mean max(GAE, 0)),
        ``mean_value`` (mean V(s_t), t < T, for MaxMC), ``return`` (undiscounted sum of
        rewards, without entropy bonus) and ``length`` (T, as a float).
    """
    r, v = _episode_arrays(rewards, values)
    adv = gae(r, v, last_value, terminated, gamma, lam, log_probs, alpha)
    return {
        'l1_value_loss': l1_value_loss(adv),
        'positive_value_loss': positive_value_loss(adv),
        'mean_value': float(v.mean()),
        'return': float(r.sum()),
        'length': float(r.size),
    }


# -- level scores by name -------------------------------------------------------------------

@dataclass(frozen=True)
class ScoreContext:
    """Per-level running information a score may need besides the episode itself."""

    max_return: float = float('nan')
    """Best undiscounted return seen on this level so far, this episode included (MaxMC)."""
    protagonist_returns: tuple[float, ...] = ()
    """Returns of the protagonist on this level in the current round (PAIRED family)."""
    antagonist_returns: tuple[float, ...] = ()
    """Returns of the antagonist on this level in the current round (PAIRED family)."""


ScoreFunction = Callable[['EpisodeOutcome', ScoreContext], float]


def _l1(outcome: 'EpisodeOutcome', ctx: ScoreContext) -> float:
    return float(outcome.l1_value_loss)


def _pvl(outcome: 'EpisodeOutcome', ctx: ScoreContext) -> float:
    return float(outcome.positive_value_loss)


def _max_mc(outcome: 'EpisodeOutcome', ctx: ScoreContext) -> float:
    best = ctx.max_return
    if math.isnan(best):
        best = float(outcome.episode_return)
    return max_mc(max(best, float(outcome.episode_return)), float(outcome.mean_value))


def _paired(outcome: 'EpisodeOutcome', ctx: ScoreContext) -> float:
    return paired_regret(ctx.antagonist_returns, ctx.protagonist_returns)


def _flexible(outcome: 'EpisodeOutcome', ctx: ScoreContext) -> float:
    return flexible_regret(ctx.protagonist_returns, ctx.antagonist_returns)


SCORE_FUNCTIONS: dict[str, ScoreFunction] = {
    'l1_value_loss': _l1,
    'positive_value_loss': _pvl,
    'max_mc': _max_mc,
    'paired_regret': _paired,
    'flexible_regret': _flexible,
}
"""Level score by name: ``fn(outcome, context) -> float`` (nan where the outcome is unscored)."""

SINGLE_STUDENT_SCORES: tuple[str, ...] = ('l1_value_loss', 'positive_value_loss', 'max_mc')
"""Scores computable from one student's episodes (the ones PLR / PLR-perp / ACCEL accept)."""


def score_names() -> tuple[str, ...]:
    """Names of all registered level scores."""
    return tuple(sorted(SCORE_FUNCTIONS))


def score_function(name: str) -> ScoreFunction:
    """The level score ``name``; unknown names raise :class:`UnknownNameError` listing all."""
    try:
        return SCORE_FUNCTIONS[name]
    except KeyError:
        raise UnknownNameError('score function', name, tuple(SCORE_FUNCTIONS)) from None
