"""In CI the tests fail, not skip, when ``rclpy``, ``ued_ros_msgs``, ``gymnasium`` or ``mujoco``
is missing.

The graph, e2e and fault tests ``pytest.importorskip`` rclpy and the built ``ued_ros_msgs``
interface package, and the tests that step a MuJoCo env ``importorskip`` gymnasium and mujoco:
on a machine without them they are skipped. In CI (environment variable ``CI`` set to ``true``,
``1`` or ``yes``, as CI services and ``CI=true .ci/run`` do) such a missing module is a broken
setup (``scripts/setup.sh`` installs all four); these hooks turn each of those skips (at
collection, in a conftest or in a test) into a failure, so the suite cannot go green by
skipping them. ``test/conftest.py`` imports the hooks; any other skip is left alone.
"""

import os

import pytest

__all__ = ['REQUIRED_MODULES', 'ROS_MODULES', 'SIM_MODULES', 'in_ci',
           'pytest_make_collect_report', 'pytest_runtest_makereport']

ROS_MODULES: tuple[str, ...] = ('rclpy', 'ued_ros_msgs')
"""ROS modules whose absence fails the tests in CI."""
SIM_MODULES: tuple[str, ...] = ('gymnasium', 'mujoco', 'dm_control')
"""Simulation modules whose absence fails the tests in CI (dm_control: the MuJoCo models it
ships, requirements-models.txt; its tests skip with "could not import 'dm_control'")."""
REQUIRED_MODULES: tuple[str, ...] = ROS_MODULES + SIM_MODULES
"""Every top-level module whose absence fails the tests in CI."""


def in_ci() -> bool:
    """Whether the tests run in CI (``CI`` is true / 1 / yes, any case)."""
    return os.environ.get('CI', '').strip().lower() in ('true', '1', 'yes')


def _missing_ros_module(report) -> 'str | None':
    """The skip message of ``report`` if it skipped for a missing required module (ROS or
    simulation, :data:`REQUIRED_MODULES`), else None."""
    if not report.skipped:
        return None
    longrepr = report.longrepr
    message = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(
        longrepr)
    if 'could not import' not in message:
        return None
    if any(f"'{m}'" in message or f"'{m}." in message for m in REQUIRED_MODULES):
        return message
    return None


def _fail(report, message: str) -> None:
    report.outcome = 'failed'
    if any(f"'{m}'" in message or f"'{m}." in message for m in SIM_MODULES):
        why = ('in CI the MuJoCo tests must run, not skip (gymnasium and mujoco are required; '
               'scripts/setup.sh installs them)')
    else:
        why = ('in CI the ROS tests must run, not skip (rclpy and ued_ros_msgs are required; '
               'scripts/setup.sh builds ued_ros_msgs into the venv)')
    report.longrepr = f'{message}\nCI={os.environ.get("CI")!r}: {why}'



@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    """A module or conftest that skipped for a missing required module fails in CI."""
    outcome = yield
    report = outcome.get_result()
    message = _missing_ros_module(report) if in_ci() else None
    if message:
        _fail(report, message)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A test (or fixture) that skipped for a missing required module fails in CI."""
    outcome = yield
    report = outcome.get_result()
    message = _missing_ros_module(report) if in_ci() else None
    if message:
        _fail(report, message)
