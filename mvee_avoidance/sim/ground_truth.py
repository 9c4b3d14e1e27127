"""
Ground truth for evaluation only: the people's true capsules and the true arm-person clearance.

Nothing that stands in for the real system (perception, controller) may read these; they exist
to score it. Clearances come from pybullet's getClosestPoints between every arm link that has
collision geometry and every person body part: positive when apart, negative when penetrating
(the penetration depth). Links whose collision geometry is one capsule (cylinder + two end
spheres, as in the package's URDF) are measured through exact capsule proxies (see
SimWorld._build_capsule_proxies); other links (meshes, boxes) through their own shapes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.sim.people import PART_NAMES, Capsules


@dataclass(frozen=True)
class Clearance:
    """
    True distances between arm links and person parts at one instant.

    Attributes
    ----------
    stamp : float
        Simulation time, seconds.
    link_indices : tuple of int
        pybullet link index of each arm link measured (rows).
    link_names : tuple of str
    person_index : numpy.ndarray, shape (P,)
        Which person each column belongs to.
    part_names : tuple of str, length P
    distance : numpy.ndarray, shape (L, P)
        Signed clearance, metres (inf when farther than the query's max_distance).
    arm_points, person_points : numpy.ndarray, shape (L, P, 3)
        The closest points on the link and on the part (NaN where distance is inf).
    normals : numpy.ndarray, shape (L, P, 3)
        Unit contact normal on the part, pointing towards the link (NaN where distance is inf).

    """

    stamp: float
    link_indices: tuple
    link_names: tuple
    person_index: np.ndarray
    part_names: tuple
    distance: np.ndarray
    arm_points: np.ndarray
    person_points: np.ndarray
    normals: np.ndarray

    @property
    def minimum(self) -> float:
        """Smallest clearance over all pairs (inf with no people)."""
        return float(self.distance.min()) if self.distance.size else float('inf')

    @property
    def argmin(self) -> tuple[int, int]:
        """(row, column) of the smallest clearance."""
        return tuple(int(i)
                     for i in np.unravel_index(np.argmin(self.distance), self.distance.shape))

    def per_link(self) -> np.ndarray:
        """(L,) smallest clearance of each link to any person."""
        return self.distance.min(axis=1) if self.distance.shape[1] \
            else np.full(len(self.link_indices), np.inf)

    def per_person(self, n_people: int) -> np.ndarray:
        """(n_people,) smallest clearance of the arm to each person."""
        return np.array([self.distance[:, self.person_index == k].min()
                         if np.any(self.person_index == k)
                         else np.inf for k in range(n_people)])


def true_capsules(world, t: float | None = None) -> list[Capsules]:
    """Every person's capsules at time t (default: the world's current time)."""
    t = world.sim_time if t is None else float(t)
    return [person.capsules_at(t) for person in world.people]


def true_clearance(world, max_distance: float = 10.0) -> Clearance:
    """
    Clearance between every arm link with collision geometry and every person part, now.

    Parameters
    ----------
    world : mvee_avoidance.sim.world.SimWorld
        The simulated world at its current time.
    max_distance : float
        Pairs farther apart than this (m) report inf.

    """
    if not max_distance > 0:
        raise ValueError(f'max_distance must be > 0, got {max_distance}')
    client = world.client
    world.sync_proxies()
    links = list(world.collision_links)
    names = tuple(p.getJointInfo(world.arm, link, physicsClientId=client)[12].decode()
                  for link in links)
    columns = [(k, part, body) for k in range(len(world.people))
               for part, body in zip(PART_NAMES, world.person_bodies(k))]
    distance = np.full((len(links), len(columns)), np.inf)
    arm_points = np.full((len(links), len(columns), 3), np.nan)
    person_points = np.full((len(links), len(columns), 3), np.nan)
    normals = np.full((len(links), len(columns), 3), np.nan)
    for row, link in enumerate(links):
        proxy = world.proxy_body(link)
        body_a, link_a = (proxy, -1) if proxy is not None else (world.arm, link)
        for column, (_, _, body_b) in enumerate(columns):
            points = p.getClosestPoints(body_a, body_b, max_distance, linkIndexA=link_a,
                                        linkIndexB=-1, physicsClientId=client)
            if not points:
                continue
            best = min(points, key=lambda point: point[8])
            distance[row, column] = best[8]
            arm_points[row, column] = best[5]
            person_points[row, column] = best[6]
            normals[row, column] = best[7]
    return Clearance(stamp=world.sim_time, link_indices=tuple(links), link_names=names,
                     person_index=np.array([c[0] for c in columns], dtype=int),
                     part_names=tuple(c[1] for c in columns), distance=distance,
                     arm_points=arm_points, person_points=person_points, normals=normals)


def clearance_per_segment(truth: Clearance,
                          segment_links) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the true clearance of each arm skeleton segment (mvee/segment_distances' contents).

    Parameters
    ----------
    truth : Clearance
        What :func:`true_clearance` returned.
    segment_links : sequence of str, length S
        The link each skeleton segment belongs to (ArmModel: ``link_names[segment_link_indices]``);
        measured links not among them are ignored.

    Returns
    -------
    clearance : numpy.ndarray, shape (S,)
        Smallest clearance of the segment's link to any person part, metres (inf with none).
    robot_points, person_points : numpy.ndarray, shape (S, 3)
        The closest points of that pair, metres (zeros where the clearance is inf).

    """
    segment_of = {name: segment for segment, name in enumerate(segment_links)}
    n = len(segment_links)
    clearance = np.full(n, np.inf)
    robot = np.zeros((n, 3))
    person = np.zeros((n, 3))
    if truth.distance.shape[1] == 0:
        return clearance, robot, person
    for row, name in enumerate(truth.link_names):
        segment = segment_of.get(name)
        if segment is None:
            continue
        column = int(np.argmin(truth.distance[row]))
        if truth.distance[row, column] < clearance[segment]:
            clearance[segment] = truth.distance[row, column]
            robot[segment] = truth.arm_points[row, column]
            person[segment] = truth.person_points[row, column]
    return clearance, robot, person


def people_primitives(world, t: float | None = None) -> PrimitiveSet | None:
    """
    Return every person's capsules at time t as one PrimitiveSet, or None.

    Every person's capsules at time t (default: now) as one PrimitiveSet, obstacle_id = the
    person's index; None with no people.
    """
    capsules = true_capsules(world, t)
    if not capsules:
        return None
    return PrimitiveSet(
        capsule_a=np.vstack([c.a for c in capsules]), capsule_b=np.vstack([c.b for c in capsules]),
        capsule_radius=np.concatenate([c.radius for c in capsules]),
        obstacle_id=np.concatenate([np.full(len(c.radius), k) for k, c in enumerate(capsules)]))
