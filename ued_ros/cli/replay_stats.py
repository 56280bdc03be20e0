"""``ued-ros replay-stats RUN...``: how each run's curriculum spent its training.

Per run (:mod:`ued_ros.analysis.replay_stats`): the share of learn steps on the top 1 and top 10
levels and the effective number of levels, the level buffer's fill and evictions, and where the
replayed levels lie in the training box against the new ones. Exit codes: 0, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

__all__ = ['add_parser', 'run']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``replay-stats`` subcommand on ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        'replay-stats', help="where a run's learning went: top-level shares, buffer fill, "
                             'replayed levels in the box',
        description='Reads each run\'s logs (episodes.csv, teacher_events.csv, params.yaml) '
                    'and prints one table row per run: replay share, learn steps, the share '
                    'of them on the top 1 and top 10 levels, the effective number of levels '
                    '(1 / sum p^2), the level buffer\'s capacity, largest size and evictions; '
                    'then the positions of replayed and new levels in the training box.')
    p.add_argument('runs', nargs='+', metavar='RUN_DIR',
                   help='run directories, or directories containing them')
    p.add_argument('--role', default='protagonist', help='student (default %(default)s)')
    p.add_argument('--window', type=int, default=0,
                   help='env steps per window of the buffer trace (default: a tenth of the run)')
    p.add_argument('--json', default='', metavar='PATH',
                   help='also write every run\'s figures, the buffer trace included, as JSON')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace, out=None) -> int:
    """Print the tables; write --json."""
    from ued_ros.analysis.replay_stats import replay_stats, stats_markdown
    from ued_ros.analysis.runs import find_runs
    from ued_ros.core.errors import ConfigError

    if args.window < 0:
        raise ConfigError(f'--window {args.window}; allowed: 0 (a tenth of each run) or a '
                          'positive number of env steps')
    out = out or sys.stdout
    paths = find_runs(args.runs)
    stats = [replay_stats(p, args.role, args.window) for p in paths]
    if len({s.run for s in stats}) < len(stats):  # e.g. variants of one algo and seed
        import os

        root = pathlib.Path(os.path.commonpath([str(p) for p in paths]))
        for s, p in zip(stats, paths):
            s.run = str(p.relative_to(root)) if p != root else s.run
    print(stats_markdown(stats), file=out, end='')
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps([s.as_dict() for s in stats], indent=1, default=float))
        print(f'wrote {path}', file=out)
    return 0
