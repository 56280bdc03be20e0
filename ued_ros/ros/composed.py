"""All ued_ros nodes of one run in a single process and executor (``ued-ros train --composed``).

``python -m ued_ros.ros.composed --roles protagonist[,antagonist] --run-dir DIR [--record]
--ros-args --params-file DIR/params.yaml``. Same nodes, topics and parameters as the
multi-process graph; messages between them stay in the process.
"""

from __future__ import annotations

import argparse
import os
import sys

from rclpy.parameter import Parameter
from rclpy.utilities import remove_ros_args

from ued_ros.ros.common import spin_nodes

NAMESPACE = '/ued'


def build_nodes(roles: list[str], run_dir: str, record: bool, bag_path: str = '',
                namespace: str = NAMESPACE) -> list:
    """Create simulator + policy per role, teacher, curriculum and (optionally) recorder.

    Students live under ``<namespace>/<role>``, the rest under ``namespace`` (``ued-ros train``
    gives the run's, ``/ued/<run_id>``).
    """
    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.recorder_node import RecorderNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    nodes = []
    for role in roles:
        ns = f'{namespace}/{role}'
        nodes.append(SimulatorNode(namespace=ns,
                                   parameter_overrides=[Parameter('role', value=role)]))
        overrides = [Parameter('role', value=role)]
        if role != roles[0]:
            # Only the protagonist's budget ends the run.
            overrides.append(Parameter('total_steps', value=0))
        if run_dir:
            overrides += [
                Parameter('checkpoint_path',
                          value=os.path.join(run_dir, 'checkpoints', f'policy_{role}.pt')),
                Parameter('log_dir', value=os.path.join(run_dir, 'logs', role))]
        nodes.append(PolicyNode(namespace=ns, parameter_overrides=overrides))
    nodes.append(TeacherNode(namespace=namespace))
    nodes.append(CurriculumNode(namespace=namespace))
    if record:
        nodes.append(RecorderNode(namespace=namespace, parameter_overrides=[
            Parameter('bag_path', value=bag_path)] if bag_path else []))
    return nodes


def main(argv: 'list[str] | None' = None) -> int:
    """Entry point (see module docstring)."""
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog='ued_ros.ros.composed')
    parser.add_argument('--roles', default='protagonist')
    parser.add_argument('--run-dir', default='')
    parser.add_argument('--record', action='store_true')
    parser.add_argument('--bag-path', default='', help='bag of the recorder (default: its '
                        'bag_path parameter)')
    parser.add_argument('--executor', default='single')
    parser.add_argument('--namespace', default=NAMESPACE, help='namespace of the run')
    args = parser.parse_args(remove_ros_args(argv)[1:])
    # The protagonist's policy is the main node: the process ends when it is done.
    return spin_nodes(
        lambda: build_nodes([r for r in args.roles.split(',') if r], args.run_dir, args.record,
                            args.bag_path, args.namespace),
        argv, 'composed params', executor_kind=args.executor,
        main_node=lambda nodes: [n for n in nodes if type(n).__name__ == 'PolicyNode'][0])


if __name__ == '__main__':
    raise SystemExit(main())
