"""Launch a trained policy on a robot: the deploy node, optionally the stand-in robot.

``ros2 launch ued_ros deploy.launch.py checkpoint:=runs/hop/checkpoints/policy_protagonist.pt``
(add ``robot:=true`` for the MuJoCo stand-in robot, ``namespace:=/hopper1`` and the topic
arguments to match a robot's ros2_control names).

The deploy node subscribes ``joint_states`` (and ``odom`` for Ant and Humanoid) and publishes
``effort_controller/commands`` and ``/diagnostics``; the arguments ``joint_states``, ``odom``
and ``commands`` remap those (on the stand-in robot too, so that the two stay connected).

``autostart`` passes through as the deploy node's ``autostart`` parameter (the deploy node is a
lifecycle node). ``true`` (this launch's default, one-command use): the node configures and
activates at start and commands as soon as it has a state. ``false`` (the node's own default, for
a real robot): it starts unconfigured and commands nothing until ``ros2 lifecycle set
<namespace>/deploy configure`` and ``activate``; a bad checkpoint then fails the configure
transition and the node stays up, unconfigured.

``robot_paused:=true`` starts the stand-in robot paused (it publishes its state but does not
move) until ``ros2 param set <namespace>/robot paused false``.

Supervision (docs/LAUNCH.md): the deploy node rejecting its input (exit 2: with
``autostart:=true`` a bad checkpoint, joints or rate) or the stand-in robot exiting shuts the
launch down with one error line; any other deploy exit respawns it (``respawn:=true``, up to
three times, 1 s apart) or, by default, shuts the launch down too: a robot whose controller is
gone holds its last effort command, so whoever started it must know at once. A launch stopped
so exits with 1.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.logging import get_logger
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

TOPICS = {'joint_states': 'joint_states', 'odom': 'odom',
          'commands': 'effort_controller/commands'}
"""Launch argument -> the nodes' own topic name (remapped to the argument's value)."""


def _on_exit(what, respawns, gone):
    exits = []

    def handle(event, context):
        if context.is_shutdown:
            return None
        exits.append(event.returncode)
        code = event.returncode
        if code == 2:
            why = 'rejected its input (exit 2; the error line is above)'
        elif len(exits) <= respawns:
            get_logger('ued_ros').warning(f'{what} exited with {code}; respawning in 1 s '
                                          f'({len(exits)}/{respawns})')
            return None
        else:
            why = f'exited with {code}' + (f' {len(exits)} times' if respawns else '') + gone
        message = f'{what} {why}; stopping the launch'
        get_logger('ued_ros').error(message)
        # Shuts the launch down as Shutdown does, and `ros2 launch` exits with 1, not 0.
        raise RuntimeError(f'{message} (ros2 launch exits with 1)')

    return handle


def _nodes(context):
    from ued_ros.core.errors import ConfigError

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    def flag(name):
        value = arg(name).lower()
        if value not in ('true', 'false'):
            raise ConfigError(f'{name}:={arg(name)!r} is not allowed; allowed: true, false')
        return value == 'true'

    checkpoint, env, obs_mode = arg('checkpoint'), arg('env'), arg('obs_mode')
    robot, autostart, respawn = flag('robot'), flag('autostart'), flag('respawn')
    paused = flag('robot_paused')
    if paused and not robot:
        raise ConfigError('robot_paused:=true is not allowed without robot:=true (it pauses '
                          'the stand-in robot); allowed: robot:=true robot_paused:=true')
    if robot and not env:
        # The stand-in must be the checkpoint's robot: read it (this also checks the file).
        from ued_ros.robot.deploy import load_deploy_policy

        policy = load_deploy_policy(checkpoint, None, obs_mode or None)
        env, obs_mode = policy.env_id, policy.obs_mode
    remaps = [(own, arg(name)) for name, own in TOPICS.items() if arg(name) != own]
    extra = [arg('params_file')] if arg('params_file') else []
    ns = arg('namespace')
    deploy = {'checkpoint': checkpoint, 'env': env, 'obs_mode': obs_mode,
              'autostart': autostart}
    respawns = 3 if respawn else 0
    nodes = [Node(package='ued_ros', executable='deploy', namespace=ns, remappings=remaps,
                  parameters=[*extra, deploy], respawn=respawn, respawn_delay=1.0,
                  respawn_max_retries=respawns,
                  on_exit=_on_exit(f'deploy node {ns.rstrip("/")}/deploy', respawns,
                                   ': the robot gets no commands from it'))]
    if robot:
        # checkpoint: the stand-in is the checkpoint's model (the user's own xml_file too).
        stand_in = {'checkpoint': checkpoint, 'env': env, 'obs_mode': obs_mode or 'full',
                    'level': arg('level'), 'paused': paused}
        nodes.append(Node(package='ued_ros', executable='robot', namespace=ns,
                          remappings=remaps, parameters=[stand_in],
                          on_exit=_on_exit(f'stand-in robot {ns.rstrip("/")}/robot', 0,
                                           ': the deploy node has no robot')))
    return nodes


def generate_launch_description():
    """Declare the arguments (``ros2 launch ued_ros deploy.launch.py --show-args``)."""
    return LaunchDescription([
        DeclareLaunchArgument('checkpoint',
                              description='policy checkpoint (a run\'s checkpoints/'
                                          'policy_<role>.pt); required'),
        DeclareLaunchArgument('env', default_value='',
                              description="environment id; '' = the checkpoint's"),
        DeclareLaunchArgument('obs_mode', default_value='',
                              description="full or proprioceptive; '' = the checkpoint's"),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the deploy (and stand-in) node'),
        DeclareLaunchArgument('robot', default_value='false',
                              description='also start the MuJoCo stand-in robot node'),
        DeclareLaunchArgument('level', default_value='default',
                              description='stand-in robot level (default, level1, '
                                          "'gravity=12.0', ...)"),
        DeclareLaunchArgument('autostart', default_value='true',
                              description="the deploy node's autostart parameter: true = "
                                          'configure + activate at start; false = wait '
                                          'unconfigured for `ros2 lifecycle set`'),
        DeclareLaunchArgument('robot_paused', default_value='false',
                              description='start the stand-in robot paused (robot:=true)'),
        DeclareLaunchArgument('respawn', default_value='false',
                              description='respawn a crashed deploy node (3 times) instead '
                                          'of stopping the launch'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='params file for the deploy node (joints, rate_hz, '
                                          'safe_command, trigger ...)'),
        *(DeclareLaunchArgument(name, default_value=own,
                                description=f'topic the nodes use for {own}')
          for name, own in TOPICS.items()),
        OpaqueFunction(function=_nodes),
    ])
