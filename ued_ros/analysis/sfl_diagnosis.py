"""SFL's diagnosis on our levels: do regret approximations track regret or success rate?

Rutherford et al. (2024, "No Regrets", section 4) score levels of a trained policy with the
regret approximations of PLR and ACCEL (positive value loss, MaxMC) and find that they rank
levels by success rate, not by regret. :func:`diagnose` repeats that for one checkpoint on a
set of levels drawn uniformly from the training box:

- *Scores* from ``episodes`` rollouts per level with actions sampled from the policy, as the
  curricula see them: positive value loss (mean max(GAE, 0), soft TD errors, the policy node's
  :func:`~ued_ros.core.episodes.score_episode`), MaxMC (the level's best return of these
  rollouts minus the mean V(s_t), :func:`ued_ros.core.scores.max_mc`) and SFL's learnability
  p (1 - p) (:mod:`ued_ros.core.teachers.sfl`, survival or threshold rule).
- *Success rate* measured on separate rollouts with the policy's mean actions (as the
  evaluations do), under the same rule (threshold: relative to the policy's own
  deterministic return on the default level).
- *Regret estimate*: the best mean deterministic return of the available policies (this one
  and the ``others``, e.g. the other curricula's checkpoints of the same env) on the level
  minus this policy's; >= 0 by construction, a lower bound of the true regret.

The table holds Spearman's rank correlation (scipy) of each score with the success rate and
with the regret estimate, over the levels where both are finite.
"""

from __future__ import annotations

import csv
import math
import pathlib
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ued_ros.core import scores as score_lib
from ued_ros.core.episodes import Episode, score_episode
from ued_ros.core.levels import Level, LevelSpace
from ued_ros.core.teachers.sfl import (auto_outcome, learnability, level_successes,
                                       relative_threshold, ScoringEpisode, success_rate)

__all__ = ['SCORES', 'TARGETS', 'PAIRS', 'LevelRow', 'sample_levels', 'rollout', 'score_level',
           'regret_estimate', 'spearman_table', 'diagnose', 'level_summary', 'table_markdown',
           'write_outputs', 'scoring_cost',
           'scoring_plan', 'DIAGNOSIS_DIR', 'report_section']

SCORES = ('positive_value_loss', 'max_mc', 'learnability')
"""Level scores compared (PLR⊥ / ACCEL, jaxued's MaxMC, SFL)."""
TARGETS = ('success_rate', 'regret')
"""What each score is correlated with."""
PAIRS: tuple[tuple[str, str], ...] = (*((sc, t) for sc in SCORES for t in TARGETS),
                                      ('positive_value_loss', 'learnability'),
                                      ('max_mc', 'learnability'))
"""The (score, target) pairs of the correlation table: every score against each target, and
the two regret scores against SFL's learnability (do they pick the same levels?)."""
SCORE_LABELS = {'positive_value_loss': 'positive value loss', 'max_mc': 'MaxMC',
                'learnability': 'learnability p(1-p)', 'success_rate': 'success rate',
                'regret': 'regret estimate'}


@dataclass
class LevelRow:
    """One level of the diagnosis."""

    index: int
    level: Level
    positive_value_loss: float = float('nan')
    max_mc: float = float('nan')
    learnability: float = float('nan')
    scoring_success: float = float('nan')
    """Success rate of the sampled-action scoring rollouts (learnability's p)."""
    success_rate: float = float('nan')
    mean_return: float = float('nan')
    """Mean deterministic return of this policy."""
    best_return: float = float('nan')
    best_policy: str = ''
    regret: float = float('nan')

    def as_dict(self) -> dict[str, Any]:
        """CSV row: the level's values then the numbers."""
        return {'level': self.index, **self.level.as_dict(),
                **{k: getattr(self, k) for k in (*SCORES, 'scoring_success', 'success_rate',
                                                 'mean_return', 'best_return', 'best_policy',
                                                 'regret')}}


def sample_levels(space: LevelSpace, n: int, seed: int) -> list[Level]:
    """``n`` levels uniform over the training box (seeded; the same set for every policy)."""
    if n < 3:
        raise ValueError(f'levels = {n}; allowed: an integer >= 3 (a rank correlation)')
    rng = np.random.default_rng(seed)
    return [space.sample(rng) for _ in range(n)]


def rollout(agent: Any, env: Any, level: Level, seed: int, deterministic: bool,
            record: bool = False) -> tuple[ScoringEpisode, 'dict[str, float] | None']:
    """One episode of ``agent`` (a SACAgent) on ``level``; with ``record`` its value scores.

    Sampled actions (``deterministic`` False) draw from the agent's own generator; the value
    scores use the soft TD errors of the actions taken (``score_episode``, raw reward units).
    """
    obs = env.reset(level, seed=seed)
    ep = Episode()
    total, n, done, te = 0.0, 0, False, False
    while not done:
        if record:
            a, lp = agent.act_with_log_prob(obs[None].astype(np.float32))
            a, lp = a[0], float(lp[0])
            ep.obs.append(np.asarray(obs, np.float32))
            ep.log_probs.append(lp)
        else:
            a = agent.act(obs, deterministic=deterministic)
        obs, r, te, tr, fault = env.step(a)
        if record:
            ep.rewards.append(float(r))
        total += float(r)
        n += 1
        done = te or tr or fault
    result = ScoringEpisode(total, bool(te), n)
    if not record:
        return result, None
    cfg = agent.config
    scores = score_episode(ep, np.asarray(obs, np.float32), bool(te), agent.value,
                           reward_scale=agent.reward_scale(), alpha=agent.alpha,
                           gamma=cfg.gamma, lam=0.95, td=cfg.value_score_td,
                           reward_clip=cfg.reward_clip if cfg.normalize_reward else math.inf)
    return result, scores


def score_level(episodes: Sequence[ScoringEpisode], value_scores: Sequence[Mapping[str, float]],
                rule: str, threshold: float = float('nan')) -> dict[str, float]:
    """Positive value loss, MaxMC, learnability and its p from one level's scoring rollouts.

    Positive value loss is the mean over episodes; MaxMC is the best return of the rollouts
    minus the mean of their mean V(s_t) (jaxued's max-return MaxMC, with the level's best
    return taken from these rollouts).
    """
    if not episodes:
        return dict.fromkeys(('positive_value_loss', 'max_mc', 'learnability',
                              'scoring_success'), float('nan'))
    pvl = float(np.mean([v['positive_value_loss'] for v in value_scores]))
    best = max(e.episode_return for e in episodes)
    mmc = score_lib.max_mc(best, [v['mean_value'] for v in value_scores])
    p = success_rate(level_successes(episodes, rule, threshold))
    return {'positive_value_loss': pvl, 'max_mc': mmc, 'learnability': learnability(p),
            'scoring_success': p}


def regret_estimate(returns: Mapping[str, Sequence[float]], policy: str
                    ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(regret, best return, best policy) per level from every policy's mean returns.

    Regret = max over the policies of their mean return on the level minus ``policy``'s (>= 0).
    """
    names = list(returns)
    if policy not in returns:
        raise ValueError(f'policy {policy!r} has no returns; allowed: {", ".join(names)}')
    table = np.array([np.asarray(returns[n], dtype=np.float64) for n in names])
    best_i = np.argmax(table, axis=0)
    best = table[best_i, np.arange(table.shape[1])]
    return best - table[names.index(policy)], best, [names[i] for i in best_i]


def spearman_table(rows: Sequence[LevelRow], env_id: str = '') -> list[dict[str, Any]]:
    """Spearman's rho (and its p-value, n) of each score with each target over the levels."""
    from scipy.stats import spearmanr

    out = []
    for s, t in PAIRS:
        x = np.array([getattr(r, s) for r in rows], dtype=np.float64)
        y = np.array([getattr(r, t) for r in rows], dtype=np.float64)
        ok = np.isfinite(x) & np.isfinite(y)
        n = int(ok.sum())
        rho, pval = float('nan'), float('nan')
        if n >= 3 and np.ptp(x[ok]) > 0 and np.ptp(y[ok]) > 0:
            res = spearmanr(x[ok], y[ok])
            rho, pval = float(res.statistic), float(res.pvalue)
        out.append({'env': env_id, 'score': s, 'target': t, 'spearman': rho,
                    'p_value': pval, 'levels': n})
    return out


def diagnose(agent: Any, make_env: Callable[[], Any], space: LevelSpace, levels: Sequence[Level],
             others: 'Mapping[str, Any] | None' = None, episodes: int = 4,
             eval_episodes: int = 3, rule: str = 'auto', threshold_fraction: float = 0.5,
             seed: int = 20_000, name: str = 'policy', progress: 'Callable | None' = None
             ) -> tuple[list[LevelRow], dict[str, Any]]:
    """Score ``levels`` for ``agent`` and measure success and regret (module docstring).

    ``others`` maps names to the other available policies' agents (for the regret estimate).
    Rollout j of every level and policy is seeded ``seed + j`` (scoring rollouts ``seed +
    1000 + j``), so the policies are compared on the same initial states.
    """
    rule = auto_outcome(space.env_id) if rule == 'auto' else rule
    if rule not in ('survival', 'threshold'):
        raise ValueError(f'rule {rule!r}; allowed: auto, survival, threshold')
    env = make_env()
    policies = {name: agent, **dict(others or {})}
    info: dict[str, Any] = {'env': space.env_id, 'rule': rule, 'levels': len(levels),
                            'episodes': episodes, 'eval_episodes': eval_episodes,
                            'policies': list(policies), 'seed': seed, 'env_steps': 0}

    def det_returns(a: Any, level: Level) -> list[ScoringEpisode]:
        eps = [rollout(a, env, level, seed + j, deterministic=True)[0]
               for j in range(eval_episodes)]
        info['env_steps'] += sum(e.length for e in eps)
        return eps

    threshold = float('nan')
    if rule == 'threshold':
        ref = det_returns(agent, space.default_level())
        info['default_return'] = float(np.mean([e.episode_return for e in ref]))
        threshold = relative_threshold(info['default_return'], threshold_fraction)
        info['threshold'] = threshold
    rows: list[LevelRow] = []
    mean_returns: dict[str, list[float]] = {n: [] for n in policies}
    try:
        for i, level in enumerate(levels):
            scoring, values = [], []
            for j in range(episodes):
                e, v = rollout(agent, env, level, seed + 1000 + j, deterministic=False,
                               record=True)
                scoring.append(e)
                values.append(v)
            info['env_steps'] += sum(e.length for e in scoring)
            row = LevelRow(i, level, **score_level(scoring, values, rule, threshold))
            for n, a in policies.items():
                eps = det_returns(a, level)
                mean_returns[n].append(float(np.mean([e.episode_return for e in eps])))
                if n == name:
                    row.success_rate = success_rate(level_successes(eps, rule, threshold))
                    row.mean_return = mean_returns[n][-1]
            rows.append(row)
            if progress is not None:
                progress(i + 1, len(levels))
    finally:
        env.close()
    regret, best, who = regret_estimate(mean_returns, name)
    for r, g, b, w in zip(rows, regret, best, who):
        r.regret, r.best_return, r.best_policy = float(g), float(b), w
    info['mean_returns'] = {n: float(np.mean(v)) for n, v in mean_returns.items()}
    return rows, info


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return 'nan' if not math.isfinite(x) else f'{x:.3f}'
    return str(x)


def level_summary(rows: Sequence[LevelRow]) -> dict[str, int]:
    """How the levels spread: success rate at 0, between, at 1; regret > 0; learnability > 0.

    A correlation is undefined (NaN) where a score or a target is the same on every level,
    e.g. success 0 everywhere, or regret 0 everywhere (this policy is the best given on each).
    """
    def count(name: str, test: Callable[[float], bool]) -> int:
        return int(sum(1 for r in rows if math.isfinite(getattr(r, name)) and
                       test(getattr(r, name))))

    return {'levels': len(rows), 'success_0': count('success_rate', lambda x: x == 0.0),
            'success_between': count('success_rate', lambda x: 0.0 < x < 1.0),
            'success_1': count('success_rate', lambda x: x == 1.0),
            'regret_positive': count('regret', lambda x: x > 0.0),
            'learnability_positive': count('learnability', lambda x: x > 0.0)}


def table_markdown(table: Sequence[Mapping[str, Any]], info: Mapping[str, Any],
                   rows: 'Sequence[LevelRow] | None' = None) -> str:
    """The correlation table as markdown, with what it was computed from."""
    limit = info.get('max_episode_steps')
    lines = [f'### {info["env"]}: Spearman rank correlation over {info["levels"]} levels', '',
             f'Policy `{info.get("checkpoint", info["policies"][0])}`; success = '
             f'{info["rule"]}' + (f' (return >= {info["threshold"]:.1f}, half the policy\'s '
                                  f'default-level return {info["default_return"]:.1f})'
                                  if info['rule'] == 'threshold' else ' (no termination)')
             + f'; scores from {info["episodes"]} sampled-action rollouts per level, success '
             f'and returns from {info["eval_episodes"]} deterministic ones; regret = best mean '
             f'return of {len(info["policies"])} policies ({", ".join(info["policies"])}) '
             'minus this one\'s' + (f'; episodes of at most {limit} steps' if limit else '')
             + '.', '',
             '| score | vs success rate | p | vs regret estimate | p | vs learnability | p |',
             '|---|---|---|---|---|---|---|']
    by = {(r['score'], r['target']): r for r in table}
    for s in SCORES:
        cells = []
        for t in (*TARGETS, 'learnability'):
            c = by.get((s, t))
            cells += ['—', '—'] if c is None else [_fmt(c['spearman']), _fmt(c['p_value'])]
        lines.append(f'| {SCORE_LABELS[s]} | ' + ' | '.join(cells) + ' |')
    if rows is not None:
        c = level_summary(rows)
        lines += ['', f'Levels: success rate 0 on {c["success_0"]}, between 0 and 1 on '
                      f'{c["success_between"]}, 1 on {c["success_1"]}; regret estimate > 0 on '
                      f'{c["regret_positive"]} (elsewhere this policy is the best given); '
                      f'learnability > 0 on {c["learnability_positive"]}. nan: the score or the '
                      'target is the same on every level, no rank correlation.']
    return '\n'.join(lines) + '\n'


def write_outputs(out: 'str | pathlib.Path', rows: Sequence[LevelRow],
                  info: Mapping[str, Any]) -> dict[str, pathlib.Path]:
    """Write ``levels.csv``, ``correlations.csv``, ``correlations.md`` and ``scatter.png``."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / f for k, f in (('levels', 'levels.csv'), ('csv', 'correlations.csv'),
                                      ('md', 'correlations.md'), ('png', 'scatter.png'))}
    level_rows = [r.as_dict() for r in rows]
    with open(paths['levels'], 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(level_rows[0]))
        w.writeheader()
        w.writerows(level_rows)
    table = spearman_table(rows, info['env'])
    with open(paths['csv'], 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    paths['md'].write_text(table_markdown(table, info, rows))
    _scatter(paths['png'], rows, table, info)
    return paths


def _scatter(path: pathlib.Path, rows: Sequence[LevelRow], table: Sequence[Mapping[str, Any]],
             info: Mapping[str, Any]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(TARGETS), len(SCORES))
    by = {(r['score'], r['target']): r['spearman'] for r in table}
    for ti, t in enumerate(TARGETS):
        for si, s in enumerate(SCORES):
            ax = axes[ti][si]
            x = np.array([getattr(r, s) for r in rows], dtype=np.float64)
            y = np.array([getattr(r, t) for r in rows], dtype=np.float64)
            ok = np.isfinite(x) & np.isfinite(y)
            ax.scatter(x[ok], y[ok], s=18, alpha=0.75, color='#1f77b4')
            ax.set_xlabel(SCORE_LABELS[s])
            ax.set_ylabel(SCORE_LABELS[t])
            rho = by[(s, t)]
            ax.set_title(f'Spearman {_fmt(rho)}', fontsize=10)
            ax.grid(alpha=0.3)
    fig.suptitle(f'{info["env"]}: level scores vs success rate and regret '
                 f'({info["levels"]} levels, success = {info["rule"]})')
    fig.savefig(path, dpi=110)


def scoring_cost(episodes_csv: 'str | pathlib.Path') -> dict[str, float]:
    """Env steps of a run by kind, from its policy ``episodes.csv`` (``origin``, ``learn``).

    ``scoring``: SFL's scoring rollouts; ``other_no_learn``: other learn=0 episodes (PLR⊥'s
    new levels); ``train``: learn=1 episodes. Episodes still running at the end are in no row.
    """
    out = {'scoring': 0.0, 'other_no_learn': 0.0, 'train': 0.0, 'episodes_scoring': 0.0}
    with open(episodes_csv, newline='') as f:
        for row in csv.DictReader(f):
            n = float(row.get('length') or 0)
            if row.get('origin') == 'scoring':
                out['scoring'] += n
                out['episodes_scoring'] += 1
            elif str(row.get('learn', '1')).strip() in ('0', 'False', 'false'):
                out['other_no_learn'] += n
            else:
                out['train'] += n
    total = out['scoring'] + out['other_no_learn'] + out['train']
    out['total'] = total
    out['scoring_fraction'] = out['scoring'] / total if total else float('nan')
    return out


def scoring_plan(budget: int, rebuild_every: int, num_levels: int, episodes_per_level: int,
                 scoring_length: int, reference_level: bool = False) -> dict[str, float]:
    """The most env steps SFL's scoring rollouts can take out of a run of ``budget`` steps.

    The teacher's cadence (:class:`~ued_ros.core.teachers.sfl.SFL`) with every scoring episode
    running its full ``scoring_length`` (no level falls early): ``rebuild_every`` (T) training
    steps, then a round of (N + 1 if ``reference_level``, the relative threshold's default
    level) x ``episodes_per_level`` x ``scoring_length`` steps, and so on until the budget
    (scoring and training steps together) is spent. Episodes that terminate early make the
    real share smaller; a run's measured share is :func:`scoring_cost`. ``rounds``: rounds
    that finish; ``rounds_started``: with the last one the budget cuts short; ``rounds_if_free``:
    the rounds if scoring cost no budget (as in SFL's code).
    """
    for name, v in (('budget', budget), ('rebuild_every', rebuild_every),
                    ('num_levels', num_levels), ('episodes_per_level', episodes_per_level),
                    ('scoring_length', scoring_length)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f'{name} = {v!r}; allowed: an integer >= 1')
    per_round = (num_levels + int(bool(reference_level))) * episodes_per_level * scoring_length
    train = scoring = rounds = started = 0
    while train + scoring < budget:
        train += min(rebuild_every, budget - train - scoring)
        if train + scoring >= budget:
            break
        cost = min(per_round, budget - train - scoring)
        scoring += cost
        started += 1
        rounds += 1 if cost == per_round else 0
    return {'budget': float(budget), 'rounds': float(rounds), 'rounds_started': float(started),
            'round_steps': float(per_round),
            'scoring': float(scoring), 'train': float(train),
            'scoring_fraction': scoring / budget,
            'rounds_if_free': float((budget - 1) // rebuild_every)}


DIAGNOSIS_DIR = 'sfl_diagnosis'
"""Where ``ued-ros sfl-diagnose RUN_DIR`` writes by default, inside the run directory; the
report reads each run's ``correlations.csv`` from there."""


def report_section(run_dirs: Sequence[tuple[str, str, 'str | pathlib.Path']]
                   ) -> tuple[list[str], list[dict[str, Any]]]:
    """Markdown lines and CSV rows of the diagnoses found in ``(env, algo, run_dir)``
    (``run_dir/sfl_diagnosis/correlations.csv``): per env, algorithm and (score, target), the
    mean Spearman rho over the seeds with a diagnosis, its range and the seed count (a seed
    whose rho is undefined, e.g. success 0 on every level, is counted apart). ``([], [])``
    when no run has one."""
    from ued_ros.analysis.labels import PAPER_ALGOS, PAPER_ENVS, _order, algo_label

    import json

    from ued_ros.core import checkpoint

    found: dict[tuple[str, str], list[dict[tuple[str, str], float]]] = {}
    stale: list[str] = []
    for env, algo, run in run_dirs:
        path = pathlib.Path(run) / DIAGNOSIS_DIR / 'correlations.csv'
        if not path.is_file():
            continue
        # A diagnosis of an earlier checkpoint than the run's own now is left out, said.
        try:
            diagnosed = int(json.loads((path.parent / 'diagnosis.json').read_text())
                            .get('policy_steps', -1))
        except (OSError, ValueError, TypeError):
            diagnosed = -1
        now = checkpoint.policy_steps(pathlib.Path(run) / 'checkpoints' /
                                      'policy_protagonist.pt')
        if diagnosed >= 0 and now >= 0 and diagnosed != now:
            stale.append(f'- left out: `{pathlib.Path(run).name}`: its diagnosis is of the '
                         f'checkpoint at {diagnosed} steps, the run\'s is at {now}; rerun '
                         '`ued-ros sfl-diagnose` on it')
            continue
        with open(path, newline='') as f:
            rhos = {(r['score'], r['target']): float(r['spearman']) for r in csv.DictReader(f)}
        found.setdefault((str(env), str(algo)), []).append(rhos)
    if not found:
        return [], []
    lines = ['## Level scores against success, regret and learnability (SFL\'s diagnosis)', '',
             *stale, *([''] if stale else []),
             'Per final policy, `ued-ros sfl-diagnose RUN_DIR` scores levels drawn uniformly '
             'from the training box (sampled-action rollouts) and measures success and a '
             'regret estimate on them (`ued_ros.analysis.sfl_diagnosis`). Cells: Spearman '
             'rho, mean over the seeds diagnosed [min, max] (n); "undefined" counts seeds '
             'where a score or target was constant over the levels.', '']
    rows: list[dict[str, Any]] = []
    labels = [f'{SCORE_LABELS[sc]} vs {SCORE_LABELS[t]}' for sc, t in PAIRS]
    for env in _order({e for e, _ in found}, PAPER_ENVS):
        lines += [f'### {env}', '', '| algo | ' + ' | '.join(labels) + ' |',
                  '|---|' + '---|' * len(PAIRS)]
        for algo in _order({a for e, a in found if e == env}, PAPER_ALGOS):
            seeds = found[(env, algo)]
            cells = []
            for pair in PAIRS:
                vals = np.array([d.get(pair, math.nan) for d in seeds], dtype=np.float64)
                ok = vals[np.isfinite(vals)]
                undefined = int(vals.size - ok.size)
                row = {'env': env, 'algo': algo, 'score': pair[0], 'target': pair[1],
                       'seeds': int(ok.size), 'undefined': undefined,
                       'mean': float(ok.mean()) if ok.size else math.nan,
                       'min': float(ok.min()) if ok.size else math.nan,
                       'max': float(ok.max()) if ok.size else math.nan}
                rows.append(row)
                cell = (f'{row["mean"]:.2f} [{row["min"]:.2f}, {row["max"]:.2f}] ({ok.size})'
                        if ok.size else '—')
                cells.append(cell + (f', {undefined} undefined' if undefined else ''))
            lines.append(f'| {algo_label(algo)} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    return lines, rows
