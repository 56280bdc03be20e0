"""Learning curves over seeds: interpolation onto shared steps, bootstrap band, binning and the
Savitzky-Golay smoothing of Figure 2 (window 29, order 3, as the paper)."""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ued_ros.core.errors import ConfigError


SAVGOL_WINDOW = 29
SAVGOL_ORDER = 3


def aggregate_curves(curves: Sequence[tuple[np.ndarray, np.ndarray]], confidence: float = 0.95,
                     n_resamples: int = 2000, seed: int = 0) -> dict[str, np.ndarray]:
    """Mean and bootstrap CI over seeds of curves ``[(steps, values), ...]``.

    Every curve is linearly interpolated onto the union of all steps, inside its own step range
    (NaN outside). Returns arrays 'step', 'n', 'mean', 'lo', 'hi' (CI NaN where n < 2).
    """
    from scipy.stats import bootstrap

    curves = [(np.asarray(s, np.float64), np.asarray(v, np.float64)) for s, v in curves
              if np.size(s)]
    if not curves:
        empty = np.zeros(0)
        return {'step': empty, 'n': empty, 'mean': empty, 'lo': empty, 'hi': empty}
    grid = np.unique(np.concatenate([s for s, _ in curves]))
    y = np.full((len(curves), grid.size), np.nan)
    for i, (s, v) in enumerate(curves):
        inside = (grid >= s[0]) & (grid <= s[-1])
        y[i, inside] = np.interp(grid[inside], s, v)
    avail = ~np.isnan(y)
    n = avail.sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        mean = np.nanmean(y, axis=0)
    lo = np.full(grid.size, np.nan)
    hi = np.full(grid.size, np.nan)
    patterns, inverse = np.unique(avail.T, axis=0, return_inverse=True)
    for k, mask in enumerate(patterns):
        cols = np.flatnonzero(inverse.ravel() == k)
        if mask.sum() < 2:
            continue
        sub = y[mask][:, cols]
        if np.all(sub == sub[:1]):
            lo[cols], hi[cols] = sub[0], sub[0]
            continue
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            res = bootstrap((sub,), np.mean, axis=0, vectorized=True, method='percentile',
                            confidence_level=confidence, n_resamples=n_resamples,
                            rng=np.random.default_rng(seed))
        lo[cols], hi[cols] = res.confidence_interval.low, res.confidence_interval.high
    return {'step': grid, 'n': n.astype(np.float64), 'mean': mean, 'lo': lo, 'hi': hi}


def savgol_window(n: int, window: int = SAVGOL_WINDOW, order: int = SAVGOL_ORDER) -> 'int | None':
    """Savitzky-Golay window for a series of ``n`` points.

    ``window`` itself when ``n >= window``; otherwise the largest odd number <= ``n`` that is
    greater than ``order``; None when there is none (the series is then left unsmoothed).
    """
    if window < 1 or window % 2 == 0 or window <= order:
        raise ConfigError(f'Savitzky-Golay window {window!r} with order {order!r}; allowed: '
                          'an odd window greater than the order')
    if n >= window:
        return window
    w = n if n % 2 == 1 else n - 1
    return w if w > order else None


def smooth(y: 'np.ndarray | Sequence[float]', window: int = SAVGOL_WINDOW,
           order: int = SAVGOL_ORDER) -> tuple[np.ndarray, 'int | None']:
    """``savgol_filter(y, w, order)`` with ``w = savgol_window(len(y))``; returns (y', w).

    ``w`` None means the series was too short and is returned unchanged (a copy).
    """
    from scipy.signal import savgol_filter

    y = np.asarray(y, dtype=np.float64)
    w = savgol_window(y.size, window, order)
    if w is None:
        return y.copy(), None
    return savgol_filter(y, w, order), w


def bin_series(steps: np.ndarray, values: np.ndarray, width: float) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """Mean of ``values`` in step bins ``[k w, (k+1) w)``; returns (bin centres, means).

    Empty bins are NaN; non-finite values are ignored.
    """
    if not width > 0:
        raise ConfigError(f'bin width {width!r}; allowed: a number > 0')
    steps, values = np.asarray(steps, np.float64), np.asarray(values, np.float64)
    ok = np.isfinite(steps) & np.isfinite(values)
    steps, values = steps[ok], values[ok]
    if not steps.size:
        return np.zeros(0), np.zeros(0)
    idx = (steps // width).astype(np.int64)
    nbins = int(idx.max()) + 1
    sums = np.bincount(idx, weights=values, minlength=nbins)
    counts = np.bincount(idx, minlength=nbins)
    with np.errstate(invalid='ignore', divide='ignore'):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return (np.arange(nbins) + 0.5) * width, means
