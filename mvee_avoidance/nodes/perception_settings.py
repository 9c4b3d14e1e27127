"""
perception_node's parameter values -> its settings.

the perception parameters, the camera pose and the arm.

The camera pose is the static transform ``world_frame`` -> ``camera_frame`` (the optical
frame), given as ``camera_pose`` (x y z qx qy qz qw, or x y z roll pitch yaw) or
``camera_position`` + ``camera_orientation``, by default the simulator's camera (config/sim.yaml
``cameras[0]``: :func:`simulator_camera_defaults`), or taken from tf where tf2_ros is
importable (``camera_pose_source``, nodes/camera_tf.py: a full ROS 2 install; tf2_ros is not
on PyPI).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.camera import CameraExtrinsics
from mvee_avoidance.core.geometry.kinematics import ArmModel, with_segment_radii
from mvee_avoidance.core.parameter_schema import ParameterError
from mvee_avoidance.core.perception.parameters import PerceptionParameters, parameter_schema
from mvee_avoidance.ros.parameters import parameter_guard

__all__ = ['arm_model', 'build_settings', 'camera_pose_values', 'simulator_camera_defaults']


def simulator_camera_defaults() -> dict:
    """
    Return the camera defaults of the simulator's default camera (config/sim.yaml cameras[0]).

    One source for both: a standalone perception_node beside sim_node sees the scene where
    the simulator renders it. Returns ``camera_position``, ``camera_orientation`` (x, y, z, w)
    and ``camera_frame``.
    """
    from mvee_avoidance.sim.config import default_camera
    camera = default_camera()
    return {'camera_position': tuple(round(v, 6) for v in camera.position),
            'camera_orientation': tuple(round(v, 6) for v in camera.quaternion),
            'camera_frame': camera.frame_id}


def build_settings(values: dict) -> SimpleNamespace:
    """
    Return the node's settings from its parameter values (name -> value).

    Every value is valid on its own (the schema's rules); this checks how they fit together.
    Returns the values not of the perception schema as attributes, ``camera_position`` (3,) m
    and ``camera_orientation`` (x, y, z, w) as the pose in effect, plus ``perception``
    (PerceptionParameters) and ``extrinsics`` (CameraExtrinsics).
    """
    perception_names = {spec.name for spec in parameter_schema()}
    perception = PerceptionParameters.from_dict(
        {k: v for k, v in values.items() if k in perception_names})
    node = {k: v for k, v in values.items() if k not in perception_names}
    position, orientation = camera_pose_values(node)
    extrinsics = CameraExtrinsics.from_pose(position, orientation)
    if not node['camera_frame']:
        node['camera_frame'] = simulator_camera_defaults()['camera_frame']
    node['camera_position'], node['camera_orientation'] = tuple(position.tolist()), tuple(
        orientation.tolist())
    return SimpleNamespace(perception=perception, extrinsics=extrinsics, **node)


def camera_pose_values(node: dict) -> tuple[np.ndarray, np.ndarray]:
    """
    (position, unit quaternion (x, y, z, w)) of the camera from the node's parameter values.

    ``camera_pose`` (7 values x y z qx qy qz qw, or 6 x y z roll pitch yaw) when not empty,
    else ``camera_position`` and ``camera_orientation`` (each empty = the simulator's camera);
    ``camera_pose`` together with either of the others set (to other than its default) is refused.

    Raises
    ------
    ParameterError
        A wrong number of values or a quaternion whose norm is not 1 within
        :data:`~mvee_avoidance.core.geometry.transforms.QUATERNION_NORM_TOLERANCE`.

    """
    from mvee_avoidance.core.geometry.transforms import (QUATERNION_NORM_TOLERANCE,
                                                         pose_from_values, unit_quaternion)
    tolerance = QUATERNION_NORM_TOLERANCE
    pose = node.get('camera_pose') or ()
    if pose:
        defaults = simulator_camera_defaults()
        others = [name for name in ('camera_position', 'camera_orientation')
                  if node.get(name) and (len(node[name]) != len(defaults[name])
                                         or not np.allclose(node[name], defaults[name], rtol=0.0,
                                                            atol=1e-9))]
        if others:      # two poses given: which one is meant cannot be guessed
            raise ParameterError('camera_pose', pose,
                                 'not together with camera_position or camera_orientation',
                                 f'{" and ".join(others)} given too')
        if len(pose) not in (6, 7):
            raise ParameterError('camera_pose', pose,
                                 'size 7 (x y z qx qy qz qw) or 6 (x y z roll pitch yaw)',
                                 f'has {len(pose)} elements')
        try:
            return pose_from_values(pose, tolerance)
        except ValueError as error:
            raise ParameterError('camera_pose', pose, f'unit quaternion (norm 1 +- {tolerance:g})',
                                 str(error)) from None
    defaults = None
    position, orientation = node['camera_position'], node['camera_orientation']
    if not position or not orientation:
        defaults = simulator_camera_defaults()
    position = position or defaults['camera_position']
    orientation = orientation or defaults['camera_orientation']
    if len(position) != 3:
        raise ParameterError('camera_position', position, 'fixed_size<>: [3]',
                             f'has {len(position)} elements')
    if len(orientation) != 4:
        raise ParameterError('camera_orientation', orientation, 'fixed_size<>: [4]',
                             f'has {len(orientation)} elements')
    try:
        orientation = unit_quaternion(orientation, tolerance)
    except ValueError as error:
        raise ParameterError('camera_orientation', orientation,
                             f'unit quaternion (norm 1 +- {tolerance:g})', str(error)) from None
    return np.asarray(position, dtype=np.float64), orientation


def arm_model(settings) -> ArmModel:
    """
    Return the arm of ``settings.urdf_path`` with ``settings.segment_radii``.

    The arm of ``settings.urdf_path`` (empty: the package's URDF) with
    ``settings.segment_radii``.

    Raises
    ------
    InvalidParameters
        The URDF is not a readable 7-joint serial arm, or the radii do not fit its segments.

    """
    with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=settings.urdf_path):
        model = ArmModel.from_urdf(settings.urdf_path or default_urdf_path())
    with parameter_guard('one radius per skeleton segment of this arm (0 = the URDF\'s)',
                         segment_radii=settings.segment_radii):
        return with_segment_radii(model, settings.segment_radii)
