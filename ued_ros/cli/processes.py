"""Node processes of a run: one supervised process per node (:class:`_Proc`), its command line
and its environment (confined to this host, ROS logs in the run directory)."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
from typing import Any

def _pdeathsig():
    """A preexec_fn making the child get SIGTERM when the supervisor dies (Linux), or None."""
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return preexec


class _Proc:
    """One supervised node process (``argv`` may be a function, called at every start).

    Created stopped: :meth:`start` starts it (``_start_here``).
    """

    def __init__(self, name: str, argv: 'list[str] | Any', env: dict[str, str],
                 log: pathlib.Path):
        self.name, self.argv, self.env, self.log = name, argv, env, log
        self.restarts = 0
        self.exits: list[int] = []
        self.popen: subprocess.Popen | None = None
        self.fh = None
        self.started_argv: list[str] = []

    def start(self) -> None:
        if self.fh is not None:
            self.fh.close()
        self.fh = open(self.log, 'a')
        self.started_argv = self.argv() if callable(self.argv) else list(self.argv)
        # cwd: the proc/ folder (MuJoCo writes MUJOCO_LOG.TXT into the working directory).
        self.popen = subprocess.Popen(self.started_argv, env=self.env, stdout=self.fh,
                                      stderr=subprocess.STDOUT, start_new_session=True,
                                      preexec_fn=_pdeathsig(), cwd=self.log.parent)

    def poll(self) -> 'int | None':
        return self.popen.poll() if self.popen else 0

    def stop(self, sig: int = signal.SIGINT) -> None:
        if self.popen and self.popen.poll() is None:
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> 'int | None':
        if not self.popen:
            return 0
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def tail(self, n: int = 5) -> str:
        try:
            return ''.join(self.log.read_text().splitlines(True)[-n:])
        except OSError:
            return ''


def _ros_params(values: dict[str, Any]) -> list[str]:
    """``-p name:=value`` arguments for ``values``."""
    return [a for k, v in values.items() for a in ('-p', f'{k}:={v}')]


def _node_argv(module: str, ns: str, params_file: pathlib.Path, extra: list[str]) -> list[str]:
    return [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args', '-r', f'__ns:={ns}',
            '--params-file', str(params_file), *extra]


def _ros_env(run: pathlib.Path) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['ROS_LOG_DIR'] = str(run / 'ros_logs')
    env.setdefault('PYTHONUNBUFFERED', '1')
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


class _Elsewhere:
    """The main policy of a ``--only simulators`` host: it runs on the learner host."""

    popen = fh = None
    restarts = 0

    def __init__(self, name: str) -> None:
        self.name, self.exits = name, []

    def poll(self) -> None:
        return None
