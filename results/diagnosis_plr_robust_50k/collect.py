"""Collect the diagnosis runs' small results into this folder (run from the repo root).

    .venv/bin/python results/diagnosis_plr_robust_50k/collect.py /work/diag /work/diag12

Each ROOT holds one sweep directory per variant (ROOT/<variant>/runs/<run>); several roots
(seed 0 in one session, seeds 1-2 in the next) are read as one table.

Writes runs.csv (per run: variant, algo@variant, env, commit, CPU, wall seconds, updates, transfer means per level, the best
and final evaluation on the default level, the steps at which the evaluation first reached
1,000 and 2,000) and curves.csv (every evaluation point). replay_stats.md / .json come from
``ued-ros replay-stats`` on the same directories.
"""

import csv
import json
import pathlib
import sys


def main(roots: list[str]) -> None:
    here = pathlib.Path(__file__).resolve().parent
    rows, curves = [], []
    runs = sorted((run for root in roots for run in pathlib.Path(root).glob('*/runs/*')),
                  key=lambda r: (r.parent.parent.name, r.name))
    for run in runs:
        if not (run / 'transfer.json').is_file():
            print(f'skipped (not finished and evaluated): {run}')
            continue
        info = json.loads((run / 'run.json').read_text())
        transfer = json.loads((run / 'transfer.json').read_text())
        prov = info.get('provenance') or {}
        evals = list(csv.DictReader(open(run / 'logs' / 'protagonist' / 'eval.csv')))
        means = [(int(e['step']), float(e['mean_return'])) for e in evals]
        variant = run.parent.parent.name
        sweep = json.loads((run.parent.parent / 'sweep.json').read_text())
        seconds = next((r.get('seconds') for r in sweep.get('runs', [])
                        if r.get('name') == run.name), '')
        first = lambda x: next((s for s, m in means if m >= x), '')  # noqa: E731
        rows.append({
            'variant': variant, 'run': run.name, 'env': info['env'],
            'algo': info['algo'] + ('' if variant == 'default' else f'@{variant}'),
            'seed': info['seed'], 'steps': info['steps'], 'state': 'finished',
            'seconds': round(seconds, 1) if seconds else '', 'overrides': ' '.join(info.get('overrides') or []),
            'commit': (prov.get('git') or {}).get('commit', 'unknown'),
            'dirty': (prov.get('git') or {}).get('dirty', ''),
            'cpu': (prov.get('host') or {}).get('cpu', ''),
            'updates': transfer.get('updates_run'),
            **{f'transfer_{k}': round(v['mean'], 1) for k, v in transfer['levels'].items()},
            'eval_best': max(m for _, m in means), 'eval_final': means[-1][1],
            'first_step_eval_ge_1000': first(1000), 'first_step_eval_ge_2000': first(2000)})
        curves += [{'variant': variant, 'run': run.name, 'step': s, 'mean_return': round(m, 1)}
                   for s, m in means]
    for name, data in (('runs.csv', rows), ('curves.csv', curves)):
        with open(here / name, 'w', newline='') as f:
            w = csv.DictWriter(f, fieldnames=list(data[0]))
            w.writeheader()
            w.writerows(data)
    _summary(here, rows)
    print(f'wrote {len(rows)} runs to {here}')


def _summary(here: pathlib.Path, rows: list[dict]) -> None:
    """summary.md: per variant, the seeds and the mean and range of what the runs ended at."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r['algo'], []).append(r)
    lines = ['| variant | seeds | gradient updates (mean) | transfer, default level: mean '
             '[min, max] | per seed | final evaluation: mean | commits |',
             '|---|---|---|---|---|---|---|']
    for algo, rs in sorted(by.items()):
        t = [float(r['transfer_default']) for r in rs]
        per = ', '.join(f's{r["seed"]} {float(r["transfer_default"]):.0f}'
                        for r in sorted(rs, key=lambda r: int(r['seed'])))
        commits = ', '.join(sorted({r['commit'][:7] for r in rs}))
        lines.append(f'| {algo} | {len(rs)} | {sum(int(r["updates"]) for r in rs) / len(rs):,.0f}'
                     f' | {sum(t) / len(t):.0f} [{min(t):.0f}, {max(t):.0f}] | {per} | '
                     f'{sum(float(r["eval_final"]) for r in rs) / len(rs):.0f} | {commits} |')
    (here / 'summary.md').write_text(
        '# Diagnosis runs by variant (written by collect.py from runs.csv\'s rows)\n\n'
        'Hopper-v5, 50,000 steps (dr_half: 25,000), the `study` sweep scale. Transfer: the mean '
        'return of 10 rollouts on the default level with the final policy. The seeds column '
        'says how many runs a row has: a range, not a confidence interval.\n\n'
        + '\n'.join(lines) + '\n')


if __name__ == '__main__':
    if len(sys.argv) < 2:
        sys.exit('usage: collect.py ROOT [ROOT ...]')
    main(sys.argv[1:])
