"""Launch the ued_ros graph on a Jazzy install.

``ros2 launch ued_ros train.launch.py algo:=plr_robust env:=Hopper-v5``.

Uses the same params files as ``ued-ros train`` (share/ued_ros/params/*.yaml, plus
params/algos/<algo>.yaml when it exists). The paired family (paired, repaired, clutr) needs
``roles:=protagonist,antagonist``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    share = get_package_share_directory('ued_ros')
    params = os.path.join(share, 'params')
    algo = LaunchConfiguration('algo').perform(context)
    env = LaunchConfiguration('env').perform(context)
    roles = [r for r in LaunchConfiguration('roles').perform(context).split(',') if r]
    files = [os.path.join(params, f'{n}.yaml')
             for n in ('simulator', 'policy', 'curriculum', 'teacher', 'recorder')]
    algo_file = os.path.join(params, 'algos', f'{algo}.yaml')
    if os.path.exists(algo_file):
        files.append(algo_file)
    # The policy computes episode value scores only for algorithms that read them (a user
    # params_file, loaded after, can still turn them on).
    from ued_ros.core.teachers import REGISTRY
    scoring = ([{'score_episodes': bool(REGISTRY[algo].needs_value_scores)}]
               if algo in REGISTRY else [])
    extra = LaunchConfiguration('params_file').perform(context)
    user = [extra] if extra else []
    files += user
    nodes = []
    for role in roles:
        ns = f'/ued/{role}'
        nodes.append(Node(package='ued_ros', executable='simulator', namespace=ns,
                          parameters=[*files, {'env': env, 'role': role}]))
        nodes.append(Node(package='ued_ros', executable='policy', namespace=ns,
                          parameters=[*files[:len(files) - len(user)], *scoring, *user,
                                      {'env': env, 'role': role}]))
    nodes.append(Node(package='ued_ros', executable='teacher', namespace='/ued',
                      parameters=[*files, {'env': env, 'algo': algo}]))
    nodes.append(Node(package='ued_ros', executable='curriculum', namespace='/ued',
                      parameters=[*files, {'roles': roles}]))
    if LaunchConfiguration('record').perform(context).lower() == 'true':
        nodes.append(Node(package='ued_ros', executable='recorder', namespace='/ued',
                          parameters=[*files]))
    return nodes


def generate_launch_description():
    """Arguments: algo, env, roles, record, params_file."""
    return LaunchDescription([
        SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE',
                               os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')),
        DeclareLaunchArgument('algo', default_value='dr'),
        DeclareLaunchArgument('env', default_value='Hopper-v5'),
        DeclareLaunchArgument('roles', default_value='protagonist'),
        DeclareLaunchArgument('record', default_value='true'),
        DeclareLaunchArgument('params_file', default_value=''),
        OpaqueFunction(function=_nodes),
    ])
