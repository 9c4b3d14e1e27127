"""
ament_python build of mvee_avoidance (colcon build, or pip install for a plain venv).

Python dependencies and their versions live in requirements.txt, ROS dependency keys in
package.xml; install_requires stays empty as in every ament_python package, so colcon never
tries to install anything behind the user's back.
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'mvee_avoidance'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    package_data={package_name: ['data/*.urdf', 'data/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='mvee_avoidance developers',
    maintainer_email='mvee-avoidance@example.org',
    description='Skeleton-based obstacle modelling and multiple virtual end-effector (MVEE) '
                'reactive avoidance for a redundant 7-DOF arm.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'arm_info = mvee_avoidance.tools.arm_info:main',
            'mvee_camera_pose = mvee_avoidance.tools.camera_pose:main',
            'controller_node = mvee_avoidance.nodes.controller_node:main',
            'perception_node = mvee_avoidance.nodes.perception_node:main',
            'sim_node = mvee_avoidance.nodes.sim_node:main',
            'mvee_bringup = mvee_avoidance.bringup:main',
            'mvee_record = mvee_avoidance.tools.record:main',
            'mvee_replay = mvee_avoidance.tools.replay:main',
            'mvee_process_bag = mvee_avoidance.tools.process_bag:main',
            'mvee_campaign = mvee_avoidance.campaign.runner:main',
        ],
    },
)
