"""
One episode in one process: simulator, perception and controller in a closed loop, no DDS.

The same pieces as the ROS system, wired directly: ``SimWorld`` (pybullet arm, people, the
synthetic Kinect with its noise), ``PerceptionPipeline`` (what perception_node runs on every
frame, self-filtered with the arm at the image time) and the controller behind the same
``CommandSupervisor`` as controller_node (hold on stale or not-ready input, integrate on the
previous command). Timing is that of a machine fast enough for the real system:

- physics and control at ``control_rate`` (one physics step per control period, as in the demo);
- a depth frame every camera period; its obstacles reach the controller ``perception_latency``
  seconds after the image time (processing + transport; by default one camera period, which is
  pessimistic for a 30 Hz pipeline that takes ~10 ms);
- the controller sees the joint state of the current step.

Ground truth, for scoring only, comes from the URDF's own collision geometry (the arm links'
capsules as pybullet places them; links of other shapes, such as the KUKA iiwa's meshes, through
pybullet's closest points) against the people's true capsules, at every control step (every
few steps while everyone is far from the arm).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry import PrimitiveSet, segments_vs_primitives
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.core.control.supervisor import CommandSupervisor
from mvee_avoidance.sim import ground_truth

__all__ = ['ClosedLoop', 'EpisodeOutcome', 'LinkContact']

#: A contact point on the arm whose Jacobian norm is below this (m/rad) cannot be moved away
#: from the person by any joint (the column on its pedestal, the shoulder sphere where joint
#: axes 1 and 2 meet): at the arm's 1.7 rad/s it moves at most ~3 cm/s.
IMMOBILE_MOBILITY = 0.02
#: Below this true clearance (m) the contact point's mobility is evaluated.
NEAR = 0.05
#: Minimum true clearances below this (m) are exact; above it they may be up to 5 cm high.
NEAR_EXACT = 0.10
#: Far from everyone the ground truth is evaluated every this many control steps (10 ms).
TRUTH_STRIDE = 5


@dataclass
class LinkContact:
    """
    One contact between an arm link and a person: its onset and its deepest moment.

    Whether the link could have moved away is judged at the onset: the person's part came at
    the link's contact point at ``person_speed`` (m/s along the contact normal), and the fastest
    the joints could take that point away along the normal, every joint at its velocity limit
    in the helpful direction, is ``escape_speed``. A contact counts against the avoidance
    (``avoidable``) unless the person was faster than that; a point on a joint axis (the column
    on its pedestal) has an escape speed of zero.
    """

    time: float                  # s, deepest moment
    link: str                    # URDF link name
    depth: float                 # most negative true clearance, m
    onset: float = 0.0           # s
    part: str = ''               # the person's body part
    person_speed: float = 0.0    # m/s towards the link at the onset
    escape_speed: float = 0.0    # m/s the link's contact point could retreat at most
    avoidable: bool = True       # escape_speed >= person_speed


@dataclass
class EpisodeOutcome:
    """What one closed-loop episode measured (times in sim seconds, distances in metres)."""

    duration: float
    min_true_clearance: float                       # over the episode, every link
    min_true_clearance_movable: float               # contact points that can move away only
    min_true_clearance_per_link: dict = field(default_factory=dict)
    contacts: list = field(default_factory=list)    # LinkContact per (link) contact episode
    min_perceived_clearance: float = math.inf       # what the controller saw (its own step)
    # per processed frame: true clearance at the image time
    frame_true: list = field(default_factory=list)
    # ... and perceived (perception's distances)
    frame_perceived: list = field(default_factory=list)
    # ... and whether the person point nearest the arm is in the image
    frame_in_view: list = field(default_factory=list)
    stops: list = field(default_factory=list)       # protective stop durations, s
    stop_at_end: bool = False  # the last stop was still on when the episode ended
    holds: dict = field(default_factory=dict)       # hold cause -> seconds held
    # when the tool entered the goal tolerance for good (NaN: not at the end)
    time_to_goal: float = math.nan
    final_goal_distance: float = math.nan
    frames: int = 0
    wall_time: float = 0.0
    perception_ms: list = field(default_factory=list)
    # with run(trace_every=n): sim time of every n-th step
    trace_time: list = field(default_factory=list)
    trace_q: list = field(default_factory=list)     # ... and the measured joint positions then
    trace_true: list = field(default_factory=list)  # ... per-link true clearance (last evaluated)
    # ... the controller's per-segment clearance (NaN: holding)
    trace_seen: list = field(default_factory=list)
    trace_state: list = field(default_factory=list)  # ... 'stop', 'hold: <cause>' or ''

    @property
    def contact(self) -> bool:
        """True when a person touched a link that could have moved away (see LinkContact)."""
        return any(c.avoidable for c in self.contacts)

    def perception_errors(self, near: float = 0.5) -> np.ndarray:
        """
        Return the perception errors of the near frames whose nearest person point is in view.

        Perceived minus true clearance of the frames with true clearance < ``near`` (m) whose
        nearest person point is inside the camera's image (what lies outside it cannot be seen;
        those frames are counted by :meth:`frames_out_of_view`).
        """
        true = np.asarray(self.frame_true, dtype=np.float64)
        perceived = np.asarray(self.frame_perceived, dtype=np.float64)
        in_view = np.asarray(self.frame_in_view, dtype=bool)
        keep = (true < near) & in_view
        return perceived[keep] - true[keep]

    def frames_out_of_view(self, near: float = 0.5) -> int:
        """Count frames with true clearance < ``near`` whose nearest person point is off-image."""
        true = np.asarray(self.frame_true, dtype=np.float64)
        return int(np.count_nonzero((true < near) & ~np.asarray(self.frame_in_view, dtype=bool)))

    def to_dict(self) -> dict:
        errors = self.perception_errors()
        return {
            'duration': self.duration,
            'contact': self.contact,
            'min_true_clearance': self.min_true_clearance,
            'min_true_clearance_movable': self.min_true_clearance_movable,
            'min_true_clearance_per_link': self.min_true_clearance_per_link,
            'contacts': [c.__dict__ for c in self.contacts],
            'min_perceived_clearance': self.min_perceived_clearance,
            'perception_error_near': errors.tolist(),
            'frames_near': int(errors.size),
            'frames_near_out_of_view': self.frames_out_of_view(),
            'stops': self.stops,
            'stop_at_end': self.stop_at_end,
            'holds': self.holds,
            'time_to_goal': self.time_to_goal,
            'final_goal_distance': self.final_goal_distance,
            'frames': self.frames,
            'wall_time': self.wall_time,
            'perception_ms_median':
                float(np.median(self.perception_ms)) if self.perception_ms else math.nan,
        }


def _intrinsics(camera) -> CameraIntrinsics:
    k = camera.intrinsics
    return CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)


class ClosedLoop:
    """
    Simulator + perception + supervised controller, stepped together (see the module docstring).

    Parameters
    ----------
    world : mvee_avoidance.sim.world.SimWorld
        With its people placed; its physics rate must equal the control rate.
    goal : array_like, shape (3,)
        Tool goal, metres.
    controller_params : ControllerParameters, optional
    perception_params : PerceptionParameters, optional
    perception_latency : float
        Seconds from the image time to when its obstacles reach the controller (>= 0).
    resync_tolerance : float
        As controller_node's parameter (rad).
    model : ArmModel, optional
        Default: from the world's URDF.

    """

    def __init__(self, world, goal, controller_params: ControllerParameters | None = None,
                 perception_params: PerceptionParameters | None = None,
                 perception_latency: float | None = None, resync_tolerance: float = 0.05,
                 model: ArmModel | None = None):
        self.world = world
        self.params = controller_params or ControllerParameters()
        if abs(world.rate_hz - self.params.control_rate) > 1e-9:
            raise ValueError(f'the world steps at {world.rate_hz} Hz, the controller at '
                             f'{self.params.control_rate} Hz: they must be equal')
        self.model = model or ArmModel.from_urdf(world.urdf_path)
        self.goal = np.array(goal, dtype=np.float64)
        camera = world.cameras[0]
        self.camera_period = 1.0 / camera.rate_hz
        self.latency = self.camera_period if perception_latency is None \
            else float(perception_latency)
        if not (math.isfinite(self.latency) and self.latency >= 0):
            raise ValueError(f'perception_latency must be >= 0 s, got {perception_latency}')
        self.pipeline = PerceptionPipeline(_intrinsics(camera),
                                           CameraExtrinsics.from_pose(camera.position,
                                                                      camera.quaternion),
                                           perception_params, arm=self.model)
        controller = controller_for(self.model, self.params)
        self.supervisor = CommandSupervisor(
            controller, self.params.input_timeout, resync_tolerance,
            needs_obstacles=self.params.method != 'attraction_only')
        self.supervisor.set_goal(self.goal)
        self._links = self._link_table()

    def _link_table(self):
        """
        (names, pybullet link indices, ArmModel link index) of the links the truth measures.

        Every link with collision geometry. Where each of them is one capsule (the package arm)
        the truth is the exact capsule distance, computed here; otherwise (mesh or box links,
        e.g. the KUKA iiwa) pybullet's closest points on the links' own shapes
        (sim/ground_truth.py), which cost a few hundred pybullet queries per evaluation.
        """
        import pybullet as p
        capsules = self.world.arm_capsule_links()
        self._exact_capsules = set(capsules) == set(self.world.collision_links)
        links = sorted(capsules) if self._exact_capsules else list(self.world.collision_links)
        names = [p.getJointInfo(self.world.arm, link,
                                physicsClientId=self.world.client)[12].decode()
                 for link in links]
        model_index = [self.model.link_index(name) for name in names]
        return names, links, model_index

    def _true_clearance(self, detail: bool = False):
        """
        Return the per-link clearance to every person and the arm point of each, now.

        (L,) per-link clearance to every person and (L, 3) the arm point of each, now (on the
        capsule's axis, or on the link's surface for the other shapes).

        ``detail``: also (L, 3) the person surface point, (L, 3) the unit normal from the
        person to the arm and (L,) the index of the person capsule (people in order, 10 each).
        """
        if not self._exact_capsules:
            return self._true_clearance_of_shapes(detail)
        people = self.world.people_capsules()
        capsules = self.world.arm_capsule_links()
        names, links, _ = self._links
        start = np.array([capsules[link][0] for link in links])
        end = np.array([capsules[link][1] for link in links])
        radius = np.array([capsules[link][2] for link in links])
        if not people:
            middle = 0.5 * (start + end)
            if detail:
                return (np.full(len(links), np.inf), middle, middle, np.zeros((len(links), 3)),
                        np.full(len(links), -1))
            return np.full(len(links), np.inf), middle
        a = np.concatenate([c.a for c in people])
        b = np.concatenate([c.b for c in people])
        r = np.concatenate([c.radius for c in people])
        found = segments_vs_primitives(start, end, radius, PrimitiveSet(capsule_a=a, capsule_b=b,
                                                                        capsule_radius=r))
        clearance, index = found.minimum()
        rows = np.arange(len(links))
        if detail:
            return (clearance, found.robot_point[rows, index], found.obstacle_point[rows, index],
                    found.normal[rows, index], index)
        return clearance, found.robot_point[rows, index]

    def _true_clearance_of_shapes(self, detail: bool):
        """:meth:`_true_clearance` from pybullet's closest points (links that are not capsules)."""
        truth = ground_truth.true_clearance(self.world)
        rows = np.arange(len(truth.link_indices))
        if not truth.distance.shape[1]:
            origins = np.array([state[4] for state in self._link_states()])
            if detail:
                return (np.full(len(rows), np.inf), origins, origins, np.zeros((len(rows), 3)),
                        np.full(len(rows), -1))
            return np.full(len(rows), np.inf), origins
        index = np.argmin(truth.distance, axis=1)
        clearance = truth.distance[rows, index]
        arm_points = truth.arm_points[rows, index]
        if detail:
            return (clearance, arm_points, truth.person_points[rows, index],
                    truth.normals[rows, index], index)
        return clearance, arm_points

    def _link_states(self):
        import pybullet as p
        _, links, _ = self._links
        return p.getLinkStates(self.world.arm, links, computeForwardKinematics=True,
                               physicsClientId=self.world.client)

    def _contact_onset(self, t: float, i: int, q) -> LinkContact:
        """Judge a contact of link i starting now (see LinkContact)."""
        names, _, model_index = self._links
        _, arm_points, person_points, normals, parts = self._true_clearance(detail=True)
        part = int(parts[i])
        person = self.world.people[part // 10]
        local = part % 10
        va, vb = person.capsule_velocities_at(t)
        capsule = person.capsules_at(t)
        axis = capsule.b[local] - capsule.a[local]
        length2 = float(axis @ axis)
        s = 0.0 if length2 < 1e-12 \
            else float(np.clip((person_points[i] - capsule.a[local]) @ axis / length2, 0, 1))
        velocity = (1.0 - s) * va[local] + s * vb[local]
        normal = normals[i]
        jacobian = self.model.point_jacobian(q, model_index[i], arm_points[i])
        escape = float(
            np.sum(np.abs(normal @ jacobian) * np.asarray(self.model.joint_limits.velocity)))
        approach = float(velocity @ normal)
        return LinkContact(t, names[i], math.inf, onset=t,
                           part=f'{person.name}/{person.part_names[local]}', person_speed=approach,
                           escape_speed=escape, avoidable=escape >= approach)

    def _in_image(self, point) -> bool:
        camera = self.world.cameras[0]
        local = (np.asarray(point) - camera.position) @ camera.rotation
        if local[2] <= 0.0:
            return False
        k = camera.intrinsics
        u, v = k.fx * local[0] / local[2] + k.cx, k.fy * local[1] / local[2] + k.cy
        return bool(0.0 <= u < k.width and 0.0 <= v < k.height)

    @property
    def startup_time(self) -> float:
        """Sim seconds perception needs before its first world model reaches the controller."""
        frames = self.pipeline.params.background_frames if self.pipeline.background is not None \
            else 0
        return frames * self.camera_period + self.latency

    def _mobility(self, q, link_index: int, point) -> float:
        return float(np.linalg.norm(self.model.point_jacobian(q, link_index, point)))

    def run(self, duration: float, trace_every: int = 0, camera: bool = True,
            oracle: bool | str = False, hold_until: float = 0.0) -> EpisodeOutcome:
        """
        Run ``duration`` sim seconds from the world's current state.

        ``trace_every`` > 0 records the joint positions every that many steps; ``camera`` False
        renders and perceives nothing (for a controller that needs no obstacles). ``oracle``
        True hands the controller the people's true capsules and velocities at every step
        instead of perception's output (a diagnostic: what the control law does with perfect
        perception and no latency); ``oracle='camera'`` hands them over as the camera would,
        sampled at its frame rate and delivered after perception's latency (with ``camera``
        False): what separates the latency from the perceived geometry. ``hold_until``: the
        arm holds until this sim time (the run without perception waits as long as
        perception's start-up takes, so that every controller starts moving at the same time).
        """
        if oracle not in (False, True, 'camera') or (oracle == 'camera' and camera):
            raise ValueError("oracle must be False, True or 'camera' (with camera=False), got "
                             f"{oracle!r}")
        world, supervisor, params = self.world, self.supervisor, self.params
        wall_start = time.perf_counter()
        dt = 1.0 / world.rate_hz
        names, links, model_index = self._links
        n_steps = int(round(duration / dt))
        t0 = world.sim_time
        next_frame = t0
        queue = deque()
        outcome = EpisodeOutcome(duration=duration, min_true_clearance=math.inf,
                                 min_true_clearance_movable=math.inf)
        per_link = np.full(len(links), np.inf)
        open_contacts = {}
        stop_started = None
        truth_skip = 0
        last_truth = np.full(len(links), np.inf)
        tolerance = params.goal_tolerance
        entered = math.nan
        for step in range(n_steps):
            now = world.sim_time
            q = world.joint_positions()
            qdot = world.joint_velocities()
            if step % 10 == 0:
                at_goal = np.linalg.norm(self.model.tool_point(q) - self.goal) <= tolerance
                entered = (entered if not math.isnan(entered) else now - t0) if at_goal \
                    else math.nan
            tracing = trace_every and step % trace_every == 0
            if tracing:
                outcome.trace_time.append(now)
                outcome.trace_q.append(q)
            if camera and now >= next_frame - 1e-9:
                next_frame += self.camera_period
                frame = world.render(0)
                skeleton = self.model.skeleton(q)
                started = time.perf_counter()
                result = self.pipeline.process(frame.depth_m, now, skeleton)
                outcome.perception_ms.append((time.perf_counter() - started) * 1e3)
                outcome.frames += 1
                velocity = np.zeros((len(result.primitives), 3))
                by_id = {int(k): v for k, v in zip(result.obstacle_ids, result.velocities)}
                for j, k in enumerate(result.primitives.obstacle_id):
                    velocity[j] = by_id.get(int(k), np.zeros(3))
                not_ready = None if result.background_ready else 'learning the background'
                queue.append((now + self.latency, now, result.primitives, velocity, not_ready))
                if result.background_ready:
                    true_now, _, person_point, _, _ = self._true_clearance(detail=True)
                    nearest = person_point[int(np.argmin(true_now))] \
                        if np.isfinite(true_now).any() else None
                    outcome.frame_in_view.append(nearest is not None and self._in_image(nearest))
                    perceived = np.inf
                    if len(result.primitives):
                        perceived = float(segments_vs_primitives(
                            skeleton.start, skeleton.end, skeleton.radius,
                            result.primitives).clearance.min())
                    outcome.frame_true.append(float(true_now.min()))
                    outcome.frame_perceived.append(perceived)
            if oracle == 'camera' and now >= next_frame - 1e-9:
                next_frame += self.camera_period
                oracle_due = True
            else:
                oracle_due = oracle is True
            if oracle_due:
                capsules = world.people_capsules()
                if capsules:
                    velocity = np.concatenate([0.5 * np.add(*person.capsule_velocities_at(now))
                                               for person in world.people])
                    truth = PrimitiveSet(capsule_a=np.concatenate([c.a for c in capsules]),
                                         capsule_b=np.concatenate([c.b for c in capsules]),
                                         capsule_radius=np.concatenate(
                                             [c.radius for c in capsules]))
                else:
                    velocity, truth = np.zeros((0, 3)), PrimitiveSet.empty()
                if oracle == 'camera':
                    queue.append((now + self.latency, now, truth, velocity, None))
                else:
                    queue.clear()
                    supervisor.take_obstacles(now, truth, velocity, now)
            while queue and queue[0][0] <= now + 1e-9:
                _, stamp, primitives, velocity, not_ready = queue.popleft()
                supervisor.take_obstacles(stamp, primitives, velocity, now, not_ready)
            supervisor.take_joint_state(now, q, qdot, now)
            tick = supervisor.tick(now)
            if now < hold_until:
                tick = supervisor.hold('waiting for the start')
            if tick.command is not None:
                world.command_positions(tick.command)
            # bookkeeping: holds, stops, goal
            cause = tick.hold_cause
            if cause is not None:
                outcome.holds[cause] = outcome.holds.get(cause, 0.0) + dt
            diag = tick.diagnostics
            stopped = diag is not None and diag.protective_stop
            if tracing:
                outcome.trace_true.append(last_truth.copy())
                outcome.trace_seen.append(np.full(self.model.segment_radii.shape, np.nan)
                                          if diag is None
                                          else np.asarray(diag.clearance, dtype=float).copy())
                outcome.trace_state.append(f'hold: {cause}' if cause
                                           else ('stop' if stopped else ''))
            if stopped and stop_started is None:
                stop_started = now
            elif not stopped and stop_started is not None and diag is not None:
                outcome.stops.append(now - stop_started)
                stop_started = None
            if diag is not None:
                outcome.min_perceived_clearance = min(outcome.min_perceived_clearance,
                                                      float(diag.min_clearance))
            world.step()
            # Ground truth after the step. Far from everyone it is evaluated every TRUTH_STRIDE
            # steps only: nothing closes 5 cm in that time (a 2 m/s hand against the arm's fastest
            # point), so no contact and no clearance below NEAR_EXACT is missed.
            if truth_skip > 0:
                truth_skip -= 1
                continue
            clearance, points = self._true_clearance()
            last_truth = clearance
            if clearance.min() > NEAR_EXACT + 0.05:
                truth_skip = TRUTH_STRIDE - 1
            per_link = np.minimum(per_link, clearance)
            q_after = None
            for i in np.flatnonzero(clearance < NEAR):
                if q_after is None:
                    q_after = world.joint_positions()
                if self._mobility(q_after, model_index[i], points[i]) >= IMMOBILE_MOBILITY:
                    outcome.min_true_clearance_movable = min(outcome.min_true_clearance_movable,
                                                             float(clearance[i]))
                if clearance[i] < 0.0:
                    contact = open_contacts.get(i)
                    if contact is None:
                        contact = open_contacts[i] = self._contact_onset(world.sim_time, int(i),
                                                                         q_after)
                    if clearance[i] < contact.depth:
                        contact.time, contact.depth = world.sim_time, float(clearance[i])
            for i in [i for i in open_contacts if not clearance[i] < 0.0]:
                outcome.contacts.append(open_contacts.pop(i))
            far = clearance >= NEAR
            if far.any():
                outcome.min_true_clearance_movable = min(outcome.min_true_clearance_movable,
                                                         float(clearance[far].min()))
        if stop_started is not None:
            outcome.stops.append(world.sim_time - stop_started)
            outcome.stop_at_end = True
        outcome.contacts.extend(open_contacts.values())
        outcome.min_true_clearance_per_link = {name: float(v) for name, v in zip(names, per_link)}
        outcome.min_true_clearance = float(per_link.min()) if per_link.size else math.inf
        tool = self.model.tool_point(world.joint_positions())
        outcome.final_goal_distance = float(np.linalg.norm(tool - self.goal))
        outcome.time_to_goal = entered if outcome.final_goal_distance <= tolerance else math.nan
        outcome.wall_time = time.perf_counter() - wall_start
        return outcome
