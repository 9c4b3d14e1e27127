"""
arm_info: print an arm's kinematic chain, limits and capsule skeleton (default arm or a URDF).

Usage: ``arm_info [URDF] [--q Q1 ... Q7]`` (``ros2 run mvee_avoidance arm_info`` after colcon).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.kinematics import ArmModel


def main(args=None) -> int:
    parser = argparse.ArgumentParser(prog='arm_info', description=__doc__.strip().splitlines()[0])
    parser.add_argument('urdf', nargs='?', help='URDF path (default: the package arm)')
    parser.add_argument('--q', nargs=7, type=float, metavar='Q', help='joint positions, radians')
    options = parser.parse_args(args)
    path = options.urdf or str(default_urdf_path())
    try:
        model = ArmModel.from_urdf(path)
        q = np.zeros(7) if options.q is None else np.array(options.q)
        skeleton = model.skeleton(q)
        tool = model.tool_point(q)
    except (ValueError, FileNotFoundError) as error:
        print(f'arm_info: {error}', file=sys.stderr)
        return 2
    limits = model.joint_limits
    print(f'URDF: {path}')
    print(f'chain: {model.base_link} -> {model.tip_link}')
    print(f'{"joint":<12}{"lower":>9}{"upper":>9}{"vel":>8}{"effort":>8}  (rad, rad/s, N m)')
    for i, name in enumerate(model.joint_names):
        print(f'{name:<12}{limits.lower[i]:>9.3f}{limits.upper[i]:>9.3f}'
              f'{limits.velocity[i]:>8.2f}{limits.effort[i]:>8.1f}')
    label = 'zero pose' if options.q is None else 'q'
    print(f'tool point at {label}: [{tool[0]:.3f}, {tool[1]:.3f}, {tool[2]:.3f}] m')
    print(f'skeleton: {len(skeleton.radius)} capsule segments')
    for i in range(len(skeleton.radius)):
        a, b = skeleton.start[i], skeleton.end[i]
        print(f'  segment {i}: link {skeleton.link_index[i]}  radius {skeleton.radius[i]:.3f} m '
              f'({model.radius_sources[i]})  '
              f'[{a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f}] -> [{b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f}]')
    base = model.base_capsules
    for a, b, r in zip(base.start, base.end, base.radius):
        print(f'  base capsule: radius {r:.3f} m  [{a[0]:.3f}, {a[1]:.3f}, {a[2]:.3f}] -> '
              f'[{b[0]:.3f}, {b[1]:.3f}, {b[2]:.3f}]')
    if model.unread_meshes:
        print(f'collision meshes not read (their segments get the default radius): '
              f'{", ".join(model.unread_meshes)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
