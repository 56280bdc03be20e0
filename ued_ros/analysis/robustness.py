"""Robustness over the level box: a final policy on a grid over the *allowed* range.

Beyond the paper (which measured the unmodified env and three transfer levels): minimax-regret
curricula claim to improve the worst case over the level space, so every final checkpoint is
also rolled out on a grid that spans each parameter's allowed range (0.5x-1.5x of the default;
:mod:`ued_ros.core.levels`), not only the training box (+-30 %).

Grid (:func:`plan_grid`). Up to two level parameters of the one schema
(:func:`ued_ros.core.levels.level_space`), by default the env's paper parameters
(``space.varied``: gravity and gear_scale; Swimmer viscosity and gear_scale). Each axis has
``points`` evenly spaced values from ``allowed_low`` to ``allowed_high``, both ends included
(default 7: 7 x 7 = 49 levels). An integer parameter (:data:`~ued_ros.core.levels.INTEGER_PARAMS`,
``action_delay``) takes the distinct whole values nearest to those points (``action_delay``
with 7 points: 0, 1, 2, 3, 4). A point within 1e-9 of the default is the default, so with an
odd number of points the unmodified env is a grid level. Every other parameter keeps its
default.

Rollouts. Each grid level gets ``episodes`` deterministic rollouts (default 3) through
:func:`ued_ros.analysis.transfer.evaluate_policy`, the transfer evaluation's own loop: episode
``j`` of *every* level is seeded ``seed + j`` (``seed`` default
:data:`ued_ros.analysis.transfer.DEFAULT_SEED` = 10,000), for every model, so cells are paired
across levels, seeds and algorithms. The time limit is the run's own evaluation limit. When
the default level is not on the grid (even ``points``) it is rolled out too, as
``default``, for the relative numbers below.

Summary of one model (:func:`summarize`), over the grid levels' mean returns:

- ``mean``: the mean over levels of the level's mean return;
- ``worst``: the level with the lowest mean return (its grid parameters and mean);
- ``cvar``: CVaR at 10 % = the mean of the worst ``ceil(0.10 x levels)`` level means
  (:func:`cvar`; 49 levels: the worst 5, 4 levels: the worst 1);
- ``relative_*``: the same divided by the default level's mean (None unless that is > 0).

The result is ``<run>/robustness.json`` (``robustness_<role>.json`` for another role), format
:data:`ROBUSTNESS_FORMAT`, written atomically. It is current (:func:`robustness_is_current`)
when it has the same grid, episodes, seed and time limit and was computed from the
checkpoint now in the run; a current file is not recomputed.

Report (:func:`report_section`): per env one figure ``robustness_<env>.png`` with a heat-map
per algorithm (mean over seeds of each level's mean return; divided by the score tables'
normaliser when there is one, else raw; one colour scale for all algorithms of the env) and a
table per algorithm: mean over levels, worst level and CVaR@10 %, each the mean over seeds of
the per-seed statistic with a 95 % bootstrap CI over seeds
(:func:`ued_ros.analysis.stats.cell_stats`). Where SFL is among the runs, SFL's claim
(:func:`sfl_claim`: its per-seed CVaR@10 % and worst level above every regret-based
curriculum's, by the claims table's rule) follows the env's table, with ``sfl_claim.csv``.

Pure Python: no rclpy.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import re
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.analysis.stats import CVAR_FRACTION, cvar, cvar_count
from ued_ros.core.errors import CheckpointError, ConfigError, LevelError
from ued_ros.core.levels import Level, LevelSpace, level_space

__all__ = [
    'CVAR_FRACTION',
    'DEFAULT_EPISODES',
    'DEFAULT_POINTS',
    'ROBUSTNESS_FORMAT',
    'Grid',
    'RobustnessJob',
    'axis_points',
    'cvar',
    'cvar_count',
    'evaluate_grid',
    'format_summary',
    'load_robustness',
    'plan_grid',
    'plan_job',
    'report_section',
    'robustness_is_current',
    'robustness_path',
    'run_job',
    'summarize',
    'write_robustness',
]

ROBUSTNESS_FORMAT = 'ued_ros.robustness/1'
"""Value of ``robustness.json['format']``."""
DEFAULT_POINTS = 7
"""Grid points per axis (7 x 7 = 49 levels)."""
DEFAULT_EPISODES = 3
"""Rollouts per grid level and model."""
MAX_AXES = 2
"""Parameters a grid may span (a heat-map has two axes)."""
PROTAGONIST = 'protagonist'


# ------------------------------------------------------------------------------- the grid
def axis_points(spec: Any, points: int = DEFAULT_POINTS) -> tuple[float, ...]:
    """``points`` evenly spaced values over ``spec``'s allowed range, both ends included.

    An integer parameter takes the distinct whole values nearest to those points (so at most
    ``allowed_high - allowed_low + 1`` of them); a value within 1e-9 of the default is the
    default exactly.
    """
    points = _check_points(points)
    values = np.linspace(spec.allowed_low, spec.allowed_high, points)
    if spec.integer:
        return tuple(float(v) for v in sorted({float(round(v)) for v in values}))
    tol = 1e-9 * max(1.0, abs(spec.default))
    return tuple(float(spec.default) if abs(v - spec.default) <= tol else float(v)
                 for v in values)


def _check_points(points: Any) -> int:
    from ued_ros.core.validation import is_int

    if not is_int(points) or int(points) < 2:
        raise ConfigError(f'--points {points!r}; allowed: an integer >= 2 (grid points per '
                          'axis, both ends of the allowed range included)')
    return int(points)


def _check_episodes(episodes: Any) -> int:
    from ued_ros.core.validation import is_int

    if not is_int(episodes) or int(episodes) < 1:
        raise ConfigError(f'--episodes {episodes!r}; allowed: an integer >= 1 (rollouts per '
                          'grid level)')
    return int(episodes)


def _level_name(params: Sequence[str], values: Sequence[float]) -> str:
    return ','.join(f'{p}={v:.6g}' for p, v in zip(params, values))


@dataclass(frozen=True)
class Grid:
    """The levels of a robustness evaluation: the product of one axis per parameter."""

    env_id: str
    """Environment of the level space."""
    params: tuple[str, ...]
    """The parameters the grid spans (1 or 2), first = the heat-map's x axis."""
    axes: tuple[tuple[float, ...], ...]
    """The values of each parameter, ascending."""

    @property
    def shape(self) -> tuple[int, ...]:
        """Points per axis."""
        return tuple(len(a) for a in self.axes)

    @property
    def size(self) -> int:
        """Number of grid levels."""
        return int(np.prod(self.shape))

    def cells(self) -> list[tuple[tuple[int, ...], str, dict[str, float]]]:
        """``(index, name, {param: value})`` of every level, the first axis outermost."""
        out = []
        for index in np.ndindex(*self.shape):
            values = [self.axes[k][i] for k, i in enumerate(index)]
            out.append((tuple(int(i) for i in index), _level_name(self.params, values),
                        dict(zip(self.params, values))))
        return out

    def levels(self, space: 'LevelSpace | None' = None) -> dict[str, Level]:
        """``{name: level}`` of every grid level (other parameters at their default)."""
        space = space or level_space(self.env_id)
        return {name: space.make(values) for _, name, values in self.cells()}

    def as_dict(self, space: 'LevelSpace | None' = None) -> dict[str, Any]:
        """JSON-ready description (axes, units, allowed and training ranges, defaults)."""
        space = space or level_space(self.env_id)
        specs = [space.spec(p) for p in self.params]
        return {'params': list(self.params), 'axes': [list(a) for a in self.axes],
                'shape': list(self.shape),
                'units': {s.name: s.unit for s in specs},
                'default': {s.name: s.default for s in specs},
                'train': {s.name: [s.train_low, s.train_high] for s in specs},
                'allowed': {s.name: [s.allowed_low, s.allowed_high] for s in specs}}

    @classmethod
    def from_dict(cls, env_id: str, data: Mapping[str, Any]) -> 'Grid':
        """The grid of a robustness.json ``grid`` entry."""
        return cls(env_id, tuple(str(p) for p in data['params']),
                   tuple(tuple(float(v) for v in a) for a in data['axes']))

    def same_as(self, other: 'Grid') -> bool:
        """Same env, parameters and axis values (to 1e-9 relative)."""
        return (self.env_id == other.env_id and self.params == other.params
                and self.shape == other.shape
                and all(np.allclose(a, b, rtol=1e-9, atol=1e-12)
                        for a, b in zip(self.axes, other.axes)))


def _parse_params(params: 'str | Sequence[str] | None') -> 'tuple[str, ...] | None':
    if params is None:
        return None
    names = params.split(',') if isinstance(params, str) else list(params)
    names = [str(n).strip() for n in names]
    if not names or not all(names):
        raise ConfigError(f'--params {params!r} has an empty name; allowed: one or two level '
                          'parameter names, comma-separated (e.g. gravity,gear_scale)')
    return tuple(names)


def plan_grid(space: LevelSpace, params: 'str | Sequence[str] | None' = None,
              points: int = DEFAULT_POINTS) -> Grid:
    """The grid over the allowed range of ``params`` (default ``space.varied``).

    ``params`` is a sequence of names or a comma-separated string. Raises
    :class:`~ued_ros.core.errors.UnknownNameError` for a name the env does not have (listing
    the allowed ones), :class:`ConfigError` for ``points`` < 2, more than two parameters or a
    name given twice.
    """
    names = _parse_params(params) or tuple(space.varied)
    points = _check_points(points)
    if len(names) > MAX_AXES:
        raise ConfigError(f'--params {",".join(names)} names {len(names)} parameters; allowed: '
                          f'one or two (the heat-map axes) of {", ".join(space.names)}')
    if len(set(names)) != len(names):
        raise ConfigError(f'--params {",".join(names)} names a parameter twice; allowed: each '
                          'once')
    specs = [space.spec(n) for n in names]  # UnknownNameError names the allowed parameters
    return Grid(space.env_id, tuple(names), tuple(axis_points(s, points) for s in specs))


def summarize(levels: Mapping[str, Mapping[str, Any]], grid_params: Sequence[str],
              default_mean: 'float | None' = None,
              fraction: float = CVAR_FRACTION) -> dict[str, Any]:
    """Mean over levels, worst and best level, CVaR of the level means (see module doc).

    ``levels`` maps a level name to a result with ``mean`` and ``params``; ``default_mean`` is
    the unmodified env's mean return (for the ``relative_*`` entries).
    """
    names = list(levels)
    means = np.array([float(levels[n]['mean']) for n in names], dtype=np.float64)
    if not means.size:
        raise LevelError('a robustness summary needs at least one level; got none')

    def level(k: int) -> dict[str, Any]:
        params = levels[names[k]].get('params', {})
        return {'name': names[k], 'params': {p: params.get(p) for p in grid_params},
                'mean': float(means[k])}

    out = {'levels': int(means.size), 'mean': float(means.mean()),
           'worst': level(int(np.argmin(means))), 'best': level(int(np.argmax(means))),
           'cvar_fraction': float(fraction), 'cvar_levels': cvar_count(means.size, fraction),
           'cvar': cvar(means, fraction), 'default_mean': default_mean}
    ok = default_mean is not None and math.isfinite(default_mean) and default_mean > 0
    for key, value in (('mean', out['mean']), ('worst', out['worst']['mean']),
                       ('cvar', out['cvar'])):
        out[f'relative_{key}'] = value / default_mean if ok else None
    return out


# ------------------------------------------------------------------------------- evaluation
def evaluate_grid(policy: Any, grid: Grid, episodes: int = DEFAULT_EPISODES,
                  seed: 'int | None' = None,
                  max_episode_steps: 'int | None' = None) -> dict[str, Any]:
    """Roll ``policy`` (:class:`~ued_ros.analysis.transfer.LoadedPolicy`) out on every grid level.

    One :func:`~ued_ros.analysis.transfer.evaluate_policy` call (one env for every level); episode
    ``j`` of every level is seeded ``seed + j``. Returns the JSON-ready result (no file).
    """
    from ued_ros.analysis.transfer import DEFAULT_SEED, evaluate_policy

    episodes = _check_episodes(episodes)
    seed = DEFAULT_SEED if seed is None else int(seed)
    if policy.env_id != grid.env_id:
        raise CheckpointError(f'checkpoint {policy.checkpoint!r} is for {policy.env_id!r}; '
                              f'the grid is for {grid.env_id!r}')
    space = level_space(grid.env_id, env_options=policy.env_options)
    levels = grid.levels(space)
    default = space.default_level()
    default_name = next((n for n, lv in levels.items() if lv == default), None)
    todo = dict(levels) if default_name else {**levels, 'default': default}
    result = evaluate_policy(policy, todo, episodes, seed, max_episode_steps)
    default_result = result['levels'].pop('default', None)
    for index, name, _ in grid.cells():
        result['levels'][name]['index'] = list(index)
    default_mean = float((default_result or result['levels'][default_name])['mean'])
    result.update(format=ROBUSTNESS_FORMAT, grid=grid.as_dict(space),
                  default_level=default_name or 'default',
                  default_result=default_result,
                  summary=summarize(result['levels'], grid.params, default_mean))
    return result


def robustness_path(run_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST) -> pathlib.Path:
    """``<run>/robustness.json`` for the protagonist, ``<run>/robustness_<role>.json`` else."""
    name = 'robustness.json' if role == PROTAGONIST else f'robustness_{role}.json'
    return pathlib.Path(run_dir) / name


def write_robustness(path: 'str | os.PathLike[str]', result: Mapping[str, Any]) -> pathlib.Path:
    """Write ``result`` as JSON atomically (NaN as null)."""
    from ued_ros.analysis.runs import json_safe

    path = pathlib.Path(path)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(json_safe(dict(result)), indent=1))
    os.replace(tmp, path)
    return path


def load_robustness(path: 'str | os.PathLike[str]',
                    role: str = PROTAGONIST) -> 'dict[str, Any] | None':
    """A robustness result (a file, or a run directory's); None when there is none.

    A file that is not valid JSON or has another format raises :class:`CheckpointError`.
    """
    path = pathlib.Path(path)
    if path.is_dir():
        path = robustness_path(path, role)
    if not path.is_file():
        return None
    from ued_ros.analysis.transfer import read_result_file

    return read_result_file(path, 'robustness', ROBUSTNESS_FORMAT)


def robustness_is_current(path: 'str | os.PathLike[str]', grid: Grid, episodes: int,
                          checkpoint: 'str | os.PathLike[str]', seed: 'int | None' = None,
                          max_episode_steps: 'int | None' = None) -> bool:
    """Whether the result at ``path`` has this grid, episodes, seed and time limit and was
    computed from ``checkpoint`` as it is now (same file, or newer with the same step count)."""
    from ued_ros.analysis.transfer import DEFAULT_SEED, computed_from

    try:
        data = load_robustness(path)
    except CheckpointError:
        return False
    ckpt = pathlib.Path(checkpoint)
    if data is None or not ckpt.is_file():
        return False
    try:
        same = (Grid.from_dict(str(data['env']), data['grid']).same_as(grid)
                and int(data['episodes']) == int(episodes)
                and int(data['eval_seed']) == (DEFAULT_SEED if seed is None else int(seed))
                and data.get('max_episode_steps') == max_episode_steps
                and len(data.get('levels', {})) == grid.size)
    except (KeyError, TypeError, ValueError):
        return False
    return same and computed_from(data, ckpt)


@dataclass(frozen=True)
class RobustnessJob:
    """One checkpoint's robustness evaluation, checked before anything runs."""

    checkpoint: str
    """The policy checkpoint."""
    run_dir: 'str | None'
    """Its run directory (None for a lone checkpoint)."""
    role: str
    """Student role (the output file's name)."""
    grid: Grid
    """The levels."""
    episodes: int
    """Rollouts per level."""
    seed: int
    """Seed of episode 0 (episode j: seed + j)."""
    max_episode_steps: 'int | None'
    """Time limit (the run's own unless given)."""
    out: str
    """The result file."""


def _checkpoint_env(ckpt: pathlib.Path) -> str:
    from ued_ros.core import checkpoint

    state = checkpoint.load(ckpt)
    try:
        return str(state['env'])
    except (KeyError, TypeError):
        raise CheckpointError(f'checkpoint {str(ckpt)!r} is not a policy checkpoint (no env); '
                              'allowed: a checkpoints/policy_<role>.pt file') from None


def plan_job(target: 'str | os.PathLike[str]', role: str = PROTAGONIST,
             params: 'str | Sequence[str] | None' = None, points: int = DEFAULT_POINTS,
             episodes: int = DEFAULT_EPISODES, seed: 'int | None' = None,
             max_episode_steps: 'int | None' = None,
             out: 'str | os.PathLike[str] | None' = None) -> RobustnessJob:
    """Check one RUN_DIR|CHECKPOINT target and its options; nothing is evaluated.

    The target is resolved as ``ued-ros evaluate`` does
    (:func:`ued_ros.analysis.transfer.resolve_target`). ``out`` defaults to the run's
    robustness.json (a checkpoint inside a run: the run's file of that checkpoint's role; a
    lone checkpoint: ``<checkpoint stem>.robustness.json`` beside it).
    """
    from ued_ros.analysis.transfer import DEFAULT_SEED, resolve_target, run_max_episode_steps

    episodes = _check_episodes(episodes)
    _check_points(points)
    run_dir, ckpt = resolve_target(target, role)
    if not ckpt.is_file():
        raise CheckpointError(f'run {str(run_dir)!r} has no checkpoint {ckpt.name!r} (did the '
                              'run write one? it is saved every checkpoint_every steps)')
    if not pathlib.Path(target).is_dir():
        m = re.fullmatch(r'policy_(.+)\.pt', ckpt.name)
        role = m.group(1) if m else role
    env, options = None, []
    if run_dir is not None and pathlib.Path(target).is_dir():
        try:
            info = json.loads((run_dir / 'run.json').read_text())
            env, options = info.get('env'), info.get('env_options') or []
        except (OSError, ValueError):
            env = None
    from ued_ros.core.env_options import parse_env_options

    env = str(env) if env else _checkpoint_env(ckpt)
    grid = plan_grid(level_space(env, env_options=parse_env_options(env, options)), params,
                     points)
    if max_episode_steps is None and run_dir is not None:
        max_episode_steps = run_max_episode_steps(run_dir)
    if out is None:
        out = (robustness_path(run_dir, role) if run_dir is not None
               else ckpt.with_name(f'{ckpt.stem}.robustness.json'))
    return RobustnessJob(checkpoint=str(ckpt.resolve()),
                         run_dir=str(run_dir) if run_dir is not None else None, role=role,
                         grid=grid, episodes=episodes,
                         seed=DEFAULT_SEED if seed is None else int(seed),
                         max_episode_steps=max_episode_steps, out=str(out))


def run_job(job: RobustnessJob, force: bool = False) -> tuple[dict[str, Any], bool]:
    """Evaluate ``job`` and write its file; ``(result, skipped)``.

    A current result file (:func:`robustness_is_current`) is read back instead, unless
    ``force``.
    """
    if not force and robustness_is_current(job.out, job.grid, job.episodes, job.checkpoint,
                                           job.seed, job.max_episode_steps):
        return load_robustness(job.out) or {}, True
    from ued_ros.analysis.transfer import load_policy

    policy = load_policy(job.checkpoint)
    result = evaluate_grid(policy, job.grid, job.episodes, job.seed, job.max_episode_steps)
    if job.run_dir is not None:
        try:
            info = json.loads((pathlib.Path(job.run_dir) / 'run.json').read_text())
        except (OSError, ValueError):
            info = {}
        result.update(run_dir=job.run_dir, algo=info.get('algo'), run_seed=info.get('seed'),
                      run_steps=info.get('steps'))
    write_robustness(job.out, result)
    return result, False


def format_summary(result: Mapping[str, Any]) -> str:
    """One line: grid, mean over levels, worst level, CVaR."""
    s = result['summary']
    g = result['grid']
    shape = ' x '.join(map(str, g['shape']))
    worst = ', '.join(f'{p}={v:.4g}' for p, v in s['worst']['params'].items())
    return (f'{result["env"]} {" x ".join(g["params"])} {shape} grid, {result["episodes"]} '
            f'rollouts per level: mean {s["mean"]:.1f}, worst {s["worst"]["mean"]:.1f} '
            f'({worst}), CVaR@{s["cvar_fraction"] * 100:.0f}% {s["cvar"]:.1f} (worst '
            f'{s["cvar_levels"]} of {s["levels"]}), default {_num(s.get("default_mean"), 1)}')


def _num(v: Any, digits: int = 2) -> str:
    return f'{v:.{digits}f}' if isinstance(v, (int, float)) and math.isfinite(v) else 'n/a'


# ------------------------------------------------------------------------------- report
def _grid_key(result: Mapping[str, Any]) -> tuple:
    g = result['grid']
    return (tuple(g['params']), tuple(tuple(round(float(v), 9) for v in a) for a in g['axes']),
            int(result['episodes']))


def _level_matrix(result: Mapping[str, Any]) -> np.ndarray:
    shape = tuple(result['grid']['shape'])
    m = np.full(shape, np.nan)
    for lv in result['levels'].values():
        m[tuple(lv['index'])] = float(lv['mean']) if lv.get('mean') is not None else np.nan
    return m


def report_section(run_dirs: Sequence[tuple[str, str, 'str | os.PathLike[str]']],
                   out_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST,
                   normalisers: 'Mapping[str, float] | None' = None,
                   confidence: float = 0.95, n_resamples: int = 5000, seed: int = 0
                   ) -> tuple[list[str], list[dict[str, Any]], list[pathlib.Path]]:
    """Markdown lines, CSV rows and heat-map files of the robustness results of
    ``(env, algo, run_dir)``.

    Per env, the runs with a robustness.json of the most common grid (parameters, axes,
    episodes), computed from the run's checkpoint as it is now, enter; others are listed as
    left out. Each run (seed) gives per-level mean returns; per algorithm the table shows, for the mean over levels, the worst level and
    CVaR@10 %, the mean over seeds of the per-seed value with a 95 % bootstrap CI over seeds
    (:func:`~ued_ros.analysis.stats.cell_stats`; 'none' with one seed). Values are divided by
    ``normalisers[env]`` (the score tables' best default-level mean) when it is a positive
    finite number, else raw returns. Writes ``robustness_<env>.png`` into ``out_dir``: one
    heat-map per algorithm of the seed-mean level means, one colour scale per env. Returns
    ``([], [], [])`` when no run has a robustness result.
    """
    from ued_ros.analysis.labels import PAPER_ALGOS, PAPER_ENVS, _order, algo_label
    from ued_ros.analysis.stats import cell_stats
    from ued_ros.analysis.transfer import checkpoint_path, computed_from

    out = pathlib.Path(out_dir)
    by_env: dict[str, list[tuple[str, str, dict[str, Any]]]] = {}
    notes: list[str] = []
    for env, algo, run_dir in run_dirs:
        try:
            data = load_robustness(run_dir, role)
        except CheckpointError as exc:
            notes.append(f'`{pathlib.Path(run_dir).name}`: {exc}')
            continue
        if data is None:
            continue
        ckpt = checkpoint_path(run_dir, role)
        if ckpt.is_file() and not computed_from(data, ckpt):
            notes.append(f'`{pathlib.Path(run_dir).name}`: robustness.json is stale (computed '
                         f'from the checkpoint at {data.get("checkpoint_steps")} steps, which '
                         'has changed since); rerun `ued-ros robustness` on it')
            continue
        try:
            _grid_key(data)
            ok = bool(np.isfinite(_level_matrix(data)).any())
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            notes.append(f'`{pathlib.Path(run_dir).name}`: malformed robustness.json ({exc!r})')
            continue
        if not ok:
            notes.append(f'`{pathlib.Path(run_dir).name}`: no finite level mean')
            continue
        by_env.setdefault(str(env), []).append((str(algo), str(run_dir), data))
    if not by_env:
        return [], [], []
    rows: list[dict[str, Any]] = []
    claim_rows: list[dict[str, Any]] = []
    per_seed: dict[tuple[str, str], dict[str, list[float]]] = {}
    files: list[pathlib.Path] = []
    lines = ['## Robustness over the level box (`ued-ros robustness`)', '',
             'Beyond the paper: each final checkpoint on a grid over the *allowed* range of '
             'two level parameters (evenly spaced, both ends included; the dashed box in the '
             'heat-maps is the training range of the schema, +-30 %, the outlined cell (or a '
             'star) the unmodified env), the same deterministic rollouts per level (episode j seeded seed + j on '
             'every level, for every model). Per seed: **mean** over the levels of the level\'s '
             'mean return; **worst** = the lowest level mean; **CVaR@10 %** = the mean of the '
             'worst ceil(10 % of the levels) level means (49 levels: the worst 5). The table '
             'gives the mean over seeds of each with a 95 % bootstrap CI over seeds (n/a with '
             'one seed); the heat-maps show the mean over seeds of each level\'s mean.', '']
    lines += [f'- left out: {n}' for n in notes] + ([''] if notes else [])
    for env in _order(by_env, PAPER_ENVS):
        entries = by_env[env]
        counts: dict[tuple, int] = {}
        for _, _, d in entries:
            counts[_grid_key(d)] = counts.get(_grid_key(d), 0) + 1
        key = max(counts, key=lambda k: (counts[k], int(np.prod([len(a) for a in k[1]]))))
        used = [(a, r, d) for a, r, d in entries if _grid_key(d) == key]
        for a, r, d in entries:
            if _grid_key(d) != key:
                lines.append(f'- {env}: `{pathlib.Path(r).name}` left out (another grid: '
                             f'{", ".join(d["grid"]["params"])} {d["grid"]["shape"]}, '
                             f'{d["episodes"]} rollouts)')
        grid = used[0][2]['grid']
        norm = float((normalisers or {}).get(env, math.nan))
        scaled = math.isfinite(norm) and norm > 0
        factor = 1.0 / norm if scaled else 1.0
        unit = 'normalised' if scaled else 'raw'
        maps: dict[str, np.ndarray] = {}
        algos = _order({a for a, _, _ in used}, PAPER_ALGOS)
        shape = ' × '.join(map(str, grid['shape']))
        lines += [f'### {env}: {" × ".join(grid["params"])}, {shape} levels, '
                  f'{used[0][2]["episodes"]} rollouts each', '',
                  ('Values divided by the score tables\' normaliser (best mean return on the '
                   f'unmodified env, {norm:.1f}).' if scaled else
                   'Raw returns (no score-table normaliser for this env).'), '',
                  '| algo | seeds | mean over levels [95 % CI] | worst level [95 % CI] | '
                  'CVaR@10 % [95 % CI] | worst level of the mean map |',
                  '|---|---|---|---|---|---|']
        for algo in algos:
            mats = [_level_matrix(d) * factor for a, _, d in used if a == algo]
            flat = [m[np.isfinite(m)] for m in mats]
            stats = {'mean': [float(f.mean()) for f in flat],
                     'worst': [float(f.min()) for f in flat],
                     'cvar': [cvar(f) for f in flat]}
            cells = {k: cell_stats([[x] for x in v], confidence, n_resamples, seed)
                     for k, v in stats.items()}
            mean_map = np.mean(np.stack(mats), axis=0)
            maps[algo] = mean_map
            wi = np.unravel_index(int(np.nanargmin(mean_map)), mean_map.shape)
            worst_params = {p: float(grid['axes'][k][wi[k]]) for k, p in enumerate(grid['params'])}
            row = {'env': env, 'algo': algo, 'seeds': len(mats),
                   'params': '+'.join(grid['params']), 'shape': 'x'.join(map(str, grid['shape'])),
                   'episodes': used[0][2]['episodes'], 'units': unit,
                   'normaliser': norm if scaled else math.nan,
                   'cvar_levels': cvar_count(int(np.isfinite(mats[0]).sum()))}
            for k, c in cells.items():
                row.update({k: c.mean, f'{k}_lo': c.mean_lo, f'{k}_hi': c.mean_hi})
            row['ci_over'] = cells['mean'].ci_over
            row['worst_level'] = ','.join(f'{p}={v:.4g}' for p, v in worst_params.items())
            row['worst_level_mean'] = float(mean_map[wi])
            rows.append(row)
            d = 2 if scaled else 1
            lines.append(
                f'| {algo_label(algo)} | {len(mats)} | ' + ' | '.join(
                    f'{_num(cells[k].mean, d)} [{_num(cells[k].mean_lo, d)}, '
                    f'{_num(cells[k].mean_hi, d)}]' for k in ('mean', 'worst', 'cvar'))
                + f' | {row["worst_level"]} ({_num(row["worst_level_mean"], d)}) |')
            per_seed[(env, algo)] = stats
        path = out / f'robustness_{env}.png'
        _plot_heatmaps(env, grid, maps, {a: sum(1 for x, _, _ in used if x == a) for a in maps},
                       unit, path)
        files.append(path)
        lines += ['', f'![robustness {env}]({path.name})', '']
        claim_md, rows_env = sfl_claim(env, {a: per_seed[(env, a)] for a in algos}, confidence,
                                       n_resamples, seed)
        lines += claim_md
        claim_rows += rows_env
    if claim_rows:
        from ued_ros.analysis.runs import _write_rows

        files.append(_write_rows(out / 'sfl_claim.csv', claim_rows, tuple(claim_rows[0])))
    return lines, rows, files


SFL_CLAIM_STATS = (('cvar', 'CVaR@10 %'), ('worst', 'worst level'))
"""The per-seed robustness statistics of SFL's claim, with their labels."""


def sfl_claim(env: str, per_seed: Mapping[str, Mapping[str, Sequence[float]]],
              confidence: float = 0.95, n_resamples: int = 5000, seed: int = 0
              ) -> tuple[list[str], list[dict[str, Any]]]:
    """SFL's claim on one env's robustness grid: its CVaR@10 % (and worst level) is higher
    than that of every regret-based curriculum present (:data:`~ued_ros.analysis.labels.
    REGRET_BASED`). ``per_seed[algo][stat]``: one value per seed.

    Per statistic, the verdict rule of the claims table ('X best', :func:`ued_ros.analysis.
    study.verdict`): P(SFL > Y) over the seeds with its stratified bootstrap CI for every
    rival Y; supported when every CI lies above 0.5, contradicted when one lies below, and
    not resolvable with too few seeds (:func:`~ued_ros.analysis.stats.seeds_can_separate`)
    or no rival. Returns markdown lines and CSV rows; ``([], [])`` without SFL."""
    from ued_ros.analysis.labels import REGRET_BASED, algo_label
    from ued_ros.analysis.stats import poi_ci, seeds_can_separate
    from ued_ros.analysis.study import UNRESOLVED, verdict

    if 'sfl' not in per_seed:
        return [], []
    rivals = [a for a in REGRET_BASED if a in per_seed]
    lines = [f'**SFL\'s claim on {env}** (Rutherford et al. 2024: a better worst case than '
             'regret-based curricula): P(SFL > Y) over the seeds, 95 % stratified bootstrap '
             'CI, for every regret-based curriculum Y here; supported if every CI > 0.5, '
             'contradicted if one is < 0.5; not resolvable below 4 + 4 (or 3 + 5) seeds.', '',
             '| statistic | verdict | P(SFL > Y) [95 % CI] |', '|---|---|---|']
    rows: list[dict[str, Any]] = []
    n_sfl = len(per_seed['sfl'][SFL_CLAIM_STATS[0][0]])
    for stat, label in SFL_CLAIM_STATS:
        x = np.asarray(per_seed['sfl'][stat], float)
        intervals, cells = [], []
        thin = []
        for y_algo in rivals:
            y = np.asarray(per_seed[y_algo][stat], float)
            p, lo, hi = poi_ci([x], [y], confidence, n_resamples, seed)
            intervals.append((lo, hi))
            if not seeds_can_separate(x.size, y.size, confidence):
                thin.append(y_algo)
            cells.append(f'{algo_label(y_algo)} {p:.2f} [{lo:.2f}, {hi:.2f}]')
            rows.append({'env': env, 'statistic': stat, 'rival': y_algo, 'seeds_sfl': x.size,
                         'seeds_rival': y.size, 'poi': p, 'poi_lo': lo, 'poi_hi': hi})
        result = UNRESOLVED if thin else verdict(intervals, 0.5)
        why = ''
        if not rivals:
            why = ' (no regret-based curriculum in these runs)'
        elif thin:
            why = (f' ({n_sfl} seed{"s" if n_sfl != 1 else ""} of SFL against '
                   + ', '.join(f'{len(per_seed[a][stat])} of {algo_label(a)}' for a in thin)
                   + ')')
        for r in rows:
            if r['statistic'] == stat:
                r['verdict'] = result
        lines.append(f'| {label} | {result}{why} | {"; ".join(cells) or "—"} |')
    return lines + [''], rows


def _edges(values: Sequence[float]) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2.0
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def _mark_default(ax: Any, axes: Sequence[np.ndarray], default: Sequence[float]) -> None:
    """Outline the default level's cell where it is a grid level, else a star at it."""
    from matplotlib.patches import Rectangle

    hits = [np.flatnonzero(np.isclose(a, d, rtol=1e-9, atol=1e-12)) for a, d in
            zip(axes, default)]
    if all(h.size for h in hits):
        (i,), (j,) = hits[0][:1], hits[1][:1]
        ex, ey = _edges(axes[0]), _edges(axes[1])
        ax.add_patch(Rectangle((ex[i], ey[j]), ex[i + 1] - ex[i], ey[j + 1] - ey[j],
                               fill=False, lw=2.0, ec='white'))
    else:
        ax.plot([default[0]], [default[1]], marker='*', ms=10, mfc='white', mec='black',
                ls='none')


def _plot_heatmaps(env: str, grid: Mapping[str, Any], maps: Mapping[str, np.ndarray],
                   seeds: Mapping[str, int], unit: str, path: pathlib.Path) -> None:
    """One panel per algorithm; shared colour scale; default level and training box marked."""
    from matplotlib.patches import Rectangle

    from ued_ros.analysis.figures import _new_figure
    from ued_ros.analysis.labels import algo_label

    params = list(grid['params'])
    axes_v = [np.asarray(a, dtype=np.float64) for a in grid['axes']]
    two = len(params) == 2
    x = axes_v[0]
    y = axes_v[1] if two else np.array([0.0])
    fig, axs = _new_figure(1, max(1, len(maps)), w=4.4, h=3.8 if two else 1.8)
    finite = np.concatenate([m[np.isfinite(m)].ravel() for m in maps.values()] or [[0.0]])
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if vmax <= vmin:
        vmax = vmin + 1e-9
    mesh = None
    fmt = '{:.2f}' if unit == 'normalised' else '{:.0f}'
    for ax, (algo, m) in zip(axs[0], maps.items()):
        c = m.T if two else m.reshape(1, -1)  # rows = y (second parameter)
        mesh = ax.pcolormesh(_edges(x), _edges(y), c, cmap='viridis', vmin=vmin, vmax=vmax,
                             shading='flat')
        if c.size <= 100:
            for j in range(c.shape[0]):
                for i in range(c.shape[1]):
                    if np.isfinite(c[j, i]):
                        light = (c[j, i] - vmin) / (vmax - vmin) > 0.6
                        ax.text(x[i], y[j], fmt.format(c[j, i]), ha='center', va='center',
                                fontsize=6, color='black' if light else 'white')
        t0 = grid['train'][params[0]]
        default = [grid['default'][p] for p in params] + ([] if two else [0.0])
        if two:
            t1 = grid['train'][params[1]]
            ax.add_patch(Rectangle((t0[0], t1[0]), t0[1] - t0[0], t1[1] - t1[0], fill=False,
                                   ls='--', lw=1.2, ec='white'))
            ax.set_ylabel(f'{params[1]} ({grid["units"][params[1]]})')
            ax.set_yticks(y, [f'{v:.3g}' for v in y], fontsize=7)
        else:
            for t in t0:
                ax.axvline(t, ls='--', lw=1.2, color='white')
            ax.set_yticks([])
        _mark_default(ax, [x, y], default)
        ax.set_xticks(x, [f'{v:.3g}' for v in x], fontsize=7)
        ax.set_xlabel(f'{params[0]} ({grid["units"][params[0]]})')
        n = seeds.get(algo, 0)
        ax.set_title(f'{algo_label(algo)} ({n} seed{"s" if n != 1 else ""})', fontsize=10)
    what = ('mean return / normaliser' if unit == 'normalised' else 'mean return')
    fig.suptitle(f'{env}: {what} per level over the allowed range, mean over seeds\n'
                 'dashed: training box; solid cell (or star): the unmodified env', fontsize=10)
    width, height = fig.get_size_inches()
    if width < 6.5:  # room for the title
        width = 6.5
        fig.set_size_inches(width, height)
    right = 1.0 - 1.1 / width  # room for the colour bar and its label
    fig.tight_layout(rect=(0, 0, right, 0.93))
    if mesh is not None:
        cax = fig.add_axes((right + 0.15 / width, 0.15, 0.15 / width, 0.7))
        fig.colorbar(mesh, cax=cax, label=what)
    fig.savefig(path)
