"""``ued-ros robustness``: each final policy on a grid over the allowed level range.

Examples::

    ued-ros robustness runs/Hopper-v5_dr_s0                      # 7 x 7 gravity x gear, 3 each
    ued-ros robustness sweeps/cpu/runs/Hopper-v5_*_s* --jobs 2
    ued-ros robustness runs/x --points 5 --episodes 5 --params gravity,gear_scale
    ued-ros robustness runs/x/checkpoints/policy_protagonist.pt --params mass_scale,action_delay

Writes ``<run>/robustness.json`` (:mod:`ued_ros.analysis.robustness` has the grid, the seeds and
the statistics); a run whose file already has the same grid, episodes, seed, time limit and
checkpoint is skipped. ``ued-ros report`` adds the heat-maps and the table.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import sys
from typing import Any, Sequence

__all__ = ['add_parser', 'run', 'evaluate_quiet', 'ensure_robustness']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``robustness`` subcommand on ``sub`` (an argparse subparsers object)."""
    from ued_ros.analysis.robustness import DEFAULT_EPISODES, DEFAULT_POINTS
    from ued_ros.analysis.transfer import DEFAULT_SEED

    p = sub.add_parser(
        'robustness', help='evaluate checkpoints on a grid over the allowed level range',
        description='Deterministic rollouts of each final policy on a points x points grid '
                    'over the allowed range of two level parameters (default: the env\'s '
                    'paper parameters, gravity and gear_scale; Swimmer viscosity and '
                    'gear_scale); writes RUN_DIR/robustness.json with the mean over levels, '
                    'the worst level and CVaR@10 % (the mean of the worst ceil(10 % of the '
                    'levels) level means).',
        epilog='Episode j of every level is seeded SEED + j, the same for every model, so grid '
               'cells are paired. A current robustness.json (same grid, episodes, seed, time '
               'limit and checkpoint) is not recomputed (--force recomputes).')
    p.add_argument('targets', nargs='+', metavar='RUN_DIR|CHECKPOINT',
                   help='run directories or checkpoints/policy_<role>.pt files')
    p.add_argument('--points', type=int, default=DEFAULT_POINTS,
                   help='grid points per parameter, both ends of the allowed range included '
                        '(default %(default)s)')
    p.add_argument('--episodes', type=int, default=DEFAULT_EPISODES,
                   help='rollouts per grid level (default %(default)s)')
    p.add_argument('--params', default=None, metavar='A[,B]',
                   help="one or two level parameters (default: the env's varied ones, "
                        'gravity,gear_scale)')
    p.add_argument('--jobs', type=int, default=1,
                   help='checkpoints evaluated in parallel worker processes (default '
                        '%(default)s)')
    p.add_argument('--role', default='protagonist',
                   help='student role of a run directory (default %(default)s)')
    p.add_argument('--seed', type=int, default=DEFAULT_SEED,
                   help='seed of episode 0; episode j uses seed + j (default %(default)s)')
    p.add_argument('--max-episode-steps', type=int, default=None,
                   help="episode time limit (default: the run's own, else the env's)")
    p.add_argument('--out', default=None,
                   help='result file, one target only (default RUN_DIR/robustness.json)')
    p.add_argument('--force', action='store_true', help='recompute a current result')
    p.set_defaults(func=run)
    return p


def _run_job(job: Any, force: bool) -> tuple[bool, str, bool]:
    """One job in a worker: ``(ok, summary line or error, skipped)``."""
    try:
        from ued_ros.analysis.robustness import format_summary, run_job

        result, skipped = run_job(job, force)
        return True, format_summary(result), skipped
    except Exception as exc:  # noqa: BLE001 - reported per run, the others go on
        return False, f'robustness evaluation failed: {type(exc).__name__}: {exc}', False


def evaluate_quiet(run_dir: str, role: str, points: int, episodes: int) -> tuple[bool, str]:
    """Robustness evaluation of one run (the sweep's worker); ``(ok, one line)``."""
    try:
        from ued_ros.analysis.robustness import plan_job

        job = plan_job(run_dir, role, None, points, episodes)
    except Exception as exc:  # noqa: BLE001 - reported per run
        return False, f'robustness evaluation failed: {type(exc).__name__}: {exc}'
    ok, text, skipped = _run_job(job, False)
    if not ok:
        return False, text
    return True, ('robustness (current, kept): ' if skipped else 'robustness: ') + text


def _execute(jobs: Sequence[Any], workers: int, force: bool, out) -> list[tuple[Any, str]]:
    """Run ``jobs`` (in a spawned pool when ``workers`` > 1); print a line each; failures."""
    import multiprocessing

    failures: list[tuple[Any, str]] = []

    def report(job: Any, ok: bool, text: str, skipped: bool) -> None:
        where = job.run_dir or job.checkpoint
        if ok:
            print(f'{"kept" if skipped else "wrote"} {job.out}: {text}', file=out, flush=True)
        else:
            failures.append((job, text))
            print(f'FAILED {where}: {text}', file=out, flush=True)

    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            report(job, *_run_job(job, force))
        return failures
    ctx = multiprocessing.get_context('spawn')
    with concurrent.futures.ProcessPoolExecutor(min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(_run_job, job, force): job for job in jobs}
        for fut in concurrent.futures.as_completed(futures):
            report(futures[fut], *fut.result())
    return failures


def ensure_robustness(runs: Sequence[Any], role: str = 'protagonist', points: int = 7,
                      episodes: int = 3, jobs: int = 1, out=None) -> list[tuple[Any, str]]:
    """Evaluate every run (a :class:`~ued_ros.analysis.runs.RunRecord`) whose robustness.json is
    missing or not current; return the failures ``(job, text)``."""
    from ued_ros.analysis.robustness import plan_job, robustness_is_current

    out = out or sys.stdout
    todo, failures = [], []
    for r in runs:
        if not r.has_checkpoint or role not in r.roles:
            continue
        try:
            job = plan_job(r.path, role, None, points, episodes)
        except Exception as exc:  # noqa: BLE001 - reported per run
            failures.append((r, f'robustness evaluation failed: {exc}'))
            print(f'  FAILED {r.name}: robustness: {exc}', file=out, flush=True)
            continue
        if not robustness_is_current(job.out, job.grid, job.episodes, job.checkpoint, job.seed,
                                     job.max_episode_steps):
            todo.append(job)
    if todo:
        print(f'robustness evaluation of {len(todo)} run(s), {points} points per axis, '
              f'{episodes} episodes per level ...', file=out, flush=True)
        failures += _execute(todo, jobs, False, out)
    return failures


def run(args: argparse.Namespace, out=None) -> int:
    """Execute ``ued-ros robustness``; return 0, or 1 when an evaluation failed."""
    from ued_ros.core.errors import ConfigError
    from ued_ros.analysis.robustness import plan_job

    out = out or sys.stdout
    if args.jobs < 1:
        raise ConfigError(f'--jobs {args.jobs}; allowed: an integer >= 1')
    if args.out is not None and len(args.targets) > 1:
        raise ConfigError(f'--out {args.out!r} with {len(args.targets)} targets; allowed: '
                          '--out with one RUN_DIR|CHECKPOINT only')
    # Every target and option is checked before anything is evaluated.
    jobs = [plan_job(t, args.role, args.params, args.points, args.episodes, args.seed,
                     args.max_episode_steps, args.out) for t in args.targets]
    failures = _execute(jobs, args.jobs, args.force, out)
    return 1 if failures else 0


def main(argv: 'list[str] | None' = None) -> int:
    """Run ``robustness`` without the umbrella command (``python -m ued_ros.cli.robustness``)."""
    from ued_ros.cli.entry import run_subcommand

    return run_subcommand('robustness', add_parser, argv)


if __name__ == '__main__':
    raise SystemExit(main())
