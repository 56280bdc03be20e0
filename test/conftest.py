"""Shared fixtures: every ROS test gets its own DDS domain, localhost discovery, a log dir."""

import itertools
import os
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'test'))  # ued_test_helpers

# In CI (CI=true) a test that skips for a missing rclpy / ued_ros_msgs fails instead.
from ci_required import pytest_make_collect_report, pytest_runtest_makereport  # noqa: E402,F401

# Domains 20..99 are for the test suite. A test holds an flock on /tmp/ued_ros_domain_<id>.lock
# for as long as it runs, so pytest processes running at the same time never share a domain.
_DOMAIN_RANGE = range(20, 100)
_DOMAINS = itertools.count(os.getpid() % len(_DOMAIN_RANGE))


def _next_domain():
    """A free domain id and the open lock file that reserves it (closed at the test's end);
    the lock scheme of the Ray sweep backend's tasks, so tests and tasks never share one."""
    from ued_ros.cli.sweep_backend import lock_domain

    return lock_domain(_DOMAIN_RANGE.start, len(_DOMAIN_RANGE),
                       start=next(_DOMAINS) % len(_DOMAIN_RANGE))


@pytest.fixture
def ros_env(tmp_path, monkeypatch, request):
    """Environment for a ROS test: unique ROS_DOMAIN_ID, LOCALHOST discovery, temp ROS_LOG_DIR.

    Returns the environment dict (also applied to this process) for subprocesses.
    """
    domain, lock = _next_domain()
    request.addfinalizer(lock.close)
    log_dir = tmp_path / 'ros_logs'
    log_dir.mkdir()
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    monkeypatch.setenv('ROS_LOG_DIR', str(log_dir))
    monkeypatch.setenv('PYTHONUNBUFFERED', '1')
    if sys.prefix != sys.base_prefix:
        monkeypatch.setenv('AMENT_PREFIX_PATH', sys.prefix)
    return dict(os.environ)


@pytest.fixture(autouse=True, scope='session')
def _one_torch_thread():
    """One torch thread, as the nodes use: two threads collapse on a shared 2-core machine."""
    try:
        import torch
    except ImportError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
