"""
perception_node's topics, for its ``--help`` and the README (see nodes/interface.py).

the node's module docstring says what it does with them.
"""
from __future__ import annotations

from mvee_avoidance.nodes.interface import Topic
from mvee_avoidance.ros.qos import SENSOR_QOS, STATE_INTAKE_QOS, STATE_QOS, image_intake_qos

TOPICS = (
    Topic('in', 'camera/depth/image_raw', 'sensor_msgs/Image', image_intake_qos(False),
          '16UC1 (mm) or 32FC1 (m); reliable with image_reliability:=reliable; newest frame '
          'only'),
    Topic('in', 'camera/depth/camera_info', 'sensor_msgs/CameraInfo', SENSOR_QOS,
          'K and the image size'),
    Topic('in', 'joint_states', 'sensor_msgs/JointState', STATE_INTAKE_QOS,
          'for the self-filter (the state nearest each image stamp)'),
    Topic('out', 'mvee/obstacles', 'visualization_msgs/MarkerArray', STATE_QOS,
          'capsules, boxes, velocities, skeleton; stamped with the image time; only while '
          'subscribed'),
    Topic('out', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS,
          'the same primitives, one record each (what controller_node reads)'),
    Topic('out', 'mvee/segment_distances', 'sensor_msgs/PointCloud2', STATE_QOS,
          'per arm segment at the image time (needs self_filter)'),
    Topic('out', 'mvee/debug_image', 'sensor_msgs/Image', SENSOR_QOS,
          'rgb8, publish_debug_image:=true'),
    Topic('out', '/diagnostics', 'diagnostic_msgs/DiagnosticArray', STATE_QOS,
          'frame counts, 1 Hz'),
)
