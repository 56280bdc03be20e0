"""The teacher's record of levels per episode (``teacher_levels.csv``): assigned, ran, dropped.

``teacher_levels.csv`` is append-only (a resumed teacher continues its level ids after the
largest one in it). Every row names one episode by its key (role and
``core.episodes.KEY_COLUMNS``: slot, generation, episode_index) and has a ``status``:

* ``assigned``: the teacher's level for that episode went out (written when proposed);
* ``ran``: the level the episode actually ran, from its result (id, origin, learn and the
  values read back from the MuJoCo model, its ``return``); written for every result the
  teacher receives, manual and fault episodes included (``reason`` says why those are not
  scored);
* ``dropped``: an assignment whose episode ran another level, with the ``reason``: displaced
  by a manual level set from outside the curriculum (the first episode that ran it), not
  applied in time (the slot repeated its level, a manual one included), or its simulator
  restarted before the episode was reported (interrupted, or never started). An assignment made before the teacher itself restarted whose result never came
  stays ``assigned`` only: the result may have been published while the teacher was down, so
  the teacher cannot say it did not run (``ued-ros check`` compares with episodes.csv).

So for every episode the teacher heard of, ``ran`` is what ran, and no assigned level is left
looking as if it ran when it did not. :class:`LevelLog` is the pure bookkeeping; the teacher
node writes the rows it returns.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from typing import Iterable, Mapping

from ued_ros.core.levels import MANUAL_LEVEL_ID_BASE, MANUAL_ORIGIN

__all__ = ['COLUMNS', 'LevelLog', 'STATUSES', 'handed_out_ids']

COLUMNS = ('time', 'role', 'slot', 'generation', 'episode_index', 'status', 'level_id',
           'origin', 'learn', 'score', 'return', 'reason')
"""Columns of ``teacher_levels.csv`` before the level parameters (one column each)."""
STATUSES = ('assigned', 'ran', 'dropped')
"""Values of its ``status`` column."""


def handed_out_ids(rows: Iterable[Mapping[str, str]]) -> list[int]:
    """Teacher level ids in rows of ``teacher_levels.csv`` (not manual ids, not 0)."""
    out = []
    for r in rows:
        text = str(r.get('level_id', ''))
        if text.isdigit() and 0 < int(text) < MANUAL_LEVEL_ID_BASE:
            out.append(int(text))
    return out


class LevelLog:
    """Assignments waiting for their episode's result, and the rows to log about them.

    ``keep`` bounds the assignments kept per (role, slot): older ones are results the teacher
    never got (it was down, or the episode was never reported); they stay ``assigned``. It is a
    memory bound only, far above the lag of a loaded machine: results come from the policy
    after its update phase, so a slot of short episodes can have a dozen or more assignments
    out before their results arrive in a burst (seen: 14 within 2 s, InvertedPendulum under
    load; with the old bound of 8 the oldest were forgotten and then not recorded as dropped).
    """

    def __init__(self, keep: int = 1024, clock=time.time):
        if keep < 1:
            raise ValueError(f'LevelLog keep = {keep!r}; allowed: >= 1')
        self.keep = int(keep)
        self.clock = clock
        # (role, slot) -> {(generation, episode_index): assigned row}, oldest first
        self._pending: dict[tuple[str, int], OrderedDict] = {}
        # keys (role, slot, generation, episode_index) of assignments restored from the log
        self._restored: set[tuple] = set()
        # (role, slot) -> the latest (generation, episode_index) whose result came
        self._latest: dict[tuple[str, int], tuple[int, int]] = {}
        # (role, slot) -> (generation, level_id) of the latest episode that ran
        self._last_level: dict[tuple[str, int], tuple[int, int]] = {}

    def _row(self, status: str, role: str, slot: int, generation: int, episode_index: int,
             level_id: int, origin: str, learn: bool, values: Mapping[str, float],
             score: float = math.nan, ret: float = math.nan, reason: str = '') -> dict:
        return {'time': self.clock(), 'role': role, 'slot': int(slot),
                'generation': int(generation), 'episode_index': int(episode_index),
                'status': status, 'level_id': int(level_id), 'origin': origin,
                'learn': int(bool(learn)), 'score': score, 'return': ret, 'reason': reason,
                **{k: float(v) for k, v in values.items()}}

    def assigned(self, role: str, slot: int, generation: int, episode_index: int,
                 level_id: int, origin: str, learn: bool, score: float,
                 values: Mapping[str, float]) -> list[dict]:
        """The teacher proposed ``level_id`` for the episode: the ``assigned`` row."""
        row = self._row('assigned', role, slot, generation, episode_index, level_id, origin,
                        learn, values, score=score)
        waiting = self._pending.setdefault((role, int(slot)), OrderedDict())
        waiting[(int(generation), int(episode_index))] = row
        while len(waiting) > self.keep:
            waiting.popitem(last=False)
        return [row]

    def ran(self, role: str, slot: int, generation: int, episode_index: int, level_id: int,
            origin: str, learn: bool, values: Mapping[str, float], episode_return: float,
            reason: str = '') -> list[dict]:
        """The result of an episode came: what ran, and any assignment that did not run.

        Rows, in order: ``dropped`` for the assignments of this slot's earlier generations
        (their simulator restarted: those episodes were never reported), ``dropped`` for this
        episode's assignment if another level ran in it, then the ``ran`` row.
        """
        slot, generation, episode_index = int(slot), int(generation), int(episode_index)
        out = []
        waiting = self._pending.get((role, slot), OrderedDict())
        for key in [k for k in waiting if k[0] < generation]:
            old = waiting.pop(key)
            if (role, slot) + key in self._restored:
                continue  # its result may have come while this teacher was down: unknown
            out.append(dict(old, time=self.clock(), status='dropped', reason=(
                f'simulator restarted (generation {key[0]} ended, now {generation}) before '
                'this episode was reported (interrupted or never started)')))
        mine = waiting.pop((generation, episode_index), None)
        if mine is not None and int(mine['level_id']) != int(level_id):
            # A manual level id is new at every outside set: the first episode that runs it
            # displaced the assignment; a slot that runs it again (its previous episode ran
            # it too) repeated it because this assignment was late.
            repeat = self._last_level.get((role, slot)) == (generation, int(level_id))
            if origin == MANUAL_ORIGIN and not repeat:
                why = (f'displaced by manual level {level_id} (set from outside the '
                       'curriculum)')
            else:
                why = (f'not applied: the episode ran level {level_id} ({origin}) (the '
                       'assignment came too late or was not set; the slot repeated its level)')
            out.append(dict(mine, time=self.clock(), status='dropped', reason=why))
        out.append(self._row('ran', role, slot, generation, episode_index, level_id, origin,
                             learn, values, ret=episode_return, reason=reason))
        self._saw(role, slot, generation, episode_index, level_id)
        return out

    def _saw(self, role: str, slot: int, generation: int, episode_index: int,
             level_id: int) -> None:
        key = (int(generation), int(episode_index))
        if key > self._latest.get((role, int(slot)), (-1, -1)):
            self._latest[(role, int(slot))] = key
            self._last_level[(role, int(slot))] = (int(generation), int(level_id))

    def reported(self, role: str, slot: int, generation: int, episode_index: int) -> bool:
        """Whether the episode's result (or a later one of its slot) already came.

        A slot runs its episodes in order, so a request for such an episode is stale: it was
        published before the episode ran (a repeated request, or one the teacher read after
        the result) and an assignment for it now could never run. The teacher ignores it.
        """
        return (int(generation), int(episode_index)) <= self._latest.get(
            (role, int(slot)), (-1, -1))

    def restore(self, rows: Iterable[Mapping[str, str]]) -> int:
        """Rebuild the waiting assignments from an existing log (a resumed teacher).

        Returns how many assignments still wait for their episode's result.
        """
        settled = set()
        assigned = []
        for r in rows:
            try:
                key = (r['role'], int(r['slot']), int(r['generation']), int(r['episode_index']))
            except (KeyError, TypeError, ValueError):
                continue  # a log of an older version (no key columns): nothing to restore
            if r.get('status') == 'assigned':
                assigned.append((key, dict(r)))
            elif r.get('status') in ('ran', 'dropped'):
                settled.add(key)
                if r.get('status') == 'ran':
                    try:
                        self._saw(*key, int(r['level_id']))
                    except (KeyError, TypeError, ValueError):
                        self._saw(*key, -1)
        for key, row in assigned:
            if key not in settled:
                waiting = self._pending.setdefault(key[:2], OrderedDict())
                waiting[key[2:]] = row
                self._restored.add(key)
                while len(waiting) > self.keep:
                    waiting.popitem(last=False)
        return sum(len(w) for w in self._pending.values())

    @property
    def waiting(self) -> int:
        """Assignments waiting for their episode's result."""
        return sum(len(w) for w in self._pending.values())
