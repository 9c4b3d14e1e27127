"""
A person's body.

dimensions, the ten capsules, the speed limits people keep near robots, and the minimum-jerk
profile every motion follows.

Body frame: x forward, y left, z up, origin on the floor under the pelvis. Speeds stay within what
people do near robots (the figures ISO/TS 15066 and ISO 13855 work with): the body walks at no
more than 1.6 m/s and no body point, hands and feet included, moves faster than 2 m/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ['PART_NAMES', 'ARMS', 'MAX_WALK_SPEED', 'MAX_POINT_SPEED', 'PERSON_COLORS',
           'BodyDimensions', 'vector_norm', 'Capsules', 'min_jerk', 'inverse_min_jerk',
           'wrap_angle']


PART_NAMES = ('torso', 'head', 'upper_arm_left', 'forearm_left', 'upper_arm_right',
              'forearm_right', 'thigh_left', 'shank_left', 'thigh_right', 'shank_right')
ARMS = ('left', 'right')
#: Speed limits the scripts are built to respect (m/s).
MAX_WALK_SPEED = 1.6
MAX_POINT_SPEED = 2.0
#: Distinct person colours (RGBA), none of them the arm's grey or orange.
PERSON_COLORS = ((0.25, 0.45, 0.85, 1.0), (0.2, 0.7, 0.35, 1.0), (0.75, 0.3, 0.7, 1.0),
                 (0.85, 0.75, 0.2, 1.0), (0.3, 0.75, 0.8, 1.0))


@dataclass(frozen=True)
class BodyDimensions:
    """
    Segment lengths and capsule radii of an adult, metres (default: 1.75 m stature).

    Proportions follow common anthropometric tables (hip height ~0.53, shoulder height ~0.82,
    upper arm ~0.17, forearm + hand to the palm ~0.19 of stature); radii are those of capsules
    that enclose the limbs of a medium build.
    """

    hip_height: float = 0.94
    hip_half_width: float = 0.09
    thigh_length: float = 0.44
    shank_length: float = 0.43
    torso_bottom: float = 0.98
    torso_top: float = 1.36
    shoulder_height: float = 1.42
    shoulder_half_width: float = 0.19
    upper_arm_length: float = 0.30
    forearm_length: float = 0.34       # elbow to the centre of the palm
    head_bottom: float = 1.52
    head_top: float = 1.66
    torso_radius: float = 0.16
    head_radius: float = 0.095
    upper_arm_radius: float = 0.05
    forearm_radius: float = 0.04
    thigh_radius: float = 0.075
    shank_radius: float = 0.055
    stride_length: float = 1.3         # one full gait cycle (two steps) at normal speed

    @classmethod
    def adult(cls, height: float = 1.75) -> 'BodyDimensions':
        """Dimensions scaled uniformly to a stature `height` (m, 1.2 .. 2.2)."""
        if not 1.2 <= height <= 2.2:
            raise ValueError(f'body height must be in [1.2, 2.2] m, got {height}')
        scale = height / 1.75
        base = cls()
        return cls(**{name: getattr(base, name) * scale for name in base.__dataclass_fields__})

    @property
    def radii(self) -> np.ndarray:
        """Capsule radius of each part in PART_NAMES order, shape (10,), metres."""
        return np.array([self.torso_radius, self.head_radius,
                         self.upper_arm_radius, self.forearm_radius,
                         self.upper_arm_radius, self.forearm_radius,
                         self.thigh_radius, self.shank_radius, self.thigh_radius,
                         self.shank_radius])

    @property
    def lengths(self) -> np.ndarray:
        """Segment length of each part in PART_NAMES order, shape (10,), metres."""
        return np.array([self.torso_top - self.torso_bottom, self.head_top - self.head_bottom,
                         self.upper_arm_length, self.forearm_length,
                         self.upper_arm_length, self.forearm_length,
                         self.thigh_length, self.shank_length, self.thigh_length,
                         self.shank_length])

    @property
    def arm_length(self) -> float:
        """Shoulder to palm, fully stretched (m)."""
        return self.upper_arm_length + self.forearm_length

    @property
    def leg_length(self) -> float:
        return self.thigh_length + self.shank_length


def vector_norm(v) -> float:
    """Euclidean norm of a 3-tuple, as numpy.linalg.norm computes it (sqrt of numpy's dot)."""
    v = np.array(v)
    return math.sqrt(v.dot(v))


class Capsules(NamedTuple):
    """World capsules: axis endpoints a, b (N, 3) and radius (N,), metres."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray


def min_jerk(tau: float) -> tuple[float, float]:
    """
    Minimum-jerk progress s(tau) = 10 tau^3.

    15 tau^4 + 6 tau^5 and ds/dtau, tau clipped to [0, 1].
    """
    tau = min(max(tau, 0.0), 1.0)
    tau2 = tau * tau
    return tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2), 30.0 * tau2 * (1.0 - tau) ** 2


def inverse_min_jerk(s: float) -> float:
    """Tau in [0, 1] with min_jerk(tau) = s (bisection; s is monotone in tau)."""
    low, high = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (low + high)
        if min_jerk(mid)[0] < s:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
