"""``ued-ros check RUN_DIR``: do a run's records agree with each other? (pure: no rclpy)

A run writes the same facts several times: the policy's ``logs/<role>/episodes.csv``, the
teacher's ``logs/teacher_levels.csv`` and ``logs/teacher_events.csv``, and the bag (the
``<role>/episode`` results and ``teacher_events``). :func:`check_records` cross-checks them:

1. keys unique: an episode key (role, ``core.episodes.KEY_COLUMNS``: slot, generation,
   episode_index) appears once in episodes.csv, once in the bag, and at most once per status
   in teacher_levels.csv (``core.level_log``);
2. every episode has its result in the teacher's record (a ``ran`` row) and every ``ran`` row
   its episode in episodes.csv;
3. every result's level (id and origin) is the one the teacher's record says ran, and an
   assignment whose episode ran another level is recorded as ``dropped``; the bag's results
   carry the same level and return as episodes.csv;
4. counts agree: episodes in episodes.csv and in the bag, teacher events (kind, level, detail)
   in teacher_events.csv and in the bag, manual and fault episodes and the teacher's
   ``manual_ignored`` / ``fault_ignored`` events, ``dropped`` rows and ``dropped`` events.

Gaps that a supervised restart explains are notes, not disagreements (``status.json``
``restarts``, and what the run directory shows across ``--resume`` sessions:
:func:`restarts_seen`): results the teacher missed while it was down, episodes.csv rows a
resumed policy cut back, teacher_events.csv rows cut back to the teacher's checkpoint,
messages a killed recorder never flushed. Anything else is a problem; ``ued-ros check`` exits 1 if there is one.
"""

from __future__ import annotations

import collections
import csv
import json
import math
import pathlib
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

from ued_ros.core.episodes import KEY_COLUMNS

__all__ = ['CheckReport', 'RunRecords', 'check_records', 'check_run', 'load_run']

EXAMPLES = 5
"""Examples listed per problem."""


@dataclass
class RunRecords:
    """What a run recorded, as plain rows (CSV dicts of strings; bag messages as dicts)."""

    episodes: dict[str, list[dict]] = field(default_factory=dict)
    """role -> rows of ``logs/<role>/episodes.csv``."""
    teacher_levels: list[dict] = field(default_factory=list)
    teacher_events: list[dict] = field(default_factory=list)
    bag_episodes: 'dict[str, list[dict]] | None' = None
    """role -> results on ``<role>/episode`` in the bag (None: no bag)."""
    bag_events: 'list[dict] | None' = None
    """``teacher_events`` messages in the bag (kind, level_id, detail; None: no bag)."""
    restarts: dict[str, int] = field(default_factory=dict)
    """Restarts per supervised node (``teacher``, ``<role>/policy``, ``recorder``, ...): the
    larger of ``status.json``'s (the last session only) and what the run directory shows
    across sessions (:func:`restarts_seen`)."""
    teacher_roles: 'list[str] | None' = None
    """Roles whose results the teacher receives (None: every role with an episodes.csv)."""


@dataclass
class CheckReport:
    """Counts, notes (explained gaps) and problems (disagreements) of one run."""

    counts: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when nothing disagrees."""
        return not self.problems

    def text(self, name: str = 'run') -> str:
        """The report ``ued-ros check`` prints."""
        lines = [f'{name}: ' + ('records agree' if self.ok else
                                f'{len(self.problems)} disagreement(s)')]
        lines += [f'  {k}: {v}' for k, v in self.counts.items()]
        lines += [f'  note: {n}' for n in self.notes]
        lines += [f'  DISAGREE: {p}' for p in self.problems]
        return '\n'.join(lines)


def _key(row: dict) -> tuple[str, str, str]:
    """(slot, generation, episode_index) as strings ('' generation: a log of an older run)."""
    return tuple(str(row.get(c, '')).strip() for c in KEY_COLUMNS)  # type: ignore[return-value]


def _dupes(keys: Iterable) -> list:
    counts = collections.Counter(keys)
    return [k for k, n in counts.items() if n > 1]


def _show(items: list) -> str:
    items = list(items)
    more = f' (+{len(items) - EXAMPLES} more)' if len(items) > EXAMPLES else ''
    return ', '.join(str(x) for x in items[:EXAMPLES]) + more


def _same_number(a, b, tol: float = 1e-6) -> bool:
    try:
        x, y = float(a), float(b)
    except (TypeError, ValueError):
        return str(a) == str(b)
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) and math.isnan(y)
    return abs(x - y) <= tol * max(1.0, abs(x), abs(y))


def check_records(rec: RunRecords) -> CheckReport:
    """Cross-check the records of one run (module docstring)."""
    out = CheckReport()
    restarted = lambda name: rec.restarts.get(name, 0) > 0  # noqa: E731
    teacher_down = restarted('teacher')
    recorder_down = restarted('recorder')

    def gap(what: str, items: list, explained: bool, why: str) -> None:
        if not items:
            return
        text = f'{what}: {len(items)} ({_show(sorted(items))})'
        (out.notes if explained else out.problems).append(
            text + (f'; explained: {why}' if explained else ''))

    levels = collections.defaultdict(list)  # (role, key) -> teacher_levels rows
    for r in rec.teacher_levels:
        levels[(r.get('role', ''), _key(r))].append(r)
    has_status = bool(rec.teacher_levels) and 'status' in rec.teacher_levels[0]
    by_status = collections.Counter(r.get('status', 'assigned') for r in rec.teacher_levels)
    out.counts['teacher_levels.csv rows'] = dict(sorted(by_status.items()))
    if rec.teacher_levels and not has_status:
        out.notes.append('teacher_levels.csv has no status column (a run of an older version): '
                         'the levels that ran are not recorded there; only keys are checked')
    teacher_roles = rec.teacher_roles if rec.teacher_roles is not None else list(rec.episodes)
    if rec.bag_episodes is None:
        out.notes.append('no bag (a run with --no-record): the CSV logs only are checked')

    # 1. keys unique
    for role, rows in sorted(rec.episodes.items()):
        out.counts[f'{role} episodes.csv rows'] = len(rows)
        if rows and 'generation' not in rows[0]:
            out.notes.append(f'{role} episodes.csv has no generation column (an older run): '
                             'keys are (slot, episode_index) and repeat after a restart')
        d = _dupes(_key(r) for r in rows)
        if d:
            out.problems.append(f'{role} episodes.csv: {len(d)} episode keys (slot, generation, '
                                f'episode_index) repeat: {_show(sorted(d))}')
    for (role, key), rows in sorted(levels.items()):
        for status, n in collections.Counter(r.get('status', 'assigned') for r in rows).items():
            if n > 1:
                out.problems.append(f'teacher_levels.csv: {role} episode {key} has {n} '
                                    f'{status!r} rows')
    if rec.bag_episodes is not None:
        for role, msgs in sorted(rec.bag_episodes.items()):
            d = _dupes(_key(m) for m in msgs)
            if d:
                out.problems.append(f'bag {role}/episode: {len(d)} episode keys repeat: '
                                    f'{_show(sorted(d))}')

    # 2. and 3. every episode has its result in the teacher's record, with the same level
    if has_status:
        for role in teacher_roles:
            rows = rec.episodes.get(role, [])
            ran = {k: v for (r, k), v in levels.items() if r == role}
            csv_keys = {_key(r): r for r in rows}
            missing, wrong, undropped, unseen = [], [], [], []
            for key, row in csv_keys.items():
                got = [x for x in ran.get(key, []) if x.get('status') == 'ran']
                if not got:
                    missing.append(key)
                    continue
                if (str(got[0].get('level_id')) != str(row.get('level_id'))
                        or got[0].get('origin') != row.get('origin')):
                    wrong.append((key, f'episodes.csv {row.get("level_id")} '
                                       f'{row.get("origin")} vs teacher {got[0].get("level_id")} '
                                       f'{got[0].get("origin")}'))
            for key, group in ran.items():
                assigned = [x for x in group if x.get('status') == 'assigned']
                dropped = [x for x in group if x.get('status') == 'dropped']
                if key in csv_keys and assigned:
                    ran_id = str(csv_keys[key].get('level_id'))
                    if str(assigned[0].get('level_id')) != ran_id and not dropped:
                        # No "ran" row: the teacher never saw this episode's result (it was
                        # down), so it could not record the assignment as dropped either.
                        seen = any(x.get('status') == 'ran' for x in group)
                        (undropped if seen else unseen).append(
                            (key, f'assigned {assigned[0].get("level_id")}, ran {ran_id}'))
                    if str(assigned[0].get('level_id')) == ran_id and dropped:
                        wrong.append((key, f'level {ran_id} ran but is recorded as dropped'))
            extra = [k for k, g in ran.items() if k not in csv_keys
                     and any(x.get('status') == 'ran' for x in g)]
            gap(f'{role}: episodes in episodes.csv without a "ran" row in teacher_levels.csv',
                missing, teacher_down, 'the teacher was restarted (results published while '
                'it was down never reached it)')
            gap(f'{role}: assignments whose episode ran another level, unseen by the teacher '
                '(no "ran" row), not recorded as dropped', unseen, teacher_down,
                'the teacher was restarted (it never saw these episodes, so it could not '
                'record their assignments as dropped)')
            gap(f'{role}: "ran" rows of teacher_levels.csv without their episode in '
                'episodes.csv', extra, restarted(f'{role}/policy'),
                'the policy was restarted (a resumed policy cuts its episodes.csv back)')
            if wrong:
                out.problems.append(f'{role}: {len(wrong)} episodes whose level disagrees '
                                    f'with teacher_levels.csv: {_show(wrong)}')
            if undropped:
                out.problems.append(f'{role}: {len(undropped)} assignments whose episode ran '
                                    'another level are not recorded as dropped: '
                                    f'{_show(undropped)}')

    # 3./4. the bag's results against episodes.csv
    if rec.bag_episodes is not None:
        for role, rows in sorted(rec.episodes.items()):
            msgs = {_key(m): m for m in rec.bag_episodes.get(role, [])}
            out.counts[f'{role} bag episodes'] = len(rec.bag_episodes.get(role, []))
            csv_keys = {_key(r): r for r in rows}
            gap(f'{role}: episodes in episodes.csv but not in the bag',
                [k for k in csv_keys if k not in msgs], recorder_down,
                'the recorder was restarted (its unflushed messages are lost)')
            gap(f'{role}: episodes in the bag but not in episodes.csv',
                [k for k in msgs if k not in csv_keys], restarted(f'{role}/policy'),
                'the policy was restarted (a resumed policy cuts its episodes.csv back)')
            wrong = [k for k, r in csv_keys.items() if k in msgs and not (
                str(msgs[k]['level_id']) == str(r.get('level_id'))
                and msgs[k]['origin'] == r.get('origin')
                and _same_number(msgs[k]['return'], r.get('return')))]
            if wrong:
                out.problems.append(f'{role}: {len(wrong)} episodes whose level or return '
                                    f'differs between the bag and episodes.csv: {_show(wrong)}')

    # 4. counts of events
    kinds = collections.Counter(r.get('kind', '') for r in rec.teacher_events)
    out.counts['teacher_events.csv'] = dict(sorted(kinds.items()))
    if rec.bag_events is not None:
        bag_kinds = collections.Counter(m['kind'] for m in rec.bag_events)
        out.counts['bag teacher_events'] = dict(sorted(bag_kinds.items()))
        as_tuple = lambda e: (e.get('kind', ''), str(e.get('level_id', '')),  # noqa: E731
                              e.get('detail', ''))
        in_csv = collections.Counter(as_tuple(e) for e in rec.teacher_events)
        in_bag = collections.Counter(as_tuple(e) for e in rec.bag_events)
        gap('teacher events in the bag but not in teacher_events.csv',
            list((in_bag - in_csv).elements()), teacher_down,
            'the teacher was restarted (teacher_events.csv is cut back to its checkpoint)')
        gap('teacher events in teacher_events.csv but not in the bag',
            list((in_csv - in_bag).elements()), recorder_down,
            'the recorder was restarted (its unflushed messages are lost)')
    if has_status:
        explained = teacher_down
        for origin_kind, flag in (('manual_ignored', 'manual'), ('fault_ignored', 'fault')):
            if flag == 'manual':
                n_csv = sum(r.get('origin') == 'manual' for role in teacher_roles
                            for r in rec.episodes.get(role, []))
            else:
                n_csv = sum(str(r.get('fault', '0')) == '1' for role in teacher_roles
                            for r in rec.episodes.get(role, []))
            n_events = kinds.get(origin_kind, 0)
            if n_csv != n_events:
                text = (f'{flag} episodes: {n_csv} in episodes.csv, {n_events} '
                        f'{origin_kind} events in teacher_events.csv')
                (out.notes if explained else out.problems).append(
                    text + ('; explained: the teacher was restarted' if explained else ''))
        if by_status.get('dropped', 0) != kinds.get('dropped', 0):
            text = (f'dropped assignments: {by_status.get("dropped", 0)} rows in '
                    f'teacher_levels.csv, {kinds.get("dropped", 0)} dropped events')
            (out.notes if explained else out.problems).append(
                text + ('; explained: the teacher was restarted' if explained else ''))
    restarts = {k: v for k, v in rec.restarts.items() if v}
    out.counts['restarts'] = restarts or 'none'
    return out


# -- loading a run directory ------------------------------------------------------------------

def _read_csv(path: pathlib.Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def _episode_dict(msg) -> dict:
    return {'slot': int(msg.slot), 'generation': int(getattr(msg, 'generation', 0)),
            'episode_index': int(msg.episode_index), 'level_id': int(msg.level.level_id),
            'origin': str(msg.level.origin), 'return': float(msg.episode_return),
            'role': str(msg.role)}


def load_run(run_dir: 'str | pathlib.Path', bag: bool = True) -> RunRecords:
    """Read a run directory's records (``bag=False``: leave the bag out).

    Raises:
        ConfigError: ``run_dir`` is not a run directory (no ``logs/``), or a bag is unfinished.
    """
    from ued_ros.core.errors import ConfigError

    run = pathlib.Path(run_dir)
    logs = run / 'logs'
    if not logs.is_dir():
        raise ConfigError(f'{str(run)!r} is not a run directory (no logs/); allowed: the '
                          '--run-dir of ued-ros train')
    rec = RunRecords()
    for path in sorted(logs.glob('*/episodes.csv')):
        rec.episodes[path.parent.name] = _read_csv(path)
    rec.teacher_levels = _read_csv(logs / 'teacher_levels.csv')
    rec.teacher_events = _read_csv(logs / 'teacher_events.csv')
    for name in ('status.json', 'run.json'):
        try:
            info = json.loads((run / name).read_text())
        except (OSError, ValueError):
            continue
        if name == 'status.json':
            rec.restarts = {k: int(v) for k, v in (info.get('restarts') or {}).items()}
        elif info.get('roles'):
            rec.teacher_roles = [r for r in info['roles'] if r in rec.episodes]
    for name, n in restarts_seen(run, rec.episodes).items():
        rec.restarts[name] = max(n, rec.restarts.get(name, 0))
    if bag:
        from ued_ros.bag import bag_dirs, read_bag

        dirs = bag_dirs(run)
        if dirs:
            rec.bag_episodes = {role: [] for role in rec.episodes}
            rec.bag_events = []
            for m in read_bag(dirs):
                name = m.topic.rsplit('/', 2)
                if m.topic.endswith('/teacher_events'):
                    rec.bag_events.append({'kind': str(m.msg.kind),
                                           'level_id': int(m.msg.level_id),
                                           'detail': str(m.msg.detail)})
                elif name[-1] == 'episode' and len(name) == 3:
                    rec.bag_episodes.setdefault(name[-2], []).append(_episode_dict(m.msg))
    return rec


def restarts_seen(run: pathlib.Path, episodes: 'dict[str, list[dict]]') -> dict[str, int]:
    """Restarts the run directory shows, over every session (``--resume`` included).

    ``status.json`` counts the last supervisor's restarts only; the node logs in ``proc/`` are
    appended across sessions: the teacher's ``resumed teacher from`` lines, a policy's
    ``resumed from`` lines; every recorder start after the first writes a new ``bag_<n>``;
    every simulator start has its own generation in episodes.csv.
    """
    seen: dict[str, int] = {}

    def count(path: pathlib.Path, mark: str) -> int:
        try:
            return path.read_text(errors='replace').count(mark)
        except OSError:
            return 0

    try:  # a composed run (--composed, the smoke scale): every node logs to one file
        composed = (run / 'proc' / 'composed.log').read_text(errors='replace')
    except OSError:
        composed = ''
    seen['teacher'] = (count(run / 'proc' / 'teacher.log', 'resumed teacher from')
                       + composed.count('resumed teacher from'))
    for role, rows in episodes.items():
        # composed.log lines name their node: '[<namespace>.<role>.policy]: resumed from ...'
        mark = re.compile(r'[.\[]' + re.escape(role) + r'\.policy\]: resumed from ')
        seen[f'{role}/policy'] = (count(run / 'proc' / f'{role}_policy.log', 'resumed from')
                                  + len(mark.findall(composed)))
        gens = collections.defaultdict(set)
        for r in rows:
            gens[r.get('simulator', '0')].add(r.get('generation', ''))
        for sim, g in gens.items():
            name = f'{role}/simulator' + (f'_{sim}' if sim not in ('0', '') else '')
            seen[name] = max(0, len(g - {''}) - 1)
    bags = [d for d in run.glob('bag*') if d.is_dir()]
    seen['recorder'] = max(0, len(bags) - 1)
    return {k: v for k, v in seen.items() if v}


def check_run(run_dir: 'str | pathlib.Path', bag: bool = True) -> CheckReport:
    """:func:`check_records` of :func:`load_run`."""
    return check_records(load_run(run_dir, bag))
