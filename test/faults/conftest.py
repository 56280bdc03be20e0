"""Fixtures of the fault-injection suite: real processes, real signals, bounded waits.

Every process runs in its own session (so a test kills exactly the process it means), with the
``ros_env`` of the test (unique ROS_DOMAIN_ID, LOCALHOST discovery, temporary ROS_LOG_DIR) and
is killed at the end of the test whatever happened. Random kill points come from
``numpy.random.default_rng`` seeded with FAULT_SEED and the test name: a failure reproduces with
the same seed (``UED_FAULT_SEED=<n> pytest test/faults``).
"""

import zlib

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('ued_ros_msgs.msg')

from fault_helpers import FAULT_SEED, Procs  # noqa: E402


@pytest.fixture
def procs(tmp_path):
    """Start processes that are SIGKILLed (whole group) when the test ends."""
    group = Procs(tmp_path)
    yield group
    group.kill_all()


@pytest.fixture
def fault_rng(request):
    """A generator seeded from FAULT_SEED and the test name (stable across runs)."""
    return np.random.default_rng([FAULT_SEED, zlib.crc32(request.node.nodeid.encode())])


@pytest.fixture
def ctx(ros_env):
    """An rclpy context of its own for in-process nodes (shut down after the test)."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)
