"""
Print the optical-frame pose of a camera placed at a point and looking at another.

    mvee_camera_pose --position X Y Z --look-at X Y Z [--up X Y Z] [--parent base_link] [--child
    FRAME]
    python -m mvee_avoidance.tools.camera_pose --position 1.6 1.2 1.1 --look-at 0.3 -0.3 0.2

The optical frame is REP 103's (z forward along the line of sight, x right and y down in the
image); ``--up`` is the world direction that is up in the image (default +z). Prints the pose
as x y z qx qy qz qw (``static_transform_publisher``'s order, perception_node's
``camera_pose``) and as x y z roll pitch yaw (radians, fixed axes as in URDF ``rpy``), and the
equivalent perception_node parameter and static_transform_publisher command. The rotation is
the one the simulator's camera uses for ``pose: {eye, target, up}`` (config/sim.yaml).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from mvee_avoidance.core.geometry.transforms import (look_at_rotation, matrix_to_quaternion,
                                                     matrix_to_rpy)


def look_at_pose(position, look_at,
                 up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the pose of the optical frame looking from ``position`` at ``look_at``.

    (position (3,), quaternion (x, y, z, w) with w >= 0, roll pitch yaw (3,)) of the optical
    frame.

    Raises
    ------
    ValueError
        position and look_at coincide, or up is parallel to the line of sight.

    """
    rotation = look_at_rotation(position, look_at, up)
    return np.asarray(position,
                      dtype=np.float64), matrix_to_quaternion(rotation), matrix_to_rpy(rotation)


def _number(value: float) -> str:
    text = f'{value:.6f}'.rstrip('0').rstrip('.')
    return '0.0' if text in ('', '-', '0', '-0') else text


def _numbers(values) -> str:
    return ' '.join(_number(float(v)) for v in values)


def pose_text(position, quaternion, rpy, parent: str = 'base_link',
              child: str = 'camera_depth_optical_frame') -> str:
    """Return the lines main prints."""
    seven = list(position) + list(quaternion)
    six = list(position) + list(rpy)
    p, q, r = _numbers(position).split(), _numbers(quaternion).split(), _numbers(rpy).split()
    return '\n'.join([
        f'x y z qx qy qz qw:     {_numbers(seven)}',
        f'x y z roll pitch yaw:  {_numbers(six)}',
        f'perception_node:       -p camera_pose:=[{",".join(_numbers(seven).split())}] '
        f'-p world_frame:={parent} -p camera_frame:={child}',
        f'static transform:      ros2 run tf2_ros static_transform_publisher --x {p[0]} --y '
        f'{p[1]} --z {p[2]} '
        f'--qx {q[0]} --qy {q[1]} --qz {q[2]} --qw {q[3]} --frame-id {parent} --child-frame-id '
        f'{child}', f'  (or --roll {r[0]} --pitch {r[1]} --yaw {r[2]} instead of the quaternion)',
    ])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='mvee_camera_pose',
                                     description=__doc__.strip().split('\n\n')[0],
                                     epilog='Optical frame (REP 103): z forward, x right, y down.')
    parser.add_argument('--position', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                        help='camera (optical frame origin) in the parent frame, m')
    parser.add_argument('--look-at', nargs=3, type=float, required=True, metavar=('X', 'Y', 'Z'),
                        help='the point the camera looks at, in the parent frame, m')
    parser.add_argument('--up', nargs=3, type=float, default=(0.0, 0.0, 1.0),
                        metavar=('X', 'Y', 'Z'),
                        help='world direction up in the image (default 0 0 1)')
    parser.add_argument('--parent', default='base_link', help='parent frame (default base_link)')
    parser.add_argument('--child', default='camera_depth_optical_frame',
                        help='camera optical frame (default camera_depth_optical_frame)')
    options = parser.parse_args(argv)
    try:
        position, quaternion, rpy = look_at_pose(options.position, options.look_at, options.up)
    except ValueError as error:
        print(f'mvee_camera_pose: {error}', file=sys.stderr)
        return 2
    print(pose_text(position, quaternion, rpy, options.parent, options.child))
    return 0


if __name__ == '__main__':
    sys.exit(main())
