"""Launch the ued_ros training graph on a Jazzy install.

``ros2 launch ued_ros train.launch.py algo:=plr_robust env:=Hopper-v5``.

Uses the same params files as ``ued-ros train`` (share/ued_ros/params/*.yaml, plus
params/algos/<algo>.yaml when it exists). The students (one simulator + policy per role:
protagonist, plus antagonist for paired, repaired and clutr) and every per-algorithm setting
come from the teacher registry through ``ued_ros.core.algo_graph.launch_nodes``, the same
function ``ued-ros train`` derives its graph from. The run's files (CSV logs, checkpoints,
bag) go to ``run_dir`` (default ``runs/<run_id>``) in ``ued-ros train``'s layout.

Supervision (docs/LAUNCH.md): simulators, policies, teacher and curriculum respawn after a
crash (policy and teacher resume from their checkpoints), up to ``respawns`` times each; a
node that rejects its input (exit 2), hits a numerical fault (3) or loses its stream (5), the
recorder dying or a node out of respawns shut the whole launch down with one error line
saying why, and ``ros2 launch`` exits with 1; the protagonist's policy finishing its
``total_steps`` ends it too (exit 0).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable,
                            Shutdown)
from launch.logging import get_logger
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _on_exit(spec):
    """``on_exit`` of one node: respawn (launch_ros does it) or shut the launch down."""
    from ued_ros.core.algo_graph import launch_exit

    exits = []

    def handle(event, context):
        if context.is_shutdown:
            return None  # the launch is stopping: every node exits
        exits.append(event.returncode)
        action, message = launch_exit(spec, event.returncode, len(exits))
        log = get_logger('ued_ros')
        if action == 'respawn':
            log.warning(message)
            return None
        if action == 'done':
            log.info(message)
            return [Shutdown(reason=message)]
        log.error(message)
        # An exception shuts the launch down like Shutdown does, and makes `ros2 launch` exit
        # with 1 (after Shutdown it exits with 0): a script sees the run failed.
        raise RuntimeError(f'{message} (ros2 launch exits with 1)')

    return handle


def _nodes(context):
    from ued_ros.core.algo_graph import launch_nodes, launch_run_dir, make_run_id

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    extra = arg('params_file')
    # Every run its own id and namespace /ued/<run_id> (a fresh one unless run_id:= is given).
    run_id = arg('run_id') or make_run_id(arg('env'), arg('algo'), 0)
    run_dir = launch_run_dir(arg('run_dir'), run_id, arg('resume').lower() == 'true')
    specs = launch_nodes(arg('algo'), arg('env'),
                         os.path.join(get_package_share_directory('ued_ros'), 'params'),
                         user_files=[extra] if extra else [],
                         record=arg('record').lower() == 'true', run_id=run_id,
                         simulators=int(arg('simulators')),
                         num_envs=int(arg('num_envs')) if arg('num_envs') else None,
                         run_dir=run_dir, respawns=int(arg('respawns')))
    get_logger('ued_ros').info(f'run id {run_id}, namespace /ued/{run_id}, run directory '
                               f'{run_dir}')
    # launch_exit reads the protagonist policy's checkpoint (torch) when the policy exits: import
    # torch now, as importing it then took longer under load than the respawn delay that the
    # decision must beat (launch respawned a finished policy).
    import torch  # noqa: F401
    return [Node(**spec, on_exit=_on_exit(spec)) for spec in specs]


def generate_launch_description():
    """Declare the arguments (``ros2 launch ued_ros train.launch.py --show-args``)."""
    return LaunchDescription([
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')),
        DeclareLaunchArgument('algo', default_value='dr',
                              description='teacher algorithm (a name of the teacher registry)'),
        DeclareLaunchArgument('env', default_value='Hopper-v5'),
        DeclareLaunchArgument('record', default_value='true',
                              description='start the recorder (rosbag2 bag in run_dir/bag)'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='a params file applied after the package ones'),
        DeclareLaunchArgument('run_id', default_value='',
                              description="run id and namespace /ued/<run_id>; '' = fresh"),
        DeclareLaunchArgument('run_dir', default_value='',
                              description="logs, checkpoints and bag; '' = runs/<run_id>"),
        DeclareLaunchArgument('resume', default_value='false',
                              description='continue the run in run_dir (else it must be new)'),
        # K simulator processes per role, num_envs slots each ('' = the params files' num_envs).
        DeclareLaunchArgument('simulators', default_value='1'),
        DeclareLaunchArgument('num_envs', default_value=''),
        DeclareLaunchArgument('respawns', default_value='3',
                              description='respawns per node before the launch gives up'),
        OpaqueFunction(function=_nodes),
    ])
