"""ued_ros: regret-based curricula for SAC on MuJoCo as a ROS 2 node graph (ament_python)."""

import os

from setuptools import find_packages, setup

package_name = 'ued_ros'


def _tree_data_files(top):
    """``(share/ued_ros/<dir>, [files])`` for every folder under ``top`` that holds files."""
    out = []
    for folder, dirs, files in os.walk(top):
        dirs[:] = [d for d in dirs if d != '__pycache__']
        if files:
            out.append((os.path.join('share', package_name, folder),
                        sorted(os.path.join(folder, f) for f in files)))
    return sorted(out)


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['ued_ros', 'ued_ros.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # Every file under params/ (node files, algos/, scales/) and launch/, folders kept.
        *_tree_data_files('params'),
        *_tree_data_files('launch'),
    ],
    package_data={package_name: ['py.typed']},
    install_requires=['setuptools'],
    # pip install -e '.[ray]': ued-ros sweep --backend ray (docs/CLUSTER.md).
    extras_require={'ray': ['ray==2.60.0']},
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
