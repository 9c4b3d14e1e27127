"""
ROS 2 launch file (for users with a full ROS 2 install): the simulated system.

    ros2 launch mvee_avoidance mvee_sim.launch.py [avoidance:=false] [scenario:=paper]

Starts sim_node, perception_node and controller_node with the same parameters mvee_bringup
derives (camera pose from config/sim.yaml, sim time everywhere). Without a ROS 2 install
(PyPI-only environments), ``mvee_bringup`` does the same job.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    from mvee_avoidance.bringup import system_parameters
    avoidance = LaunchConfiguration('avoidance').perform(context).lower() not in ('false', '0',
                                                                                  'no')
    scenario = LaunchConfiguration('scenario').perform(context) or None
    lock_step = LaunchConfiguration('lock_step').perform(context).lower() in ('true', '1', 'yes')
    extra = {'sim_node': {'lock_step': lock_step}}
    nodes = system_parameters(scenario=scenario, avoidance=avoidance, extra=extra)
    return [Node(package='mvee_avoidance', executable=n.name, name=n.name, output='screen',
                 parameters=[n.parameters]) for n in nodes]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('avoidance', default_value='true',
                              description='false: attraction only'),
        DeclareLaunchArgument('scenario', default_value='paper',
                              description='paper | reach | walk | random'),
        DeclareLaunchArgument('lock_step', default_value='false',
                              description='true: the simulation waits for every command and '
                                          'frame'),
        OpaqueFunction(function=_nodes),
    ])
