"""The real-time deployment evaluation: its grid of cells, their statistics and the table (no
rclpy; ``ued-ros deploy-eval`` in :mod:`ued_ros.cli.deploy_eval` runs the processes).

A *cell* is one level (named or user), one actuation latency and one observation-noise std.
In each cell the ``deploy`` node drives the ``robot`` stand-in for ``episodes`` real-time
episodes, seeded ``seed + j`` as the lockstep evaluation of the same checkpoint on the same
level (:func:`ued_ros.analysis.transfer.evaluate_policy`), so the ratio real-time / lockstep
isolates what real time, latency and noise cost. The result is ``<run>/deploy_eval.json``
(format :data:`DEPLOY_EVAL_FORMAT`) and ``<run>/deploy_eval.md``.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.core.errors import ConfigError
from ued_ros.core.levels import Level

__all__ = ['DEPLOY_EVAL_FORMAT', 'Cell', 'plan_cells', 'parse_number_list', 'summarize_cell',
           'deploy_eval_path', 'write_result', 'load_result', 'format_table', 'NOMINAL_CELL',
           'gap_section', 'report_section']

DEPLOY_EVAL_FORMAT = 'ued_ros.deploy_eval/1'
"""Value of ``deploy_eval.json['format']``."""


@dataclass(frozen=True)
class Cell:
    """One level x latency x noise combination."""

    level_name: str
    level: Level
    latency_ms: float
    noise: float

    @property
    def key(self) -> str:
        """Stable identifier, e.g. ``level2|latency=10|noise=0.01``."""
        return f'{self.level_name}|latency={self.latency_ms:g}|noise={self.noise:g}'


def parse_number_list(text: 'str | Sequence[float]', what: str, low: float = 0.0,
                      high: float = math.inf) -> list[float]:
    """``'0,10,20'`` (or a list) to floats in [low, high]; errors name the bad item."""
    items = text.split(',') if isinstance(text, str) else list(text)
    out = []
    for item in items:
        try:
            v = float(str(item).strip())
        except ValueError:
            raise ConfigError(f'{what} {item!r} is not a number; allowed: comma-separated '
                              f'numbers in [{low:g}, {high:g}]') from None
        if not math.isfinite(v) or not low <= v <= high:
            raise ConfigError(f'{what} {v:g} is outside [{low:g}, {high:g}]; allowed: '
                              f'comma-separated numbers in that range')
        out.append(v)
    if not out:
        raise ConfigError(f'{what}: empty list; allowed: one or more numbers')
    return out


def plan_cells(levels: Mapping[str, Level], latencies_ms: Sequence[float],
               noises: Sequence[float]) -> list[Cell]:
    """Every level x latency x noise, levels outermost (the robot changes level least)."""
    return [Cell(name, level, float(lat), float(noise)) for name, level in levels.items()
            for lat in latencies_ms for noise in noises]


def summarize_cell(cell: Cell, returns: Sequence[float], lengths: Sequence[int],
                   fell: Sequence[bool], lockstep_returns: Sequence[float],
                   extra: 'Mapping[str, Any] | None' = None) -> dict[str, Any]:
    """JSON-ready statistics of one cell: mean [95 % bootstrap CI], ratio to lockstep."""
    from ued_ros.analysis.stats import cell_stats

    stats = cell_stats([returns])
    lock = float(np.mean(lockstep_returns)) if len(lockstep_returns) else math.nan
    mean = stats.mean if stats else math.nan
    return {
        'level': cell.level_name,
        'params': cell.level.as_dict(),
        'latency_ms': cell.latency_ms,
        'noise': cell.noise,
        'returns': [float(r) for r in returns],
        'lengths': [int(n) for n in lengths],
        'fell': [bool(f) for f in fell],
        'mean': mean,
        'ci_low': stats.mean_lo if stats else math.nan,
        'ci_high': stats.mean_hi if stats else math.nan,
        'lockstep_returns': [float(r) for r in lockstep_returns],
        'lockstep_mean': lock,
        # Signed ratio of means; undefined when the lockstep mean is ~0.
        'ratio': mean / lock if abs(lock) > 1e-9 else math.nan,
        **dict(extra or {}),
    }


def deploy_eval_path(run_dir: 'str | os.PathLike[str]', role: str = 'protagonist'
                     ) -> pathlib.Path:
    """``<run>/deploy_eval.json`` for the protagonist, ``deploy_eval_<role>.json`` otherwise."""
    name = 'deploy_eval.json' if role == 'protagonist' else f'deploy_eval_{role}.json'
    return pathlib.Path(run_dir) / name


def write_result(path: 'str | os.PathLike[str]', result: Mapping[str, Any]) -> None:
    """Write ``result`` as JSON atomically, and its table beside it (``.md``)."""
    path = pathlib.Path(path)
    tmp = path.with_suffix('.json.tmp')
    from ued_ros.analysis.runs import json_safe

    tmp.write_text(json.dumps(json_safe(dict(result)), indent=1))
    os.replace(tmp, path)
    path.with_suffix('.md').write_text(format_table(result) + '\n')


def _read(path: pathlib.Path) -> 'dict[str, Any] | None':
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get('format') == DEPLOY_EVAL_FORMAT else None


def load_result(run_dir: 'str | os.PathLike[str]', role: str = 'protagonist'
                ) -> 'dict[str, Any] | None':
    """The run's deploy_eval.json, or None when there is none or it has another format."""
    path = deploy_eval_path(run_dir, role)
    return _read(path) if path.is_file() else None


def load_results(run_dir: 'str | os.PathLike[str]', role: str = 'protagonist'
                 ) -> list[dict[str, Any]]:
    """Every deploy-eval result of ``role`` in the run directory (``deploy_eval*.json``: the
    default file and any written there with ``--out``), in file-name order."""
    out = []
    for path in sorted(pathlib.Path(run_dir).glob('deploy_eval*.json')):
        data = _read(path)
        if data is not None and data.get('role', 'protagonist') == role:
            out.append(data)
    return out


def _f(v: Any, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '–'
    return f'{v:.{digits}f}'


def format_table(result: Mapping[str, Any]) -> str:
    """Markdown table of a deploy-eval result, one row per cell."""
    head = (f'Real-time deployment of {result.get("env")} {result.get("algo") or ""} '
            f'({result.get("role")}, checkpoint at {result.get("checkpoint_steps")} steps): '
            f'deploy node -> robot stand-in at {_f(result.get("rate_hz"))} Hz, '
            f'{result.get("episodes")} episodes per cell, trigger {result.get("trigger")}; '
            'lockstep = the same checkpoint, levels and seeds without ROS').replace('  ', ' ')
    rows = ['| level | latency ms | noise | real-time return [95 % CI] | lockstep | ratio | '
            'fell | period p50 / p99 ms | safe cmds |',
            '|---|---|---|---|---|---|---|---|---|']
    for c in result.get('cells', []):
        fell = c.get('fell') or []
        rows.append(
            f'| {c["level"]} | {c["latency_ms"]:g} | {c["noise"]:g} | {_f(c.get("mean"))} '
            f'[{_f(c.get("ci_low"))}, {_f(c.get("ci_high"))}] | {_f(c.get("lockstep_mean"))} | '
            f'{_f(c.get("ratio"), 2)} | {sum(bool(f) for f in fell)}/{len(fell)} | '
            f'{_f(c.get("period_p50_ms"), 2)} / {_f(c.get("period_p99_ms"), 2)} | '
            f'{c.get("safe_commands", "–")} |')
    return '\n'.join([head, '', *rows])


def report_section(run_dirs: Sequence[tuple[str, str, 'str | os.PathLike[str]']],
                   role: str = 'protagonist') -> tuple[list[str], list[dict[str, Any]]]:
    """Markdown lines and CSV rows of the deploy-eval results of ``(env, algo, run_dir)``.

    Every ``deploy_eval*.json`` of a run counts (:func:`load_results`). Cells of the same env,
    algorithm, trigger, level, latency and noise are pooled over runs (seeds), a run's episodes
    of a cell from all its files forming one model:
    real-time mean [95 % bootstrap CI, over seeds when there are two or more], the lockstep mean
    and their ratio. Returns ``([], [])`` when no run has a deploy_eval.json.
    """
    from ued_ros.analysis.labels import algo_label
    from ued_ros.analysis.stats import cell_stats

    pooled: dict[tuple, dict[str, Any]] = {}
    for env, algo, run_dir in run_dirs:
        for result in load_results(run_dir, role):
            _pool(pooled, env, algo, str(run_dir), result)
    if not pooled:
        return [], []
    rows = []
    for (env, algo, level, lat, noise, trigger), p in sorted(pooled.items()):
        stats = cell_stats(list(p['real'].values()))
        lock = float(np.mean(p['lock'])) if p['lock'] else math.nan
        mean = stats.mean if stats else math.nan
        rows.append({'env': env, 'algo': algo, 'level': level, 'latency_ms': lat,
                     'noise': noise, 'seeds': len(p['real']), 'episodes': p['n'],
                     'mean': mean, 'ci_low': stats.mean_lo if stats else math.nan,
                     'ci_high': stats.mean_hi if stats else math.nan,
                     'ci_over': stats.ci_over if stats else 'none', 'lockstep_mean': lock,
                     'ratio': mean / lock if abs(lock) > 1e-9 else math.nan,
                     'fell': p['fell'], 'period_p99_ms': float(np.nanmax(p['p99']))
                     if not all(math.isnan(x) for x in p['p99']) else math.nan,
                     'safe_commands': p['safe'], 'trigger': trigger})
    lines = ['## Real-time deployment (`ued-ros deploy-eval`)', '',
             'The deploy node drives the real-time robot stand-in through `joint_states` -> '
             '`effort_controller/commands`; lockstep = the same checkpoints on the same levels '
             'and seeds without ROS. Ratio = real-time mean / lockstep mean. Cells of one run '
             'with the same level, latency, noise and trigger are pooled (e.g. a 10-episode '
             'check of the default level and the grid\'s episodes of it).', '',
             '| env | algo | trigger | level | latency ms | noise | seeds | real-time [95 % CI] | '
             'lockstep | ratio | fell | p99 period ms | safe cmds |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(
            f'| {r["env"]} | {algo_label(r["algo"])} | {r["trigger"]} | {r["level"]} | '
            f'{r["latency_ms"]:g} | '
            f'{r["noise"]:g} | '
            f'{r["seeds"]} | {_f(r["mean"])} [{_f(r["ci_low"])}, {_f(r["ci_high"])}] | '
            f'{_f(r["lockstep_mean"])} | {_f(r["ratio"], 2)} | {r["fell"]}/{r["episodes"]} | '
            f'{_f(r["period_p99_ms"], 2)} | {r["safe_commands"]} |')
    return lines + [''], rows


def _pool(pooled: dict, env: str, algo: str, run: str, result: Mapping[str, Any]) -> None:
    """Add the cells of one deploy-eval result to ``pooled`` (keyed by env, algo, cell)."""
    for c in result.get('cells', []):
        key = (env, algo, c['level'], float(c['latency_ms']), float(c['noise']),
               str(result.get('trigger')))
        p = pooled.setdefault(key, {'real': {}, 'lock': [], 'p99': [], 'safe': 0, 'fell': 0,
                                    'n': 0})
        # One model per run: its episodes of this cell, from every file of the run.
        p['real'].setdefault(run, []).extend(
            r for r in c.get('returns', []) if r is not None)
        p['lock'] += [r for r in c.get('lockstep_returns', []) if r is not None]
        p['p99'].append(c.get('period_p99_ms') or math.nan)
        p['safe'] += int(c.get('safe_commands') or 0)
        p['fell'] += sum(bool(f) for f in c.get('fell', []))
        p['n'] += len(c.get('returns', []))


NOMINAL_CELL = ('default', 0.0, 0.0)
"""(level, latency ms, noise) of the cell the gap is measured against: the unmodified level
without latency or noise."""


def _seed_stat(values: Sequence[float]) -> 'tuple[float, float, float]':
    """Mean and 95 % bootstrap CI over seeds of one value per seed (NaN where none)."""
    from ued_ros.analysis.stats import cell_stats

    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    stats = cell_stats([[v] for v in vals]) if vals else None
    if stats is None:
        return math.nan, math.nan, math.nan
    return stats.mean, stats.mean_lo, stats.mean_hi


def _short(commit: str) -> str:
    """12 characters of a commit, keeping a '+dirty' mark."""
    return commit[:12] + ('+dirty' if commit.endswith('+dirty') else '')


def _cell_order(cell: str) -> tuple:
    """Sort key of ``level|latency=L|noise=N``: the default level first, then by level name,
    latency and noise as numbers."""
    level, _, rest = cell.partition('|')
    nums = [float(part.partition('=')[2]) for part in rest.split('|') if '=' in part]
    return (level != 'default', level, *nums)


def gap_section(run_dirs: Sequence[tuple[str, str, 'str | os.PathLike[str]']],
                role: str = 'protagonist', nominal: tuple[str, float, float] = NOMINAL_CELL
                ) -> tuple[list[str], list[dict[str, Any]]]:
    """The sim-to-real gap of each (env, algorithm row, trigger) over its deploy-eval cells.

    Per seed (run) and cell: the mean real-time return of its episodes, and its *ratio to the
    nominal cell* (:data:`NOMINAL_CELL`) of the same seed. Over the cells that every seed of
    the row has, excluding the nominal one: the *mean cell* (per seed the mean over cells of
    the ratio) and the *worst cell* (per seed the lowest cell ratio). Every number is the mean
    over seeds with a 95 % bootstrap CI over seeds (one value per seed). The row that *closes
    the gap best* has the highest mean-cell (and, a second verdict, worst-cell) ratio; each
    verdict says whether its CI lies above every other row's CI of that env ('resolved') or
    overlaps one ('this scale cannot tell'). The commits of the deploy-eval results are listed.
    Returns markdown lines and CSV rows (one per row x cell, plus cell ``'mean'`` and
    ``'worst'``); ``([], [])`` when no run has a nominal cell.
    """
    from ued_ros.core.provenance import commit_of

    pooled: dict[tuple, dict[str, Any]] = {}
    commits: dict[str, None] = {}
    for env, algo, run_dir in run_dirs:
        for result in load_results(run_dir, role):
            commits[commit_of(result.get('provenance'))] = None
            _pool(pooled, env, algo, str(run_dir), result)
    # (env, algo, trigger) -> run -> (level, latency, noise) -> that run's returns in the cell
    per: dict[tuple[str, str, str], dict[str, dict[tuple, list[float]]]] = {}
    for (env, algo, level, lat, noise, trig), p in pooled.items():
        for run, returns in p['real'].items():
            per.setdefault((env, algo, trig), {}).setdefault(run, {})[(level, lat, noise)] = \
                [float(r) for r in returns]
    nominal = (nominal[0], float(nominal[1]), float(nominal[2]))
    rows: list[dict[str, Any]] = []
    summary: dict[tuple[str, str, str], dict[str, tuple[float, float, float]]] = {}
    grids: dict[tuple[str, str, str], list[tuple]] = {}
    for group, seeds in sorted(per.items()):
        seeds = {run: cells for run, cells in seeds.items()
                 if cells.get(nominal) and abs(float(np.mean(cells[nominal]))) > 1e-9}
        if not seeds:
            continue
        common = set.intersection(*(set(c) for c in seeds.values())) - {nominal}
        grid = sorted(common, key=lambda k: (k[0] != 'default', k[0], k[1], k[2]))
        grids[group] = grid
        base = {run: float(np.mean(cells[nominal])) for run, cells in seeds.items()}
        ratio = {run: {k: float(np.mean(cells[k])) / base[run] for k in grid}
                 for run, cells in seeds.items()}
        env, algo, trig = group
        common_row = {'env': env, 'algo': algo, 'trigger': trig, 'seeds': len(seeds)}
        for k in [nominal] + grid:
            ret = _seed_stat([float(np.mean(cells[k])) for cells in seeds.values()])
            rat = (1.0, 1.0, 1.0) if k == nominal else _seed_stat([ratio[r][k] for r in seeds])
            rows.append({**common_row, 'cell': f'{k[0]}|latency={k[1]:g}|noise={k[2]:g}',
                         'return': ret[0], 'return_lo': ret[1], 'return_hi': ret[2],
                         'ratio': rat[0], 'ratio_lo': rat[1], 'ratio_hi': rat[2]})
        summary[group] = {'nominal': _seed_stat(list(base.values())), 'n': len(seeds)}
        if grid:
            summary[group]['mean'] = _seed_stat([float(np.mean(list(ratio[r].values())))
                                                 for r in seeds])
            summary[group]['worst'] = _seed_stat([min(ratio[r].values()) for r in seeds])
            worst_ret = [min(float(np.mean(cells[k])) for k in grid) for cells in seeds.values()]
            summary[group]['worst_return'] = _seed_stat(worst_ret)
            for name in ('mean', 'worst'):
                m, lo, hi = summary[group][name]
                rows.append({**common_row, 'cell': name, 'ratio': m, 'ratio_lo': lo,
                             'ratio_hi': hi})
    if not summary:
        return [], []

    def ci(t: 'tuple[float, float, float] | None', digits: int = 2) -> str:
        return '–' if t is None else f'{_f(t[0], digits)} [{_f(t[1], digits)}, {_f(t[2], digits)}]'

    from ued_ros.analysis.labels import algo_label

    lines = ['## Sim-to-real gap over the deploy-eval cells', '',
             f'Per seed, each cell\'s mean real-time return divided by that seed\'s return on '
             f'the nominal cell ({nominal[0]}, latency {nominal[1]:g} ms, noise {nominal[2]:g}); '
             '*mean cell* = the mean of a seed\'s cell ratios, *worst cell* = its lowest cell '
             'ratio, over the cells every seed of the row has (nominal excluded). Mean over '
             'seeds [95 % bootstrap CI over seeds]. Ratios compare a row with itself: a row '
             'that learned less on the nominal cell can keep a higher ratio, so read them next '
             'to the nominal return. Deploy-eval results written at commit(s) '
             f'{", ".join(_short(c) for c in commits)}.',
             '',
             '| env | row | trigger | seeds | cells | nominal return | mean-cell ratio | '
             'worst-cell ratio | worst-cell return |', '|---|---|---|---|---|---|---|---|---|']
    for (env, algo, trig), s in summary.items():
        lines.append(f'| {env} | {algo_label(algo)} | {trig} | '
                     f'{s["n"]} | {len(grids[(env, algo, trig)])} | '
                     f'{ci(s["nominal"], 1)} | {ci(s.get("mean"))} | {ci(s.get("worst"))} | '
                     f'{ci(s.get("worst_return"), 1)} |')
    lines.append('')
    for env in sorted({g[0] for g in summary}):
        for trig in sorted({g[2] for g in summary if g[0] == env}):
            groups = [g for g in summary if g[0] == env and g[2] == trig and 'mean' in summary[g]]
            if len(groups) < 2:
                continue
            for stat in ('mean', 'worst'):
                best = max(groups, key=lambda g: summary[g][stat][0])
                lo = summary[best][stat][1]
                others = [summary[g][stat][2] for g in groups if g != best]
                resolved = all(math.isfinite(lo) and math.isfinite(o) and lo > o for o in others)
                no_ci = not math.isfinite(lo) or not all(math.isfinite(o) for o in others)
                lines.append(
                    f'- {env}, trigger {trig}: the highest {stat}-cell ratio is '
                    f'{algo_label(best[1])} ({ci(summary[best][stat])}); '
                    + ('its CI lies above every other row\'s: resolved.' if resolved else
                       'a row has fewer than 2 seeds, so no CI: this scale cannot tell which '
                       'row closes the gap best.' if no_ci else
                       'its CI overlaps another row\'s: this scale cannot tell which row '
                       'closes the gap best.'))
        # Per-cell ratios, one column per row (algorithm @ training space).
        groups = sorted((g for g in summary if g[0] == env),
                        key=lambda g: (g[2], g[1]))
        cells = sorted({r['cell'] for r in rows if r['env'] == env and '|' in r['cell']},
                       key=_cell_order)
        by = {(r['algo'], r['trigger'], r['cell']): r for r in rows if r['env'] == env}
        lines += ['', f'Per-cell ratio to the nominal cell, {env} (mean over seeds [95 % CI]):',
                  '', '| cell | ' + ' | '.join(f'{algo_label(g[1])} ({g[2]})' for g in groups)
                  + ' |', '|---|' + '---|' * len(groups)]
        for c in cells:
            vals = []
            for g in groups:
                r = by.get((g[1], g[2], c))
                vals.append('–' if r is None else ci((r['ratio'], r['ratio_lo'], r['ratio_hi'])))
            lines.append(f'| {c} | ' + ' | '.join(vals) + ' |')
    return lines + [''], rows
