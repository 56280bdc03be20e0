"""The score tables (paper Tables 4-6 and beyond): cells from transfer.json, markdown and CSV."""

from __future__ import annotations

import csv
import math
import pathlib
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ued_ros.analysis.labels import (PAPER_ALGOS, PAPER_ENVS, PAPER_TABLE, TABLE_LEVELS,
                                     _order, algo_label, env_label)
from ued_ros.analysis.stats import CellStats, cell_stats, normalisers
from ued_ros.core.levels import TRANSFER_LEVELS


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
    """The columns of ``table`` that the paper has numbers for (``analysis.paper``)."""
    from ued_ros.analysis.paper import PAPER_SCORES

    return {c for c in cols if not c.variant and any(
        (table, c.env, a) in PAPER_SCORES for a in PAPER_ALGOS)}


def tables_markdown(t: ScoreTables, paper: bool = False) -> str:
    """Markdown of every table: the paper's normalised means (best per column in bold; with
    ``paper``, the paper's own number in a 'paper <env>' column beside each env it has), then
    the IQM over seeds with its 95 % stratified bootstrap CI (rliable), and the normalisers."""
    from ued_ros.analysis.paper import paper_score, paper_table_ref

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
    from ued_ros.analysis.paper import paper_score, paper_table_ref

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
