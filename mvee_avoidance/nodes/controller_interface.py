"""
Topics and parameter schema of controller_node, for its ``--help`` and the README.

controller_node's topics and parameter schema, for its ``--help`` and the README (see
nodes/interface.py); the node's module docstring says what it does with them.
"""
from __future__ import annotations

from mvee_avoidance.ros.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from mvee_avoidance.nodes.interface import Topic

TOPICS = (
    Topic('in', 'joint_states', 'sensor_msgs/JointState', STATE_QOS, 'matched by joint name'),
    Topic('in', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS,
          'obstacle_source:=primitives (default)'),
    Topic('in', 'mvee/obstacles', 'visualization_msgs/MarkerArray', STATE_QOS,
          'obstacle_source:=markers'),
    Topic('in', 'goal_pose', 'geometry_msgs/PoseStamped', LATCHED_QOS,
          'tool-point goal in world_frame'),
    Topic('out', 'joint_commands', 'std_msgs/Float64MultiArray', COMMAND_QOS,
          'joint positions, URDF joint order (a forward_position_controller\'s commands topic)'),
    Topic('out', '<trajectory_topic>', 'trajectory_msgs/JointTrajectory', COMMAND_QOS,
          'when trajectory_topic is set: the same positions as one point at one control period, '
          'for a joint_trajectory_controller'),
    Topic('out', '<forward_command_topic>', 'std_msgs/Float64MultiArray', COMMAND_QOS,
          'when forward_command_topic is set: the joint_commands message, for a '
          'forward_position_controller (e.g. /forward_position_controller/commands)'),
    Topic('out', 'mvee/segment_distances', 'sensor_msgs/PointCloud2', STATE_QOS,
          'at diagnostics_rate'),
    Topic('out', 'mvee/control_points', 'sensor_msgs/PointCloud2', STATE_QOS,
          'at diagnostics_rate'),
    Topic('out', 'mvee/reaction_force', 'geometry_msgs/Vector3Stamped', STATE_QOS,
          'at diagnostics_rate'),
    Topic('out', 'mvee/latency', 'std_msgs/Float64MultiArray', STATE_QOS,
          'one record per obstacle frame'),
    Topic('out', '/diagnostics', 'diagnostic_msgs/DiagnosticArray', STATE_QOS, '1 Hz'),
)

#: (config file, namespace) pairs of the parameter schema.
SCHEMA = (('controller.yaml', 'controller_node'), ('controller.yaml', 'mvee_controller'))
