"""What every ``ued-ros`` command shares at start: ROS arguments stripped, bad input as one line.

:func:`ued_ros.cli.main.main` (the umbrella) and each subcommand module's own ``main()``
(``python -m ued_ros.cli.evaluate ...``) both run through here, so a subcommand never imports
the umbrella that imports it (no import circle) and both behave the same.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

from ued_ros.core.errors import UedError

__all__ = ['command_argv', 'run_guarded', 'run_subcommand']


def command_argv(argv: 'list[str] | None') -> list[str]:
    """The command's arguments (``sys.argv[1:]`` when ``argv`` is None), ROS arguments
    (``--ros-args ...``) removed; without rclpy the arguments as they are."""
    from ued_ros.ros.common import configure_ros_environment

    configure_ros_environment()
    try:
        import rclpy.utilities

        argv = rclpy.utilities.remove_ros_args(sys.argv if argv is None else ['ued-ros', *argv])
        return list(argv[1:])
    except ModuleNotFoundError as exc:
        if exc.name != 'rclpy':
            raise  # rclpy is there but broken: show that, not a half-working command
        return list(sys.argv[1:] if argv is None else argv)  # no ROS: evaluate / report work


def run_guarded(fn: Callable[[], 'int | None']) -> int:
    """``fn()`` as an exit code; a :class:`UedError` (bad input) prints one ``error:`` line and
    gives 2."""
    try:
        return int(fn() or 0)
    except UedError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2


def run_subcommand(name: str, add_parser: Callable[[Any], argparse.ArgumentParser],
                   argv: 'list[str] | None' = None) -> int:
    """Run subcommand ``name`` on its own, as ``ued-ros <name> ARGS`` would: ``add_parser``
    registers it (its module's ``add_parser``), its ``func`` runs the parsed arguments."""
    parser = argparse.ArgumentParser(prog='ued-ros')
    add_parser(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args([name, *command_argv(argv)])
    return run_guarded(lambda: args.func(args))
