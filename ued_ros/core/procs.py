"""Stop child processes: a signal, a bounded wait, SIGKILL, reaped (train, sweep, bench, tests).

A child started with ``start_new_session=True`` leads a process group of its own; it is
signalled as a group (``os.killpg``), so whatever it started goes too. Any other child is
signalled alone: the caller's own group is never signalled.
"""

from __future__ import annotations

import os
import signal
import subprocess
from typing import Callable, Iterable

__all__ = ['signal_group', 'stop_groups']


def signal_group(proc: subprocess.Popen, sig: int) -> bool:
    """Send ``sig`` to ``proc``'s group (to ``proc`` alone if it leads none); False if gone."""
    if proc.poll() is not None:
        return False
    try:
        if os.getpgid(proc.pid) == proc.pid:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def stop_groups(procs: Iterable[subprocess.Popen], sig: int = signal.SIGINT,
                timeout_s: float = 10.0, kill_timeout_s: float = 5.0,
                on_kill: Callable[[subprocess.Popen], None] | None = None
                ) -> list[int | None]:
    """Stop every process (group) and reap it; return the exit codes (None: not reaped).

    ``sig`` goes to all of them first; then each in turn is waited for up to ``timeout_s``
    seconds, and one still running then gets SIGKILL (``on_kill(proc)`` is called just before)
    and up to ``kill_timeout_s`` more seconds.
    """
    procs = list(procs)
    for proc in procs:
        signal_group(proc, sig)
    codes: list[int | None] = []
    for proc in procs:
        code = _wait(proc, timeout_s)
        if code is None:
            if on_kill is not None:
                on_kill(proc)
            signal_group(proc, signal.SIGKILL)
            code = _wait(proc, kill_timeout_s)
        codes.append(code)
    return codes


def _wait(proc: subprocess.Popen, timeout_s: float) -> int | None:
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None


def set_realtime_priority(priority: int) -> 'str | None':
    """Run the calling thread (and threads it starts later) under SCHED_FIFO at ``priority``.

    What control loops on robots do (ros2_control's controller manager: FIFO 50), so that a
    busy machine delays the loop by a scheduling quantum at most instead of several. 0 leaves
    the scheduler alone. Returns None on success, else why it was not possible (e.g. EPERM
    without CAP_SYS_NICE) for the caller to report; a priority outside 0..99 raises.
    """
    from ued_ros.core.errors import ConfigError

    if not 0 <= int(priority) <= 99:
        raise ConfigError(f'realtime priority {priority}; allowed: 0 (off) or 1..99 (SCHED_FIFO)')
    if not priority:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as exc:
        return f'SCHED_FIFO priority {priority} not granted ({exc}); running at normal priority'
    return None
