"""Every parameter of every node has a value, read as ``ros2 param dump`` reads it.

Each node is built in-process with its default parameters (the deploy node needs a checkpoint,
the recorder a bag path) and spun in one executor; a parameter client lists every parameter and
gets them all in one request. rclpy answers a get request that names a parameter declared with
a type and no value with nothing at all (``ros2 param dump`` then prints
``ros__parameters: {}``), so the test also checks the answer has one value per name.
"""

import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('ued_ros_msgs.msg')

from ued_test_helpers import write_policy_checkpoint  # noqa: E402

pytestmark = pytest.mark.graph


def test_every_node_answers_a_parameter_dump_with_every_value(ros_env, tmp_path):
    from rcl_interfaces.msg import ParameterType
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.deploy_node import DeployNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.recorder_node import RecorderNode
    from ued_ros.ros.robot_node import RobotNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt')
    specs = [(SimulatorNode, {}), (PolicyNode, {'log_dir': str(tmp_path / 'policy_logs'),
                                                'checkpoint_path': str(tmp_path / 'p.pt')}),
             (CurriculumNode, {}), (TeacherNode, {'algo': 'plr_robust'}),
             (RecorderNode, {'bag_path': str(tmp_path / 'bag')}), (RobotNode, {}),
             (DeployNode, {'checkpoint': str(ckpt)})]
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    nodes = []
    try:
        for cls, overrides in specs:
            nodes.append(cls(context=ctx, parameter_overrides=[
                Parameter(k, value=v) for k, v in overrides.items()]))
        client_node = rclpy.create_node('dumper', context=ctx)
        exe = SingleThreadedExecutor(context=ctx)
        for node in [*nodes, client_node]:
            exe.add_node(node)

        def wait(future, what):
            for _ in range(3000):
                if future.done():
                    return future.result()
                exe.spin_once(timeout_sec=0.01)
            pytest.fail(f'timed out waiting for {what}')

        dumped = {}
        for node in nodes:
            name = node.get_fully_qualified_name()
            client = AsyncParameterClient(client_node, name)
            assert client.wait_for_services(timeout_sec=30.0), name
            names = list(wait(client.list_parameters(), f'{name} list').result.names)
            values = wait(client.get_parameters(names), f'{name} get').values
            assert len(values) == len(names), (name, len(values), len(names))
            unset = [n for n, v in zip(names, values)
                     if v.type == ParameterType.PARAMETER_NOT_SET]
            assert not unset, f'{name}: parameters without a value: {unset}'
            dumped[name] = dict(zip(names, values))
        assert list(dumped['/deploy']['joints'].string_array_value) == []
        assert list(dumped['/robot']['joints'].string_array_value) == []
        assert list(dumped['/deploy']['effort_limits'].double_array_value) == []
        # The robot's reset service is node-private.
        services = dict(client_node.get_service_names_and_types())
        for _ in range(200):
            if '/robot/reset' in services:
                break
            exe.spin_once(timeout_sec=0.01)
            services = dict(client_node.get_service_names_and_types())
        assert services.get('/robot/reset') == ['std_srvs/srv/Trigger']
        assert '/reset' not in services
    finally:
        for node in nodes:
            closer = getattr(node, 'close', None)
            if closer is not None and not isinstance(node, TeacherNode):
                closer()
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
