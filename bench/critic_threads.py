"""``sac.critic_threads: 2`` in the graph: training rate at 1 update per step and in phases.

    .venv/bin/python bench/critic_threads.py [--rounds 3] [--out FILE]

(default FILE: results/bench/critic_threads_<tag>.json)

The twin critics' passes of the fused update run on two threads (one is the policy node's own;
torch releases the GIL inside every op). This measures what that gives where it matters, each
condition rotated over rounds, side by side on this machine:

- **graph, 1 update per step** (``--scale small``, HalfCheetah DR; the bench's training rate):
  steps/s over a ``--window`` s window after learning starts, at ``critic_threads`` 1 and 2
  (``update_threads`` 0, as the main bench) and at ``update_threads`` -1 (auto, the default),
  with Stable-Baselines3 SAC (same hyperparameters, one process) at 1 torch thread (the main
  bench's baseline) and at 2 (torch's default here: what a user running SB3 gets);
- **graph, update phases** (``--scale cpu``: 1000 env steps, then 1000 updates; the simulator
  idles during a phase): wall seconds of ``ued-ros train --env Hopper-v5 --algo dr --steps
  8000 --scale cpu``, evaluation off, at ``critic_threads`` 1 and 2.

The update alone, and beside a periodic load, is ``bench/update_threads.py``'s ``twins=2``.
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
import perf  # noqa: E402

RATE_ENV = 'HalfCheetah-v5'
PHASE_CMD = ['--env', 'Hopper-v5', '--algo', 'dr', '--scale', 'cpu', '--no-record',
             '--set', 'policy.eval_interval=0', '--set', 'policy.sac.update_threads=0']


def graph_rate(threads: int, window_s: float, tmp: pathlib.Path,
               update_threads: int = 0) -> dict[str, Any]:
    """Training steps/s of the graph at 1 update per step with ``critic_threads`` and
    ``update_threads`` (0, the main bench's: one thread; -1: auto, the default)."""
    run = H.GraphRun(RATE_ENV, workdir=tmp / f'rate_{threads}_{time.monotonic_ns()}',
                     overrides=perf._graph_overrides('cpu', 'events') + [
                         'policy.sac.learning_starts=1000',
                         f'policy.sac.critic_threads={threads}',
                         f'policy.sac.update_threads={update_threads}'])
    out = perf._window_rate(run, lambda x: x.get('updates', 0) >= 20, window_s)
    upd = [x['train/update_s'] for x in run.samples[-10:] if 'train/update_s' in x]
    out['update_ms'] = 1e3 * statistics.median(upd) if upd else None
    return out


def sb3_rate(threads: int, window_s: float) -> dict[str, Any]:
    """Stable-Baselines3 SAC's training steps/s at ``threads`` torch threads."""
    return H.run_worker('sb3', {'env': RATE_ENV, 'learning_starts': 1000, 'window_s': window_s,
                                'skip_updates': 20, 'device': 'cpu', 'threads': threads})


def phase_run(threads: int, steps: int, tmp: pathlib.Path) -> dict[str, Any]:
    """Wall seconds of a ``--scale cpu`` Hopper DR run of ``steps`` with ``critic_threads``."""
    res = H.train_runs([*PHASE_CMD, '--steps', str(steps),
                        '--set', f'policy.sac.critic_threads={threads}'],
                       tmp / f'phase_{threads}_{time.monotonic_ns()}')
    return {'wall_s': res['wall_s'], 'steps_per_s': steps / res['wall_s'],
            'command': res['commands'][0]}


def run(rounds: int, window_s: float, steps: int) -> dict[str, Any]:
    tmp = pathlib.Path(tempfile.mkdtemp(prefix='ued_critic_threads_'))
    kinds = {'graph critic_threads=1': lambda: graph_rate(1, window_s, tmp),
             'graph critic_threads=2': lambda: graph_rate(2, window_s, tmp),
             'graph update_threads=-1': lambda: graph_rate(1, window_s, tmp, -1),
             'sb3 threads=1': lambda: sb3_rate(1, window_s),
             'sb3 threads=2': lambda: sb3_rate(2, window_s),
             'phases critic_threads=1': lambda: phase_run(1, steps, tmp),
             'phases critic_threads=2': lambda: phase_run(2, steps, tmp)}
    names = list(kinds)
    samples: dict[str, list[dict[str, Any]]] = {k: [] for k in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for k in order:
            res = kinds[k]()
            res['load_after'] = H.loadavg()
            samples[k].append(res)
            H.log(f'round {r + 1}/{rounds} {k}: {res["steps_per_s"]:.1f} steps/s'
                  + (f', {res["wall_s"]:.1f} s' if 'wall_s' in res else ''))
    med = {k: statistics.median(x['steps_per_s'] for x in v) for k, v in samples.items()}
    ratios = {
        'graph_twins_vs_one': med['graph critic_threads=2'] / med['graph critic_threads=1'],
        'phases_twins_vs_one': med['phases critic_threads=2'] / med['phases critic_threads=1'],
        'sb3_two_vs_one_thread': med['sb3 threads=2'] / med['sb3 threads=1'],
        'graph_vs_sb3_1thread': med['graph critic_threads=1'] / med['sb3 threads=1'],
        'graph_vs_sb3_2threads': med['graph critic_threads=1'] / med['sb3 threads=2'],
        'graph_twins_vs_sb3_2threads': (med['graph critic_threads=2']
                                        / med['sb3 threads=2']),
        'graph_auto_vs_one': med['graph update_threads=-1'] / med['graph critic_threads=1'],
        'graph_auto_vs_sb3_1thread': med['graph update_threads=-1'] / med['sb3 threads=1'],
        'graph_auto_vs_sb3_2threads': med['graph update_threads=-1'] / med['sb3 threads=2']}
    return {'samples': samples, 'steps_per_s_median': med, 'ratios': ratios}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--window', type=float, default=20.0, help='seconds per rate window')
    p.add_argument('--steps', type=int, default=8000, help='env steps of each phase run')
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    res = H.result_header(rounds=args.rounds, window_s=args.window, phase_steps=args.steps,
                          rate_env=RATE_ENV, phase_args=PHASE_CMD)
    res.update(run(args.rounds, args.window, args.steps))
    return H.finish(res, args.out, 'critic_threads', ('condition', 'steps/s (median)'),
                    [(res['steps_per_s_median'], '.1f'), (res['ratios'], '.2f')])


if __name__ == '__main__':
    raise SystemExit(main())
