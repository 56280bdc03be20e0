"""ued_ros: regret-based curricula for SAC on MuJoCo as a ROS 2 node graph (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'ued_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['ued_ros', 'ued_ros.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/params', glob('params/*.yaml')),
        ('share/' + package_name + '/params/algos', glob('params/algos/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    package_data={package_name: ['py.typed']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ued_ros developers',
    maintainer_email='ued-ros@example.org',
    description='Regret-based curricula (UED) for SAC on MuJoCo as a ROS 2 node graph',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'simulator = ued_ros.ros.simulator_node:main',
            'policy = ued_ros.ros.policy_node:main',
            'curriculum = ued_ros.ros.curriculum_node:main',
            'teacher = ued_ros.ros.teacher_node:main',
            'recorder = ued_ros.ros.recorder_node:main',
            'deploy = ued_ros.ros.deploy_node:main',
            'robot = ued_ros.ros.robot_node:main',
            'ued-ros = ued_ros.cli.main:main',
        ],
    },
)
