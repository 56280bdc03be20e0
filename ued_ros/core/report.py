"""Reports over run directories: normalised score tables (Tables 4-6), curves (Figures 1-2).

Pure Python (numpy, scipy, matplotlib with the Agg canvas): no rclpy.

Score tables (paper, section 5.2). One table per level: the unmodified env ('default') and
transfer levels 1-3 of Table 3; rows are algorithms, columns environments (plus, for Swimmer,
a column for the density variant of each transfer level). A cell pools every rollout of every
model (seed) of that algorithm: the paper's value is the mean of 50 rollouts, 10 from each of 5
models. Normalisation: per environment, every cell (all levels, all statistics) is divided by
the highest mean default-level score over the algorithms, so the best algorithm on the
unmodified env scores 1.0. Beyond the paper, every cell also has:

- the interquartile mean (IQM, ``scipy.stats.trim_mean(x, 0.25)``: the mean of the middle 50 %
  of the pooled rollouts, robust to a few failed episodes), and
- 95 % percentile bootstrap confidence intervals of the mean and of the IQM, computed with
  ``scipy.stats.bootstrap``. With two or more models the bootstrap resamples *models* (with
  their rollouts: a cluster bootstrap, so the interval reflects seed-to-seed variation as in
  rliable); with one model it resamples that model's rollouts (``ci_over`` says which). The
  normaliser is treated as a constant.
- rliable's statistics (Agarwal et al. 2021): the run scores (a model's score = the mean of its
  rollouts), their IQM and its 95 % percentile CI from the stratified bootstrap over seeds
  (:func:`stratified_bootstrap_ci`, which the probability of improvement and the claims of
  :mod:`ued_ros.core.study` share). The markdown IQM table shows these with >= 2 seeds.
- The paper's own number (:mod:`ued_ros.core.paper`, Tables 4-6) beside ours, where it has one.

Figure 1: periodic deterministic evaluation on the unmodified env (``logs/<role>/eval.csv``),
mean and 95 % bootstrap CI over seeds per algorithm, one panel per environment. Seeds are
aligned by linear interpolation on the union of their evaluation steps (inside each seed's own
range).

Figure 2: the parameters of the levels the protagonist trained on (``learn = 1`` rows of
``logs/teacher_levels.csv``, placed at env steps through ``logs/<role>/episodes.csv``), averaged
in bins of one evaluation interval, averaged over seeds and smoothed with a Savitzky-Golay filter
(window 29, order 3, as the paper). A series shorter than 29 bins is smoothed with the largest odd
window <= its length that is > the order, or not at all; the figure says which.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
import shutil
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ued_ros.core import provenance as prov
from ued_ros.core.errors import ConfigError
from ued_ros.core.levels import TRANSFER_LEVELS

__all__ = [
    'ALGO_LABELS',
    'ENV_LABELS',
    'PAPER_ALGOS',
    'PAPER_ENVS',
    'TABLE_LEVELS',
    'CellStats',
    'Column',
    'RunRecord',
    'ScoreTables',
    'aggregate_curves',
    'bin_series',
    'bootstrap_ci',
    'build_report',
    'cell_stats',
    'collect_transfer',
    'find_runs',
    'iqm',
    'iqm_of_runs',
    'json_safe',
    'load_run',
    'normalisers',
    'provenance_lines',
    'read_eval_curve',
    'read_level_trace',
    'run_scores',
    'savgol_window',
    'score_tables',
    'smooth',
    'space_rows',
    'stratified_bootstrap_ci',
    'tables_markdown',
    'training_space',
]

PAPER_ALGOS: tuple[str, ...] = ('dr', 'plr', 'plr_robust', 'accel', 'paired', 'repaired',
                                'clutr')
"""Row order of the paper's tables."""
ALGO_LABELS: dict[str, str] = {'dr': 'DR', 'plr': 'PLR', 'plr_robust': 'PLR⊥', 'accel': 'ACCEL',
                               'paired': 'PAIRED', 'repaired': 'REPAIRED', 'clutr': 'CLUTR'}
PAPER_ENVS: tuple[str, ...] = ('HalfCheetah-v5', 'Ant-v5', 'Swimmer-v5', 'Hopper-v5',
                               'Walker2d-v5', 'Humanoid-v5')
"""Column order of the paper's tables."""
ENV_LABELS: dict[str, str] = {'HalfCheetah-v5': 'Cheet', 'Ant-v5': 'Ant', 'Swimmer-v5': 'Swim',
                              'Hopper-v5': 'Hop', 'Walker2d-v5': 'Walk', 'Humanoid-v5': 'Hum'}
TABLE_LEVELS: tuple[str, ...] = ('default', 'level1', 'level2', 'level3')
"""The tables: the unmodified env and the transfer levels of Table 3 (Tables 4, 5, 6)."""
PAPER_TABLE = {'level1': 4, 'level2': 5, 'level3': 6}
SAVGOL_WINDOW = 29
SAVGOL_ORDER = 3
PROTAGONIST = 'protagonist'
_COLORS = ('#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2',
           '#7f7f7f', '#bcbd22', '#17becf')
_SPACE_COLORS = ('#393b79', '#8c6d31', '#637939', '#843c39', '#7b4173', '#3182bd',
                 '#e6550d', '#31a354', '#756bb1', '#636363')


def algo_label(algo: str) -> str:
    """Display name of an algorithm (paper spelling); a row trained on another level space
    keeps its suffix (``dr@sim2real`` -> ``DR @sim2real``, see :func:`space_rows`)."""
    base, at, space = algo.partition('@')
    return ALGO_LABELS.get(base, base) + (f' @{space}' if at else '')


def env_label(env: str) -> str:
    """Short column name of an environment (paper abbreviation)."""
    return ENV_LABELS.get(env, env.removesuffix('-v5'))


def _order(names: Iterable[str], canonical: Sequence[str]) -> tuple[str, ...]:
    """``names`` in ``canonical`` order; ``algo@space`` rows right after their algorithm."""
    rank = {n: i for i, n in enumerate(canonical)}

    def key(n: str) -> tuple[int, str, str]:
        base, _, space = n.partition('@')
        return (rank.get(base, len(rank)), base if base not in rank else '', space)

    return tuple(sorted(set(names), key=key))


def _color(algo: str) -> str:
    order = list(PAPER_ALGOS)
    base, at, _ = algo.partition('@')
    i = order.index(base) if base in order else len(order) + (sum(map(ord, base)) % 3)
    # Another level space (``algo@space``): a second palette, one colour per algorithm.
    return (_SPACE_COLORS if at else _COLORS)[i % len(_SPACE_COLORS if at else _COLORS)]


# ------------------------------------------------------------------------------- statistics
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


# ------------------------------------------------------------------------------- runs
@dataclass(frozen=True)
class RunRecord:
    """One run directory as written by ``ued-ros train``."""

    path: pathlib.Path
    env: str
    algo: str
    seed: int
    steps: int
    scale: str
    num_envs: int
    roles: tuple[str, ...]
    info: dict[str, Any] = field(repr=False)
    """run.json as read."""
    status: 'dict[str, Any] | None' = field(repr=False)
    """status.json as read (None while running or after a kill)."""

    @property
    def name(self) -> str:
        """``<env>_<algo>_s<seed>``."""
        return f'{self.env}_{self.algo}_s{self.seed}'

    @property
    def has_checkpoint(self) -> bool:
        """Whether the protagonist's policy checkpoint exists."""
        return (self.path / 'checkpoints' / f'policy_{self.roles[0]}.pt').is_file()

    @property
    def finished(self) -> bool:
        """status.json says exit code 0 and the checkpoint exists."""
        return bool(self.status) and self.status.get('exit_code') == 0 and self.has_checkpoint

    @property
    def state(self) -> str:
        """'finished', 'failed (exit N)' or 'incomplete'."""
        if self.finished:
            return 'finished'
        if self.status:
            return f'failed (exit {self.status.get("exit_code")})'
        return 'incomplete'

    def policy_param(self, name: str, default: Any = None) -> Any:
        """A policy-node parameter from the run's params.yaml (``default`` if absent)."""
        return _node_param(self.path, 'policy', name, default)

    @property
    def provenance(self) -> 'dict[str, Any] | None':
        """What started the run (run.json ``provenance``); None for runs written before it."""
        p = self.info.get('provenance')
        return p if isinstance(p, dict) else None

    @property
    def commits(self) -> tuple[str, ...]:
        """Commits of the start and of every resume (``<sha>+dirty``, ``'unknown'``), unique."""
        resumes = self.info.get('resume_provenance')
        every = [self.provenance] + (list(resumes) if isinstance(resumes, list) else [])
        return tuple(dict.fromkeys(prov.commit_of(p if isinstance(p, dict) else None)
                                   for p in every))


def provenance_lines(runs: Sequence[RunRecord]) -> tuple[list[str], list[str]]:
    """One line per run (commit, packages, CPU) and the warnings about mixed provenance.

    A warning is given when the runs (which share every table and figure of a report) come
    from more than one commit (a resume from another commit counts), when a commit is unknown
    and when a checkout was dirty.
    """
    lines = []
    for r in runs:
        text = prov.summary(r.provenance)
        if len(r.commits) > 1:
            text += f'; resumed across commits {", ".join(c[:12] for c in r.commits)}'
        lines.append(f'{r.name}: {text}')
    warnings_: list[str] = []
    by_commit: dict[str, list[str]] = {}
    for r in runs:
        for c in r.commits:
            by_commit.setdefault(c.removesuffix('+dirty'), []).append(r.name)
    if len(by_commit) > 1:
        parts = '; '.join(f'{c[:12]}: {", ".join(sorted(set(names)))}'
                          for c, names in sorted(by_commit.items()))
        warnings_.append(f'the runs of these tables come from {len(by_commit)} different '
                         f'commits ({parts}); their scores may not be comparable')
    dirty = sorted({r.name for r in runs if any(c.endswith('+dirty') for c in r.commits)})
    if dirty:
        warnings_.append(f'{len(dirty)} run(s) started from a checkout with uncommitted '
                         f'changes (dirty), so their commit does not pin their code: '
                         f'{", ".join(dirty)}')
    return lines, warnings_


def _node_param(run: pathlib.Path, node: str, name: str, default: Any = None) -> Any:
    path = run / 'params.yaml'
    if not path.is_file():
        return default
    from ued_ros.core.params_files import load_params_file

    for key, values in load_params_file(path).items():
        if key.rstrip('/').endswith(node) and name in values:
            return values[name]
    return default


def _read_json(path: pathlib.Path) -> 'dict[str, Any] | None':
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def load_run(path: 'str | pathlib.Path') -> RunRecord:
    """Read a run directory's run.json and status.json; a malformed run.json raises."""
    p = pathlib.Path(path).resolve()
    info = _read_json(p / 'run.json')
    if info is None:
        raise ConfigError(f'{str(p)!r} is not a run directory (no readable run.json); '
                          "allowed: a directory written by 'ued-ros train'")
    try:
        return RunRecord(path=p, env=str(info['env']), algo=str(info['algo']),
                         seed=int(info['seed']), steps=int(info['steps']),
                         scale=str(info.get('scale', '')), num_envs=int(info.get('num_envs', 1)),
                         roles=tuple(info.get('roles') or (PROTAGONIST,)), info=info,
                         status=_read_json(p / 'status.json'))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f'{str(p / "run.json")!r} lacks or mangles {exc}; allowed: the '
                          "run.json 'ued-ros train' writes (env, algo, seed, steps, ...)") \
            from None


def find_runs(paths: Iterable['str | pathlib.Path']) -> list[pathlib.Path]:
    """Run directories among ``paths``; a directory that is not a run is searched below."""
    out: list[pathlib.Path] = []
    for raw in paths:
        p = pathlib.Path(raw).resolve()
        if not p.is_dir():
            raise ConfigError(f'{str(p)!r} is not a directory; allowed: run directories or '
                              'directories containing them')
        if (p / 'run.json').is_file():
            found = [p]
        else:
            found = sorted(q.parent for q in p.rglob('run.json'))
        if not found:
            raise ConfigError(f'no run directory (with run.json) in {str(p)!r}')
        out += [q for q in found if q not in out]
    return out


def _read_csv(path: pathlib.Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def _float(text: 'str | None') -> float:
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


def read_eval_curve(run: 'str | pathlib.Path',
                    role: str = PROTAGONIST) -> tuple[np.ndarray, np.ndarray]:
    """(steps, mean_return) of ``logs/<role>/eval.csv``; a repeated step keeps its last row."""
    rows = _read_csv(pathlib.Path(run) / 'logs' / role / 'eval.csv')
    by_step: dict[int, float] = {}
    for r in rows:
        step, value = _float(r.get('step')), _float(r.get('mean_return'))
        if math.isfinite(step) and math.isfinite(value):
            by_step[int(step)] = value
    steps = np.array(sorted(by_step), dtype=np.float64)
    return steps, np.array([by_step[int(s)] for s in steps], dtype=np.float64)


def read_level_trace(run: 'str | pathlib.Path', params: Sequence[str],
                     role: str = PROTAGONIST) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Env step and parameters of every training level (learn = 1) of ``role``.

    Values come from ``logs/teacher_levels.csv`` (its ``ran`` rows) and steps from
    ``logs/<role>/episodes.csv`` (joined on the episode key: slot, generation, episode index;
    proposals not yet played are dropped). Without
    teacher_levels.csv the ``level.<param>`` columns of episodes.csv are used.
    """
    run = pathlib.Path(run)
    episodes = _read_csv(run / 'logs' / role / 'episodes.csv')
    # Episode key: slot, generation (restart generation; '' in logs of older runs), index.
    key = lambda r: (r.get('slot'), r.get('generation', ''), r.get('episode_index'))  # noqa
    step_of = {key(r): _float(r.get('step')) for r in episodes}
    proposals = _read_csv(run / 'logs' / 'teacher_levels.csv')
    if proposals and 'role' in proposals[0]:
        mine = [r for r in proposals if r.get('role') == role]
        proposals = mine or proposals
    if proposals and 'status' in proposals[0]:  # the level each episode ran (core.level_log)
        proposals = [r for r in proposals if r.get('status') == 'ran']
    rows: list[tuple[float, dict[str, str]]] = []
    for r in proposals:
        step = step_of.get(key(r), math.nan)
        if math.isfinite(step) and str(r.get('learn', '1')).strip() in ('1', 'True', 'true'):
            rows.append((step, {p: r.get(p, '') for p in params}))
    if not rows:
        for r in episodes:
            if str(r.get('learn', '1')).strip() in ('1', 'True', 'true'):
                rows.append((_float(r.get('step')),
                             {p: r.get(f'level.{p}', '') for p in params}))
    rows.sort(key=lambda t: t[0])
    steps = np.array([s for s, _ in rows], dtype=np.float64)
    return steps, {p: np.array([_float(v[p]) for _, v in rows]) for p in params}


# ------------------------------------------------------------------------------- curves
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


# ------------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Column:
    """One table column: an environment, or Swimmer's density variant of a transfer level."""

    env: str
    variant: str = ''
    """'' (the paper's level) or 'density' (Swimmer: the fluid change applied to density)."""

    @property
    def label(self) -> str:
        """Column header."""
        return env_label(self.env) + (f' ({self.variant})' if self.variant else '')


def _split_level(name: str) -> 'tuple[str, str] | None':
    base, _, variant = name.partition('_')
    if base not in TABLE_LEVELS:
        return None
    return base, variant


TransferSamples = dict[tuple[str, str, str], list[np.ndarray]]
"""(level name as in transfer.json, env, algo) -> one array of rollout returns per model."""


def collect_transfer(transfers: Iterable[Mapping[str, Any]]) -> TransferSamples:
    """Group the rollouts of transfer.json contents (with 'env' and 'algo') by cell."""
    out: TransferSamples = {}
    for t in transfers:
        for level, res in t.get('levels', {}).items():
            returns = np.asarray(res.get('returns', []), dtype=np.float64)
            if returns.size:
                out.setdefault((level, str(t['env']), str(t['algo'])), []).append(returns)
    return out


@dataclass
class ScoreTables:
    """The score tables of one report: raw and normalised statistics per cell."""

    algos: tuple[str, ...]
    envs: tuple[str, ...]
    columns: dict[str, tuple[Column, ...]]
    """Columns of each table ('default', 'level1', ...)."""
    raw: dict[tuple[str, Column, str], 'CellStats | None']
    """(table, column, algo) -> statistics of the raw returns (None: no runs)."""
    normalised: dict[tuple[str, Column, str], 'CellStats | None']
    """Same cells divided by the env's normaliser (None: no runs or no normaliser)."""
    normalisers: dict[str, float]
    """env -> highest mean default-level return over the algorithms."""

    def cell(self, table: str, env: str, algo: str, variant: str = '',
             normalised: bool = True) -> 'CellStats | None':
        """Statistics of one cell."""
        cells = self.normalised if normalised else self.raw
        return cells[(table, Column(env, variant), algo)]


def score_tables(samples: TransferSamples, algos: 'Sequence[str] | None' = None,
                 envs: 'Sequence[str] | None' = None, confidence: float = 0.95,
                 n_resamples: int = 5000, seed: int = 0) -> ScoreTables:
    """Build every table. ``algos`` / ``envs`` default to those in ``samples`` (paper order).

    Every algorithm x env cell exists (None where there is no data); Swimmer density columns
    are added to a transfer table when any algorithm has that variant.
    """
    algos = tuple(algos) if algos else _order({a for _, _, a in samples}, PAPER_ALGOS)
    envs = tuple(envs) if envs else _order({e for _, e, _ in samples}, PAPER_ENVS)
    variants: dict[str, set[tuple[str, str]]] = {t: set() for t in TABLE_LEVELS}
    for level, env, _ in samples:
        split = _split_level(level)
        if split and split[1] and env in envs:
            variants[split[0]].add((env, split[1]))
    columns: dict[str, tuple[Column, ...]] = {}
    for table in TABLE_LEVELS:
        cols: list[Column] = []
        for env in envs:
            cols.append(Column(env))
            cols += [Column(env, v) for e, v in sorted(variants[table]) if e == env]
        columns[table] = tuple(cols)
    raw: dict[tuple[str, Column, str], CellStats | None] = {}
    for table, cols in columns.items():
        for col in cols:
            level = table + (f'_{col.variant}' if col.variant else '')
            for algo in algos:
                raw[(table, col, algo)] = cell_stats(samples.get((level, col.env, algo), []),
                                                     confidence, n_resamples, seed)
    norms = normalisers({env: {a: raw[('default', Column(env), a)].mean for a in algos
                               if raw[('default', Column(env), a)] is not None}
                         for env in envs})
    normalised = {key: (s.scaled(1.0 / norms[key[1].env])
                        if s is not None and math.isfinite(norms[key[1].env]) else None)
                  for key, s in raw.items()}
    return ScoreTables(algos, envs, columns, raw, normalised, norms)


def _table_title(table: str) -> str:
    if table == 'default':
        return 'Unmodified environment'
    k = int(table[-1])
    first, gear = TRANSFER_LEVELS[k]
    return (f'Level {k} (paper Table {PAPER_TABLE[table]}): gravity / viscosity '
            f'{first * 100:+.0f} %, motor gear ratio {gear * 100:+.0f} %')


def _fmt(v: float, digits: int = 2) -> str:
    return f'{v:.{digits}f}' if v is not None and math.isfinite(v) else 'n/a'


def _markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '|'.join(['---'] * len(header)) + '|']
    lines += ['| ' + ' | '.join(r) + ' |' for r in rows]
    return lines


def _paper_columns(table: str, cols: Sequence[Column]) -> set[Column]:
    """The columns of ``table`` that the paper has numbers for (``core.paper``)."""
    from ued_ros.core.paper import PAPER_SCORES

    return {c for c in cols if not c.variant and any(
        (table, c.env, a) in PAPER_SCORES for a in PAPER_ALGOS)}


def tables_markdown(t: ScoreTables, paper: bool = False) -> str:
    """Markdown of every table: the paper's normalised means (best per column in bold; with
    ``paper``, the paper's own number in a 'paper <env>' column beside each env it has), then
    the IQM over seeds with its 95 % stratified bootstrap CI (rliable), and the normalisers."""
    from ued_ros.core.paper import paper_score, paper_table_ref

    lines: list[str] = []
    for table in TABLE_LEVELS:
        cols = t.columns[table]
        beside = _paper_columns(table, cols) if paper else set()
        lines += [f'### {_table_title(table)}', '',
                  'Normalised mean score (1.0 = best mean on the unmodified env; bold = best '
                  'in the column; n/a = no normaliser; — = no runs)'
                  + (f'; "paper" columns: the paper\'s {paper_table_ref(table)}, its 5 seeds x '
                     f'5.76M steps' if beside else '; the paper has no table of this level'
                     if paper and table == 'default' else '') + '.', '']
        rows = []
        best = {}
        for col in cols:
            vals = [t.normalised[(table, col, a)].mean for a in t.algos
                    if t.normalised[(table, col, a)] is not None]
            best[col] = max(vals) if vals else None
        for algo in t.algos:
            row = [algo_label(algo)]
            for col in cols:
                s = t.normalised[(table, col, algo)]
                if s is None:
                    row.append('—' if t.raw[(table, col, algo)] is None else 'n/a')
                    continue
                text = _fmt(s.mean)
                row.append(f'**{text}**' if best[col] is not None and s.mean == best[col]
                           else text)
            rows.append(row)
            for i in sorted((cols.index(c) for c in beside), reverse=True):
                value = paper_score(table, cols[i].env, algo)
                row.insert(i + 2, _fmt(value) if value is not None else '')
        header = [c.label for c in cols]
        for i in sorted((cols.index(c) for c in beside), reverse=True):
            header.insert(i + 1, f'paper {cols[i].label}')
        lines += _markdown_table([''] + header, rows) + ['']
        sizes = [(c.n_models, c.n_rollouts) for c in (t.raw[(table, col, a)] for col in cols
                                                       for a in t.algos) if c is not None]
        common = max(set(sizes), key=sizes.count) if sizes else (0, 0)
        lines += ['IQM over seeds of the normalised scores (rliable: a seed\'s score is the '
                  'mean of its rollouts; IQM of the seed scores) [95 % stratified bootstrap CI '
                  'over seeds]; † a single seed: IQM of its rollouts [CI over its rollouts]. '
                  f'Cells pool {common[0]} seed(s), {common[1]} rollouts unless marked '
                  '(seeds/rollouts).', '']
        rows = []
        for algo in t.algos:
            row = [algo_label(algo)]
            for col in cols:
                s = t.normalised[(table, col, algo)]
                if s is None:
                    row.append('—')
                    continue
                if s.n_models >= 2:
                    text = f'{_fmt(s.run_iqm)} [{_fmt(s.run_iqm_lo)}, {_fmt(s.run_iqm_hi)}]'
                else:
                    text = f'{_fmt(s.iqm)} [{_fmt(s.iqm_lo)}, {_fmt(s.iqm_hi)}]'
                    text += '†' if s.ci_over == 'rollouts' else ''
                if (s.n_models, s.n_rollouts) != common:
                    text += f' ({s.n_models}/{s.n_rollouts})'
                row.append(text)
            rows.append(row)
        lines += _markdown_table([''] + [c.label for c in cols], rows) + ['']
    lines += ['### Normalisers (highest mean return on the unmodified env)', '']
    lines += _markdown_table(['env', 'return'],
                             [[e, _fmt(t.normalisers[e], 1)] for e in t.envs]) + ['']
    return '\n'.join(lines)


_CSV_FIELDS = ('table', 'level', 'env', 'column', 'algo', 'n_models', 'n_rollouts', 'ci_over',
               'normaliser', 'mean', 'mean_lo', 'mean_hi', 'iqm', 'iqm_lo', 'iqm_hi',
               'raw_mean', 'raw_mean_lo', 'raw_mean_hi', 'raw_iqm', 'raw_iqm_lo', 'raw_iqm_hi',
               'run_iqm', 'run_iqm_lo', 'run_iqm_hi', 'run_scores', 'paper', 'paper_ref')


def _write_tables_csv(t: ScoreTables, out: pathlib.Path) -> list[pathlib.Path]:
    from ued_ros.core.paper import paper_score, paper_table_ref

    stats = ('mean', 'mean_lo', 'mean_hi', 'iqm', 'iqm_lo', 'iqm_hi')
    long_path = out / 'scores.csv'
    with open(long_path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=_CSV_FIELDS)
        w.writeheader()
        for table in TABLE_LEVELS:
            for col in t.columns[table]:
                for algo in t.algos:
                    raw, norm = t.raw[(table, col, algo)], t.normalised[(table, col, algo)]
                    row: dict[str, Any] = {
                        'table': table, 'env': col.env, 'column': col.label, 'algo': algo,
                        'level': table + (f'_{col.variant}' if col.variant else ''),
                        'normaliser': t.normalisers[col.env],
                        'n_models': raw.n_models if raw else 0,
                        'n_rollouts': raw.n_rollouts if raw else 0,
                        'ci_over': raw.ci_over if raw else 'none'}
                    for s in stats:
                        row[s] = getattr(norm, s) if norm else ''
                        row[f'raw_{s}'] = getattr(raw, s) if raw else ''
                    for s in ('run_iqm', 'run_iqm_lo', 'run_iqm_hi'):
                        row[s] = getattr(norm, s) if norm else ''
                    row['run_scores'] = ' '.join(f'{v:.6g}' for v in norm.run_scores) \
                        if norm else ''
                    value = None if col.variant else paper_score(table, col.env, algo)
                    row['paper'] = value if value is not None else ''
                    row['paper_ref'] = paper_table_ref(table) if value is not None else ''
                    w.writerow(row)
    paths = [long_path]
    for table in TABLE_LEVELS:
        path = out / f'table_{table}.csv'
        with open(path, 'w', newline='') as f:
            w = csv.writer(f)
            w.writerow(['algo'] + [c.label for c in t.columns[table]])
            for algo in t.algos:
                w.writerow([algo_label(algo)] + [
                    '' if t.normalised[(table, c, algo)] is None
                    else f'{t.normalised[(table, c, algo)].mean:.4f}'
                    for c in t.columns[table]])
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------- figures
def _new_figure(nrows: int, ncols: int, w: float = 5.2, h: float = 3.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w * ncols, h * nrows + 1.0), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _steps_axis(ax) -> None:
    from matplotlib.ticker import EngFormatter

    ax.xaxis.set_major_formatter(EngFormatter(sep=''))
    ax.set_xlabel('env steps (protagonist, all slots)')
    ax.grid(True, alpha=0.3)


def _finish(fig, title: str, entries: Mapping[str, Any], foot: Sequence[str],
            path: pathlib.Path) -> None:
    """Suptitle, one shared legend under the panels, a footnote; save as PNG."""
    import textwrap

    width, height = fig.get_size_inches()
    foot = [part for line in foot for part in textwrap.wrap(line, int(width * 19))]
    ncol = max(1, min(len(entries), int(width // 2.2)))
    rows = math.ceil(len(entries) / ncol) if entries else 0
    bottom = (0.12 + rows * 0.24 + len(foot) * 0.15 + 0.1) / height
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    if entries:
        fig.legend(list(entries.values()), list(entries), loc='lower center', ncol=ncol,
                   fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, (len(foot) * 0.15 + 0.08) / height))
    if foot:
        fig.text(0.01, 0.01, '\n'.join(foot), fontsize=7, va='bottom')
    fig.savefig(path)


def _seed_text(counts: Iterable[int]) -> str:
    counts = sorted(set(counts))
    if not counts:
        return '0 seeds'
    n = f'{counts[0]}' if len(counts) == 1 else f'{counts[0]}-{counts[-1]}'
    return f'{n} seed{"" if counts == [1] else "s"}'


def plot_learning_curves(curves: Mapping[str, Mapping[str, dict[str, np.ndarray]]],
                         seeds: Mapping[tuple[str, str], int], path: pathlib.Path) -> None:
    """Figure 1: one panel per env, mean and 95 % CI over seeds per algorithm."""
    from matplotlib.lines import Line2D

    envs = list(curves)
    ncols = min(3, max(1, len(envs)))
    nrows = max(1, math.ceil(len(envs) / ncols))
    fig, axes = _new_figure(nrows, ncols)
    used: dict[str, list[int]] = {}
    for i, env in enumerate(envs):
        ax = axes[i // ncols][i % ncols]
        for algo, c in curves[env].items():
            if not c['step'].size:
                continue
            used.setdefault(algo, []).append(seeds.get((env, algo), 0))
            ax.plot(c['step'], c['mean'], color=_color(algo), lw=1.8,
                    marker='o' if c['step'].size < 15 else None, ms=3)
            if np.isfinite(c['lo']).any():
                ax.fill_between(c['step'], c['lo'], c['hi'], color=_color(algo), alpha=0.18,
                                lw=0)
        ax.set_title(env)
        ax.set_ylabel('episode return (unmodified env)')
        _steps_axis(ax)
        if not ax.lines:
            ax.text(0.5, 0.5, 'no evaluation data', ha='center', va='center',
                    transform=ax.transAxes)
    for j in range(len(envs), nrows * ncols):
        axes[j // ncols][j % ncols].set_visible(False)
    entries = {f'{algo_label(a)} ({_seed_text(n)})': Line2D([], [], color=_color(a), lw=2)
               for a, n in used.items()}
    foot = ['Periodic deterministic evaluation of the protagonist on the unmodified env '
            '(logs/<role>/eval.csv). Line: mean over seeds; band: 95 % bootstrap CI over '
            'seeds (none with one seed).']
    _finish(fig, 'Learning curves (Figure 1)', entries, foot, path)


def plot_level_trends(env: str, trends: Mapping[str, Mapping[str, dict[str, Any]]],
                      specs: Mapping[str, Any], path: pathlib.Path, width: float) -> None:
    """Figure 2 for one env: a panel per parameter, a smoothed mean line per algorithm."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    params = list(trends)
    ncols = min(3, max(1, len(params)))        # one panel per varied parameter, 3 a row
    nrows = max(1, math.ceil(len(params) / ncols))
    fig, axes = _new_figure(nrows, ncols, w=5.6, h=4.0)
    for k in range(len(params), nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    used: dict[str, list[int]] = {}
    windows: dict[tuple[int, 'int | None'], set[str]] = {}
    for i, name in enumerate(params):
        ax = axes[i // ncols][i % ncols]
        spec = specs.get(name)
        if spec is not None:
            ax.axhspan(spec.train_low, spec.train_high, color='0.88', alpha=0.5, lw=0)
            ax.axhline(spec.default, color='k', ls=':', lw=1)
            ax.set_ylabel(f'{name} [{spec.unit}]')
        else:
            ax.set_ylabel(name)
        for algo, tr in trends[name].items():
            if not tr['x'].size:
                continue
            used.setdefault(algo, []).append(tr['seeds'])
            ax.plot(tr['x'], tr['raw'], color=_color(algo), lw=0.7, alpha=0.35)
            ax.plot(tr['x'], tr['smooth'], color=_color(algo), lw=1.9)
            if tr['window'] != SAVGOL_WINDOW:
                windows.setdefault((int(tr['x'].size), tr['window']), set()).add(
                    algo_label(algo))
        ax.set_title(f'{env}: {name}')
        _steps_axis(ax)
        if not any(tr['x'].size for tr in trends[name].values()):
            ax.text(0.5, 0.5, 'no training levels logged', ha='center', va='center',
                    transform=ax.transAxes)
    entries: dict[str, Any] = {f'{algo_label(a)} ({_seed_text(n)})':
                               Line2D([], [], color=_color(a), lw=2) for a, n in used.items()}
    entries['default value'] = Line2D([], [], color='k', ls=':', lw=1)
    entries['training range'] = Patch(color='0.88', alpha=0.5)
    foot = [f'Parameters of the protagonist\'s training levels (learn = 1), mean per '
            f'{width:g}-step bin and over seeds (thin); bold: Savitzky-Golay filter, window '
            f'{SAVGOL_WINDOW}, order {SAVGOL_ORDER}.']
    for (n, w), algos in sorted(windows.items(), key=lambda kv: -kv[0][0]):
        what = f'window shrunk to {w}' if w else f'too short for order {SAVGOL_ORDER}: bold = thin'
        foot.append(f'{n} bins ({", ".join(sorted(algos))}): {what}.')
    _finish(fig, f'Level parameters throughout training (Figure 2): {env}', entries, foot,
            path)


# ------------------------------------------------------------------------------- the report
@dataclass
class Report:
    """What :func:`build_report` wrote and computed."""

    out_dir: pathlib.Path
    files: list[pathlib.Path]
    tables: ScoreTables
    runs: list[RunRecord]
    """Runs that entered the tables and figures."""
    skipped: list[tuple[RunRecord, str]]
    """Runs left out, with the reason."""
    provenance: list[str] = field(default_factory=list)
    """One line per run of :attr:`runs`: commit, package versions, CPU."""
    warnings: list[str] = field(default_factory=list)
    """Provenance warnings (runs from different commits, dirty checkouts)."""


def _varied_params(run: RunRecord, space: Any) -> list[str]:
    from ued_ros.core.levels import resolve_varied

    varied = _node_param(run.path, 'teacher', 'varied', None)
    names = [v for v in (varied or []) if v]
    # Presets ('sim2real', 'paper') as the teacher expanded them.
    return list(resolve_varied(names, space.params, space.varied)) or list(space.varied)


def training_space(run: RunRecord) -> str:
    """The level space a run's curriculum varied, as a row suffix: '' for the env's default
    (the paper's gravity and gear), else the :data:`~ued_ros.core.levels.VARY_PRESETS` name
    whose parameters it varied (``sim2real``), else the parameters joined by '+'."""
    from ued_ros.core.levels import VARY_PRESETS, level_space, resolve_varied

    try:
        space = level_space(run.env)
    except Exception:  # noqa: BLE001 - an env without a schema has only the default space
        return ''
    names = tuple(_varied_params(run, space))
    if set(names) == set(space.varied):
        return ''
    for preset in VARY_PRESETS:
        if set(names) == set(resolve_varied([preset], space.params, space.varied)):
            return preset
    return '+'.join(names)


def space_rows(runs: Sequence[RunRecord]) -> list[RunRecord]:
    """Runs with ``algo`` renamed ``algo@<space>`` where their curriculum varied another level
    space than the env's default (:func:`training_space`), so a report of DR on the paper's
    space and DR on the ``sim2real`` preset shows two rows instead of pooling them."""
    out = []
    for r in runs:
        space = training_space(r)
        out.append(dataclasses.replace(r, algo=f'{r.algo}@{space}') if space else r)
    return out


def _level_trends(runs: Sequence[RunRecord], role: str
                  ) -> dict[str, tuple[dict[str, dict[str, dict[str, Any]]], dict[str, Any],
                                 float]]:
    from ued_ros.core.levels import level_space

    out = {}
    for env in _order({r.env for r in runs}, PAPER_ENVS):
        env_runs = [r for r in runs if r.env == env]
        try:
            space = level_space(env)
            specs = {p.name: p for p in space.params}
        except Exception:  # noqa: BLE001 - a figure without units beats no figure
            space, specs = None, {}
        params = []
        for r in env_runs:
            for p in (_varied_params(r, space) if space else ['gravity', 'gear_scale']):
                if p not in params:
                    params.append(p)
        widths = [float(r.policy_param('eval_interval', 0) or 0) for r in env_runs]
        widths = [w for w in widths if w > 0]
        width = min(widths) if widths else max(max(r.steps for r in env_runs) / 50.0, 1.0)
        traces = {r.path: read_level_trace(r.path, params, role) for r in env_runs}
        by_param: dict[str, dict[str, dict[str, Any]]] = {p: {} for p in params}
        for algo in _order({r.algo for r in env_runs}, PAPER_ALGOS):
            algo_runs = [r for r in env_runs if r.algo == algo]
            for p in params:
                binned = [bin_series(traces[r.path][0], traces[r.path][1][p], width)
                          for r in algo_runs]
                binned = [b for b in binned if b[0].size]
                if not binned:
                    continue
                nb = max(b[0].size for b in binned)
                mat = np.full((len(binned), nb), np.nan)
                for i, (_, m) in enumerate(binned):
                    mat[i, :m.size] = m
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore')
                    mean = np.nanmean(mat, axis=0)
                x = (np.arange(nb) + 0.5) * width
                ok = np.isfinite(mean)
                y_s, w = smooth(mean[ok])
                by_param[p][algo] = {'x': x[ok], 'raw': mean[ok], 'smooth': y_s, 'window': w,
                                     'seeds': len(binned)}
        out[env] = (by_param, specs, width)
    return out


def _final_eval(run: RunRecord, role: str) -> float:
    _, values = read_eval_curve(run.path, role)
    return float(values[-1]) if values.size else math.nan


def _copy_configs(runs: Sequence[RunRecord], out: pathlib.Path) -> list[dict[str, Any]]:
    cfg = out / 'configs'
    cfg.mkdir(parents=True, exist_ok=True)
    entries = []
    for r in runs:
        copied = {}
        for name in ('run.json', 'params.yaml', 'status.json', 'command.txt'):
            src = r.path / name
            if src.is_file():
                dst = cfg / f'{r.name}.{name}'
                shutil.copyfile(src, dst)
                copied[name] = str(dst.relative_to(out))
        entries.append({'name': r.name, 'path': str(r.path), 'env': r.env, 'algo': r.algo,
                        'seed': r.seed, 'steps': r.steps, 'scale': r.scale,
                        'num_envs': r.num_envs, 'roles': list(r.roles), 'state': r.state,
                        'seconds': (r.status or {}).get('seconds'),
                        'provenance': r.provenance, 'commits': list(r.commits),
                        'resume_provenance': r.info.get('resume_provenance', []),
                        'copies': copied})
    return entries


def build_report(runs: Sequence[RunRecord], out_dir: 'str | pathlib.Path',
                 algos: 'Sequence[str] | None' = None, envs: 'Sequence[str] | None' = None,
                 role: str = PROTAGONIST, confidence: float = 0.95, n_resamples: int = 5000,
                 seed: int = 0, include_unfinished: bool = False,
                 extra: 'Mapping[str, Any] | None' = None,
                 title: str = 'ued_ros report') -> Report:
    """Write the report directory: report.md, CSVs, PNG figures, configs/ and manifest.json.

    Only finished runs enter tables and figures unless ``include_unfinished``; transfer
    results are read from each run's transfer.json (runs without one are left out of the
    tables). ``algos`` / ``envs`` fix the rows / columns (so missing runs show as '—').
    ``extra`` is stored in manifest.json (e.g. the sweep's configuration).
    """
    from ued_ros.core.transfer import load_transfer

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = space_rows(runs)
    used: list[RunRecord] = []
    skipped: list[tuple[RunRecord, str]] = []
    transfers: list[dict[str, Any]] = []
    transfer_of: dict[pathlib.Path, dict[str, Any]] = {}
    for r in sorted(runs, key=lambda r: (r.env, r.algo, r.seed, str(r.path))):
        if algos and r.algo not in algos or envs and r.env not in envs:
            skipped.append((r, 'not a requested algorithm / env'))
            continue
        if not r.finished and not include_unfinished:
            skipped.append((r, r.state))
            continue
        used.append(r)
        try:
            t = load_transfer(r.path, role)
        except ValueError as exc:
            skipped.append((r, f'left out of the score tables: {exc}'))
            continue
        if t is None:
            skipped.append((r, 'left out of the score tables: no transfer.json'))
            continue
        transfers.append({**t, 'env': r.env, 'algo': r.algo})
        transfer_of[r.path] = transfers[-1]
    files: list[pathlib.Path] = []

    tables = score_tables(collect_transfer(transfers),
                          algos or _order({r.algo for r in used}, PAPER_ALGOS),
                          envs or _order({r.env for r in used}, PAPER_ENVS),
                          confidence, n_resamples, seed)
    files += _write_tables_csv(tables, out)

    # Figure 1
    curves: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    seeds: dict[tuple[str, str], int] = {}
    curve_rows = []
    for env in tables.envs:
        curves[env] = {}
        for algo in tables.algos:
            rs = [r for r in used if r.env == env and r.algo == algo]
            cs = [c for c in (read_eval_curve(r.path, role) for r in rs) if c[0].size]
            seeds[(env, algo)] = len(cs)
            agg = aggregate_curves(cs, confidence, min(n_resamples, 2000), seed)
            curves[env][algo] = agg
            for k in range(agg['step'].size):
                curve_rows.append({'env': env, 'algo': algo, 'step': int(agg['step'][k]),
                                   'n_seeds': int(agg['n'][k]), 'mean': agg['mean'][k],
                                   'ci_lo': agg['lo'][k], 'ci_hi': agg['hi'][k]})
    fig1 = out / 'learning_curves.png'
    plot_learning_curves(curves, seeds, fig1)
    files.append(fig1)
    files.append(_write_rows(out / 'learning_curves.csv', curve_rows,
                             ('env', 'algo', 'step', 'n_seeds', 'mean', 'ci_lo', 'ci_hi')))

    # Figure 2
    trend_rows = []
    trend_figs = []
    for env, (by_param, specs, width) in _level_trends(used, role).items():
        path = out / f'level_trends_{env}.png'
        plot_level_trends(env, by_param, specs, path, width)
        trend_figs.append(path)
        for p, by_algo in by_param.items():
            for algo, tr in by_algo.items():
                for k in range(tr['x'].size):
                    trend_rows.append({'env': env, 'param': p, 'algo': algo,
                                       'step': float(tr['x'][k]), 'seeds': tr['seeds'],
                                       'mean': tr['raw'][k], 'smoothed': tr['smooth'][k],
                                       'window': tr['window'] or 0})
    files += trend_figs
    files.append(_write_rows(out / 'level_trends.csv', trend_rows,
                             ('env', 'param', 'algo', 'step', 'seeds', 'mean', 'smoothed',
                              'window')))

    # runs table, configs, manifest
    run_rows = []
    for r in list(used) + [s for s, _ in skipped if s not in used]:
        t_default = transfer_of.get(r.path, {}).get('levels', {}).get('default', {}).get(
            'mean', '')
        run_rows.append({'name': r.name, 'env': r.env, 'algo': r.algo, 'seed': r.seed,
                         'steps': r.steps, 'scale': r.scale, 'state': r.state,
                         'seconds': (r.status or {}).get('seconds', ''),
                         'final_eval_return': _final_eval(r, role),
                         'transfer_default_mean': t_default, 'path': str(r.path)})
    files.append(_write_rows(out / 'runs.csv', run_rows, tuple(run_rows[0]) if run_rows
                             else ('name',)))
    prov_lines, prov_warnings = provenance_lines(used)
    from ued_ros.core import study

    study_part = study.build(tables, used, transfer_of, out, role, confidence, n_resamples, seed)
    files += study_part.files
    manifest = {'created': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'role': role,
                'confidence': confidence, 'n_resamples': n_resamples,
                'report_provenance': prov.collect(), 'warnings': prov_warnings,
                'study': study_part.manifest,
                'runs': _copy_configs(list(used) + [s for s, _ in skipped if s not in used], out),
                'skipped': [{'name': r.name, 'path': str(r.path), 'reason': why}
                            for r, why in skipped], **dict(extra or {})}
    (out / 'manifest.json').write_text(json.dumps(json_safe(manifest), indent=2))
    files.append(out / 'manifest.json')

    md = _report_markdown(title, tables, used, skipped, run_rows, fig1, trend_figs, out,
                          extra)
    from ued_ros.core.deploy_eval import gap_section, report_section

    deploy_md, deploy_rows = report_section([(r.env, r.algo, r.path) for r in used], role)
    if deploy_rows:
        md += '\n'.join(['', *deploy_md])
        files.append(_write_rows(out / 'deploy_eval.csv', deploy_rows, tuple(deploy_rows[0])))
    gap_md, gap_rows = gap_section([(r.env, r.algo, r.path) for r in used], role)
    if gap_rows:
        md += '\n'.join(['', *gap_md])
        files.append(_write_rows(out / 'deploy_gap.csv', gap_rows, (
            'env', 'algo', 'trigger', 'seeds', 'cell', 'return', 'return_lo', 'return_hi',
            'ratio', 'ratio_lo', 'ratio_hi')))
    from ued_ros.core import robustness

    rob_md, rob_rows, rob_files = robustness.report_section(
        [(r.env, r.algo, r.path) for r in used], out, role, tables.normalisers, confidence,
        n_resamples, seed)
    if rob_rows:
        md += '\n'.join(['', *rob_md])
        files += [*rob_files, _write_rows(out / 'robustness.csv', rob_rows, tuple(rob_rows[0]))]
    md += '\n'.join(['', *study_part.markdown])
    md += '\n'.join(['', '## Provenance', ''] + [f'- **warning:** {w}' for w in prov_warnings]
                     + [f'- `{line}`' for line in prov_lines] + [''])
    (out / 'report.md').write_text(md)
    files.insert(0, out / 'report.md')
    return Report(out, files, tables, used, skipped, prov_lines, prov_warnings)


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None, paths as str, numpy scalars as Python (JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, pathlib.Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _write_rows(path: pathlib.Path, rows: Sequence[Mapping[str, Any]],
                fields: Sequence[str]) -> pathlib.Path:
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(fields), extrasaction='ignore')
        w.writeheader()
        w.writerows(rows)
    return path


def _report_markdown(title: str, tables: ScoreTables, used: Sequence[RunRecord],
                     skipped: Sequence[tuple[RunRecord, str]], run_rows: Sequence[dict],
                     fig1: pathlib.Path, trend_figs: Sequence[pathlib.Path],
                     out: pathlib.Path, extra: 'Mapping[str, Any] | None') -> str:
    scales = sorted({r.scale for r in used})
    steps = sorted({r.steps for r in used})
    lines = [f'# {title}', '',
             f'{len(used)} runs ({", ".join(tables.algos) or "none"} on '
             f'{", ".join(tables.envs) or "none"}); scale {", ".join(scales) or "-"}; '
             f'steps {", ".join(map(str, steps)) or "-"}. Created '
             f'{time.strftime("%Y-%m-%d %H:%M")}.', '']
    if extra and extra.get('sweep'):
        sw = extra['sweep']
        sc = sw.get('scale') if isinstance(sw.get('scale'), dict) else {'name': sw.get('scale')}
        lines += [f'Sweep scale `{sc.get("name")}` (training preset `{sc.get("preset", "?")}`, '
                  f'{sc.get("steps", "?")} steps, seeds {list(sc.get("seeds", []))}, '
                  f'{sc.get("num_envs", "?")} env slot(s), composed {sc.get("composed", "?")}, '
                  f'overrides {list(sc.get("overrides", []))}): {sw.get("runs")} runs; this '
                  f'invocation trained {sw.get("trained", "?")} ({sw.get("jobs")} in parallel, '
                  f'wall time {sw.get("wall_s", 0):.0f} s) and kept {sw.get("skipped", 0)} '
                  'finished before (their times: runs table). '
                  'Full configuration: `manifest.json` (key `sweep`) and `../sweep.json`.', '']
    lines += ['## Method', '',
              '- Transfer scores: deterministic rollouts of each final protagonist checkpoint '
              '(`transfer.json`, 10 per model unless stated), pooled over seeds; Table 3 levels; '
              'Swimmer density columns apply the fluid change to density instead of viscosity.',
              '- Normalisation (paper): per environment every cell is divided by the highest '
              'mean score on the unmodified environment.',
              '- Beyond the paper, rliable\'s method (Agarwal et al. 2021): a seed\'s score in '
              'a cell is the mean of its normalised rollouts; the IQM (25 % trimmed mean) is '
              'taken over the seed scores (over seeds x levels for several levels), with a 95 % '
              'percentile CI from the *stratified* bootstrap (seeds resampled within each '
              'level, independently per algorithm); probability of improvement and the '
              'claims below use the same bootstrap. Computed with `scipy.stats.bootstrap` '
              '(`ued_ros.core.report.stratified_bootstrap_ci`), not the `rliable` package: '
              'rliable 1.2.0 pulls arch, statsmodels, pandas, seaborn, formulaic, patsy and '
              'absl-py (~170 MB the project does not otherwise need) and, as pip resolves it '
              'today (pandas 3), fails on import (arch 7.2 vs pandas 3); with pandas < 3 it '
              'gives the same IQM, probability of improvement and CIs as this code (checked '
              'once, outside the tests). The mean\'s CI resamples seeds with their '
              'rollouts (cluster bootstrap). With one seed the IQM and its CI are over that '
              'seed\'s rollouts (†) and say nothing about seed variation.', '',
              '## Score tables', '', tables_markdown(tables, paper=True), '',
              '## Learning curves (Figure 1)', '', f'![learning curves]({fig1.name})', '',
              '## Level parameter trends (Figure 2)', '']
    lines += [f'![{p.stem}]({p.name})' for p in trend_figs] + ['']
    lines += ['## Runs', '', 'Exact configuration of every run: `configs/<run>.run.json` and '
              '`configs/<run>.params.yaml` (copies), `manifest.json` (paths).', '']
    rows = [[r['name'], r['state'], f'{r["steps"]}',
             _fmt(float(r['seconds']), 0) if r['seconds'] != '' else '',
             _fmt(r['final_eval_return'], 1),
             _fmt(float(r['transfer_default_mean']), 1) if r['transfer_default_mean'] != ''
             else '—'] for r in run_rows]
    lines += _markdown_table(['run', 'state', 'steps', 'seconds', 'final eval return',
                              'transfer default mean'], rows) + ['']
    if skipped:
        lines += ['Left out of tables / figures:', '']
        lines += [f'- `{r.name}`: {why}' for r, why in skipped] + ['']
    return '\n'.join(lines)
