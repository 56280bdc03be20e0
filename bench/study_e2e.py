"""End to end: the study scale's training run, two code versions back to back, one and two at once.

    .venv/bin/python bench/study_e2e.py --before /path/to/baseline/tree [--after TREE] \
        [--steps 50000]

Runs the command ``ued-ros sweep --scale study`` gives each run (Hopper-v5, DR, the ``cpu``
preset, composed graph, no bag; ``--steps`` scales it down, nothing else changes), from each
source tree. A tree with its own ``.venv`` runs with it; a tree without one (a detached
worktree of the baseline commit) runs with this venv's Python and ``PYTHONPATH=<tree>``, which
wins over the editable install (checked: the run's ``ued_ros.__file__`` must lie in the tree).

Plan (``--plan``), interleaved so that the shared machine's drift hits both versions alike:

``before`` alone, ``after`` alone; two ``before`` runs at once (seeds 0 and 1, as
``sweep --jobs 2`` runs them), two ``after`` runs at once; ``after`` alone, ``before`` alone.

Each run gets its own ROS domain (``--domain-base``, default 101: helper h18's range), localhost
discovery and a temporary ``ROS_LOG_DIR``; every run is started with ``nice`` (``--nice``). Wall
time, steps/s (steps / wall time, start-up and evaluations included, as a user sees it), the CPU
seconds of the batch's process trees, and the 1-minute load average sampled every 5 s during
the batch (other users of the machine show up there) are written to
``results/bench/study_e2e_<host-tag>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402

PLANS = {
    'full': [('alone', ['before']), ('alone', ['after']), ('two_at_once', ['before', 'before']),
             ('two_at_once', ['after', 'after']), ('alone', ['after']), ('alone', ['before'])],
    'alone': [('alone', ['before']), ('alone', ['after']), ('alone', ['after']),
              ('alone', ['before'])],
    'two': [('two_at_once', ['before', 'before']), ('two_at_once', ['after', 'after'])],
}
"""Batches in order. ``full``: B A, BB AA, A B, so that a drift of the machine's load over the
plan hits both versions alike (results are written after every batch)."""


def python_and_env(tree: pathlib.Path) -> tuple[str, dict[str, str]]:
    """The interpreter that runs ``tree``'s code and the extra environment it needs."""
    own = tree / '.venv' / 'bin' / 'python'
    if own.is_file():
        return str(own), {'VIRTUAL_ENV': str(tree / '.venv'),
                          'AMENT_PREFIX_PATH': str(tree / '.venv')}
    return sys.executable, {'PYTHONPATH': str(tree), 'AMENT_PREFIX_PATH': sys.prefix}


def check_import(tree: pathlib.Path) -> str:
    """``ued_ros.__file__`` as the run of ``tree`` imports it; raise unless it is in ``tree``."""
    py, extra = python_and_env(tree)
    env = {**os.environ, **extra}
    got = subprocess.run([py, '-c', 'import ued_ros; print(ued_ros.__file__)'], env=env,
                         cwd=tree, capture_output=True, text=True, check=True).stdout.strip()
    if not pathlib.Path(got).resolve().is_relative_to(tree):
        raise SystemExit(f'error: the run of {tree} imports ued_ros from {got}, not from the tree')
    return got


def argv(tree: pathlib.Path, steps: int, seed: int, run_dir: pathlib.Path,
         nice: int) -> list[str]:
    """``sweep.train_argv`` of the study scale (Hopper-v5, DR), ``steps``, ``tree``'s Python."""
    import dataclasses

    from ued_ros.cli.sweep import SCALES, train_argv

    scale = dataclasses.replace(SCALES['study'], steps=steps)
    cmd = train_argv(scale, 'Hopper-v5', 'dr', seed, run_dir)
    cmd[0] = python_and_env(tree)[0]
    return (['nice', '-n', str(nice)] if nice else []) + cmd


def run_batch(jobs: list[tuple[str, pathlib.Path, int]], steps: int, domain: int, nice: int,
              tmp: pathlib.Path) -> dict[str, Any]:
    """Start every (label, tree, seed) at once; wait for all; their wall and CPU time, load."""
    procs = []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    for k, (label, tree, seed) in enumerate(jobs):
        work = tmp / f'{label}_{seed}_{time.monotonic_ns()}'
        (work / 'ros_logs').mkdir(parents=True)
        env = H.ros_env(domain + k, work / 'ros_logs')
        env.update(python_and_env(tree)[1])
        cmd = argv(tree, steps, seed, work / 'run', nice)
        log = open(work / 'train.log', 'w')
        commit = H.code_commit(tree)  # the tree's code as this run starts (it may have moved)
        procs.append((label, seed, cmd, subprocess.Popen(cmd, cwd=tree, env=env, stdout=log,
                                                         stderr=subprocess.STDOUT),
                      time.monotonic(), log, work, commit))
    loads, walls = [], {}
    while len(walls) < len(procs):
        loads.append(os.getloadavg()[0])
        for i, (_, _, _, proc, t0, _, _, _) in enumerate(procs):
            if i not in walls and proc.poll() is not None:
                walls[i] = time.monotonic() - t0
        time.sleep(5.0)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    rows = []
    for i, (label, seed, cmd, proc, _, log, work, commit) in enumerate(procs):
        log.close()
        if proc.returncode != 0:
            raise RuntimeError(f'{label} seed {seed} exited {proc.returncode}:\n'
                               + (work / 'train.log').read_text()[-3000:])
        rows.append({'label': label, 'seed': seed, 'steps': steps, 'wall_s': walls[i],
                     'steps_per_s': steps / walls[i], 'command': shlex.join(cmd),
                     'commit': commit})
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {'runs': rows, 'batch_cpu_s': cpu, 'load1_during': {
        'mean': statistics.fmean(loads), 'min': min(loads), 'max': max(loads),
        'samples': len(loads)}}


def main(args: list[str] | None = None) -> int:
    """Run the plan; print and write the figures."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--before', default='', help='source tree of the baseline (required)')
    p.add_argument('--after', default=str(H.REPO), help='source tree of the new code')
    p.add_argument('--steps', type=int, default=50_000)
    p.add_argument('--plan', default='full', choices=sorted(PLANS))
    p.add_argument('--domain-base', type=int, default=101)
    p.add_argument('--nice', type=int, default=10)
    p.add_argument('--out', default='')
    p.add_argument('--resummarize', default='', metavar='JSON',
                   help='only recompute the summary of a result file (in place)')
    a = p.parse_args(args)
    if a.resummarize:
        path = pathlib.Path(a.resummarize)
        res = json.loads(path.read_text())
        res['summary'] = summary(res)
        path.write_text(json.dumps(res, indent=2) + '\n')
        print(json.dumps(res['summary'], indent=2))
        return 0
    if not a.before:
        p.error('--before is required')
    trees = {'before': pathlib.Path(a.before).resolve(), 'after': pathlib.Path(a.after).resolve()}
    res: dict[str, Any] = {
        'machine': H.machine_info('cpu'), 'steps': a.steps, 'plan': a.plan,
        'command': shlex.join([sys.executable, *sys.argv]),
        'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'load_start': H.loadavg(),
        **{k: str(t) for k, t in trees.items()},
        **{f'{k}_commit': H.code_commit(t) for k, t in trees.items()},
        **{f'{k}_imports': check_import(t) for k, t in trees.items()}, 'batches': []}
    out = pathlib.Path(a.out) if a.out else (H.REPO / 'results' / 'bench' /
                                             f'study_e2e_{H.host_tag("cpu")}.json')
    with tempfile.TemporaryDirectory(prefix='ued_e2e_') as tmpdir:
        for kind, labels in PLANS[a.plan]:
            jobs = [(lb, trees[lb], seed) for seed, lb in enumerate(labels)]
            H.log(f'{kind}: {", ".join(f"{lb} seed {s}" for lb, _, s in jobs)}')
            load = H.loadavg()
            b = run_batch(jobs, a.steps, a.domain_base, a.nice, pathlib.Path(tmpdir))
            for r in b['runs']:
                H.log(f'  {r["label"]} seed {r["seed"]}: {r["wall_s"]:.0f} s, '
                      f'{r["steps_per_s"]:.1f} steps/s '
                      f'(load1 mean {b["load1_during"]["mean"]:.1f})')
            res['batches'].append({'kind': kind, 'load_before': load, 'load_after': H.loadavg(),
                                   **b})
            res['summary'] = summary(res)
            out.write_text(json.dumps(res, indent=2) + '\n')  # partial results survive
    print(json.dumps(res['summary'], indent=2))
    print(f'wrote {out}')
    return 0


def summary(res: dict[str, Any]) -> dict[str, Any]:
    """Mean wall time, steps/s and steps per CPU-second per (kind, label); after / before.

    Steps per CPU-second (the batch's process trees, all runs of the batch together) depends
    far less on what else runs on the machine than steps per wall-second does.
    """
    s: dict[str, Any] = {}
    for b in res['batches']:
        steps = sum(r['steps'] for r in b['runs'])
        for r in b['runs']:
            d = s.setdefault(b['kind'], {}).setdefault(r['label'], {
                'wall_s': [], 'steps_per_s': [], 'load1_during': [], 'steps_per_cpu_s': []})
            d['wall_s'].append(r['wall_s'])
            d['steps_per_s'].append(r['steps_per_s'])
            d['load1_during'].append(b['load1_during']['mean'])
            d['steps_per_cpu_s'].append(steps / b['batch_cpu_s'] if b.get('batch_cpu_s')
                                        else None)
    for kind, by in s.items():
        for d in by.values():
            d['mean_wall_s'] = statistics.fmean(d['wall_s'])
            d['mean_steps_per_s'] = statistics.fmean(d['steps_per_s'])
            cpu = [x for x in d['steps_per_cpu_s'] if x]
            d['mean_steps_per_cpu_s'] = statistics.fmean(cpu) if cpu else None
        if 'before' in by and 'after' in by:
            by['after_vs_before_steps_per_s'] = (by['after']['mean_steps_per_s']
                                                 / by['before']['mean_steps_per_s'])
            a, b = by['after']['mean_steps_per_cpu_s'], by['before']['mean_steps_per_cpu_s']
            by['after_vs_before_steps_per_cpu_s'] = a / b if a and b else None
    return s


if __name__ == '__main__':
    raise SystemExit(main())
