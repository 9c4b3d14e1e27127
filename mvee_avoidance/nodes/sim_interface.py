"""
sim_node's topics, for its ``--help`` and the README (see nodes/interface.py).

the node's module docstring says what it does with them.
"""
from __future__ import annotations

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from mvee_avoidance.nodes.interface import Topic
from mvee_avoidance.ros.qos import COMMAND_QOS, IMAGE_QOS, STATE_QOS

#: /clock: reliable, keep last 10 (what rclpy's time source subscribes with).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)

TOPICS = (
    Topic('in', 'joint_commands', 'std_msgs/Float64MultiArray', COMMAND_QOS,
          '7 positions, URDF joint order'),
    Topic('in', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS,
          'lock_step only: its stamp'),
    Topic('out', '/clock', 'rosgraph_msgs/Clock', CLOCK_QOS, 'every physics step'),
    Topic('out', 'joint_states', 'sensor_msgs/JointState', STATE_QOS, 'at joint_state_rate'),
    Topic('out', 'camera/depth/image_raw', 'sensor_msgs/Image', IMAGE_QOS,
          'depth_encoding, camera rate'),
    Topic('out', 'camera/depth/camera_info', 'sensor_msgs/CameraInfo', IMAGE_QOS,
          'with every image'),
    Topic('out', 'sim/ground_truth/clearance', 'sensor_msgs/PointCloud2', STATE_QOS,
          'true clearance per arm segment (evaluation only)'),
    Topic('out', 'sim/ground_truth/people', 'visualization_msgs/MarkerArray', STATE_QOS,
          "the people's true capsules (evaluation only; only while subscribed)"),
)
