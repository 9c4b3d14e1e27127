"""
Alias keeping the old import path of QoS, ProblemLog, FrameStats and run_node, now moved.

Moved: QoS and the Fast DDS profile to :mod:`mvee_avoidance.ros.qos`, ``ProblemLog`` to
:mod:`~mvee_avoidance.nodes.problems`, ``FrameStats`` to :mod:`~mvee_avoidance.nodes.frame_stats`,
``run_node`` to :mod:`~mvee_avoidance.nodes.run`; this alias keeps the old import path for this
release.
"""
from mvee_avoidance.ros.qos import (COMMAND_QOS, DDS_PROFILE_VARIABLES, IMAGE_INTAKE_DEPTH,
                                    IMAGE_QOS, LATCHED_QOS, SENSOR_QOS, STATE_INTAKE_QOS,
                                    STATE_QOS, image_intake_qos, package_dds_profile, take_waiting,
                                    use_package_dds_profile)
from mvee_avoidance.nodes.frame_stats import (FrameStats)
from mvee_avoidance.nodes.problems import (ProblemLog)
from mvee_avoidance.nodes.run import (SHUTDOWN_GRACE_S, SPIN_STEP_S, run_node)

__all__ = ['COMMAND_QOS', 'DDS_PROFILE_VARIABLES', 'FrameStats', 'IMAGE_INTAKE_DEPTH', 'IMAGE_QOS',
           'LATCHED_QOS', 'ProblemLog', 'SENSOR_QOS', 'SHUTDOWN_GRACE_S', 'SPIN_STEP_S',
           'STATE_INTAKE_QOS', 'STATE_QOS', 'image_intake_qos', 'package_dds_profile', 'run_node',
           'take_waiting', 'use_package_dds_profile']
