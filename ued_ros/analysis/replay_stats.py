"""How a run's curriculum spent its training, from the run's own logs.

Three questions asked of a collapsing replay curriculum (PLR⊥, ACCEL), answered for any run:

- **Concentration of learning**: the share of the student's learn steps (env steps of the
  episodes it trained on: ``learn = 1`` in episodes.csv; under PLR⊥ only replays) taken on
  the top 1 and top 10 levels, and the effective number of levels ``1 / sum_i p_i^2``
  (inverse Simpson index of the learn-step shares ``p_i``: k levels sharing equally give k).
- **The level buffer over time**: its size (inserts minus evictions in teacher_events.csv),
  its fill against ``capacity`` and the evictions, per window of env steps; whether it ever
  filled and evicted.
- **Where the replayed levels lie** in the training box: per varied parameter the quartiles
  of the position ``(value - low) / (high - low)`` of the replayed episodes' levels (0 = the
  low corner), and the share within 10 % of each bound, beside the same for new levels.

:func:`replay_stats` reads one run directory; :func:`stats_markdown` is the table that
``ued-ros replay-stats`` prints. Inputs are the CSV logs every run writes (episodes.csv,
teacher_events.csv, params.yaml); nothing is re-run.
"""

from __future__ import annotations

import collections
import math
import pathlib
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.analysis.runs import _node_param, _read_csv, load_run

__all__ = ['ReplayStats', 'concentration', 'buffer_trace', 'box_positions', 'replay_stats',
           'stats_markdown']

EDGE = 0.1
"""Share of the box width counted as 'at a bound' in :func:`box_positions`."""


@dataclass
class ReplayStats:
    """The answers of the module docstring for one run."""

    run: str
    algo: str
    steps: int
    """Env steps of the episodes in episodes.csv (the last episode's end)."""
    episodes: int
    replay_share: float
    """Share of episodes that ran a replayed level (origin 'replay')."""
    learn_steps: int
    distinct_learn_levels: int
    top1_share: float
    top10_share: float
    effective_levels: float
    capacity: 'int | None'
    inserts: int
    evictions: int
    max_size: int
    buffer: list[dict[str, float]] = field(default_factory=list)
    """Per window: end step, buffer size, fill (size / capacity), evictions so far."""
    positions: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    """``{param: {'replay'|'new': {q25, q50, q75, at_low, at_high, n}}}``."""

    def as_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)


def _int(text: Any, default: int = 0) -> int:
    try:
        return int(float(text))
    except (TypeError, ValueError):
        return default


def concentration(rows: Sequence[Mapping[str, str]]) -> dict[str, float]:
    """Learn-step shares of the levels in episodes.csv ``rows`` (module docstring).

    Returns learn_steps, distinct_learn_levels, top1_share, top10_share, effective_levels
    (NaN shares when nothing was learned on).
    """
    per_level: collections.Counter = collections.Counter()
    for r in rows:
        if str(r.get('learn', '1')) in ('1', 'True', 'true'):
            per_level[str(r.get('level_id'))] += _int(r.get('length'))
    total = sum(per_level.values())
    if total <= 0:
        return {'learn_steps': 0, 'distinct_learn_levels': 0, 'top1_share': math.nan,
                'top10_share': math.nan, 'effective_levels': math.nan}
    shares = np.array(sorted(per_level.values(), reverse=True), float) / total
    return {'learn_steps': int(total), 'distinct_learn_levels': int(len(shares)),
            'top1_share': float(shares[0]), 'top10_share': float(shares[:10].sum()),
            'effective_levels': float(1.0 / np.sum(shares ** 2))}


def buffer_trace(events: Sequence[Mapping[str, str]], episode_steps: Sequence[int],
                 capacity: 'int | None', window: int) -> tuple[list[dict[str, float]], dict]:
    """The buffer's size per window of env steps, from teacher_events.csv ``events``.

    ``episode_steps[k]`` is the env step at which the k-th episode (teacher order) ended; an
    event's ``episodes`` column (episodes observed when it happened) places it in time.
    Returns the windows and the totals (inserts, evictions, max_size).
    """
    if window <= 0:
        raise ValueError(f'window = {window!r}; allowed: > 0 env steps')
    last = episode_steps[-1] if episode_steps else 0

    def step_of(n_episodes: int) -> int:
        if not episode_steps or n_episodes <= 0:
            return 0
        return int(episode_steps[min(n_episodes, len(episode_steps)) - 1])

    changes = []
    for e in events:
        kind = e.get('kind')
        if kind in ('insert', 'evict'):
            changes.append((step_of(_int(e.get('episodes'))), 1 if kind == 'insert' else -1))
    changes.sort(key=lambda c: c[0])  # stable: an insert and its eviction stay in order
    size = inserts = evictions = max_size = 0
    out, i = [], 0
    edges = list(range(window, last + window, window)) or [window]
    for end in edges:
        while i < len(changes) and changes[i][0] <= end:
            at = changes[i][0]
            while i < len(changes) and changes[i][0] == at:  # one episode's changes at once
                size += changes[i][1]
                inserts += changes[i][1] > 0
                evictions += changes[i][1] < 0
                i += 1
            max_size = max(max_size, size)
        out.append({'step': float(min(end, last) if last else end), 'size': float(size),
                    'fill': float(size / capacity) if capacity else math.nan,
                    'evictions': float(evictions)})
    return out, {'inserts': inserts, 'evictions': evictions, 'max_size': max_size}


def box_positions(rows: Sequence[Mapping[str, str]], low: Mapping[str, float],
                  high: Mapping[str, float], edge: float = EDGE) -> dict[str, dict]:
    """Positions in the training box of the levels of replayed and of new episodes.

    'new' is every teacher level that was not a replay (new, dr, an ACCEL child); manual and
    SFL scoring episodes are left out.
    """
    out: dict[str, dict] = {}
    for name in low:
        span = float(high[name]) - float(low[name])
        out[name] = {}
        for origin in ('replay', 'new'):
            vals = []
            for r in rows:
                # 'new': every level the teacher did not replay (new, dr, edited children)
                if (r.get('origin') == 'replay') != (origin == 'replay') or \
                        r.get('origin') in ('manual', 'scoring'):
                    continue
                try:
                    v = float(r.get(f'level.{name}', 'nan'))
                except ValueError:
                    continue
                if math.isfinite(v) and span > 0:
                    vals.append((v - float(low[name])) / span)
            a = np.array(vals, float)
            if a.size == 0:
                out[name][origin] = {'n': 0}
                continue
            q25, q50, q75 = np.quantile(a, [0.25, 0.5, 0.75])
            out[name][origin] = {'n': int(a.size), 'q25': float(q25), 'q50': float(q50),
                                 'q75': float(q75), 'at_low': float(np.mean(a <= edge)),
                                 'at_high': float(np.mean(a >= 1.0 - edge))}
    return out


def replay_stats(run_dir: 'str | pathlib.Path', role: str = 'protagonist',
                 window: int = 0) -> ReplayStats:
    """:class:`ReplayStats` of one run directory (``window`` 0: a tenth of its steps)."""
    from ued_ros.core.levels import level_space

    rec = load_run(run_dir)
    rows = _read_csv(rec.path / 'logs' / role / 'episodes.csv')
    events = _read_csv(rec.path / 'logs' / 'teacher_events.csv')
    steps = [_int(r.get('step')) for r in rows]
    last = max(steps, default=0)
    capacity = _node_param(rec.path, 'teacher', 'algo_config.capacity')
    capacity = _int(capacity, 0) or None
    trace, totals = buffer_trace(events, sorted(steps), capacity,
                                 window or max(1, -(-last // 10)))
    varied = _node_param(rec.path, 'teacher', 'varied') or ()
    varied = [v for v in ([varied] if isinstance(varied, str) else varied) if v] or None
    space = level_space(rec.env, varied)
    idx = [space.names.index(n) for n in space.varied]
    low = dict(zip(space.varied, space.train_low[idx]))
    high = dict(zip(space.varied, space.train_high[idx]))
    conc = concentration(rows)
    n = len(rows)
    return ReplayStats(
        run=rec.name, algo=rec.algo, steps=last, episodes=n,
        replay_share=(sum(r.get('origin') == 'replay' for r in rows) / n) if n else math.nan,
        capacity=capacity, buffer=trace, positions=box_positions(rows, low, high),
        **conc, **totals)


def _f(x: Any, digits: int = 2) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return '-'
    return f'{x:.{digits}f}' if isinstance(x, float) else str(x)


def stats_markdown(stats: Sequence[ReplayStats]) -> str:
    """The tables ``ued-ros replay-stats`` prints: one row per run, then the box positions."""
    lines = ['| run | steps | episodes | replay share | learn steps | levels learned on | '
             'top-1 share | top-10 share | effective levels | capacity | max size | '
             'evictions |', '|' + '---|' * 12]
    for s in stats:
        lines.append(f'| {s.run} | {s.steps} | {s.episodes} | {_f(s.replay_share)} | '
                     f'{s.learn_steps} | {s.distinct_learn_levels} | {_f(s.top1_share)} | '
                     f'{_f(s.top10_share)} | {_f(s.effective_levels, 1)} | '
                     f'{s.capacity or "-"} | {s.max_size} | {s.evictions} |')
    lines += ['', 'Levels in the training box (position 0 = low bound, 1 = high bound; '
              f'"at low/high": within {EDGE:.0%} of the bound), replayed vs new episodes:', '',
              '| run | parameter | origin | episodes | q25 | median | q75 | at low | at high |',
              '|' + '---|' * 9]
    for s in stats:
        for name, by_origin in s.positions.items():
            for origin, p in by_origin.items():
                if not p.get('n'):
                    continue
                lines.append(f'| {s.run} | {name} | {origin} | {p["n"]} | {_f(p["q25"])} | '
                             f'{_f(p["q50"])} | {_f(p["q75"])} | {_f(p["at_low"])} | '
                             f'{_f(p["at_high"])} |')
    return '\n'.join(lines) + '\n'
