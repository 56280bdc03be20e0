"""Launch the ued_ros graph on a Jazzy install.

``ros2 launch ued_ros train.launch.py algo:=plr_robust env:=Hopper-v5``.

Uses the same params files as ``ued-ros train`` (share/ued_ros/params/*.yaml, plus
params/algos/<algo>.yaml when it exists). The students (one simulator + policy per role:
protagonist, plus antagonist for paired, repaired and clutr) and every per-algorithm setting
come from the teacher registry through ``ued_ros.core.algo_graph.launch_nodes``, the same
function ``ued-ros train`` derives its graph from.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    from ued_ros.core.algo_graph import launch_nodes

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    extra = arg('params_file')
    # Every run its own id and namespace /ued/<run_id> (a fresh one unless run_id:= is given).
    specs = launch_nodes(arg('algo'), arg('env'),
                         os.path.join(get_package_share_directory('ued_ros'), 'params'),
                         user_files=[extra] if extra else [],
                         record=arg('record').lower() == 'true', run_id=arg('run_id') or None,
                         simulators=int(arg('simulators')),
                         num_envs=int(arg('num_envs')) if arg('num_envs') else None)
    return [Node(**spec) for spec in specs]


def generate_launch_description():
    """Arguments: algo, env, record, params_file, run_id ('' = fresh), simulators, num_envs."""
    return LaunchDescription([
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')),
        DeclareLaunchArgument('algo', default_value='dr'),
        DeclareLaunchArgument('env', default_value='Hopper-v5'),
        DeclareLaunchArgument('record', default_value='true'),
        DeclareLaunchArgument('params_file', default_value=''),
        DeclareLaunchArgument('run_id', default_value=''),
        # K simulator processes per role, num_envs slots each ('' = the params files' num_envs).
        DeclareLaunchArgument('simulators', default_value='1'),
        DeclareLaunchArgument('num_envs', default_value=''),
        OpaqueFunction(function=_nodes),
    ])
