"""Learning benchmark: SAC learns inside the graph, side by side with SB3 SAC, same budget.

    .venv/bin/pip install -r requirements-bench.txt
    .venv/bin/python bench/learning.py [--quick] [--device cpu|cuda]
    .venv/bin/ued-ros bench --learning [--quick]                       # the same

For each env (InvertedPendulum-v5, Hopper-v5) and seed, in rotating order:

* ``graph``: the SAC student in lockstep with a simulator, as separate ROS processes, on the
  unmodified env (no teacher: the same task as SB3's);
* ``graph_dr`` (full mode): the whole ``ued-ros train`` graph with the DR teacher (training
  levels vary +-30 % in gravity and gear; evaluation is on the unmodified env);
* ``sb3``: Stable-Baselines3 SAC with the same hyperparameters in one process.

All use 2x256 networks, Adam 3e-4, batch 256, replay 1e6, 1000 random warm-up steps, then one
update per env step, observation and reward normalisation. The score is the mean return of 10
deterministic episodes on the unmodified env after the budget (the graph's policy node runs
the evaluation itself, ``eval.csv``); steps/s is the budget over the training wall time.
Writes ``results/bench/learning_<host-tag>.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import shlex
import statistics
import sys
import tempfile
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402

ENVS = ('InvertedPendulum-v5', 'Hopper-v5')
BUDGETS = {'quick': {'InvertedPendulum-v5': 3000, 'Hopper-v5': 5000},
           'full': {'InvertedPendulum-v5': 5000, 'Hopper-v5': 15000}}
LEARNING_STARTS = 1000


def add_arguments(p: argparse.ArgumentParser, shared: bool = True) -> None:
    """Options of bench/learning.py; ``shared=False`` adds only those perf.py lacks."""
    if shared:
        p.add_argument('--quick', action='store_true', help='smaller budgets, one seed')
        p.add_argument('--device', default='cpu', help='torch device: cpu | cuda')
        p.add_argument('--envs', default='', help=f'comma list (default {",".join(ENVS)})')
        p.add_argument('--out', default='', help='JSON path (default '
                       'results/bench/learning_<host-tag>.json)')
        p.add_argument('--host-tag', default='', help='file-name tag')
    p.add_argument('--seeds', default='', help='comma list of seeds (default 0 quick, 0,1 full)')
    p.add_argument('--budgets', default='', help='ENV=STEPS,... (default per mode)')
    p.add_argument('--variants', default='',
                   help='graph,graph_dr,sb3 (default graph,sb3 quick; all full)')


def _eval_rows(path: pathlib.Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def _graph(env_id: str, steps: int, seed: int, variant: str, device: str,
           tmp: pathlib.Path) -> dict[str, Any]:
    work = tmp / f'{variant}_{env_id}_s{seed}_{time.monotonic_ns()}'
    policy = {'total_steps': steps, 'eval_interval': steps, 'eval_episodes': 10,
              'sac.learning_starts': LEARNING_STARTS, 'sac.update_interval': 1,
              'sac.updates_per_interval': 1, 'sac.device': device,
              'checkpoint_every': 10**9}
    if variant == 'graph':
        logs = work / 'logs'
        run: H.GraphRun = H.NodesRun(env_id, seed=seed, workdir=work, policy_params=[
            f'{k}:={v}' for k, v in {**policy, 'log_dir': str(logs)}.items()])
        eval_csv = logs / 'eval.csv'
    else:
        run = H.GraphRun(env_id, steps=steps, workdir=work, algo='dr', overrides=[
            f'policy.{k}={v}' for k, v in {**policy, 'stats_period_s': 0.5}.items()
            if k != 'total_steps'] + [f'teacher.seed={seed}', f'simulator.seed={seed}',
                                      f'policy.sac.seed={seed}'])
        eval_csv = run.run_dir / 'logs' / 'protagonist' / 'eval.csv'
    t0 = time.monotonic()
    run.run(lambda samples: False, timeout_s=3600)
    wall = time.monotonic() - t0
    rows = _eval_rows(eval_csv)
    if not rows:
        raise RuntimeError(f'{variant} {env_id}: no evaluation written\n{run.tail()}')
    last = rows[-1]
    moving = [s for s in run.samples if s.get('steps', 0) > 0]
    train_s = moving[-1]['t'] - moving[0]['t'] if len(moving) > 1 else None
    steps_done = moving[-1]['steps'] - moving[0]['steps'] if len(moving) > 1 else 0
    return {'variant': variant, 'env': env_id, 'seed': seed, 'steps': steps,
            'eval_step': int(float(last['step'])), 'eval_mean': float(last['mean_return']),
            'eval_std': float(last['std_return']), 'eval_returns': json.loads(last['returns']),
            'steps_per_s': steps_done / train_s if train_s else None,
            'wall_s_including_startup': wall, 'returncode': run.returncode,
            'command': ' ; '.join(shlex.join(c) for c in run.commands())}


def _table(res: dict[str, Any]) -> str:
    lines = ['| env | budget (steps) | learner | eval return (mean of seeds) | per seed | '
             'steps/s |', '|---|---|---|---|---|---|']
    for env_id, e in res['envs'].items():
        for variant, v in e['variants'].items():
            seeds = ', '.join(f'{r["eval_mean"]:.1f}' for r in v['runs'])
            sps = [r['steps_per_s'] for r in v['runs'] if r.get('steps_per_s')]
            lines.append(f'| {env_id} | {e["budget"]} | {variant} | {v["eval_mean"]:.1f} | '
                         f'{seeds} | {statistics.median(sps):.1f} |' if sps else
                         f'| {env_id} | {e["budget"]} | {variant} | {v["eval_mean"]:.1f} | '
                         f'{seeds} | - |')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """``bench/learning.py`` entry point."""
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(prog='bench/learning.py', description=__doc__.split('\n')[0])
    add_arguments(p)
    return run(p.parse_args(argv), [sys.executable, 'bench/learning.py', *argv])


def run(args: argparse.Namespace, command: list[str] | None = None) -> int:
    """Run the learning benchmark; print the table; write JSON and markdown."""
    from perf import check_device, check_sb3

    check_device(args.device)
    mode = 'quick' if args.quick else 'full'
    envs = [e for e in args.envs.split(',') if e] or list(ENVS)
    seeds = [int(x) for x in args.seeds.split(',') if x] or ([0] if args.quick else [0, 1])
    variants = [v for v in args.variants.split(',') if v] or (
        ['graph', 'sb3'] if args.quick else ['graph', 'graph_dr', 'sb3'])
    if 'sb3' in variants:
        check_sb3('ued-ros bench --learning (variant sb3)')
    budgets = dict(BUDGETS[mode])
    for item in filter(None, args.budgets.split(',')):
        k, v = item.split('=')
        budgets[k] = int(v)
    tag = args.host_tag or H.host_tag(args.device)
    out = pathlib.Path(args.out) if args.out else \
        H.REPO / 'results' / 'bench' / f'learning_{tag}.json'
    res: dict[str, Any] = {'command': shlex.join(command or sys.argv), 'host_tag': tag,
                           'machine': H.machine_info(args.device), 'code_commit': H.code_commit(),
                           'mode': mode,
                           'learning_starts': LEARNING_STARTS, 'seeds': seeds,
                           'load_start': H.loadavg(), 'envs': {}}
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='ued_bench_learn_') as tmpdir:
        tmp = pathlib.Path(tmpdir)
        for env_id in envs:
            steps = budgets.get(env_id, 10000)
            runs: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
            for i, seed in enumerate(seeds):
                order = variants[i % len(variants):] + variants[:i % len(variants)]
                for variant in order:
                    H.log(f'learning {env_id} {steps} steps seed {seed}: {variant}')
                    if variant == 'sb3':
                        r = H.run_worker('sb3_learn', {
                            'env': env_id, 'steps': steps, 'seed': seed,
                            'learning_starts': LEARNING_STARTS, 'device': args.device},
                            timeout=3600)
                        r.update(variant='sb3', env=env_id, seed=seed)
                    else:
                        r = _graph(env_id, steps, seed, variant, args.device, tmp)
                    H.log(f'  eval return {r["eval_mean"]:.1f}, '
                          f'{r["steps_per_s"] or float("nan"):.1f} steps/s')
                    runs[variant].append(r)
            res['envs'][env_id] = {'budget': steps, 'variants': {
                v: {'runs': rs, 'eval_mean': statistics.fmean(r['eval_mean'] for r in rs)}
                for v, rs in runs.items()}}
    res['seconds'] = time.monotonic() - t0
    res['load_end'] = H.loadavg()
    table = _table(res)
    res['table_markdown'] = table
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2, default=float) + '\n')
    md = out.with_suffix('.md')
    md.write_text(f'# Learning benchmark ({tag})\n\n`{res["command"]}`\n\n{table}\n\n'
                  f'Deterministic evaluation, 10 episodes on the unmodified env after the budget '
                  f'({LEARNING_STARTS} random warm-up steps, then 1 update per step). '
                  f'`graph`: simulator + policy processes on the unmodified env; `graph_dr`: '
                  f'the full ued-ros train graph with the DR teacher; `sb3`: Stable-Baselines3 '
                  f'SAC, same hyperparameters, one process. Load average '
                  f'{res["load_start"]} -> {res["load_end"]} on {res["machine"]["cores"]} '
                  f'cores.\n')
    print(table)
    print(f'\n{res["seconds"]:.0f} s; wrote {out} and {md}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
