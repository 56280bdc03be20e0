"""``sac.update_threads: -1`` (auto): the torch threads of the updates, chosen by timing.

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

Before step 2, an optional ``idle()`` (the agent's: :func:`idle_seconds`, the idle time of
the cores this process may use) read around the reference must show at least ``min_idle``
idle cores per extra thread: otherwise other work (another run of a sweep, another user)
holds the cores that the extra threads would take from it, and ``more`` is not probed. (A
probe times this process only: a second thread that took another run's core could look
faster here while the other run slows down.) Then an optional ``screen(threads)`` (the
agent's: its main matmul, a few times, the fastest's seconds) runs at both thread counts: if
it is slower at ``more``, the probe of whole updates is not tried (on shared cores one of
them can take a second; the matmul takes milliseconds there).

Signs of shared cores (too few idle cores, the screen slower at ``more``, a probe slower at
``more`` than at ``base``, one update past 4 times the reference) skip the next ``backoff``
phases' probes of ``more``, doubling up to ``max_backoff``, so a machine that stays shared
pays for a probe rarely. A probe that is faster but by less than ``gain``, or a block
without gain, tries again in the next phase (free cores, a noisy moment: the probe costs
nothing there).

The default schedule updates once per env step, in calls too short to be phases of their own
(under ``3 * probe`` updates). :meth:`AutoThreads.cycle` plans ``window`` consecutive such
calls as one phase whose units are the calls: a call's time runs to the start of the next,
so it holds the whole lockstep round around the update, the simulator's step on the other
core included (a second update thread that slowed the round loses its probe). A call's time
also holds any pause before the next call (an evaluation, a checkpoint), so a window judges
its reference, probe and blocks by their median calls, and falls back after two calls in a
row past 4 times the reference.

The choice must change the wall time, not the result. The fused update runs its narrow
products (a weight gradient of a few rows, whose long sum a BLAS may split across threads) at
one thread (``fused.NARROW``), and before auto first runs more threads the agent compares two
whole updates of a probe agent of its shapes at both thread counts (``SACAgent._update_bits``)
and, where they differ in any bit, turns auto off and says so in ``SACAgent.fallbacks``.
test/unit/test_sac_phase_threads.py checks the bits on the machine it runs on.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from typing import Any, Callable, Generator

__all__ = ['AUTO', 'AutoThreads', 'idle_seconds', 'usable_cores']

AUTO = -1
"""The value of ``SACConfig.update_threads`` that selects :class:`AutoThreads`."""


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity; ``os.cpu_count()`` elsewhere)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def idle_seconds() -> 'float | None':
    """Idle seconds so far of the cores this process may run on, summed (Linux's /proc/stat:
    idle and iowait; None where it cannot be read)."""
    try:
        cpus = os.sched_getaffinity(0)
        ticks = 0
        with open('/proc/stat', encoding='ascii') as f:
            for line in f:
                if line.startswith('cpu') and line[3].isdigit():
                    name, *fields = line.split()
                    if int(name[3:]) in cpus:
                        ticks += int(fields[3]) + int(fields[4])
        return ticks / os.sysconf('SC_CLK_TCK')
    except (AttributeError, OSError, ValueError, IndexError):
        return None


class AutoThreads:
    """Per update phase (or window of short update calls), the faster of ``base`` and ``more``
    torch threads (see the module)."""

    def __init__(self, base: int, more: int, probe: int = 20, guard: int = 25,
                 gain: float = 0.9, max_backoff: int = 16, window: int = 500,
                 min_idle: float = 0.5,
                 clock: Callable[[], float] = time.perf_counter,
                 screen: 'Callable[[int], float] | None' = None,
                 idle: 'Callable[[], float | None] | None' = None):
        if (base < 1 or probe < 1 or guard < 1 or max_backoff < 1 or not 0.0 < gain <= 1.0
                or window < 3 * probe or not min_idle >= 0.0):
            raise ValueError(f'AutoThreads(base={base}, probe={probe}, guard={guard}, '
                             f'gain={gain}, max_backoff={max_backoff}, window={window}, '
                             f'min_idle={min_idle}); allowed: base, probe, guard, max_backoff '
                             '>= 1, gain in (0, 1], window >= 3 * probe and min_idle >= 0')
        self.base, self.more = int(base), max(int(more), int(base))
        self.probe, self.guard, self.gain = int(probe), int(guard), float(gain)
        self.max_backoff, self.window = int(max_backoff), int(window)
        self.clock = clock
        self.screen = screen
        self.idle, self.min_idle = idle, float(min_idle)
        self.skip = 0          # phases left before ``more`` is probed again
        self.backoff = 1       # phases a lost probe skips next
        self.last: dict[str, float] = self._blank()
        """The latest phase: its threads (units at each, averaged), the probes' ms per
        unit, the screen's time at more / at base threads and the idle cores beside the
        reference (NaN where not run or not known)."""
        self.last_unit = 'update'
        """The unit of ``last``: 'update' (a phase of :meth:`run`) or 'call' (a window of
        :meth:`cycle`, its ms per call and the time to the next)."""
        self.planned = 0
        """Phases and windows run to their end (``last`` is the latest of them)."""
        self._window: 'dict[str, Any] | None' = None  # the window of cycle() calls under way

    def _blank(self) -> dict[str, float]:
        return {'threads': float(self.base), 'base_ms': math.nan, 'more_ms': math.nan,
                'screen': math.nan, 'idle': math.nan}

    def __getstate__(self) -> dict[str, Any]:
        # A window under way holds its plan, a generator (not copyable): a copy starts a new one.
        return {**self.__dict__, '_window': None}

    @property
    def min_phase(self) -> int:
        """The fewest updates of one call that :meth:`run` probes as a phase of its own."""
        return 3 * self.probe

    def run(self, num_updates: int, updates: Callable[[int, int], None]) -> None:
        """Run ``num_updates`` updates as one phase, as ``updates(n, threads)`` calls (the
        caller sets the threads of each call)."""
        self._window = None  # a phase ends a window of short calls (a cycle would span it)
        plan = self._plan(int(num_updates), 'update')
        ms = None
        while True:
            try:
                n, k = plan.send(ms)
            except StopIteration:
                return
            ms = self._timed(updates, n, k)

    def cycle(self, num_updates: int, updates: Callable[[int, int], None]) -> None:
        """Run a call of fewer than :attr:`min_phase` updates (one per env step, the default
        schedule) as one cycle of a window of ``window`` such calls, planned as one phase.

        A cycle's time runs from the start of its updates to the start of the next call's, so
        it holds everything between: the lockstep round, the simulator's step, acting, and
        what a second update thread takes from them. Each chunk of cycles at one thread count
        is timed by the median of its cycles (an evaluation or a checkpoint between two calls
        sets neither the reference nor a probe)."""
        now = self.clock()
        w = self._window
        if w is None:
            w = self._new_window()
        else:
            w['times'].append(now - w['t'])
            if len(w['times']) == w['count']:
                try:
                    w['count'], w['threads'] = w['plan'].send(
                        1e3 * statistics.median(w['times']))
                    w['times'] = []
                except StopIteration:  # the window ended: the next one starts with this call
                    w = self._new_window()
        w['t'] = self.clock()
        updates(int(num_updates), w['threads'])

    def _new_window(self) -> dict[str, Any]:
        plan = self._plan(self.window, 'call')
        count, threads = next(plan)
        self._window = {'plan': plan, 'count': count, 'threads': threads, 'times': []}
        return self._window

    def _plan(self, n: int, unit: str) -> Generator[tuple[int, int], 'float | None', None]:
        """The phase of ``n`` units (updates, or calls of :meth:`cycle`): yields ``(count,
        threads)`` chunks and receives each one's milliseconds per unit; ``last`` at its end."""
        p = self.probe
        last = self._blank()
        if self.more == self.base or n < 3 * p:
            yield n, self.base
            self.last, self.last_unit = last, unit
            self.planned += 1
            return
        t0, idle0 = self.clock(), self._idle()
        base_ms = yield p, self.base
        last['base_ms'] = base_ms
        idle1 = self._idle()
        if idle0 is not None and idle1 is not None:  # idle cores beside the reference
            last['idle'] = (idle1 - idle0) / max(self.clock() - t0, 1e-9)
        # A call's time holds the pause to the next call (an evaluation, a checkpoint): in a
        # window the probe and the blocks are judged by their median calls, and it takes two
        # calls in a row past 4 times the reference to fall back (on shared cores every call
        # is slow). Updates of a phase are judged by their mean (their sum is the phase's time).
        stat = statistics.median if unit == 'call' else statistics.fmean
        strikes_out = 2 if unit == 'call' else 1
        done, at_more = p, 0
        if self.skip > 0:
            self.skip -= 1
        elif last['idle'] < self.min_idle * (self.more - self.base):
            # The cores the extra threads would need were busy beside the reference (other
            # runs, other work): more threads would take them from it, whatever they gain here.
            self._lost()
        elif self.screen is not None and not self._screened(last):
            self._lost()
        else:
            # The probe of ``more``, one unit at a time. Updates stop as soon as they can no
            # longer beat ``gain * base_ms`` (an update at more threads on shared cores can
            # take tens of times as long as at one); calls after two in a row past 4 times it.
            budget, spent, strikes, times = self.gain * base_ms * p, 0.0, 0, []
            while len(times) < p and (strikes < strikes_out if unit == 'call'
                                      else spent <= budget):
                ms = yield 1, self.more
                times.append(ms)
                spent += ms
                strikes = strikes + 1 if ms > 4.0 * base_ms else 0
            k = len(times)
            more_ms = last['more_ms'] = stat(times)
            done += k
            at_more += k
            if k == p and strikes < strikes_out and more_ms <= self.gain * base_ms:
                # At ``more`` for the rest, in blocks of ``guard`` units, each held to the
                # reference: a unit slower than 4 times it (two calls in a row), or a block
                # slower than it, and the rest of the phase runs at ``base``.
                block, strikes = [], 0
                while done < n:
                    ms = yield 1, self.more
                    done += 1
                    at_more += 1
                    block.append(ms)
                    strikes = strikes + 1 if ms > 4.0 * base_ms else 0
                    if strikes == strikes_out:  # another run's threads on the cores
                        self._lost()
                        break
                    if len(block) == self.guard:
                        if stat(block) > base_ms:  # no gain now: try again next phase
                            break
                        block = []
                else:
                    self.backoff = 1
            elif more_ms > base_ms:  # slower at more threads: the cores are shared
                self._lost()
        if done < n:
            yield n - done, self.base
        last['threads'] = (at_more * self.more + (n - at_more) * self.base) / n
        self.last, self.last_unit = last, unit
        self.planned += 1

    def _idle(self) -> 'float | None':
        return None if self.idle is None else self.idle()

    def _timed(self, updates: Callable[[int, int], None], n: int, threads: int) -> float:
        t = self.clock()
        updates(n, threads)
        return 1e3 * (self.clock() - t) / n

    def _screened(self, last: dict[str, float]) -> bool:
        """Whether the screen (a few milliseconds of the update's main matmul) runs at least
        as fast at ``more`` threads: on shared cores it runs tens of times slower, and the
        probe of whole updates (one of which can then take a second) is not tried. (Whether
        ``more`` gains is the probe's question: the screen's own gain varies with the moment.)"""
        ratio = self.screen(self.more) / max(self.screen(self.base), 1e-12)
        last['screen'] = ratio
        return ratio <= 1.0

    def _lost(self) -> None:
        self.skip = self.backoff
        self.backoff = min(2 * self.backoff, self.max_backoff)
