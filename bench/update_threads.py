"""Why ``sac.update_threads: 2`` slows the graph on 2 cores: the update beside light interference.

    .venv/bin/python bench/update_threads.py [--out results/bench/update_threads_<tag>.json]

One process times blocks of SAC updates (batch 256, 2x256, the fused update, Hopper's
dimensions) at 1 and 2 torch threads and with the twin critics on two threads (one torch
thread, ``sac.critic_threads: 2``; key ``twins=2``), first alone and then beside a second
process that wakes every ``period`` ms and computes for ``busy`` ms: the pattern of a ROS
graph's other processes (executors, DDS threads, the simulator), which on a 2-core machine
take a core's time slice from one of the update's two OpenMP threads. Conditions rotate over rounds; medians of the
wall-clock ms per update are written with the process CPU ms per update.

A parallel region cannot end before its slowest thread: when one of two threads loses its core
for a time slice, the other waits at the barrier (spinning under ``OMP_WAIT_POLICY=ACTIVE``).
One thread has no barrier to wait at. The figures show how much of the 2-thread gain survives.
The twin critics meet 4 times per update (not at every op) and wait by blocking, not spinning.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import pathlib
import statistics
import sys
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402
import _workers as W  # noqa: E402

HOPPER = (11, 3)


def _waker(period_s: float, busy_s: float, stop: Any) -> None:
    """Wake every ``period_s``, compute for ``busy_s`` (a busy loop), until ``stop`` is set."""
    while not stop.is_set():
        t = time.perf_counter()
        while time.perf_counter() - t < busy_s:
            pass
        time.sleep(max(0.0, period_s - busy_s))


def _block_ms(agent: Any, n: int) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    agent.update(n)
    return 1e3 * (time.perf_counter() - w) / n, 1e3 * (time.process_time() - c) / n


def run(rounds: int, block: int, loads: list[tuple[float, float]]) -> dict[str, Any]:
    import torch

    agents = {}
    # variant -> (torch threads, sac.critic_threads)
    variants = {'threads=1': (1, 1), 'threads=2': (2, 1), 'twins=2': (1, 2)}
    for name, (threads, twins) in variants.items():
        torch.set_num_threads(threads)
        agent = W._filled_agent(*HOPPER, {'threads': threads}, critic_threads=twins)
        agent.update(block)  # warm: buffers, optimiser states, allocator, the twin thread
        agents[name] = agent
    conditions = [(v, load) for load in [None, *loads] for v in variants]
    samples: dict[str, dict[str, list[float]]] = {}
    ctx = mp.get_context('spawn')
    for r in range(rounds):
        order = conditions[r % len(conditions):] + conditions[:r % len(conditions)]
        for variant, load in order:
            key = f'{variant} ' + ('alone' if load is None else
                                   f'beside {load[1] * 1e3:g} ms every {load[0] * 1e3:g} ms')
            stop = ctx.Event()
            proc = None
            if load is not None:
                proc = ctx.Process(target=_waker, args=(load[0], load[1], stop), daemon=True)
                proc.start()
                time.sleep(0.5)
            torch.set_num_threads(variants[variant][0])
            wall, cpu = _block_ms(agents[variant], block)
            stop.set()
            if proc is not None:
                proc.join(5)
            s = samples.setdefault(key, {'wall_ms': [], 'cpu_ms': []})
            s['wall_ms'].append(wall)
            s['cpu_ms'].append(cpu)
            H.log(f'round {r + 1}/{rounds} {key}: {wall:.2f} ms wall, {cpu:.2f} CPU-ms per update')
    out: dict[str, Any] = {'conditions': {}}
    for key, s in samples.items():
        out['conditions'][key] = {'wall_ms_median': statistics.median(s['wall_ms']),
                                  'cpu_ms_median': statistics.median(s['cpu_ms']), **s}
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--rounds', type=int, default=5)
    p.add_argument('--block', type=int, default=200, help='updates per timed block')
    p.add_argument('--out', default='')
    args = p.parse_args(argv)
    loads = [(0.010, 0.001), (0.004, 0.001), (0.002, 0.001)]
    res = H.result_header(omp_wait_policy=os.environ.get('OMP_WAIT_POLICY', '(unset)'),
                          rounds=args.rounds, block=args.block, dims=HOPPER)
    res.update(run(args.rounds, args.block, loads))
    return H.finish(res, args.out, 'update_threads', ('condition', 'wall ms / CPU ms'), [(
        {k: f'{c["wall_ms_median"]:.2f} / {c["cpu_ms_median"]:.2f}'
         for k, c in res['conditions'].items()}, '')])


if __name__ == '__main__':
    raise SystemExit(main())
