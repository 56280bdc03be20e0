"""The report says rliable gives the same IQM, probability of improvement and CIs as
``ued_ros.analysis.stats``; this test is that check, run wherever the ``rliable`` package imports.

rliable is not a dependency (its install pulls arch, statsmodels, pandas, seaborn, ... and, as pip
resolves it today with pandas 3, fails on import in arch): without it the test is skipped with
that reason, also in CI (``test/ci_required.py`` requires only the ROS and MuJoCo modules). To run
it: ``pip install rliable 'pandas<3'`` into the venv, then
``.venv/bin/python -m pytest test/unit/test_rliable_agreement.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from ued_ros.analysis import stats as ST

try:
    from rliable import library as rly
    from rliable import metrics as rlm
except Exception as exc:  # noqa: BLE001 - ImportError, or arch failing inside rliable's import
    pytest.skip(f'rliable does not import here ({type(exc).__name__}: {exc}); it is not a '
                'dependency of ued_ros', allow_module_level=True)


def _scores(seed: int, runs: int = 5, tasks: int = 3, shift: float = 0.0) -> np.ndarray:
    """A (runs x tasks) score matrix, as rliable takes it."""
    rng = np.random.default_rng(seed)
    return rng.normal(0.6 + shift, 0.2, size=(runs, tasks))


def test_iqm_and_probability_of_improvement_are_rliables():
    x, y = _scores(0, shift=0.1), _scores(1, runs=4)
    columns = lambda m: [m[:, t] for t in range(m.shape[1])]  # noqa: E731 - one task per stratum
    assert ST.iqm_of_runs(*columns(x)) == pytest.approx(float(rlm.aggregate_iqm(x)), abs=1e-12)
    assert ST.probability_of_improvement(columns(x), columns(y)) == pytest.approx(
        float(rlm.probability_of_improvement(x, y)), abs=1e-12)


def test_stratified_bootstrap_cis_are_rliables_to_monte_carlo_error():
    x, y = _scores(2, shift=0.1), _scores(3)
    columns = lambda m: [m[:, t] for t in range(m.shape[1])]  # noqa: E731
    reps = 20000
    _, iqm_ci = rly.get_interval_estimates({'x': x}, lambda s: np.array([rlm.aggregate_iqm(s)]),
                                           reps=reps)
    lo, hi = ST.stratified_bootstrap_ci(columns(x), ST.iqm_of_runs, n_resamples=reps, seed=0)
    assert (lo, hi) == pytest.approx((float(iqm_ci['x'][0][0]), float(iqm_ci['x'][1][0])),
                                     abs=0.02)
    _, poi_ci = rly.get_interval_estimates({'x,y': (x, y)}, rlm.probability_of_improvement,
                                           reps=reps)
    _, plo, phi = ST.poi_ci(columns(x), columns(y), n_resamples=reps, seed=0)
    assert (plo, phi) == pytest.approx((float(np.ravel(poi_ci['x,y'])[0]),
                                        float(np.ravel(poi_ci['x,y'])[1])), abs=0.03)
