"""Helpers of the fault-injection suite (imported by its tests and conftest.py)."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from ued_ros.core.procs import stop_groups

REPO = pathlib.Path(__file__).resolve().parents[2]
INJECT = pathlib.Path(__file__).resolve().parent / 'inject'
FAULT_SEED = int(os.environ.get('UED_FAULT_SEED', '20240613'))


def with_injection(env: dict, **faults) -> dict:
    """``env`` plus the test-only fault injector (``inject/sitecustomize.py``), armed."""
    env = dict(env)
    env['PYTHONPATH'] = os.pathsep.join([str(INJECT), str(REPO)] + [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['UED_FAULT_INJECT'] = json.dumps(faults)
    return env


def wait_for(predicate, timeout: float, period: float = 0.2, what='condition'):
    """Poll ``predicate`` until it returns a truthy value or ``timeout`` s pass (then fail).

    ``what`` names the condition in the failure (a callable is called at that moment).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f'timed out after {timeout:.0f} s waiting for '
                        f'{what() if callable(what) else what}')
        time.sleep(period)


class Procs:
    """Processes started by one test; all are killed (process group) at teardown."""

    def __init__(self, tmp_path: pathlib.Path):
        self.tmp_path = tmp_path
        self.started: list[tuple[subprocess.Popen, pathlib.Path]] = []

    def spawn(self, argv: list[str], env: dict, name: str, cwd=None) -> subprocess.Popen:
        """Start ``argv`` in its own session, output to ``<tmp>/<name>.log``."""
        log = self.tmp_path / f'{name}.log'
        fh = open(log, 'a')
        p = subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT,
                             start_new_session=True, cwd=cwd or self.tmp_path)
        fh.close()
        p.log = log  # type: ignore[attr-defined]
        self.started.append((p, log))
        return p

    def node(self, module: str, env: dict, name: str, ns: str = '/ued', *params: str,
             extra: 'list[str] | None' = None) -> subprocess.Popen:
        """Start ``python -m ued_ros.ros.<module> --ros-args -r __ns:=ns -p ...``."""
        argv = [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args', '-r', f'__ns:={ns}']
        for p in params:
            argv += ['-p', p]
        return self.spawn(argv + (extra or []), env, name)

    def kill_all(self) -> None:
        stop_groups([p for p, _ in self.started], signal.SIGKILL, timeout_s=10.0)


def read_csv(path) -> list[dict]:
    """Rows of a CSV log ([] if missing)."""
    import csv

    if not os.path.exists(path):
        return []
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def children_of(pid: int) -> list[int]:
    """Direct child pids of ``pid`` (Linux /proc)."""
    out = []
    for task in pathlib.Path(f'/proc/{pid}/task').glob('*'):
        try:
            out += [int(x) for x in (task / 'children').read_text().split()]
        except OSError:
            pass
    return out


def node_pids(train_pid: int) -> dict[str, int]:
    """``{module: pid}`` of the node processes of a ``ued-ros train`` supervisor."""
    found = {}
    for pid in children_of(train_pid):
        try:
            argv = pathlib.Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        args = [a.decode() for a in argv if a]
        for a in args:
            if a.startswith('ued_ros.ros.'):
                key = a.split('.')[-1]
                ns = next((x.split(':=')[1] for x in args if x.startswith('__ns:=')), '')
                if key in ('simulator_node', 'policy_node'):
                    key = f'{ns.rsplit("/", 1)[-1]}/{key}'
                found[key] = pid
    return found


def train_argv(*args: str) -> list[str]:
    """``python -m ued_ros.cli.main train ARGS``."""
    return [sys.executable, '-m', 'ued_ros.cli.main', 'train', *args]
