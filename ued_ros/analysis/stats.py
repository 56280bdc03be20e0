"""The statistics of every analysis section, in one place (numpy and scipy; no rclpy).

- :func:`iqm`: the interquartile mean (``scipy.stats.trim_mean(x, 0.25)``);
- :func:`bootstrap_ci`: percentile bootstrap of the pooled rollouts of a cell (cluster
  bootstrap over models with >= 2 models, else over rollouts);
- :func:`run_scores`, :func:`iqm_of_runs`, :func:`stratified_bootstrap_ci`: rliable's per-run
  scores, aggregate IQM and stratified bootstrap over seeds (Agarwal et al. 2021);
- :func:`cell_stats` / :class:`CellStats`: every statistic of one table cell;
- :func:`normalisers`: the per-env score normaliser of the tables;
- :func:`probability_of_improvement`, :func:`poi_ci`: P(X > Y) and its stratified CI;
- :func:`spread`: seed-to-seed spread (std, ddof 1); :func:`seeds_can_separate`;
- :func:`cvar`, :func:`cvar_count`: the mean of the worst ``ceil(10 %)`` levels.

Every section (:mod:`~ued_ros.analysis.tables`, :mod:`~ued_ros.analysis.study`,
:mod:`~ued_ros.analysis.robustness_section`, :mod:`~ued_ros.analysis.deploy_eval_section`)
imports them from here; this module imports no other analysis module.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ued_ros.core.errors import ConfigError


def iqm(x: 'np.ndarray | Sequence[float]', axis: 'int | None' = -1) -> 'float | np.ndarray':
    """Interquartile mean: mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``)."""
    from scipy.stats import trim_mean

    out = trim_mean(np.asarray(x, dtype=np.float64), 0.25, axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


_STATISTICS: dict[str, Callable[..., Any]] = {'mean': _mean, 'iqm': iqm}


def bootstrap_ci(per_model: Sequence['np.ndarray | Sequence[float]'], statistic: str = 'mean',
                 confidence: float = 0.95, n_resamples: int = 5000,
                 seed: int = 0) -> tuple[float, float, str]:
    """Percentile bootstrap CI of ``statistic`` ('mean' or 'iqm') of the pooled rollouts.

    ``per_model`` holds one array of rollout returns per model. With >= 2 models, models are
    resampled with replacement and their rollouts pooled (cluster bootstrap; models with more
    rollouts than the fewest are cut to that count so each model weighs the same); with one
    model its rollouts are resampled. Returns ``(low, high, over)`` with ``over`` 'models',
    'rollouts' or 'none' (too little data: NaN bounds).
    """
    if statistic not in _STATISTICS:
        raise ConfigError(f'statistic {statistic!r}; allowed: {", ".join(_STATISTICS)}')
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f'confidence {confidence!r}; allowed: a number in (0, 1)')
    stat = _STATISTICS[statistic]
    arrays = [np.asarray(a, dtype=np.float64).ravel() for a in per_model]
    arrays = [a for a in arrays if a.size]
    rng = np.random.default_rng(seed)
    kwargs = dict(n_resamples=int(n_resamples), confidence_level=confidence, method='percentile',
                  vectorized=True, rng=rng)
    if len(arrays) >= 2:
        k = min(a.size for a in arrays)
        matrix = np.stack([a[:k] for a in arrays])

        def pooled(idx: np.ndarray, axis: int = -1) -> np.ndarray:
            """Statistic of the rollouts of the resampled models ``idx`` (..., n_models)."""
            rows = matrix[np.asarray(idx).astype(np.int64)]
            return stat(rows.reshape(*rows.shape[:-2], -1), axis=-1)

        data, over, fn = (np.arange(len(arrays)),), 'models', pooled
    elif arrays and arrays[0].size >= 2:
        data, over, fn = (arrays[0],), 'rollouts', stat
    else:
        return math.nan, math.nan, 'none'
    return (*_percentile_bootstrap(data, fn, kwargs), over)


def _percentile_bootstrap(data: tuple[np.ndarray, ...], fn: Callable[..., Any],
                          kwargs: Mapping[str, Any]) -> tuple[float, float]:
    """``scipy.stats.bootstrap(data, fn, **kwargs)``'s interval: the one bootstrap call of the
    reports (each array of ``data`` is resampled on its own: ``paired`` stays False)."""
    from scipy.stats import bootstrap

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        res = bootstrap(data, fn, **kwargs)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def run_scores(per_model: Sequence['np.ndarray | Sequence[float]']) -> np.ndarray:
    """rliable's per-run score of a cell: the mean of each model's (seed's) rollouts."""
    arrays = [np.asarray(a, dtype=np.float64).ravel() for a in per_model]
    return np.array([a.mean() for a in arrays if a.size], dtype=np.float64)


def iqm_of_runs(*strata: np.ndarray, axis: int = -1) -> 'float | np.ndarray':
    """rliable's aggregate IQM: the IQM of every run score of every task pooled (the runs x
    tasks matrix flattened), one array of run scores per task; vectorised over leading axes."""
    return iqm(np.concatenate([np.asarray(s, np.float64) for s in strata], axis=axis), axis=axis)


def stratified_bootstrap_ci(strata: Sequence['np.ndarray | Sequence[float]'],
                            statistic: Callable[..., Any], confidence: float = 0.95,
                            n_resamples: int = 5000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile CI of ``statistic(*strata)`` by rliable's stratified bootstrap.

    ``strata`` holds one array of run scores per stratum: rliable's runs of one algorithm on
    one task (one stratum per task; for a statistic of two algorithms, such as the probability
    of improvement, X's tasks and then Y's). Each stratum's runs are resampled with
    replacement on their own, independently of every other stratum (rliable's
    ``StratifiedBootstrap`` / ``StratifiedIndependentBootstrap``, ``task_bootstrap=False``):
    with one task this is the plain bootstrap over seeds. ``statistic(*resampled, axis=-1)``
    must be vectorised over leading axes. Computed with ``scipy.stats.bootstrap`` (method
    'percentile', each stratum one of its independent samples). Returns NaN bounds when a
    stratum has fewer than 2 runs: with one seed there is no seed-to-seed variation to
    resample.
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f'confidence {confidence!r}; allowed: a number in (0, 1)')
    data = tuple(np.asarray(s, dtype=np.float64).ravel() for s in strata)
    if not data or min(a.size for a in data) < 2:
        return math.nan, math.nan
    if all(np.all(a == a[0]) for a in data):         # nothing varies: the point, exactly
        value = float(statistic(*data, axis=-1))
        return value, value
    return _percentile_bootstrap(data, statistic, dict(
        n_resamples=int(n_resamples), confidence_level=confidence, method='percentile',
        vectorized=True, rng=np.random.default_rng(seed)))


@dataclass(frozen=True)
class CellStats:
    """Statistics of one table cell (raw returns or normalised scores)."""

    n_models: int
    """Models (seeds) with rollouts in this cell."""
    n_rollouts: int
    """Rollouts pooled over the models."""
    mean: float
    """Mean of the pooled rollouts (the paper's number)."""
    mean_lo: float
    """Lower bound of the 95 % bootstrap CI of the mean."""
    mean_hi: float
    """Upper bound of the 95 % bootstrap CI of the mean."""
    iqm: float
    """Interquartile mean of the pooled rollouts."""
    iqm_lo: float
    """Lower bound of the 95 % bootstrap CI of the IQM."""
    iqm_hi: float
    """Upper bound of the 95 % bootstrap CI of the IQM."""
    ci_over: str
    """What the bootstrap resampled: 'models', 'rollouts' or 'none'."""
    run_scores: tuple[float, ...] = ()
    """Score of each model (seed): the mean of its rollouts (rliable's per-run score)."""
    run_iqm: float = math.nan
    """IQM of :attr:`run_scores` (rliable's interquartile mean over runs, one task)."""
    run_iqm_lo: float = math.nan
    """Lower bound of the 95 % stratified bootstrap CI of :attr:`run_iqm` (over seeds; NaN
    with one seed)."""
    run_iqm_hi: float = math.nan
    """Upper bound of that CI."""

    def scaled(self, factor: float) -> 'CellStats':
        """Every value multiplied by ``factor`` (the counts and ci_over are kept)."""
        names = ('mean', 'mean_lo', 'mean_hi', 'iqm', 'iqm_lo', 'iqm_hi', 'run_iqm',
                 'run_iqm_lo', 'run_iqm_hi')
        return dataclasses.replace(self, **{n: getattr(self, n) * factor for n in names},
                                   run_scores=tuple(v * factor for v in self.run_scores))


def cell_stats(per_model: Sequence['np.ndarray | Sequence[float]'], confidence: float = 0.95,
               n_resamples: int = 5000, seed: int = 0) -> 'CellStats | None':
    """Mean, IQM and their bootstrap CIs of one cell; None when there are no rollouts.

    Pooled rollouts (the paper's mean; cluster bootstrap, :func:`bootstrap_ci`) and, as
    rliable, the run scores (one per model), their IQM and its stratified bootstrap CI over
    seeds (:func:`stratified_bootstrap_ci`).
    """
    arrays = [np.asarray(a, dtype=np.float64).ravel() for a in per_model]
    arrays = [a for a in arrays if a.size]
    if not arrays:
        return None
    pooled = np.concatenate(arrays)
    m_lo, m_hi, over = bootstrap_ci(arrays, 'mean', confidence, n_resamples, seed)
    i_lo, i_hi, _ = bootstrap_ci(arrays, 'iqm', confidence, n_resamples, seed)
    runs = run_scores(arrays)
    r_lo, r_hi = stratified_bootstrap_ci([runs], iqm_of_runs, confidence, n_resamples, seed)
    return CellStats(n_models=len(arrays), n_rollouts=int(pooled.size),
                     mean=float(pooled.mean()), mean_lo=m_lo, mean_hi=m_hi,
                     iqm=float(iqm(pooled)), iqm_lo=i_lo, iqm_hi=i_hi, ci_over=over,
                     run_scores=tuple(float(v) for v in runs), run_iqm=float(iqm(runs)),
                     run_iqm_lo=r_lo, run_iqm_hi=r_hi)


def normalisers(default_means: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Per env, the highest mean default-level score over algorithms (``{env: {algo: mean}}``).

    An env whose best mean is not a positive finite number gets NaN: dividing by it would not
    make the best algorithm score 1.0.
    """
    out: dict[str, float] = {}
    for env, by_algo in default_means.items():
        values = [float(v) for v in by_algo.values() if v is not None and math.isfinite(v)]
        best = max(values) if values else math.nan
        out[env] = best if math.isfinite(best) and best > 0 else math.nan
    return out


def poi_statistic(*strata: np.ndarray, axis: int = -1) -> 'float | np.ndarray':
    """P(X > Y) averaged over tasks; ``strata`` are X's tasks, then Y's, in the same order.

    Each stratum holds one task's run scores (``axis``); leading axes are batch axes (the
    bootstrap's resamples). Per task: (#{x_i > y_j} + #{x_i = y_j} / 2) / (n_X n_Y).
    """
    if len(strata) % 2 or not strata:
        raise ValueError(f'{len(strata)} strata; allowed: X\'s tasks then Y\'s (an even '
                         'number, at least 2)')
    k = len(strata) // 2
    per_task = []
    for x, y in zip(strata[:k], strata[k:]):
        x = np.moveaxis(np.asarray(x, np.float64), axis, -1)[..., :, None]
        y = np.moveaxis(np.asarray(y, np.float64), axis, -1)[..., None, :]
        per_task.append(np.mean(x > y, axis=(-2, -1)) + 0.5 * np.mean(x == y, axis=(-2, -1)))
    out = np.mean(per_task, axis=0)
    return float(out) if np.ndim(out) == 0 else out


def probability_of_improvement(x_tasks: Sequence[Sequence[float]],
                               y_tasks: Sequence[Sequence[float]]) -> float:
    """rliable's P(X > Y): one array of run scores per task for X and for Y (same tasks)."""
    if len(x_tasks) != len(y_tasks):
        raise ValueError(f'{len(x_tasks)} tasks of X, {len(y_tasks)} of Y; allowed: the same')
    return poi_statistic(*x_tasks, *y_tasks)


def poi_ci(x_tasks: Sequence[Sequence[float]], y_tasks: Sequence[Sequence[float]],
           confidence: float = 0.95, n_resamples: int = 5000,
           seed: int = 0) -> tuple[float, float, float]:
    """P(X > Y) and its stratified bootstrap CI (X's and Y's runs resampled independently)."""
    p = probability_of_improvement(x_tasks, y_tasks)
    lo, hi = stratified_bootstrap_ci([*x_tasks, *y_tasks], poi_statistic, confidence,
                                     n_resamples, seed)
    return p, lo, hi


def spread(x: 'np.ndarray | Sequence[float]', axis: int = -1) -> 'float | np.ndarray':
    """Seed-to-seed spread of a cell: the sample standard deviation (ddof 1) of its run scores."""
    out = np.std(np.asarray(x, np.float64), axis=axis, ddof=1)
    return float(out) if np.ndim(out) == 0 else out


def _spread_gap(x: np.ndarray, y: np.ndarray, axis: int = -1) -> 'float | np.ndarray':
    """spread(y) - spread(x): > 0 when X is the narrower."""
    return spread(y, axis) - spread(x, axis)


def _spread_alone(x: np.ndarray, axis: int = -1) -> 'float | np.ndarray':
    return spread(x, axis)


def seeds_can_separate(n_x: int, n_y: int, confidence: float = 0.95) -> bool:
    """Whether n_x and n_y seeds can show a difference at ``confidence`` at all: a complete
    separation of the two sets of seeds has the exact (Mann-Whitney) probability
    1 / C(n_x + n_y, n_x) under no difference, which must be below (1 - confidence) / 2."""
    if n_x < 1 or n_y < 1:
        return False
    return 1.0 / math.comb(n_x + n_y, n_x) < (1.0 - confidence) / 2.0


CVAR_FRACTION = 0.10
"""CVaR level: the mean of the worst ceil(10 % of levels) level means."""


def cvar_count(n_levels: int, fraction: float = CVAR_FRACTION) -> int:
    """How many of ``n_levels`` the CVaR averages: ``ceil(fraction x n)``, at least 1.

    (49 levels at 10 %: 5; 10 levels: 1; 30 levels: 3, not the 4 that ``ceil`` of the float
    ``0.1 * 30 = 3.0000000000000004`` would give.)
    """
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f'CVaR fraction {fraction!r}; allowed: a number in (0, 1]')
    return max(1, math.ceil(round(fraction * int(n_levels), 9)))


def cvar(values: 'Sequence[float] | np.ndarray', fraction: float = CVAR_FRACTION) -> float:
    """CVaR (lower tail): the mean of the worst ``ceil(fraction x n)`` of ``values``."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if not v.size:
        return math.nan
    return float(v[:cvar_count(v.size, fraction)].mean())
