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
  :mod:`ued_ros.analysis.study` share). The markdown IQM table shows these with >= 2 seeds.
- The paper's own number (:mod:`ued_ros.analysis.paper`, Tables 4-6) beside ours, where it has one.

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

import dataclasses
import json
import math
import pathlib
import shutil
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.analysis.curves import aggregate_curves, bin_series, savgol_window, smooth
from ued_ros.analysis.figures import plot_learning_curves, plot_level_trends
from ued_ros.analysis.labels import (ALGO_LABELS, ENV_LABELS, PAPER_ALGOS, PAPER_ENVS,
                                     TABLE_LEVELS, _order)
from ued_ros.analysis.runs import (RunRecord, _node_param, _write_rows, find_runs, json_safe,
                                   load_run, provenance_lines, read_eval_curve, read_level_trace)
from ued_ros.analysis.stats import (CellStats, bootstrap_ci, cell_stats, iqm, iqm_of_runs,
                                    normalisers, run_scores, stratified_bootstrap_ci)
from ued_ros.analysis.tables import (Column, ScoreTables, _fmt, _markdown_table,
                                     _write_tables_csv, collect_transfer, score_tables,
                                     tables_markdown)
from ued_ros.core import provenance as prov

# The report's own names are build_report, Report, space_rows and training_space; the others are
# re-exported from their home modules (imported above) for callers of the one-module report.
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

PROTAGONIST = 'protagonist'
COMPETENT_RETURN: dict[str, float] = {'Hopper-v5': 2000.0}
"""Per env, the transfer return on the default level above which a seed counts as competent
(the report's 'seeds that hop' line). Hopper: standing still for a 1,000-step episode earns
about 1,000 (healthy reward 1 per step), so a mean above 2,000 needs forward hopping (published
SAC curves reach ~2,160 at 300k steps). Envs without a value get no line."""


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


def _level_mean(level: Mapping[str, Any]) -> float:
    """A transfer level's mean return (of its rollouts' returns where it lists them)."""
    returns = level.get('returns')
    return float(np.mean(returns)) if returns else float(level['mean'])


def competence_lines(algos: Sequence[str], envs: Sequence[str], runs: Sequence[RunRecord],
                     transfer_of: Mapping[pathlib.Path, Mapping[str, Any]]) -> list[str]:
    """Per env of :data:`COMPETENT_RETURN`: for each algorithm, how many of its seeds have a
    transfer mean on the default level above the threshold (of the seeds with a transfer
    result)."""
    lines: list[str] = []
    for env in envs:
        if env not in COMPETENT_RETURN:
            continue
        bar = COMPETENT_RETURN[env]
        cells = []
        for algo in algos:
            means = [_level_mean(transfer_of[r.path]['levels']['default']) for r in runs
                     if r.env == env and r.algo == algo and r.path in transfer_of
                     and 'default' in transfer_of[r.path].get('levels', {})]
            if means:
                cells.append(f'{ALGO_LABELS.get(algo, algo)} {sum(m > bar for m in means)} of '
                             f'{len(means)}')
        if cells:
            verb = 'hop' if env.startswith('Hopper') else 'are competent'
            lines.append(f'- {env}: seeds that {verb} (transfer mean on the default level '
                         f'> {bar:,.0f}): {"; ".join(cells)}.')
    return lines + [''] if lines else []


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
                        'seconds': r.training_seconds, 'attempts': r.attempts,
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
    from ued_ros.analysis.transfer import load_transfer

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
                         'seconds': '' if r.training_seconds is None else r.training_seconds,
                         'attempts': r.attempts,
                         'final_eval_return': _final_eval(r, role),
                         'transfer_default_mean': t_default, 'path': str(r.path)})
    files.append(_write_rows(out / 'runs.csv', run_rows, tuple(run_rows[0]) if run_rows
                             else ('name',)))
    prov_lines, prov_warnings = provenance_lines(used)
    from ued_ros.analysis import study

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
                          extra, competence_lines(tables.algos, tables.envs, used, transfer_of))
    from ued_ros.analysis.deploy_eval import gap_section, report_section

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
    from ued_ros.analysis import robustness

    rob_md, rob_rows, rob_files = robustness.report_section(
        [(r.env, r.algo, r.path) for r in used], out, role, tables.normalisers, confidence,
        n_resamples, seed)
    if rob_rows:
        md += '\n'.join(['', *rob_md])
        files += [*rob_files, _write_rows(out / 'robustness.csv', rob_rows, tuple(rob_rows[0]))]
    from ued_ros.analysis import sfl_diagnosis

    sfl_md, sfl_rows = sfl_diagnosis.report_section([(r.env, r.algo, r.path) for r in used])
    if sfl_rows:
        md += '\n'.join(['', *sfl_md])
        files.append(_write_rows(out / 'sfl_diagnosis.csv', sfl_rows, tuple(sfl_rows[0])))
    md += '\n'.join(['', *study_part.markdown])
    md += '\n'.join(['', '## Provenance', ''] + [f'- **warning:** {w}' for w in prov_warnings]
                     + [f'- `{line}`' for line in prov_lines] + [''])
    (out / 'report.md').write_text(md)
    files.insert(0, out / 'report.md')
    return Report(out, files, tables, used, skipped, prov_lines, prov_warnings)


def _report_markdown(title: str, tables: ScoreTables, used: Sequence[RunRecord],
                     skipped: Sequence[tuple[RunRecord, str]], run_rows: Sequence[dict],
                     fig1: pathlib.Path, trend_figs: Sequence[pathlib.Path],
                     out: pathlib.Path, extra: 'Mapping[str, Any] | None',
                     competence: Sequence[str] = ()) -> str:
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
              '(`ued_ros.analysis.stats.stratified_bootstrap_ci`), not the `rliable` package: '
              'rliable 1.2.0 pulls arch, statsmodels, pandas, seaborn, formulaic, patsy and '
              'absl-py (~170 MB the project does not otherwise need) and, as pip resolves it '
              'today (pandas 3), fails on import (arch 7.2 vs pandas 3); where it imports '
              '(pandas < 3) `test/unit/test_rliable_agreement.py` checks that it gives the '
              'same IQM and probability of improvement as this code, and the same CIs to '
              'Monte Carlo error (skipped, saying why, where rliable is absent). The mean\'s '
              'CI resamples seeds with their '
              'rollouts (cluster bootstrap). With one seed the IQM and its CI are over that '
              'seed\'s rollouts (†) and say nothing about seed variation.', '',
              '## Score tables', '', tables_markdown(tables, paper=True), '',
              *competence,
              '## Learning curves (Figure 1)', '', f'![learning curves]({fig1.name})', '',
              '## Level parameter trends (Figure 2)', '']
    lines += [f'![{p.stem}]({p.name})' for p in trend_figs] + ['']
    lines += ['## Runs', '', 'Exact configuration of every run: `configs/<run>.run.json` and '
              '`configs/<run>.params.yaml` (copies), `manifest.json` (paths).', '']
    rows = [[r['name'], r['state'], f'{r["steps"]}',
             _fmt(float(r['seconds']), 0) if r['seconds'] != '' else '', f'{r["attempts"]}',
             _fmt(r['final_eval_return'], 1),
             _fmt(float(r['transfer_default_mean']), 1) if r['transfer_default_mean'] != ''
             else '—'] for r in run_rows]
    lines += _markdown_table(['run', 'state', 'steps', 'training s', 'attempts',
                              'final eval return', 'transfer default mean'], rows) + ['']
    if any(r['attempts'] > 1 for r in run_rows):
        lines += ['Training s: wall seconds summed over a run\'s attempts (its start and every '
                  'resume); an attempt stopped without a status.json counts to its last logged '
                  'record.', '']
    if skipped:
        lines += ['Left out of tables / figures:', '']
        lines += [f'- `{r.name}`: {why}' for r, why in skipped] + ['']
    return '\n'.join(lines)
