"""stop_groups: a signal, a bounded wait, SIGKILL to the whole group, reaped."""

import os
import signal
import subprocess
import sys
import time

import pytest

from ued_ros.core.procs import signal_group, stop_groups

pytestmark = pytest.mark.skipif(sys.platform == 'win32', reason='POSIX process groups')


def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (absent, or a zombie nobody reaped yet)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            with open(f'/proc/{pid}/stat') as f:
                if f.read().rsplit(')', 1)[1].split()[0] == 'Z':
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.02)
    return False


def _spawn(script: str, new_session: bool = True) -> subprocess.Popen:
    return subprocess.Popen(['sh', '-c', script], stdout=subprocess.PIPE, text=True,
                            start_new_session=new_session)


def test_a_cooperative_group_stops_on_the_first_signal():
    # A Python process, not `sh -c 'trap "exit 7" INT; while :; do sleep 0.05; done'`, which
    # once (CI, under load) ran on past the SIGINT until the SIGKILL (-9). The likely cause is
    # sh's: a SIGINT that lands while sh forks `sleep` is taken by the child before its exec,
    # the sleep exits normally, and a shell waiting for a child that did not die of SIGINT may
    # ignore its own (wait-and-cooperative-exit). Python's handler has no such window.
    proc = subprocess.Popen(
        [sys.executable, '-c', 'import signal, sys, time\n'
         'signal.signal(signal.SIGINT, lambda *a: sys.exit(7))\n'
         'print("ready", flush=True)\n'
         'time.sleep(60)\n'], stdout=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stdout.readline() == 'ready\n'
    killed = []
    assert stop_groups([proc], signal.SIGINT, timeout_s=5.0, on_kill=killed.append) == [7]
    assert killed == []


def test_a_group_ignoring_sigint_is_killed_with_its_children_and_reaped():
    proc = _spawn('trap "" INT; sleep 30 & echo $!; wait')
    child = int(proc.stdout.readline())
    killed = []
    t0 = time.monotonic()
    codes = stop_groups([proc], signal.SIGINT, timeout_s=0.3, kill_timeout_s=5.0,
                        on_kill=killed.append)
    assert codes == [-signal.SIGKILL] and killed == [proc]
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == -signal.SIGKILL  # reaped
    assert _gone(child)


def test_every_process_gets_the_signal_before_any_wait():
    procs = [_spawn('trap "exit 0" TERM; echo ready; while :; do sleep 0.05; done')
             for _ in range(3)]
    for p in procs:
        assert p.stdout.readline() == 'ready\n'
    t0 = time.monotonic()
    assert stop_groups(procs, signal.SIGTERM, timeout_s=5.0) == [0, 0, 0]
    assert time.monotonic() - t0 < 5.0


def test_a_child_in_our_own_group_is_signalled_alone_and_a_finished_one_is_left():
    proc = _spawn('echo ready; exec sleep 30', new_session=False)
    assert proc.stdout.readline() == 'ready\n'
    assert os.getpgid(proc.pid) == os.getpgid(0)
    assert stop_groups([proc], signal.SIGTERM) == [-signal.SIGTERM]  # and we are still here
    assert not signal_group(proc, signal.SIGKILL)  # exited: nothing to signal
    assert stop_groups([proc]) == [-signal.SIGTERM]


def test_realtime_priority_is_checked_and_reported():
    import os

    import pytest

    from ued_ros.core.errors import ConfigError
    from ued_ros.core.procs import set_realtime_priority

    with pytest.raises(ConfigError, match='realtime priority 100; allowed: 0 .* 1..99'):
        set_realtime_priority(100)
    assert set_realtime_priority(0) is None  # off: nothing changes
    pid = os.fork()
    if pid == 0:  # a child, so the test process keeps its own scheduler
        note = set_realtime_priority(10)
        ok = note is None and os.sched_getscheduler(0) == os.SCHED_FIFO
        refused = note is not None and 'not granted' in note
        os._exit(0 if ok or refused else 1)
    assert os.waitpid(pid, 0)[1] == 0
