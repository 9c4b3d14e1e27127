"""
A kinematic person.

body dimensions and a motion script, posed as a pure function of time (`Person.capsules_at(t)` ->
world segments (a, b) and radii). World frame: the arm's base frame (z up); the person stands on
the floor at z = floor_z.
"""
from __future__ import annotations

import math

import numpy as np

from mvee_avoidance.sim.people.body import (ARMS, BodyDimensions, Capsules, PART_NAMES,
                                            vector_norm, PERSON_COLORS)
from mvee_avoidance.sim.people.script import MotionScript

__all__ = ['Person']


class Person:
    """
    A kinematic person: body dimensions + motion script, posed as a pure function of time.

    Parameters
    ----------
    script : MotionScript
    body : BodyDimensions, optional
    floor_z : float
        Height of the floor the person stands on (world frame, m).
    name : str
    color : tuple of 4 floats
        RGBA used when the person is drawn.

    """

    def __init__(self, script: MotionScript, body: BodyDimensions | None = None,
                 floor_z: float = -0.75, name: str = 'person', color=PERSON_COLORS[0]):
        self.script = script
        self.body = body if body is not None else BodyDimensions.adult()
        self.floor_z = float(floor_z)
        self.name = name
        self.color = tuple(float(c) for c in color)
        self._radii = self.body.radii
        self._radii.flags.writeable = False
        self._arm_reaches = {arm: [r for r in script.reaches if r.arm == arm] for arm in ARMS}

    part_names = PART_NAMES

    @property
    def radii(self) -> np.ndarray:
        """(10,) capsule radii, metres, PART_NAMES order."""
        return self._radii

    # -- gait -------------------------------------------------------------------------------
    def _gait_excursion(self, along: float, length: float, peak_speed: float) -> float:
        """
        Foot excursion amplitude (m) at distance `along` into a walk of `length` metres.

        The feet swing sinusoidally about the hips as a function of the distance walked,
        x_foot = e(s) sin(2 pi s / stride), so a foot moves at v (1 + dx_foot/ds) and its speed
        is bounded by the walk's peak speed v_p times (1 + e (2 pi / stride) + max |de/ds|).
        The envelope e(s) rises and falls smoothly over the first and last `ramp` metres and
        its plateau is the natural stride / 4 unless that bound would exceed 1.8 m/s (from
        about 0.5 m/s on the swing shrinks, so that no body point passes 2 m/s; real swinging
        feet, and hands in fast walking, move faster than that).
        """
        if length <= 0.0 or peak_speed <= 0.0:
            return 0.0
        stride = self.body.stride_length
        ramp = min(0.5, 0.35 * length)
        natural = 0.25 * stride
        capped = (1.8 / peak_speed - 1.0) / (2.0 * math.pi / stride + 1.5 / ramp)
        plateau = max(0.0, min(natural, capped))
        x = min(along, length - along) / ramp
        envelope = 1.0 if x >= 1.0 else x * x * (3.0 - 2.0 * x)
        return plateau * envelope

    # -- pose -------------------------------------------------------------------------------
    def _reach_state(self, arm: str, t: float):
        for reach in self._arm_reaches[arm]:
            if reach.t_start < t < reach.t_back:
                return reach.weight(t), reach.target
        return 0.0, None

    def _arm_points(self, side: float, shoulder: tuple, swing: float, weight: float,
                    target_body) -> tuple:
        """
        Return the elbow and palm positions by two-link IK.

        Elbow and palm positions (body frame, 3-tuples) by two-link IK with the elbow
        back-out-down.

        On Python floats (numpy's per-call overhead dominates on 3-vectors); the dot products
        stay numpy's, so the results are those of the same formulas on arrays, bit for bit.
        """
        body = self.body
        l1, l2 = body.upper_arm_length, body.forearm_length
        scale = body.arm_length / 0.64
        rest_x, rest_y, rest_z = 0.10 * scale, side * 0.03 * scale, -0.61 * scale
        c, s = math.cos(swing), math.sin(swing)
        rest_x, rest_z = c * rest_x - s * rest_z, s * rest_x + c * rest_z
        sx, sy, sz = shoulder
        hand = (sx + rest_x, sy + rest_y, sz + rest_z)
        if weight > 0.0:
            keep = 1.0 - weight
            hand = (keep * hand[0] + weight * target_body[0],
                    keep * hand[1] + weight * target_body[1],
                    keep * hand[2] + weight * target_body[2])
        reach = (hand[0] - sx, hand[1] - sy, hand[2] - sz)
        distance = vector_norm(reach)
        limit_high = (l1 + l2) * (1.0 - 1e-6)
        limit_low = abs(l1 - l2) + 1e-6
        if distance > limit_high or distance < limit_low:
            clamped = min(max(distance, limit_low), limit_high)
            factor = clamped / max(distance, 1e-12)
            reach = (reach[0] * factor, reach[1] * factor, reach[2] * factor)
            hand = (sx + reach[0], sy + reach[1], sz + reach[2])
            distance = clamped
        ax, ay, az = reach[0] / distance, reach[1] / distance, reach[2] / distance
        pole = (-0.6, side * 0.5, -1.0)
        along = float(np.dot(pole, (ax, ay, az)))
        perpendicular = (pole[0] - along * ax, pole[1] - along * ay, pole[2] - along * az)
        norm = vector_norm(perpendicular)
        if norm < 1e-9:  # reach along the pole: any perpendicular works
            perpendicular = tuple(np.cross((ax, ay, az), (0.0, 1.0, 0.0)).tolist())
            norm = vector_norm(perpendicular)
        px, py, pz = perpendicular[0] / norm, perpendicular[1] / norm, perpendicular[2] / norm
        cos_a = (l1 * l1 + distance * distance - l2 * l2) / (2.0 * l1 * distance)
        cos_a = min(1.0, max(-1.0, cos_a))
        sin_a = math.sqrt(1.0 - cos_a * cos_a)
        elbow = (sx + l1 * (cos_a * ax + sin_a * px), sy + l1 * (cos_a * ay + sin_a * py),
                 sz + l1 * (cos_a * az + sin_a * pz))
        return elbow, hand

    def capsules_at(self, t: float) -> Capsules:
        """
        Return the ten capsules at time t (s): world endpoints a, b (10, 3) and radii (10,).

        A pure function of t: the same t always gives the same capsules.
        """
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f'time must be finite, got {t}')
        body = self.body
        x, y, yaw, distance, along, length, peak_speed = self.script.root(t)
        phase = 2.0 * math.pi * distance / body.stride_length
        excursion = self._gait_excursion(along, length, peak_speed)
        swing_leg = math.asin(min(0.9, excursion / body.leg_length)) * math.sin(phase)
        swing_arm = -0.6 * swing_leg  # arms swing opposite to the leg on their side

        cos_yaw, sin_yaw = math.cos(yaw), math.sin(yaw)
        a = [(0.0, 0.0, body.torso_bottom), (0.0, 0.0, body.head_bottom)] + [None] * 8
        b = [(0.0, 0.0, body.torso_top), (0.0, 0.0, body.head_top)] + [None] * 8
        for index, (arm, side, leg_sign) in enumerate((('left', 1.0, 1.0), ('right', -1.0, -1.0))):
            shoulder = (0.0, side * body.shoulder_half_width, body.shoulder_height)
            weight, target = self._reach_state(arm, t)
            target_body = None
            if target is not None:
                dx, dy = target[0] - x, target[1] - y
                target_body = (cos_yaw * dx + sin_yaw * dy, -sin_yaw * dx + cos_yaw * dy,
                               target[2] - self.floor_z)
            elbow, hand = self._arm_points(side, shoulder, leg_sign * swing_arm, weight,
                                           target_body)
            a[2 + 2 * index], b[2 + 2 * index] = shoulder, elbow
            a[3 + 2 * index], b[3 + 2 * index] = elbow, hand
            theta = leg_sign * swing_leg
            leg_x, leg_z = math.sin(theta), -math.cos(theta)      # the leg's direction (x, 0, z)
            thigh, shank = body.thigh_length, body.shank_length
            hip = (0.0, side * body.hip_half_width, body.hip_height)
            knee = (hip[0] + thigh * leg_x, hip[1], hip[2] + thigh * leg_z)
            a[6 + 2 * index], b[6 + 2 * index] = hip, knee
            a[7 + 2 * index] = knee
            b[7 + 2 * index] = (knee[0] + shank * leg_x, knee[1], knee[2] + shank * leg_z)
        rotation = np.array([[cos_yaw, -sin_yaw, 0.0], [sin_yaw, cos_yaw, 0.0], [0.0, 0.0, 1.0]])
        offset = np.array([x, y, self.floor_z])
        return Capsules(np.array(a) @ rotation.T + offset, np.array(b) @ rotation.T + offset,
                        self._radii.copy())

    def capsule_velocities_at(self, t: float, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Velocities of the capsule endpoints (10, 3) each, m/s, central differences (step h)."""
        after = self.capsules_at(t + h)
        before = self.capsules_at(t - h)
        return (after.a - before.a) / (2.0 * h), (after.b - before.b) / (2.0 * h)

    def pelvis_at(self, t: float) -> np.ndarray:
        """Pelvis ground point (x, y) at time t, metres."""
        x, y = self.script.root(float(t))[:2]
        return np.array([x, y])
