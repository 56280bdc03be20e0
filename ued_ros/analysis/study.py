"""The study sections of a report: probability of improvement, the paper's claims checked,
schedule and gradient updates, and the study's wall time and machine load.

Pure Python (numpy, scipy): no rclpy. :func:`build` is what ``ued-ros report`` (through
:func:`ued_ros.analysis.report.build_report`) writes after the robustness section.

Statistics (rliable's method, Agarwal et al. 2021, computed with ``scipy.stats.bootstrap``
through :func:`ued_ros.analysis.stats.stratified_bootstrap_ci`; the ``rliable`` package itself
is not a dependency: rliable 1.2.0 pulls arch, statsmodels, pandas, seaborn, formulaic, patsy
and absl-py, about 170 MB the project does not otherwise need, and as pip resolves it today
(pandas 3) its import fails in arch 7.2; with pandas < 3 it gives the same IQM, probability of
improvement and CIs as this code, to Monte Carlo error: ``test/unit/test_rliable_agreement.py``,
skipped where rliable does not import):

- A **run's score** in a cell is the mean of its normalised rollouts; a cell's runs are its
  seeds (:func:`ued_ros.analysis.stats.run_scores`).
- **Probability of improvement** P(X > Y) on one task (a level of one env) is the probability
  that a random run of X scores higher than a random run of Y, ties counting 1/2 (the
  Mann-Whitney U statistic over n_X x n_Y); over several tasks it is the mean of the per-task
  values. Its 95 % CI is the percentile interval of the stratified bootstrap that resamples
  the runs of X and of Y independently, task by task (rliable's
  ``StratifiedIndependentBootstrap``).
- **Spread** of a cell is the sample standard deviation (ddof 1) of its run scores, i.e.
  the seed-to-seed spread; its CI (and that of a difference of two spreads) comes from the
  same stratified bootstrap over seeds.

Verdict rule of a claim (:func:`verdict`; ``rule`` of :data:`CLAIM_RULES` in the report):

- 'X best on tasks T' (against rivals R, every other algorithm unless the paper names them):
  for every Y in R, P(X > Y) over T with its 95 % CI. **supported** when every CI lies above
  0.5; **contradicted** when some CI lies below 0.5 (a rival is reliably better); otherwise
  **not resolvable at this scale**.
- 'X lowest': the mirror image (supported: every CI below 0.5; contradicted: some CI above).
- 'X narrowest spread': for every Y in R the difference spread(Y) - spread(X) with its CI:
  supported when every CI lies above 0; contradicted when some CI lies below 0.
- Too few seeds: not resolvable. A comparison of X and Y needs enough seeds that even a
  complete separation of their seeds could not be chance at the 95 % level, i.e. the exact
  Mann-Whitney probability 1 / C(n_X + n_Y, n_X) of a complete separation under no difference
  must be below 2.5 % (:func:`seeds_can_separate`: 4 + 4 or 3 + 5 seeds and more; 2 + 3 seeds
  give 10 %, and their bootstrap CI collapses to [0, 0] on a complete separation). Missing
  algorithms or fewer than 2 seeds in a cell: not resolvable either. The CIs are per
  comparison, 95 % each, with no multiple-comparison correction (a conjunction over rivals is
  only stricter). The IQM rank of X and whether its CI clears the runner-up's are shown
  beside the verdict (descriptive, not part of the rule).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.analysis.paper import PAPER_CLAIMS, PAPER_CONFIG, Claim, paper_score, paper_table_ref
from ued_ros.analysis.stats import (_spread_alone, _spread_gap, poi_ci, poi_statistic,
                                    probability_of_improvement, seeds_can_separate, spread,
                                    stratified_bootstrap_ci)

__all__ = ['CLAIM_RULES', 'CONTRADICTED', 'SUPPORTED', 'UNRESOLVED', 'ClaimResult',
           'StudySection', 'build', 'check_claims', 'poi_ci', 'poi_rows', 'poi_statistic',
           'probability_of_improvement', 'read_sweep_invocations', 'seeds_can_separate',
           'spread', 'update_counts', 'verdict']

SUPPORTED = 'supported'
CONTRADICTED = 'contradicted'
UNRESOLVED = 'not resolvable at this scale'
POI_LEVELS = ('default', 'level1', 'level2', 'level3')
"""The tasks of the probability-of-improvement table (each alone, then all four together)."""
CLAIM_RULES: dict[str, str] = {
    'best': 'P(X > Y) over the levels, 95 % CI, for every rival Y: supported if every CI > '
            '0.5, contradicted if some CI < 0.5, else not resolvable',
    'worst': 'P(X > Y) over the levels, 95 % CI, for every rival Y: supported if every CI < '
             '0.5, contradicted if some CI > 0.5, else not resolvable',
    'narrowest': 'spread = std (ddof 1) of the seed scores; spread(Y) - spread(X), 95 % CI, for '
                 'every rival Y: supported if every CI > 0, contradicted if some CI < 0, else '
                 'not resolvable',
}
"""The verdict rule of each claim kind, as the report prints it."""


def verdict(intervals: Sequence[tuple[float, float]], threshold: float,
            higher: bool = True) -> str:
    """The verdict of 'the statistic is above (``higher``) / below ``threshold`` for every
    rival', from each rival's 95 % CI ``(lo, hi)``.

    Supported when every CI lies on the claimed side of ``threshold``; contradicted when some
    CI lies entirely on the other side; otherwise (or with no rival, or a NaN bound) not
    resolvable at this scale.
    """
    if not intervals or any(not (math.isfinite(lo) and math.isfinite(hi))
                            for lo, hi in intervals):
        return UNRESOLVED
    if higher:
        if all(lo > threshold for lo, _ in intervals):
            return SUPPORTED
        if any(hi < threshold for _, hi in intervals):
            return CONTRADICTED
    else:
        if all(hi < threshold for _, hi in intervals):
            return SUPPORTED
        if any(lo > threshold for lo, _ in intervals):
            return CONTRADICTED
    return UNRESOLVED


# ------------------------------------------------------------------------------- claims
@dataclass
class ClaimResult:
    """One claim checked on one environment."""

    claim: Claim
    env: str
    verdict: str
    numbers: str
    """The comparison statistics behind the verdict, one string (the report's cell)."""
    paper: str = ''
    """What the paper's own table says for this env ('' where it has no table)."""
    details: list[dict[str, Any]] = field(default_factory=list)
    """One row per rival: statistic, CI (claims.csv)."""


def _scores(tables: Any, level: str, env: str, algo: str) -> tuple[np.ndarray, str]:
    """Run scores of a cell: normalised where the env has a normaliser, else raw."""
    from ued_ros.analysis.tables import Column

    key = (level, Column(env), algo)
    if key not in tables.raw or tables.raw[key] is None:
        return np.zeros(0), ''
    norm = tables.normalised.get(key)
    cell, unit = (norm, 'normalised') if norm is not None else (tables.raw[key], 'raw')
    return np.asarray(cell.run_scores, np.float64), unit


def _paper_algos(tables: Any) -> list[str]:
    return [a for a in tables.algos if '@' not in a]


def _iqm_ci(tasks: Sequence[np.ndarray], confidence: float, n_resamples: int,
            seed: int) -> tuple[float, float, float]:
    from ued_ros.analysis.stats import iqm_of_runs, stratified_bootstrap_ci

    point = float(iqm_of_runs(*tasks))
    return (point, *stratified_bootstrap_ci(tasks, iqm_of_runs, confidence, n_resamples, seed))


def _f(v: float, digits: int = 2) -> str:
    return f'{v:.{digits}f}' if v is not None and math.isfinite(v) else 'n/a'


def _ci(lo: float, hi: float, digits: int = 2) -> str:
    return f'[{_f(lo, digits)}, {_f(hi, digits)}]'


def _paper_text(claim: Claim, env: str) -> str:
    """The paper's own numbers for a claim on ``env`` (Tables 4-6), or ''."""
    from ued_ros.analysis.labels import PAPER_ALGOS, algo_label

    if claim.kind == 'narrowest' or not all(paper_score(lv, env, claim.algo) is not None
                                            for lv in claim.levels):
        return ''
    parts = []
    for level in claim.levels:
        by_algo = {a: paper_score(level, env, a) for a in PAPER_ALGOS}
        ranked = sorted(by_algo, key=lambda a: -by_algo[a])
        top = ranked[0] if claim.kind == 'best' else ranked[-1]
        rank = ranked.index(claim.algo) + 1
        parts.append(f'{paper_table_ref(level)}: {algo_label(claim.algo)} '
                     f'{by_algo[claim.algo]:.2f} (rank {rank} of {len(ranked)}; '
                     f'{"top" if claim.kind == "best" else "bottom"} {algo_label(top)} '
                     f'{by_algo[top]:.2f})')
    return '; '.join(parts)


def check_claims(tables: Any, claims: Sequence[Claim] = PAPER_CLAIMS, confidence: float = 0.95,
                 n_resamples: int = 5000, seed: int = 0) -> list[ClaimResult]:
    """Every claim on every env of ``tables`` it applies to (see the module doc's rule)."""
    from ued_ros.analysis.labels import algo_label

    out = []
    algos = _paper_algos(tables)
    for claim in claims:
        for env in tables.envs:
            if claim.envs and env not in claim.envs:
                continue
            rivals = [a for a in (claim.rivals or algos) if a != claim.algo]
            tasks = {a: [_scores(tables, lv, env, a)[0] for lv in claim.levels]
                     for a in [claim.algo, *rivals]}
            missing = [a for a, ts in tasks.items() if a not in algos
                       or any(t.size == 0 for t in ts)]
            # Seeds of each algorithm present: its fewest over the claim's levels.
            seeds = {a: min(t.size for t in ts) for a, ts in tasks.items() if a not in missing}
            few = [a for a, n in seeds.items() if n < 2]
            paper = _paper_text(claim, env)
            if claim.algo in missing:
                out.append(ClaimResult(claim, env, UNRESOLVED,
                                       f'no runs of {algo_label(claim.algo)}', paper))
                continue
            present = [a for a in rivals if a not in missing]
            details = []
            intervals = []
            if claim.kind in ('best', 'worst'):
                for y in present:
                    p, lo, hi = poi_ci(tasks[claim.algo], tasks[y], confidence, n_resamples,
                                       seed)
                    intervals.append((lo, hi))
                    details.append({'rival': y, 'statistic': f'P({claim.algo} > {y})',
                                    'value': p, 'lo': lo, 'hi': hi})
                iqms = {a: _iqm_ci(tasks[a], confidence, n_resamples, seed)
                        for a in [claim.algo, *present]}
                ranked = sorted(iqms, key=lambda a: -iqms[a][0])
                if claim.kind == 'worst':
                    ranked = ranked[::-1]
                rank = ranked.index(claim.algo) + 1
                rival = next((a for a in ranked if a != claim.algo), None)
                x = iqms[claim.algo]
                if rival is None:
                    sep = ''
                else:
                    r = iqms[rival]
                    where = ('above' if x[1] > r[2] else 'below' if x[2] < r[1]
                             else 'overlapping')
                    sep = (f'; IQM rank {rank} of {len(ranked)} '
                           f'({"highest" if claim.kind == "best" else "lowest"} first): '
                           f'{algo_label(claim.algo)} {_f(x[0])} {_ci(x[1], x[2])}, '
                           f'{"best" if claim.kind == "best" else "lowest"} rival '
                           f'{algo_label(rival)} {_f(r[0])} {_ci(r[1], r[2])}: CI {where} '
                           f'the rival\'s')
                pois = ', '.join(f'{algo_label(d["rival"])} {_f(d["value"])} '
                                 f'{_ci(d["lo"], d["hi"])}' for d in details)
                numbers = f'P({algo_label(claim.algo)} > Y): {pois}{sep}'
                v = verdict(intervals, 0.5, higher=claim.kind == 'best')
            else:
                x = tasks[claim.algo][0]
                sx = stratified_bootstrap_ci([x], _spread_alone, confidence, n_resamples, seed)
                parts = [f'spread {algo_label(claim.algo)} '
                         f'{_f(spread(x) if x.size > 1 else math.nan, 3)} {_ci(*sx, 3)}']
                for y in present:
                    ys = tasks[y][0]
                    gap = _spread_gap(x, ys) if x.size > 1 and ys.size > 1 else math.nan
                    lo, hi = stratified_bootstrap_ci([x, ys], _spread_gap, confidence,
                                                     n_resamples, seed)
                    intervals.append((lo, hi))
                    details.append({'rival': y, 'statistic': f'spread({y}) - spread'
                                    f'({claim.algo})', 'value': gap, 'lo': lo, 'hi': hi})
                    sy = spread(ys) if ys.size > 1 else math.nan
                    parts.append(f'{algo_label(y)} {_f(sy, 3)} (gap {_f(gap, 3)} '
                                 f'{_ci(lo, hi, 3)})')
                numbers = '; '.join(parts)
                v = verdict(intervals, 0.0, higher=True)
            notes = []
            if missing:
                notes.append(f'no runs of {", ".join(algo_label(a) for a in missing)}')
                v = UNRESOLVED if v == SUPPORTED else v
            n_x = seeds[claim.algo]
            thin = [y for y in present if not seeds_can_separate(n_x, seeds[y], confidence)]
            if thin and v != UNRESOLVED:
                notes.append(
                    f'{v} by the CIs alone, but with {n_x} seed(s) of '
                    f'{algo_label(claim.algo)} against '
                    + ', '.join(f'{seeds[y]} of {algo_label(y)}' for y in thin)
                    + ' even a complete separation can be chance (exact probability >= 2.5 %): '
                    'not resolvable before 4 + 4 or 3 + 5 seeds')
                v = UNRESOLVED
            if few:
                notes.append(f'fewer than 2 seeds: {", ".join(algo_label(a) for a in few)}')
            if notes:
                numbers += ' (' + '; '.join(notes) + ')'
            out.append(ClaimResult(claim, env, v, numbers, paper, details))
    return out


# ------------------------------------------------------------------------------- tables
def poi_rows(tables: Any, confidence: float = 0.95, n_resamples: int = 5000,
             seed: int = 0) -> list[dict[str, Any]]:
    """P(X > DR) per env, algorithm and level, and over all four levels ('all')."""
    rows = []
    for env in tables.envs:
        for algo in tables.algos:
            base, at, space = algo.partition('@')
            ref = 'dr' + (f'@{space}' if at else '')
            if base == 'dr' or ref not in tables.algos:
                continue
            x = {lv: _scores(tables, lv, env, algo)[0] for lv in POI_LEVELS}
            y = {lv: _scores(tables, lv, env, ref)[0] for lv in POI_LEVELS}
            for task in (*POI_LEVELS, 'all'):
                levels = POI_LEVELS if task == 'all' else (task,)
                if any(x[lv].size == 0 or y[lv].size == 0 for lv in levels):
                    continue
                p, lo, hi = poi_ci([x[lv] for lv in levels], [y[lv] for lv in levels],
                                   confidence, n_resamples, seed)
                rows.append({'env': env, 'algo': algo, 'versus': ref, 'task': task,
                             'seeds_x': min(x[lv].size for lv in levels),
                             'seeds_y': min(y[lv].size for lv in levels),
                             'poi': p, 'lo': lo, 'hi': hi})
    return rows


def _poi_markdown(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    from ued_ros.analysis.labels import algo_label, env_label
    from ued_ros.analysis.tables import _markdown_table

    lines = []
    for env in dict.fromkeys(r['env'] for r in rows):
        mine = [r for r in rows if r['env'] == env]
        table = []
        for algo in dict.fromkeys(r['algo'] for r in mine):
            cells = {r['task']: r for r in mine if r['algo'] == algo}
            table.append([f'{algo_label(algo)} > {algo_label(cells[next(iter(cells))]["versus"])}']
                         + [f'{_f(c["poi"])} {_ci(c["lo"], c["hi"])}' if c else '—'
                            for c in (cells.get(t) for t in (*POI_LEVELS, 'all'))])
        lines += [f'**{env}** ({env_label(env)})', '']
        lines += _markdown_table(['P(X > DR)', 'default', 'level 1', 'level 2', 'level 3',
                                  'all four levels'], table) + ['']
    return lines


# ------------------------------------------------------------------------------- updates
def _checkpoint_counts(path: pathlib.Path) -> 'dict[str, Any] | None':
    from ued_ros.core import checkpoint

    try:
        state = checkpoint.load(path)
        agent = state.get('agent') or {}
        sched = agent.get('schedule') or {}
        return {'env_steps': int(state['steps']), 'updates': int(state['updates_run']),
                'learn_steps': int(sched['steps']) if 'steps' in sched else None,
                'source': 'checkpoint'}
    except (ValueError, KeyError, TypeError, OSError):
        return None


def _episodes_learn_steps(run: pathlib.Path, role: str) -> 'tuple[int | None, int]':
    """The summed lengths of the learn = 1 episodes of episodes.csv (None without the file) and
    how many such rows had an unreadable length and were left out (warned once per file)."""
    import csv

    path = run / 'logs' / role / 'episodes.csv'
    if not path.is_file():
        return None, 0
    total = skipped = 0
    with open(path, newline='') as f:
        for row in csv.DictReader(f):
            if str(row.get('learn', '1')).strip() in ('1', 'True', 'true'):
                try:
                    total += int(float(row.get('length') or 0))
                except ValueError:
                    skipped += 1
    if skipped:
        warnings.warn(f'{path}: {skipped} learn = 1 episode row(s) with an unreadable length '
                      'left out of the learning-step count', stacklevel=2)
    return total, skipped


def _expected_updates(sac: Mapping[str, Any], learn_steps: 'int | None') -> 'int | None':
    from ued_ros.core.sac.agent import UpdateSchedule

    try:
        sched = UpdateSchedule(int(sac['learning_starts']), int(sac['update_interval']),
                               int(sac['updates_per_interval']))
    except (KeyError, TypeError, ValueError):
        return None
    return None if learn_steps is None else sched.advance(int(learn_steps))


def update_counts(run: Any, transfer: 'Mapping[str, Any] | None' = None,
                  role: str = 'protagonist') -> list[dict[str, Any]]:
    """Env steps, learning steps (transitions stored for training) and gradient updates of
    each role of ``run`` (a :class:`~ued_ros.analysis.runs.RunRecord`).

    The policy node counts both in its checkpoint (``steps``, ``updates_run``; the update
    schedule's step counter counts the stored, ``learn = 1`` steps); a run whose checkpoint
    cannot be read falls back to its transfer.json (``checkpoint_steps``, ``updates_run``, the
    protagonist only) and to the learn = 1 episode lengths of episodes.csv (complete episodes
    only: marked '≈'; ``learn_steps_rows_skipped`` counts its rows with an unreadable length,
    which are left out and warned about).
    """
    sac = _sac(run)
    rows = []
    for r in run.roles:
        counts = _checkpoint_counts(run.path / 'checkpoints' / f'policy_{r}.pt')
        if counts is None and r == role and transfer and 'updates_run' in transfer:
            counts = {'env_steps': transfer.get('checkpoint_steps'),
                      'updates': transfer.get('updates_run'), 'learn_steps': None,
                      'source': 'transfer.json'}
        if counts is None:
            counts = {'env_steps': None, 'updates': None, 'learn_steps': None, 'source': 'none'}
        approx = False
        counts['learn_steps_rows_skipped'] = 0
        if counts['learn_steps'] is None:
            counts['learn_steps'], counts['learn_steps_rows_skipped'] = \
                _episodes_learn_steps(run.path, r)
            approx = counts['learn_steps'] is not None
        rows.append({'run': run.name, 'env': run.env, 'algo': run.algo, 'seed': run.seed,
                     'role': r, **counts, 'learn_steps_approx': approx,
                     'expected_updates': _expected_updates(sac, counts['learn_steps'])})
    return rows


def _sac(run: Any) -> dict[str, Any]:
    """The run's policy ``sac.*`` parameters that set the schedule and the replay buffer."""
    names = ('learning_starts', 'update_interval', 'updates_per_interval', 'batch_size',
             'buffer_size')
    return {n: run.policy_param(f'sac.{n}') for n in names}


def _settings(run: Any) -> dict[str, Any]:
    from ued_ros.analysis.runs import _node_param

    sac = _sac(run)
    algo_cfg = {n: _node_param(run.path, 'teacher', f'algo_config.{n}')
                for n in ('capacity', 'min_fill_ratio', 'replay_prob')}
    return {'learning_starts': sac.get('learning_starts'),
            'update_interval': sac.get('update_interval'),
            'updates_per_interval': sac.get('updates_per_interval'),
            'batch_size': sac.get('batch_size'), 'replay_size': sac.get('buffer_size'),
            'level_buffer': algo_cfg.get('capacity'),
            'min_fill_ratio': algo_cfg.get('min_fill_ratio'),
            'replay_prob': algo_cfg.get('replay_prob'), 'num_envs': run.num_envs,
            'steps': run.steps}


_SETTING_LABELS = (('steps', 'env steps'), ('num_envs', 'env slots'),
                   ('learning_starts', 'learning_starts'), ('update_interval', 'update_interval'),
                   ('updates_per_interval', 'updates_per_interval'), ('batch_size', 'batch'),
                   ('replay_size', 'replay size'), ('level_buffer', 'level buffer capacity'),
                   ('min_fill_ratio', 'min_fill_ratio'), ('replay_prob', 'replay_prob'))
_PAPER_SETTINGS = {'steps': PAPER_CONFIG['steps'], 'num_envs': PAPER_CONFIG['processes'],
                   'update_interval': PAPER_CONFIG['update_interval'],
                   'updates_per_interval': PAPER_CONFIG['updates_per_interval'],
                   'batch_size': PAPER_CONFIG['batch_size'],
                   'replay_size': PAPER_CONFIG['replay_buffer_size'],
                   'level_buffer': PAPER_CONFIG['level_buffer_size']}


def _value_text(values: Sequence[Any]) -> str:
    uniq = list(dict.fromkeys('—' if v is None else f'{v:g}' if isinstance(v, float)
                              else str(v) for v in values))
    return ' / '.join(uniq)


def _schedule_markdown(runs: Sequence[Any], counts: Sequence[Mapping[str, Any]]) -> list[str]:
    from ued_ros.analysis.labels import algo_label
    from ued_ros.analysis.tables import _markdown_table

    from ued_ros.analysis.labels import PAPER_ALGOS, _order

    algos = list(_order({r.algo for r in runs}, PAPER_ALGOS))
    settings = {a: [_settings(r) for r in runs if r.algo == a] for a in algos}
    header = ['setting', *[algo_label(a) for a in algos], 'paper (Table 2)']
    rows = [[label, *[_value_text([s[key] for s in settings[a]]) for a in algos],
             _value_text([_PAPER_SETTINGS[key]]) if key in _PAPER_SETTINGS else '']
            for key, label in _SETTING_LABELS]
    lines = ['## Schedule and updates', '',
             'Update schedule and buffers from each run\'s params.yaml (policy `sac.*`, '
             'teacher `algo_config.*`; values that differ between seeds are separated by /; '
             '— = not a setting of that algorithm). An update phase of `updates_per_interval` '
             'gradient updates is due each time the *stored* (learn = 1) steps reach a '
             'multiple of `update_interval` at or after `learning_starts`: PLR⊥, ACCEL and '
             'REPAIRED store no steps of newly generated levels, SFL none of its scoring '
             'rollouts (env steps - stored steps = its scoring steps), so they make fewer '
             'updates for the same env steps.', '']
    lines += _markdown_table(header, rows) + ['']
    by_algo: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for c in sorted(counts, key=lambda c: (algos.index(c['algo']) if c['algo'] in algos
                                           else len(algos), c['role'])):
        by_algo.setdefault((c['algo'], c['role']), []).append(c)

    def mean(cs: Sequence[Mapping[str, Any]], key: str) -> float:
        vals = [float(c[key]) for c in cs if c.get(key) is not None]
        return float(np.mean(vals)) if vals else math.nan

    rows = []
    for (algo, role), cs in by_algo.items():
        steps, learn, upd = mean(cs, 'env_steps'), mean(cs, 'learn_steps'), mean(cs, 'updates')
        rows.append([algo_label(algo), role, str(len(cs)), _f(steps, 0), _f(learn, 0),
                     _f(learn / steps if steps else math.nan, 3), _f(upd, 0),
                     _f(upd / steps if steps else math.nan, 3)])
    lines += ['Per algorithm and role: mean over seeds of the env steps, the stored (learn = 1) '
              'steps and the gradient updates the policy actually made (its checkpoint\'s '
              'counters).', '']
    lines += _markdown_table(['algorithm', 'role', 'seeds', 'env steps', 'stored steps',
                              'stored / env', 'gradient updates', 'updates / env step'],
                             rows) + ['']
    rows = []
    for c in counts:
        def n(key: str) -> str:
            return '—' if c.get(key) is None else f'{int(c[key])}'
        learn = ('≈' if c['learn_steps_approx'] else '') + n('learn_steps')
        ok = c['expected_updates'] is None or c['updates'] is None or \
            int(c['expected_updates']) == int(c['updates'])
        rows.append([c['run'], c['role'], n('env_steps'), learn, n('updates'),
                     n('expected_updates') + ('' if ok else ' (differs)'), c['source']])
    lines += ['Per run (`expected` = the schedule applied to the stored steps; a difference '
              'means updates were skipped, e.g. while a resumed replay buffer refilled):', '']
    lines += _markdown_table(['run', 'role', 'env steps', 'stored steps', 'gradient updates',
                              'expected', 'counted in'], rows) + ['']
    return lines


# ------------------------------------------------------------------------------- manifest
def read_sweep_invocations(path: pathlib.Path) -> list[dict[str, Any]]:
    """The invocations a sweep.json records: its ``invocations`` list (each with ``started``,
    ``wall_s`` and a ``load`` sample), plus the last invocation itself when it ended without
    writing its end (killed) or the file predates the list (one entry, ``load`` None)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(data, dict):
        return []
    out = [dict(i) for i in data.get('invocations') or [] if isinstance(i, dict)]
    if data.get('started') and data['started'] not in {i.get('started') for i in out}:
        out.append({'started': data['started'], 'wall_s': data.get('wall_s'), 'load': None,
                    'note': '' if data.get('wall_s') is not None else 'no end recorded'})
    return out


def _wall(invocation: Mapping[str, Any]) -> float:
    w = invocation.get('wall_s')
    return float(w) if isinstance(w, (int, float)) else math.nan


def _load_text(load: 'Mapping[str, Any] | None') -> str:
    if not load:
        return 'not recorded'
    return (f'1-min load min {_f(load.get("min"), 1)} / mean {_f(load.get("mean"), 1)} / '
            f'max {_f(load.get("max"), 1)} over {load.get("samples", "?")} samples (start '
            f'{_f((load.get("start") or [math.nan])[0], 1)}, end '
            f'{_f((load.get("end") or [math.nan])[0], 1)}; {load.get("cpus", "?")} CPUs)')


def _study_manifest(runs: Sequence[Any], transfer_of: Mapping[Any, Mapping[str, Any]]
                    ) -> dict[str, Any]:
    from ued_ros.core import provenance as prov

    sweeps = {}
    for r in runs:
        path = r.path.parent.parent / 'sweep.json'
        if path.is_file() and str(path) not in sweeps:
            sweeps[str(path)] = read_sweep_invocations(path)
    train_s = [r.training_seconds for r in runs if r.training_seconds is not None]
    eval_s = [float(t['seconds']) for t in transfer_of.values()
              if isinstance(t.get('seconds'), (int, float))]
    walls = [w for invs in sweeps.values() for w in map(_wall, invs) if math.isfinite(w)]
    commands = {}
    for r in runs:
        p = r.path / 'command.txt'
        commands[r.name] = p.read_text().strip() if p.is_file() else None
    packages: dict[str, list[str]] = {}
    for r in runs:
        for name, version in ((r.provenance or {}).get('packages') or {}).items():
            if str(version) not in packages.setdefault(name, []):
                packages[name].append(str(version))
    try:
        load_now = list(os.getloadavg())
    except OSError:
        load_now = None
    return {'runs': len(runs), 'train_seconds_sum': sum(train_s),
            'train_seconds_runs': len(train_s), 'transfer_eval_seconds_sum': sum(eval_s),
            'sweeps': sweeps, 'sweep_wall_s_sum': sum(walls) if walls else None,
            'commits': sorted({c for r in runs for c in r.commits}),
            'packages': packages, 'commands': commands,
            'report_load': {'loadavg': load_now, 'cpus': os.cpu_count(),
                            'at': time.strftime('%Y-%m-%dT%H:%M:%S%z')},
            'report_host': prov.host_info()}


def _manifest_markdown(m: Mapping[str, Any]) -> list[str]:
    lines = ['## Manifest (study)', '',
             f'- Training time: {_f(m["train_seconds_sum"] / 3600, 2)} h summed over '
             f'{m["train_seconds_runs"]} of {m["runs"]} runs (each over its attempts: start and '
             f'resumes); transfer '
             f'evaluation {_f(m["transfer_eval_seconds_sum"] / 60, 1)} min (transfer.json).']
    if m['sweeps']:
        for path, invs in m['sweeps'].items():
            walls = [_wall(i) for i in invs]
            ended = [w for w in walls if not math.isnan(w)]
            if not ended:  # every invocation stopped from outside (e.g. at a session's end)
                total = 'wall time not recorded (no invocation recorded its end)'
            else:
                partial = sum(1 for i, w in zip(invs, walls)
                              if not math.isnan(w) and 'interrupted' in i
                              and i['interrupted'] is None)
                total = (f'wall time {_f(sum(ended) / 3600, 2)} h' + (
                    '' if len(ended) == len(walls) else
                    f' over the {len(ended)} that recorded a wall time') + (
                    f' ({partial} of them to their last progress summary: stopped from '
                    'outside)' if partial else ''))
            lines.append(f'- `{path}`: {len(invs)} invocation(s), {total}')
            for i, wall in zip(invs, walls):
                lines.append(f'  - started {i.get("started")}: wall {_f(wall, 0)} s'
                             f'{", " + i["note"] if i.get("note") else ""}; machine load: '
                             f'{_load_text(i.get("load"))}')
    else:
        lines.append('- No sweep.json beside the runs: sweep wall time and machine load were '
                     'not recorded (runs started by hand).')
    load = m['report_load']
    lines.append(f'- Machine load while this report was written: '
                 f'{" / ".join(_f(x, 1) for x in load["loadavg"]) if load["loadavg"] else "n/a"}'
                 f' (1/5/15 min) on {load["cpus"]} CPUs.')
    lines.append(f'- Commits: {", ".join(c[:12] for c in m["commits"]) or "unknown"}.')
    pk = ', '.join(f'{k} {"/".join(v)}' for k, v in m['packages'].items())
    lines.append(f'- Package versions of the runs: {pk or "not recorded"}.')
    cmds = [c for c in m['commands'].values() if c]
    lines.append(f'- Commands: {len(cmds)} of {m["runs"]} runs have command.txt (all in '
                 '`manifest.json`, key `study.commands`)'
                 # command.txt has a line per attempt (start, resumes): the first is the run's
                 + (f'; e.g. `{cmds[0].splitlines()[0]}`' if cmds else '') + '.')
    return lines + ['']


# ------------------------------------------------------------------------------- the section
@dataclass
class StudySection:
    """What :func:`build` computed and wrote."""

    markdown: list[str]
    files: list[pathlib.Path]
    manifest: dict[str, Any]
    claims: list[ClaimResult]
    poi: list[dict[str, Any]]
    counts: list[dict[str, Any]]


def _claims_markdown(results: Sequence[ClaimResult]) -> list[str]:
    from ued_ros.analysis.labels import env_label
    from ued_ros.analysis.tables import _markdown_table

    lines = ['## The paper\'s claims, checked', '',
             'Rule (written before looking at the numbers; `ued_ros/analysis/study.py`): '
             + '; '.join(f'**{k}**: {v}' for k, v in CLAIM_RULES.items())
             + '. P(X > Y): probability that a random seed of X scores above a random seed of '
             'Y (ties 1/2), averaged over the claim\'s levels, 95 % stratified bootstrap CI '
             '(seeds of X and Y resampled independently per level). Scores: normalised '
             'seed scores (mean of a seed\'s 10 rollouts). Each CI is 95 % on its own; no '
             'multiple-comparison correction.', '']
    rows = [[r.claim.text, f'§{r.claim.section}', env_label(r.env),
             ', '.join(r.claim.levels), f'**{r.verdict}**', r.numbers, r.paper or '—']
            for r in results]
    lines += _markdown_table(['claim', 'paper', 'env', 'levels', 'verdict', 'our numbers',
                              'the paper\'s own table'], rows) + ['']
    lines += ['Claims as the paper states them:', '']
    for claim in dict.fromkeys(r.claim for r in results):
        lines.append(f'- **{claim.text}** (§{claim.section}): "{claim.quote}" — {claim.note}')
    return lines + ['']


def build(tables: Any, runs: Sequence[Any], transfer_of: Mapping[Any, Mapping[str, Any]],
          out: pathlib.Path, role: str = 'protagonist', confidence: float = 0.95,
          n_resamples: int = 5000, seed: int = 0) -> StudySection:
    """Compute and write the study sections (poi.csv, claims.csv, updates.csv)."""
    from ued_ros.analysis.runs import _write_rows

    poi = poi_rows(tables, confidence, n_resamples, seed)
    claims = check_claims(tables, PAPER_CLAIMS, confidence, n_resamples, seed)
    counts = [c for r in runs for c in update_counts(r, transfer_of.get(r.path), role)]
    manifest = _study_manifest(runs, transfer_of)
    files = [_write_rows(out / 'poi.csv', poi, ('env', 'algo', 'versus', 'task', 'seeds_x',
                                                'seeds_y', 'poi', 'lo', 'hi')),
             _write_rows(out / 'claims.csv', [
                 {'claim': r.claim.key, 'env': r.env, 'verdict': r.verdict, **d}
                 for r in claims for d in (r.details or [{}])],
                 ('claim', 'env', 'verdict', 'rival', 'statistic', 'value', 'lo', 'hi')),
             _write_rows(out / 'updates.csv', counts, (
                 'run', 'env', 'algo', 'seed', 'role', 'env_steps', 'learn_steps',
                 'learn_steps_approx', 'updates', 'expected_updates', 'source'))]
    md = ['## Probability of improvement over DR', '',
          'P(X > DR) per level and over all four levels as tasks (rliable; 95 % stratified '
          'bootstrap CI, seeds of X and DR resampled independently per level). 0.5 = no '
          'difference. A CI that excludes 0.5 is evidence only with enough seeds: below 4 + 4 '
          '(or 3 + 5) seeds even a complete separation of the two sets of seeds has an exact '
          'chance probability of 2.5 % or more, and the bootstrap CI then collapses to [0, 0] '
          'or [1, 1] (the claims below take this into account).', '']
    md += _poi_markdown(poi) if poi else ['No algorithm beside DR, or no DR runs.', '']
    md += _claims_markdown(claims) if claims else []
    md += _schedule_markdown(runs, counts) if runs else []
    md += _manifest_markdown(manifest)
    return StudySection(md, files, manifest, claims, poi, counts)
