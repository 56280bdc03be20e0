"""The health of a run's streams as its node logs tell it: foreign messages, lost states and
simulator restarts (:class:`StreamHealth`, judged by the supervisor at the end of a run)."""

from __future__ import annotations

import pathlib
import re

from ued_ros.core.algo_graph import FOREIGN_MARK

__all__ = ['StreamHealth']

class StreamHealth:
    """What the node logs of a run say about its streams (read incrementally).

    Counted: the lines a node logs once per foreign run id (:data:`FOREIGN_MARK`), the states
    the policies logged as lost (``lost states A..B``) and the simulator restarts they saw
    (``state seq went back ...: simulator ... restarted`` or, a restart seen by its generation
    alone, ``state generation A -> B at seq N: simulator ... restarted``), per log file.
    """

    LOST = re.compile(r'lost states (\d+)\.\.(\d+)')
    RESTART = re.compile(r'(state seq went back|state generation \d+ -> \d+ at seq \d+)'
                         r'.*: simulator')

    def __init__(self, logs: pathlib.Path) -> None:
        """Watch what this supervisor's nodes add to the ``*.log`` files of ``logs``."""
        self.logs = logs
        # Logs are appended across restarts and resumes: only this invocation's lines count.
        self.offsets: dict[pathlib.Path, int] = {p: p.stat().st_size for p in logs.glob('*.log')}
        self.foreign: list[str] = []
        self.lost = 0
        self.restarts_seen = 0
        self._warned = False

    def scan(self, out=None) -> None:
        """Read what the logs gained since the last scan; warn once when disturbed."""
        for path in sorted(self.logs.glob('*.log')):
            try:
                with open(path, 'rb') as f:
                    f.seek(self.offsets.get(path, 0))
                    data = f.read()
            except OSError:
                continue
            end = data.rfind(b'\n') + 1  # a line still being written is read next time
            self.offsets[path] = self.offsets.get(path, 0) + end
            for line in data[:end].decode('utf-8', 'replace').splitlines():
                if FOREIGN_MARK in line:
                    self.foreign.append(f'{path.stem}: {line.strip()}')
                for a, b in self.LOST.findall(line):
                    self.lost += int(b) - int(a) + 1
                self.restarts_seen += bool(self.RESTART.search(line))
        if out is not None and not self._warned and (self.foreign or self.lost):
            self._warned = True
            print(f'warning: streams disturbed: {self.describe(self.summary({}, False))}',
                  file=out, flush=True)

    def summary(self, procs: dict, judge_restarts: bool) -> dict:
        """Counts for ``status.json``, and whether the streams are ``clean``.

        Not clean: foreign messages, lost states, or (``judge_restarts``: this supervisor runs
        the simulators) more simulator restarts seen by the policies than this supervisor made.
        """
        made = sum(p.restarts for k, p in procs.items() if 'simulator' in k.rsplit('/', 1)[-1])
        unexplained = max(self.restarts_seen - made, 0) if judge_restarts else 0
        return {'clean': not (self.foreign or self.lost or unexplained),
                'foreign_origins': len(self.foreign), 'foreign': self.foreign[:20],
                'lost_states': self.lost, 'simulator_restarts_seen': self.restarts_seen,
                'simulator_restarts_made': made, 'unexplained_restarts': unexplained}

    @staticmethod
    def describe(s: dict) -> str:
        """One line of the counts of :meth:`summary`."""
        return (f'{s["foreign_origins"]} foreign origin(s), {s["lost_states"]} lost states, '
                f'{s.get("unexplained_restarts", 0)} simulator restarts not made by the '
                f'supervisor' + (f'; first: {s["foreign"][0]}' if s['foreign'] else ''))
