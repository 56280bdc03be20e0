"""Collect the issue-24 pilot's small results into this folder (run from the repo root).

    .venv/bin/python results/pilot_hop_300k/collect.py /work/pilot

ROOT holds one sweep directory per variant (ROOT/<variant>/runs/<run>): ``hop`` (DR, the hop
preset: 1 update after every step), ``phases`` (DR, the same preset with phases of 1,000 steps
then 1,000 updates) and ``phases_plr`` (PLR⊥ at the phase schedule). Runs still training are
read too (their curves so far), so that the folder can be committed as the pilot goes.

Writes curves.csv (every evaluation: variant, run, step, mean and std return on the default
level), runs.csv (per run: variant, name, env, algo, seed, target steps, state, wall seconds
of training so far, steps reached, commits, CPU, evaluations, steps/s, the best and last
evaluation, the step at which the evaluation first reached 2,000) and budget.md: the budget rule of issue 24 item 3 applied to
each DR curve, B = the first evaluation step from which every later evaluation stays above
2,000, rounded up to a multiple of 50k and never under 100k, or 'not yet' when the curve
does not stay above 2,000 up to its last evaluation.
"""

import csv
import json
import math
import pathlib
import sys

BAR = 2000.0
ROUND = 50_000
FLOOR = 100_000


def stays_above(means: list[tuple[int, float]], bar: float = BAR) -> 'int | None':
    """The first evaluation step from which every later evaluation is above ``bar``."""
    first = None
    for step, m in means:
        if m > bar:
            first = step if first is None else first
        else:
            first = None
    return first


def budget(first: 'int | None') -> 'int | None':
    """The rule's B: ``first`` rounded up to a multiple of 50k, at least 100k."""
    if first is None:
        return None
    return max(FLOOR, int(math.ceil(first / ROUND)) * ROUND)


def _commits(info: dict) -> list[str]:
    provs = [info.get('provenance') or {}] + list(info.get('resume_provenance') or [])
    out = []
    for p in provs:
        c = ((p.get('git') or {}).get('commit') or '')[:7]
        if c and c not in out:
            out.append(c)
    return out


def _train_seconds(run: pathlib.Path) -> float:
    """Wall seconds of training: the sum over the episodes.csv time stamps' contiguous
    stretches (a gap over 120 s between episodes is a stop and a resume, not training)."""
    path = run / 'logs' / 'protagonist' / 'episodes.csv'
    times = [float(r['time']) for r in csv.DictReader(open(path))]
    return sum(b - a for a, b in zip(times, times[1:]) if b - a < 120.0)


def main(root: str) -> None:
    here = pathlib.Path(__file__).resolve().parent
    rows, curves, lines = [], [], []
    for run in sorted(pathlib.Path(root).glob('*/runs/*')):
        variant = run.parent.parent.name
        info = json.loads((run / 'run.json').read_text())
        evals = list(csv.DictReader(open(run / 'logs' / 'protagonist' / 'eval.csv')))
        means = [(int(e['step']), float(e['mean_return'])) for e in evals]
        for e in evals:
            curves.append({'variant': variant, 'run': run.name, 'step': int(e['step']),
                           'mean_return': round(float(e['mean_return']), 1),
                           'std_return': round(float(e['std_return']), 1)})
        eps = list(csv.DictReader(open(run / 'logs' / 'protagonist' / 'episodes.csv')))
        steps = int(eps[-1]['step']) if eps else 0
        secs = _train_seconds(run)
        host = (info.get('provenance') or {}).get('host') or {}
        first = stays_above(means)
        reached = next((s for s, m in means if m >= BAR), '')
        finished = (run / 'status.json').is_file() and json.loads(
            (run / 'status.json').read_text()).get('exit_code') == 0
        # env, algo, seed, steps, seconds and state as the report's runs.csv names them (the
        # results index of docs/RESULTS.md reads them).
        rows.append({'variant': variant, 'name': run.name, 'env': info['env'],
                     'algo': info['algo'], 'seed': info['seed'], 'steps': info.get('steps'),
                     'state': 'finished' if finished else 'training',
                     'seconds': round(secs), 'steps_reached': steps,
                     'commits': ' '.join(_commits(info)), 'cpu': host.get('cpu', ''),
                     'evaluations': len(means),
                     'steps_per_s': round(steps / secs, 1) if secs else '',
                     'best_eval': round(max((m for _, m in means), default=float('nan')), 1),
                     'last_eval': round(means[-1][1], 1) if means else '',
                     'first_eval_2000': reached, 'stays_above_2000_from': first or ''})
        if info['algo'] == 'dr':
            b = budget(first)
            last = means[-1][0] if means else 0
            if b and first == last:
                what = 'only its last evaluation is above 2,000: no B (nothing stays above)'
            elif b:
                what = f'every evaluation from {first:,} on is above 2,000: B = {b:,}'
            else:
                what = 'not above 2,000 at its last evaluation: no B'
            lines.append(f'- `{variant}/{run.name}`: evaluations to {last:,} steps; {what}')
    with open(here / 'runs.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with open(here / 'curves.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=['variant', 'run', 'step', 'mean_return',
                                          'std_return'])
        w.writeheader()
        w.writerows(curves)
    (here / 'budget.md').write_text(
        '# The budget rule on the pilot\'s DR curves (written by collect.py)\n\n'
        'B = the first evaluation step from which every later evaluation (10 deterministic '
        'rollouts on the default level) stays above 2,000, rounded up to a multiple of 50k, '
        'never under 100k. A curve still training can lose its B at a later dip.\n\n'
        + '\n'.join(lines) + '\n')
    print((here / 'budget.md').read_text())


if __name__ == '__main__':
    main(sys.argv[1] if len(sys.argv) > 1 else '/work/pilot')
