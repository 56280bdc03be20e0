"""``sac.update_threads: -1`` (auto): the torch threads of each update phase, chosen by timing.

A second torch thread shortens an update phase only on a core nothing else wakes on: one run
alone on the machine gains (its simulator idles during the phase), while runs that share the
cores wait for each other at every parallel region and become several times slower
(docs/PERFORMANCE.md, "Two update threads in update phases"). Which of the two holds is a
property of the machine's load now, not of the run, so auto measures it in every phase:

1. ``probe`` updates at ``base`` threads (``torch_threads``), timed: the reference;
2. unless a recent probe of ``more`` lost, up to ``probe`` updates at ``more`` threads, timed
   one by one and stopped as soon as they can no longer take at most ``gain`` times the
   reference's time per update (on shared cores one update at more threads can take tens of
   times as long as at one);
3. the rest of the phase at ``more`` if the probe won, else at ``base``. At ``more`` each
   update is held to the reference: after one slower than 4 times it (a run that started
   beside this one), or a block of ``guard`` slower than it, the rest of the phase runs at
   ``base``.

Before step 2, an optional ``screen(threads)`` (the agent's: its main matmul, a few times,
the fastest's seconds) runs at both thread counts: if it is slower at ``more``, the probe of
whole updates is not tried (on shared cores one of them can take a second; the matmul takes
milliseconds there).

Signs of shared cores (the screen slower at ``more``, a probe slower at ``more`` than at
``base``, one update past 4 times the reference) skip the next ``backoff`` phases' probes of
``more``, doubling up to ``max_backoff``, so a machine that stays shared pays for a probe
rarely. A probe that is faster but by less than ``gain``, or a block without gain, tries
again in the next phase (free cores, a noisy moment: the probe costs nothing there). Phases shorter
than ``3 * probe`` updates run at ``base``. Updates at 1 and 2 threads were bit-identical on
the machines measured (test/unit/test_sac_phase_threads.py checks it on the one it runs on),
so the choice changes the wall time, not the result.
"""

from __future__ import annotations

import math
import os
import time
from typing import Callable

__all__ = ['AUTO', 'AutoThreads', 'usable_cores']

AUTO = -1
"""The value of ``SACConfig.update_threads`` that selects :class:`AutoThreads`."""


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class AutoThreads:
    """Per update phase, the faster of ``base`` and ``more`` torch threads (see the module)."""

    def __init__(self, base: int, more: int, probe: int = 20, guard: int = 25,
                 gain: float = 0.9, max_backoff: int = 16,
                 clock: Callable[[], float] = time.perf_counter,
                 screen: 'Callable[[int], float] | None' = None):
        if base < 1 or probe < 1 or guard < 1 or max_backoff < 1 or not 0.0 < gain <= 1.0:
            raise ValueError(f'AutoThreads(base={base}, probe={probe}, guard={guard}, '
                             f'gain={gain}, max_backoff={max_backoff}); allowed: base, probe, '
                             'guard, max_backoff >= 1 and gain in (0, 1]')
        self.base, self.more = int(base), max(int(more), int(base))
        self.probe, self.guard, self.gain = int(probe), int(guard), float(gain)
        self.max_backoff = int(max_backoff)
        self.clock = clock
        self.screen = screen
        self.skip = 0          # phases left before ``more`` is probed again
        self.backoff = 1       # phases a lost probe skips next
        self.last: dict[str, float] = self._blank()
        """The latest phase: its threads (updates at each, averaged), the probes' ms per
        update and the screen's time at more / at base threads (NaN where not run)."""

    def _blank(self) -> dict[str, float]:
        return {'threads': float(self.base), 'base_ms': math.nan, 'more_ms': math.nan,
                'screen': math.nan}

    def run(self, num_updates: int, updates: Callable[[int, int], None]) -> None:
        """Run ``num_updates`` updates as ``updates(n, threads)`` calls (the caller sets the
        threads of each call)."""
        n, p = int(num_updates), self.probe
        self.last = self._blank()
        if self.more == self.base or n < 3 * p:
            updates(n, self.base)
            return
        base_ms = self._timed(updates, p, self.base)
        self.last['base_ms'] = base_ms
        done, at_more = p, 0
        if self.skip > 0:
            self.skip -= 1
        elif self.screen is not None and not self._screened():
            self._lost()
        else:
            # The probe of ``more``, one update at a time: it stops as soon as it can no longer
            # beat ``gain * base_ms`` (an update at more threads on shared cores can take tens
            # of times as long as at one).
            budget, spent, k = self.gain * base_ms * p / 1e3, 0.0, 0
            while k < p and spent <= budget:
                spent += self._timed(updates, 1, self.more) / 1e3
                k += 1
            more_ms = self.last['more_ms'] = 1e3 * spent / k
            done += k
            at_more += k
            if k == p and spent <= budget:
                # At ``more`` for the rest, in blocks of ``guard`` updates, each held to the
                # reference: one update slower than 4 times it, or a block slower than it, and
                # the rest of the phase runs at ``base``.
                block_s, block_k = 0.0, 0
                while done < n:
                    ms = self._timed(updates, 1, self.more)
                    done += 1
                    at_more += 1
                    block_s, block_k = block_s + ms, block_k + 1
                    if ms > 4.0 * base_ms:  # another run's threads on the cores
                        self._lost()
                        break
                    if block_k == self.guard:
                        if block_s > base_ms * block_k:  # no gain now: try again next phase
                            break
                        block_s, block_k = 0.0, 0
                else:
                    self.backoff = 1
            elif more_ms > base_ms:  # slower at more threads: the cores are shared
                self._lost()
        if done < n:
            updates(n - done, self.base)
        self.last['threads'] = (at_more * self.more + (n - at_more) * self.base) / n

    def _timed(self, updates: Callable[[int, int], None], n: int, threads: int) -> float:
        t = self.clock()
        updates(n, threads)
        return 1e3 * (self.clock() - t) / n

    def _screened(self) -> bool:
        """Whether the screen (a few milliseconds of the update's main matmul) runs at least
        as fast at ``more`` threads: on shared cores it runs tens of times slower, and the
        probe of whole updates (one of which can then take a second) is not tried. (Whether
        ``more`` gains is the probe's question: the screen's own gain varies with the moment.)"""
        ratio = self.screen(self.more) / max(self.screen(self.base), 1e-12)
        self.last['screen'] = ratio
        return ratio <= 1.0

    def _lost(self) -> None:
        self.skip = self.backoff
        self.backoff = min(2 * self.backoff, self.max_backoff)
