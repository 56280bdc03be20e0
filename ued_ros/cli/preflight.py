"""The pre-flight check of ``ued-ros train``: every node built once in this process (rclpy, a
private context) so bad input fails before anything starts or is written."""

from __future__ import annotations

import os
import pathlib
from typing import Any

from ued_ros.cli.run_spec import RunSpec, node_key
from ued_ros.core.algo_graph import algo_graph
from ued_ros.core.errors import ConfigError, UedError
from ued_ros.core.params_files import NodeParams

__all__ = ['preflight']

def preflight(params: NodeParams, spec: RunSpec, roles: tuple[str, ...],
              params_file: pathlib.Path, run: 'pathlib.Path | None' = None) -> None:
    """Construct every node once in this process to reject bad input before anything starts.

    With ``spec.resume`` also load every checkpoint of ``run`` into the probe nodes (env, role,
    algorithm and network shapes must match) and check that ``--steps`` lies beyond the
    policy's step.
    """
    import rclpy
    from rclpy.parameter import Parameter

    from ued_ros.ros.common import check_overrides, configure_ros_environment
    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.recorder_node import RecorderNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    configure_ros_environment()
    ctx = rclpy.Context()
    # A private domain and no discovery beyond this host: the probe nodes talk to nobody.
    rclpy.init(args=['--ros-args', '--log-level', 'warn', '--params-file', str(params_file)],
               context=ctx)
    classes = {'simulator': SimulatorNode, 'policy': PolicyNode,
               'curriculum': CurriculumNode, 'teacher': TeacherNode}
    if spec.record:
        classes['recorder'] = RecorderNode
    try:
        for name, cls in classes.items():
            graph = algo_graph(spec.algo, spec.run_id)
            kwargs: dict[str, Any] = {'context': ctx, 'namespace': graph.namespace(),
                                      'start_parameter_services': False}
            if name in ('simulator', 'policy'):
                kwargs['namespace'] = graph.namespace(roles[0])
            if name == 'recorder':
                kwargs['parameter_overrides'] = [Parameter('bag_path', value='')]
            if name == 'policy':
                kwargs['parameter_overrides'] = [Parameter('log_dir', value=''),
                                                 Parameter('resume', value=False)]
            if name == 'teacher':
                kwargs['parameter_overrides'] = [Parameter('checkpoint_path', value=''),
                                                 Parameter('log_dir', value='')]
            try:
                node = cls(**kwargs)  # the recorder opens its bag lazily: nothing is written
            except (UedError, rclpy.exceptions.ParameterException) as exc:
                raise ConfigError(f'{name}: {exc}') from None
            try:
                unknown = sorted(n for n in node._parameter_overrides
                                 if not node.has_parameter(n))
                where = next((spec.sources[(name, n)] for n in unknown
                              if (name, n) in spec.sources), f'params for {name}')
                check_overrides(node, where)
                if spec.resume and run is not None:
                    _check_resume(name, node, spec, roles, run, params)
            finally:
                closer = getattr(node, 'close', None)
                if closer is not None and name != 'teacher':
                    closer()
                node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def _check_resume(name: str, node: Any, spec: RunSpec, roles: tuple[str, ...],
                  run: pathlib.Path, params: NodeParams) -> None:
    """Verify the checkpoints a resumed ``name`` node will load (raises ConfigError)."""
    if name == 'policy':
        for role in roles:
            path = run / 'checkpoints' / f'policy_{role}.pt'
            if not path.exists():
                continue
            state = node.verify_checkpoint(str(path), node.agent, role=role)
            if role == roles[0] and int(state['steps']) >= spec.steps:
                raise ConfigError(
                    f'--resume: {str(path)!r} is already at step {int(state["steps"])}; '
                    f'allowed: --steps larger than that (got {spec.steps})')
    elif name == 'teacher':
        path = params.get(node_key('teacher'), {}).get('checkpoint_path', '')
        if path and os.path.exists(path):
            node.verify_checkpoint(path)
