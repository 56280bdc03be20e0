"""``ued-ros report``: rebuild a report (tables, CSV, figures) from existing run directories.

Runs that lack a current ``transfer.json`` are evaluated first (``--no-eval`` skips that; such
runs then appear in the figures but not in the score tables). A directory that is not itself a
run directory is searched for run directories. Examples::

    ued-ros report sweeps/smoke                       # -> sweeps/smoke/report/
    ued-ros report runs/Hopper-v5_dr_s0 runs/Hopper-v5_accel_s0 --out /tmp/rep
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import pathlib
import sys
from typing import Any, Sequence

__all__ = ['add_parser', 'run', 'ensure_transfer', 'default_out', 'print_provenance']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``report`` subcommand on ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        'report', help='score tables, learning curves and level trends from run directories',
        description='Build report.md, CSV tables and PNG figures (paper Tables 4-6, Figures '
                    '1-2, plus IQM and bootstrap CIs) from run directories.')
    p.add_argument('runs', nargs='+', metavar='RUN_DIR',
                   help='run directories, or directories containing them')
    p.add_argument('--out', default='',
                   help='report directory (default: DIR/report for a single directory of '
                        'runs, else ./report)')
    p.add_argument('--no-eval', action='store_true',
                   help='do not run the transfer evaluation for runs without transfer.json')
    p.add_argument('--episodes', type=int, default=10,
                   help='rollouts per model and level when evaluating (default %(default)s)')
    p.add_argument('--jobs', type=int, default=max(1, (os.cpu_count() or 2) // 2),
                   help='parallel transfer evaluations (default %(default)s)')
    p.add_argument('--role', default='protagonist', help='student role (default %(default)s)')
    p.add_argument('--algos', default='', help='comma list: fix the table rows (and order)')
    p.add_argument('--envs', default='', help='comma list: fix the table columns (and order)')
    p.add_argument('--include-unfinished', action='store_true',
                   help='also use runs without a successful status.json')
    p.add_argument('--bootstrap', type=int, default=5000, dest='n_resamples',
                   help='bootstrap resamples per CI (default %(default)s)')
    p.set_defaults(func=run)
    return p


def default_out(paths: Sequence[str]) -> pathlib.Path:
    """DIR/report for one directory of runs, else ./report."""
    if len(paths) == 1:
        p = pathlib.Path(paths[0])
        if p.is_dir() and not (p / 'run.json').is_file():
            return p / 'report'
    return pathlib.Path('report')


def evaluate_quiet(run_dir: str, role: str, episodes: int) -> tuple[bool, str]:
    """Evaluate one run (in a worker process); return (ok, one-line summary or error)."""
    try:
        from ued_ros.analysis.transfer import evaluate_run

        result = evaluate_run(run_dir, role, episodes)
    except Exception as exc:  # noqa: BLE001 - reported per run, the others go on
        return False, f'transfer evaluation failed: {type(exc).__name__}: {exc}'
    levels = result['levels']
    text = ', '.join(f'{k} {v["mean"]:.1f}' for k, v in levels.items() if '_' not in k)
    return True, f'transfer: {text}'


def ensure_transfer(runs: Sequence[Any], role: str = 'protagonist', episodes: int = 10,
                    jobs: int = 1, out=None) -> list[tuple[Any, str]]:
    """Evaluate every run whose transfer.json is missing or stale; return the failures.

    Evaluations run in a pool of ``jobs`` worker processes (spawned: they import torch and
    MuJoCo once each).
    """
    import multiprocessing

    from ued_ros.analysis.transfer import transfer_is_current

    out = out or sys.stdout
    todo = [r for r in runs if r.has_checkpoint and role in r.roles
            and not transfer_is_current(r.path, role, episodes)]
    failures: list[tuple[Any, str]] = []
    if not todo:
        return failures
    print(f'transfer evaluation of {len(todo)} run(s), {episodes} episodes per level ...',
          file=out, flush=True)
    ctx = multiprocessing.get_context('spawn')
    with concurrent.futures.ProcessPoolExecutor(max(1, min(jobs, len(todo))),
                                                mp_context=ctx) as pool:
        futures = {pool.submit(evaluate_quiet, str(r.path), role, episodes): r for r in todo}
        for fut in concurrent.futures.as_completed(futures):
            r = futures[fut]
            ok, text = fut.result()
            if ok:
                print(f'  {r.name}: {text}', file=out, flush=True)
            else:
                failures.append((r, text))
                print(f'  FAILED {r.name}: {text}', file=out, flush=True)
    return failures


def run(args: argparse.Namespace, out=None) -> int:
    """Execute ``ued-ros report``; return the exit code."""
    from ued_ros.analysis.report import build_report
    from ued_ros.analysis.runs import find_runs, load_run

    out = out or sys.stdout
    runs = [load_run(p) for p in find_runs(args.runs)]
    if not args.no_eval:
        ensure_transfer([r for r in runs if r.finished or args.include_unfinished], args.role,
                        args.episodes, args.jobs, out)
    target = pathlib.Path(args.out) if args.out else default_out(args.runs)
    algos = [a for a in args.algos.split(',') if a] or None
    envs = [e for e in args.envs.split(',') if e] or None
    report = build_report(runs, target, algos=algos, envs=envs, role=args.role,
                          n_resamples=args.n_resamples,
                          include_unfinished=args.include_unfinished)
    print(f'report of {len(report.runs)} run(s) ({len(report.skipped)} note(s)) in '
          f'{report.out_dir}: {", ".join(p.name for p in report.files[:6])}'
          f'{", ..." if len(report.files) > 6 else ""}', file=out)
    print_provenance(report, out)
    return 0


def print_provenance(report: Any, out=None) -> None:
    """Print each run's provenance line and every provenance warning of ``report``."""
    out = out or sys.stdout
    if report.provenance:
        print('provenance:', file=out)
        for line in report.provenance:
            print(f'  {line}', file=out)
    for w in report.warnings:
        print(f'warning: {w}', file=out)


def main(argv: 'list[str] | None' = None) -> int:
    """Run ``report`` without the umbrella command (``python -m ued_ros.cli.report``)."""
    from ued_ros.cli.entry import run_subcommand

    return run_subcommand('report', add_parser, argv)


if __name__ == '__main__':
    raise SystemExit(main())
