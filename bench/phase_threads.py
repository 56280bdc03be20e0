"""``sac.update_threads`` in update phases: one run, and two runs at once (``--jobs 2``).

    .venv/bin/python bench/phase_threads.py [--rounds 3] [--steps 8000] [--threads 0,2]
                                            [--scale cpu] [--out FILE]

(default FILE: results/bench/phase_threads_<tag>.json; with ``--threads 0,-1``:
results/bench/phase_threads_auto_<tag>.json; with ``--scale small``, the default scale of
``ued-ros train`` (one update per env step): results/bench/round_threads_auto_<tag>.json)

The ``cpu``, ``paper`` and ``hop`` schedules collect N env steps, then run N updates while the
simulator idles. ``sac.update_threads`` sets torch's threads for such a phase. This measures,
side by side and rotated over rounds, the wall seconds of ``ued-ros train --env Hopper-v5
--algo dr --scale cpu --steps S`` (evaluation off, no bag) at each ``update_threads`` of
``--threads`` (0 = ``torch_threads``, 1; 2; -1 = auto, ``core/sac/phase_threads.py``):

- **one run** on the machine: what a user training one policy gets;
- **two runs at once** (seeds 0 and 1, each its own ROS domain): what a study's
  ``ued-ros sweep --jobs 2`` gets on 2 cores, where each run's second thread competes with
  the other run. The pair's wall time is until both ended.

``--scale small`` measures the README's main job instead (one update per env step, no update
phases): auto (-1) plans its threads over windows of update calls there.

The update alone, and beside a periodic load, is ``bench/update_threads.py``.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import tempfile
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402

def train_args(scale: str) -> list[str]:
    """The measured ``ued-ros train`` arguments at ``scale`` (steps and threads apart)."""
    return ['--env', 'Hopper-v5', '--algo', 'dr', '--scale', scale, '--no-record',
            '--set', 'policy.eval_interval=0']


def phases(threads: int, copies: int, steps: int, tmp: pathlib.Path,
           scale: str = 'cpu') -> dict[str, Any]:
    """``copies`` runs at once with ``update_threads``: wall seconds and env steps/s."""
    res = H.train_runs([*train_args(scale), '--steps', str(steps),
                        '--set', f'policy.sac.update_threads={threads}'],
                       tmp / f'x{copies}_t{threads}_{time.monotonic_ns()}', copies=copies)
    res['steps_per_s'] = copies * steps / res['wall_s']  # all runs' env steps per wall second
    return res


def condition(threads: int, copies: int) -> str:
    """The name of a measured condition (the key of ``samples``)."""
    return f'{"one run" if copies == 1 else "two runs at once"} update_threads={threads}'


def ratio_key(copies: int, threads: int) -> str:
    """The key of ``wall_ratios`` for ``threads`` against 0: e.g. ``two_runs_auto_vs_0``."""
    return f'{"one_run" if copies == 1 else "two_runs"}_{"auto" if threads == -1 else threads}_vs_0'


def run(rounds: int, steps: int, threads: list[int], scale: str = 'cpu') -> dict[str, Any]:
    if 0 not in threads or len(set(threads)) != len(threads) or any(t < -1 for t in threads):
        raise SystemExit(f'--threads {threads}: allowed: distinct values >= -1, 0 among them '
                         '(the baseline of the ratios)')
    tmp = pathlib.Path(tempfile.mkdtemp(prefix='ued_phase_threads_'))
    kinds = {condition(t, copies): (t, copies) for copies in (1, 2) for t in threads}
    names = list(kinds)
    samples: dict[str, list[dict[str, Any]]] = {k: [] for k in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for k in order:
            res = phases(*kinds[k], steps, tmp, scale)
            res['load_after'] = H.loadavg()
            samples[k].append(res)
            H.log(f'round {r + 1}/{rounds} {k}: {res["wall_s"]:.1f} s '
                  f'({res["steps_per_s"]:.1f} env steps/s)')
    wall = {k: statistics.median(x['wall_s'] for x in v) for k, v in samples.items()}
    base = {c: k for k, (t, c) in kinds.items() if t == 0}
    ratios = {ratio_key(c, t): wall[k] / wall[base[c]] for k, (t, c) in kinds.items() if t != 0}
    return {'samples': samples, 'wall_s_median': wall, 'wall_ratios': ratios}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--steps', type=int, default=8000, help='env steps of each run')
    p.add_argument('--threads', default='0,2', help='update_threads values, 0 among them')
    p.add_argument('--scale', default='cpu', choices=('cpu', 'small'),
                   help='cpu: update phases (default); small: one update per env step')
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    threads = [int(t) for t in args.threads.split(',')]
    res = H.result_header(rounds=args.rounds, steps=args.steps,
                          train_args=train_args(args.scale), threads=threads)
    res.update(run(args.rounds, args.steps, threads, args.scale))
    name = 'phase_threads_auto' if -1 in threads else 'phase_threads'
    if args.scale != 'cpu':
        name = 'round' + name.removeprefix('phase')
    return H.finish(res, args.out, name, ('condition', 'wall s (median)'),
                    [(res['wall_s_median'], '.1f'), (res['wall_ratios'], '.2f')])


if __name__ == '__main__':
    raise SystemExit(main())
