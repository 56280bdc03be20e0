"""``ued-ros check RUN_DIR...``: cross-check each run's CSV logs and bag; exit 1 on disagreement.

The checks are :mod:`ued_ros.analysis.check` (keys unique, every episode with its result in the
teacher's record, the same level everywhere, counts that agree). ``ued-ros sweep`` runs them
after every run. Exit codes: 0 every run agrees, 1 some record disagrees, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ['add_parser', 'check_quiet', 'run']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``check`` subcommand on ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        'check', help="cross-check a run's CSV logs and its bag; exit 1 if they disagree",
        description='Reads RUN_DIR/logs (episodes.csv per role, teacher_levels.csv, '
                    'teacher_events.csv), status.json and the bags, and checks that episode '
                    'keys (slot, generation, episode_index) are unique, that every episode has '
                    'its result in the teacher\'s record with the same level, that an '
                    'assignment that did not run is recorded as dropped, and that the bag and '
                    'the CSVs count the same episodes and teacher events. Gaps explained by a '
                    'supervised restart (status.json) are printed as notes. Exit code 1 if '
                    'anything disagrees.')
    p.add_argument('runs', nargs='+', metavar='RUN_DIR', help='run directories (--run-dir of '
                   'ued-ros train)')
    p.add_argument('--no-bag', action='store_true', help='check the CSV logs only')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace, out=None) -> int:
    """Check every run; print each report; 1 if any disagrees."""
    from ued_ros.analysis.check import check_run

    out = out or sys.stdout
    bad = 0
    for path in args.runs:
        report = check_run(path, bag=not args.no_bag)
        print(report.text(str(path)), file=out)
        bad += not report.ok
    return 1 if bad else 0


def check_quiet(run_dir: str) -> tuple[bool, str]:
    """Check one run; return (ok, one line: 'records agree' or the first disagreement)."""
    try:
        from ued_ros.analysis.check import check_run

        report = check_run(run_dir)
    except Exception as exc:  # noqa: BLE001 - reported per run, the others go on
        return False, f'check failed: {type(exc).__name__}: {exc}'
    if report.ok:
        return True, f'check: records agree ({len(report.notes)} notes)'
    return False, (f'check: {len(report.problems)} disagreement(s): {report.problems[0]} '
                   f'(ued-ros check {run_dir})')
