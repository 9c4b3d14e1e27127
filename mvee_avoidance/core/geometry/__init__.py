"""
Shared geometry.

distances between the arm and obstacle primitives, transforms, the arm's kinematics and collision
capsules, the camera model (METHOD.md sections 5-6 and the frames every other section uses).

Modules:

- ``distance``: Distance geometry between the robot's segments and the obstacle primitives
(METHOD.md 4-6).
- ``transforms``: Rigid transforms and the package's one quaternion convention.
- ``kinematics``: Kinematics of a 7-DOF serial arm loaded from a URDF: forward kinematics,
skeleton, Jacobians.
- ``camera``: Depth camera model (METHOD.md section 1): intrinsics, extrinsics, depth decoding,
back-projection.
- ``capsule_fit``: Capsules that enclose point sets (the vertices of a link's collision mesh).

Every public name of these modules is importable from this package.
"""

from mvee_avoidance.core.geometry.distance import (TINY_LENGTH, PARALLEL_SIN_SQUARED,
                                                   TIE_TOLERANCE, ROTATION_TOLERANCE,
                                                   segment_segment, point_box, segment_box,
                                                   point_capsule, segment_capsule, point_cylinder,
                                                   superquadric_inside_outside,
                                                   cuboid_inside_outside, cylinder_inside_outside,
                                                   PrimitiveSet, Clearances,
                                                   segments_vs_primitives, cap_boxes, warm_up)
from mvee_avoidance.core.geometry.transforms import (quaternion_to_matrix, quaternions_to_matrices,
                                                     matrix_to_quaternion, pose_to_matrix,
                                                     look_at_rotation, rpy_to_matrix,
                                                     matrix_to_rpy, QUATERNION_NORM_TOLERANCE,
                                                     unit_quaternion, pose_from_values)
from mvee_avoidance.core.geometry.kinematics import (ArmModel, ForwardKinematics, JointLimits,
                                                     RobotSkeleton, N_JOINTS, with_segment_radii)
from mvee_avoidance.core.geometry.camera import (DEPTH_ENCODINGS, CameraIntrinsics,
                                                 CameraExtrinsics, decode_depth, encode_depth,
                                                 back_project, back_project_pixels)
from mvee_avoidance.core.geometry.capsule_fit import (point_segment_distances, segment_radius,
                                                      smallest_enclosing_circle, fit_capsule,
                                                      capsule_volume)

__all__ = ['ArmModel', 'CameraExtrinsics', 'CameraIntrinsics', 'Clearances', 'DEPTH_ENCODINGS',
           'ForwardKinematics', 'JointLimits', 'N_JOINTS', 'PARALLEL_SIN_SQUARED', 'PrimitiveSet',
           'QUATERNION_NORM_TOLERANCE', 'ROTATION_TOLERANCE', 'RobotSkeleton', 'TIE_TOLERANCE',
           'TINY_LENGTH', 'back_project', 'back_project_pixels', 'cap_boxes', 'capsule_volume',
           'cuboid_inside_outside', 'cylinder_inside_outside', 'decode_depth', 'encode_depth',
           'fit_capsule', 'look_at_rotation', 'matrix_to_quaternion', 'matrix_to_rpy', 'point_box',
           'point_capsule', 'point_cylinder', 'point_segment_distances', 'pose_from_values',
           'pose_to_matrix', 'quaternion_to_matrix', 'quaternions_to_matrices', 'rpy_to_matrix',
           'segment_box', 'segment_capsule', 'segment_radius', 'segment_segment',
           'segments_vs_primitives', 'smallest_enclosing_circle', 'superquadric_inside_outside',
           'unit_quaternion', 'warm_up', 'with_segment_radii']
