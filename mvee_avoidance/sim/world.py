"""
The pybullet world: a 7-DOF arm on a pedestal, the floor, static boxes and kinematic people.

Every `SimWorld` owns its own pybullet DIRECT client (never the global default one), so several
worlds can live in one process. The arm is loaded from a URDF with a fixed base at the world
origin (its base frame is the world frame), driven by position servos within the URDF's
position, velocity and effort limits, and stepped at a fixed rate. People are kinematic: their
capsules are placed with resetBasePositionAndOrientation after every step and take part in no
dynamics (mass 0, collision filtering off), so they never push the arm; rendering and the
ground-truth distance queries see them.

Determinism: pybullet in DIRECT mode is deterministic for a given sequence of calls, people are
pure functions of time, and camera noise is drawn from a generator seeded by
(seed, camera index, step count) (the edge dropouts and an offset into a fixed bank of normals,
kinect.apply_sensor_model); the same seed and commands give bit-identical results.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet as p

from mvee_avoidance import default_urdf_path
from mvee_avoidance.sim import raycast
from mvee_avoidance.sim._raycast_kernels import compose as _compose
from mvee_avoidance.core.validation import finite_array
from mvee_avoidance.sim.config import SimConfig, load_sim_config
from mvee_avoidance.sim.people import Person, people_from_config
from mvee_avoidance.sim.kinect import (LABEL_NONE, LABEL_PERSON, LABEL_ROBOT, LABEL_STATIC,
                                       DepthCamera, DepthFrame, apply_sensor_model)

FLOOR_COLOR = (0.82, 0.82, 0.80, 1.0)
PEDESTAL_COLOR = (0.45, 0.45, 0.48, 1.0)
BOX_COLOR = (0.6, 0.5, 0.35, 1.0)
_MOVABLE = (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)


def capsule_tessellation(radius: float, max_error: float = 1e-3) -> tuple[int, int]:
    """
    (n_around, n_cap) for a capsule mesh whose rendered depth stays within `max_error` (m).

    Rendering cost grows with the triangle count (about 0.6 us per triangle in TinyRenderer),
    so thin limbs get fewer facets than the torso. The facet error scales as r / n^2; the
    constant is measured (24 x 6 facets at r = 0.1 m: 1.26 mm worst pixel).
    """
    n = math.ceil(24.0 * math.sqrt(1.26e-3 * (radius / 0.1) / max_error))
    n = max(12, 4 * math.ceil(n / 4))
    return n, n // 4


def capsule_mesh(radius: float, length: float, n_around: int | None = None,
                 n_cap: int | None = None):
    """
    Triangle mesh of a capsule along z, centred at the origin.

    pybullet's own capsule visual is coarse (its depth deviates from the true capsule by up to
    ~3 cm at r = 0.1 m); this mesh has `n_around` vertices per ring and `n_cap` rings per cap
    (default: capsule_tessellation(radius), about 1 mm worst-case depth error), placed at the
    radius r 2 / (1 + cos(pi / n_around)) so the facets straddle the true surface.

    Returns
    -------
    vertices : list of [x, y, z]
    indices : list of int, three per triangle, counter-clockwise seen from outside

    """
    if n_around is None or n_cap is None:
        n_around, n_cap = capsule_tessellation(radius)
    rr = radius * 2.0 / (1.0 + math.cos(math.pi / n_around))
    half = 0.5 * length
    phis = np.concatenate([np.linspace(-math.pi / 2, 0.0, n_cap + 1)[1:],
                           np.linspace(0.0, math.pi / 2, n_cap + 1)[:-1]])
    offsets = np.concatenate([-half * np.ones(n_cap), half * np.ones(n_cap)])
    thetas = np.arange(n_around) * 2.0 * math.pi / n_around
    vertices = [[0.0, 0.0, -half - rr]]
    for phi, z0 in zip(phis, offsets):
        for theta in thetas:
            vertices.append([rr * math.cos(phi) * math.cos(theta),
                             rr * math.cos(phi) * math.sin(theta), z0 + rr * math.sin(phi)])
    vertices.append([0.0, 0.0, half + rr])
    rings, top = len(phis), len(vertices) - 1
    indices = []
    for j in range(n_around):
        k = (j + 1) % n_around
        indices += [0, 1 + k, 1 + j]
        for r in range(rings - 1):
            a, b = 1 + r * n_around + j, 1 + r * n_around + k
            c, d = 1 + (r + 1) * n_around + j, 1 + (r + 1) * n_around + k
            indices += [a, b, d, a, d, c]
        a, b = 1 + (rings - 1) * n_around + j, 1 + (rings - 1) * n_around + k
        indices += [a, b, top]
    return vertices, indices


def segment_poses(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints (N, 3) and quaternions (N, 4) (x, y, z, w) turning +z onto b - a (shortest)."""
    middle = 0.5 * (a + b)
    d = b - a
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = np.where(norm > 1e-12, d / np.maximum(norm, 1e-12), [0.0, 0.0, 1.0])
    # q = (z x d, 1 + z.d) normalised; for d = -z use a half turn about x.
    q = np.column_stack([-d[:, 1], d[:, 0], np.zeros(len(d)), 1.0 + d[:, 2]])
    flipped = q[:, 3] < 1e-9
    q[flipped] = [1.0, 0.0, 0.0, 0.0]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return middle, q


def _rpy_quaternion(rpy) -> list:
    return list(p.getQuaternionFromEuler(list(rpy)))


class SimWorld:
    """
    A pybullet world with the arm, static scenery, people and depth cameras.

    Parameters
    ----------
    config : SimConfig, optional
        All settings (default: config/sim.yaml).
    urdf_path : str or pathlib.Path, optional
        A 7-DOF arm URDF overriding config.world.urdf (default: the package's arm).
    people : list of Person, optional
        The people; default: those of config.scenario. Pass [] for an empty world.
    seed : int, optional
        Seed for random motions and camera noise (default: config.scenario.seed).
    start_time : float
        Simulated time of the first state (s); the scripted people start their motions from
        there (e.g. 27.0 to begin just before the paper scenario's closest approach).

    """

    def __init__(self, config: SimConfig | None = None, urdf_path=None, people=None,
                 seed: int | None = None, start_time: float = 0.0):
        self.config = config if config is not None else load_sim_config()
        self.seed = int(self.config.scenario.seed if seed is None else seed)
        if not math.isfinite(start_time):
            raise ValueError(f'start_time must be finite, got {start_time}')
        self.start_time = float(start_time)
        physics = self.config.physics
        self.rate_hz = physics.rate_hz
        self.dt = 1.0 / physics.rate_hz
        self._step_count = 0
        self._client = p.connect(p.DIRECT)
        if self._client < 0:
            raise RuntimeError('pybullet could not open a DIRECT client')
        try:
            self._build(urdf_path, people)
        except Exception:
            self.close()
            raise

    # -- construction -------------------------------------------------------------------------
    def _build(self, urdf_path, people) -> None:
        c = self._client
        physics = self.config.physics
        self._extra_boxes = []
        self._label_table = None
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt,
                                    numSolverIterations=physics.solver_iterations,
                                    numSubSteps=0, deterministicOverlappingPairs=1,
                                    physicsClientId=c)
        p.setGravity(*physics.gravity, physicsClientId=c)
        self.static_bodies = build_static_scene(c, self.config.world)
        path = urdf_path if urdf_path is not None \
            else (self.config.world.urdf or default_urdf_path())
        path = Path(path)
        if not path.is_file():
            raise ValueError(f'URDF not found: {path}')
        self.urdf_path = path
        self.arm = p.loadURDF(str(path), basePosition=[0.0, 0.0, 0.0], useFixedBase=True,
                              flags=p.URDF_USE_IMPLICIT_CYLINDER | p.URDF_USE_INERTIA_FROM_FILE,
                              physicsClientId=c)
        self._read_joints()
        for link in range(-1, p.getNumJoints(self.arm, physicsClientId=c)):
            p.setCollisionFilterPair(self.arm, self.static_bodies[1], link, -1, 0,
                                     physicsClientId=c)
        self._build_capsule_proxies()
        self._arm_visuals = raycast.arm_visuals(c, self.arm)  # None: meshes, TinyRenderer only
        q0 = self.config.world.initial_joint_positions
        self.set_joint_positions(np.zeros(7) if q0 is None else np.asarray(q0))
        if people is None:
            people = people_from_config(self.config.scenario, self.config.world.floor_z,
                                        seed=self.seed)
        self.people = []
        self._person_bodies = []
        self._placed_at = None          # sim time the people's pybullet bodies were last placed at
        self._capsules_cache = (None, None)
        for person in people:
            self.add_person(person)
        self.cameras = [DepthCamera(camera) for camera in self.config.cameras]
        self._static_layers = {}
        self._labelled_layers = {}      # id(camera): (static depth, label tables, labelled layer)
        self._static_version = 0

    def _read_joints(self) -> None:
        c = self._client
        joints = []
        for index in range(p.getNumJoints(self.arm, physicsClientId=c)):
            info = p.getJointInfo(self.arm, index, physicsClientId=c)
            if info[2] in _MOVABLE:
                joints.append(info)
        if len(joints) != 7:
            names = [j[1].decode() for j in joints]
            raise ValueError(f'{self.urdf_path} must have exactly 7 movable joints, found '
                             f'{len(joints)}: {names}')
        self.joint_indices = [j[0] for j in joints]
        self.joint_names = [j[1].decode() for j in joints]
        self.link_names = [j[12].decode() for j in joints]
        lower = np.array([j[8] for j in joints], dtype=np.float64)
        upper = np.array([j[9] for j in joints], dtype=np.float64)
        unlimited = lower > upper  # continuous joints: pybullet reports lower > upper
        self.lower_limits = np.where(unlimited, -np.inf, lower)
        self.upper_limits = np.where(unlimited, np.inf, upper)
        effort = np.array([j[10] for j in joints], dtype=np.float64)
        velocity = np.array([j[11] for j in joints], dtype=np.float64)
        if np.any(effort <= 0):
            raise ValueError(f'{self.urdf_path}: every movable joint needs an effort limit > 0, '
                             f'got {effort}')
        self.effort_limits = effort
        self.velocity_limits = np.where(velocity > 0, velocity, np.inf)
        self._efforts_list = effort.tolist()
        # pybullet wants a finite maxVelocity; 1e6 rad/s stands for "no limit in the URDF"
        self._velocity_limits_list = np.minimum(self.velocity_limits, 1e6).tolist()
        self._servo_limits = list(zip(self.velocity_limits.tolist(), self.lower_limits.tolist(),
                                      self.upper_limits.tolist()))
        # Link indices (pybullet) of every moving link that has collision geometry.
        self.collision_links = [index
                                for index in range(p.getNumJoints(self.arm, physicsClientId=c))
                                if p.getCollisionShapeData(self.arm, index, physicsClientId=c)]

    def _build_capsule_proxies(self) -> None:
        """
        Exact capsule stand-ins for links whose collision geometry is one capsule.

        URDF has no capsule element, so a capsule link is written as a cylinder plus a sphere at
        each end. pybullet measures cylinder distances by GJK/EPA (errors up to ~5 mm when
        penetrating); a true capsule shape gives exact capsule-capsule distances. Each proxy is
        an invisible, non-colliding body that follows its link; only the ground-truth queries
        use it.
        """
        c = self._client
        self._proxies = {}
        for link in self.collision_links:
            capsule = _link_capsule(p.getCollisionShapeData(self.arm, link, physicsClientId=c))
            if capsule is None:
                continue
            a_local, b_local, radius = capsule
            length = float(np.linalg.norm(b_local - a_local))
            if length < 1e-9:
                shape = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=c)
            else:
                shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=radius, height=length,
                                               physicsClientId=c)
            visual = p.createVisualShape(p.GEOM_SPHERE, radius=1e-3, rgbaColor=[0, 0, 0, 0],
                                         physicsClientId=c)
            body = p.createMultiBody(0.0, shape, visual, physicsClientId=c)
            p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
            self._proxies[link] = (body, a_local, b_local, radius)

    def add_person(self, person: Person) -> None:
        """Add a person to the world (kinematic capsule bodies, distinct colour)."""
        c = self._client
        bodies = []
        for radius, length in zip(person.radii, person.body.lengths):
            shape = p.createCollisionShape(p.GEOM_CAPSULE, radius=float(radius),
                                           height=float(length), physicsClientId=c)
            vertices, indices = capsule_mesh(float(radius), float(length))
            visual = p.createVisualShape(p.GEOM_MESH, vertices=vertices, indices=indices,
                                         rgbaColor=list(person.color), physicsClientId=c)
            body = p.createMultiBody(0.0, shape, visual, physicsClientId=c)
            p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=c)
            bodies.append(body)
        self.people.append(person)
        self._person_bodies.append(bodies)
        self._label_table = None
        self._capsules_cache = (None, None)
        self._place_person(len(self.people) - 1, self.sim_time)
        self._placed_at = None

    # -- stepping -----------------------------------------------------------------------------
    @property
    def client(self) -> int:
        """The pybullet physicsClientId of this world."""
        return self._client

    @property
    def sim_time(self) -> float:
        """Simulated time (s) = start_time + steps taken / physics rate."""
        return self.start_time + self._step_count / self.rate_hz

    @property
    def step_count(self) -> int:
        return self._step_count

    def step(self, n: int = 1) -> None:
        """
        Advance the physics by n fixed steps; the people move with the time.

        People are kinematic and take part in no dynamics, so their pybullet bodies are placed
        only when something looks at them (TinyRenderer, pybullet distance queries,
        :meth:`person_bodies`), not at every physics step; the analytic renderer and
        :meth:`people_capsules` use the capsules directly.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f'step count must be a positive integer, got {n!r}')
        c = self._client
        for _ in range(int(n)):
            self._drive_servos()
            p.stepSimulation(physicsClientId=c)
            self._step_count += 1

    def people_capsules(self) -> list:
        """Every person's capsules (human.Capsules) at the current sim time (computed once)."""
        t = self.sim_time
        cached_t, capsules = self._capsules_cache
        if cached_t != t:
            capsules = [person.capsules_at(t) for person in self.people]
            self._capsules_cache = (t, capsules)
        return capsules

    def place_people(self) -> None:
        """Put the people's pybullet bodies where the people are now (idempotent per time)."""
        t = self.sim_time
        if self._placed_at == t:
            return
        for index in range(len(self.people)):
            self._place_person(index, t)
        self._placed_at = t

    def _place_person(self, index: int, t: float) -> None:
        capsules = self.people_capsules()[index] if t == self.sim_time \
            else self.people[index].capsules_at(t)
        middle, quaternion = segment_poses(capsules.a, capsules.b)
        c = self._client
        for body, position, orientation in zip(self._person_bodies[index], middle.tolist(),
                                               quaternion.tolist()):
            p.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=c)

    # -- the arm ------------------------------------------------------------------------------
    def _check_q(self, q, name: str) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64) if not isinstance(q, np.ndarray) \
            else q.astype(np.float64)
        if q.shape != (7,):
            raise ValueError(f'{name} must have shape (7,), got {q.shape}')
        if not np.all(np.isfinite(q)):
            raise ValueError(f'{name} must be finite, got {q}')
        return q

    def joint_positions(self) -> np.ndarray:
        """(7,) joint positions, radians (metres for prismatic joints), URDF order."""
        states = p.getJointStates(self.arm, self.joint_indices, physicsClientId=self._client)
        return np.array([s[0] for s in states])

    def joint_velocities(self) -> np.ndarray:
        """(7,) joint velocities, rad/s."""
        states = p.getJointStates(self.arm, self.joint_indices, physicsClientId=self._client)
        return np.array([s[1] for s in states])

    def joint_efforts(self) -> np.ndarray:
        """(7,) motor torques applied in the last step, N m."""
        states = p.getJointStates(self.arm, self.joint_indices, physicsClientId=self._client)
        return np.array([s[3] for s in states])

    def clamp_to_limits(self, q) -> np.ndarray:
        """Q (7,) clipped into the URDF's joint limits."""
        return np.clip(self._check_q(q, 'joint positions'), self.lower_limits, self.upper_limits)

    def set_joint_positions(self, q) -> None:
        """
        Teleport the arm to q (7,) at rest (for resets) and hold it there.

        Raises ValueError when q is outside the joint limits.
        """
        q = self._check_q(q, 'joint positions')
        if np.any(q < self.lower_limits - 1e-9) or np.any(q > self.upper_limits + 1e-9):
            raise ValueError(f'joint positions {q} outside the limits [{self.lower_limits}, '
                             f'{self.upper_limits}]')
        for index, value in zip(self.joint_indices, q):
            p.resetJointState(self.arm, index, float(value), 0.0, physicsClientId=self._client)
        self._setpoint = q.tolist()           # servo state, Python floats (see _drive_servos)
        self._setpoint_velocity = [0.0] * 7
        self.command_positions(q)
        self._drive_servos()

    def command_positions(self, q) -> np.ndarray:
        """
        Set the joint position command (7,), clamped into the joint limits.

        Like a real drive, the servo setpoint then moves toward the command with each joint's
        velocity limit and the configured acceleration limit (physics.max_joint_acceleration),
        stopping exactly on the command; the setpoint velocity is fed forward and the servo
        applies at most the joint's effort limit. Without this a step command is an impulse
        that whips the light wrist links past their velocity limits. Returns the clamped command.
        """
        q = self.clamp_to_limits(q)
        self._command = q
        return q.copy()

    def _drive_servos(self) -> None:
        """Advance the setpoints one step toward the command and hand them to pybullet."""
        # Per joint on Python floats: for 7 values that is faster than numpy, with the same
        # arithmetic.
        dt = self.dt
        accel = self.config.physics.max_joint_acceleration
        dv = accel * dt
        settle = accel * dt * dt
        physics = self.config.physics
        c = self._client
        targets, velocities = [], []
        for index, command, setpoint, previous, (vmax, lower, upper), effort, limit in zip(
                self.joint_indices, self._command.tolist(), self._setpoint,
                self._setpoint_velocity,
                self._servo_limits, self._efforts_list, self._velocity_limits_list):
            error = command - setpoint
            if math.isinf(accel):
                step = min(max(error, -vmax * dt), vmax * dt)
                target, velocity = setpoint + step, step / dt
            else:
                # fastest velocity from which the setpoint can still stop on the command: v^2 = 2 a
                # |e|
                reachable = math.sqrt(2.0 * accel * abs(error))
                wanted = (1.0 if error > 0.0 else -1.0 if error < 0.0 else 0.0) * min(vmax,
                                                                                      reachable)
                velocity = min(max(wanted, previous - dv), previous + dv)
                step = velocity * dt
                if abs(error) <= max(abs(step), settle):    # arrive: stop exactly on the command
                    target, velocity = command, 0.0
                else:
                    target = setpoint + step
                target = min(max(target, lower), upper)
            targets.append(target)
            velocities.append(velocity)
            # per joint, for pybullet's maxVelocity clamp (the array call has none): without it
            # the servo overshoots the velocity limit by a few per cent when catching up
            p.setJointMotorControl2(self.arm, index, p.POSITION_CONTROL, targetPosition=target,
                                    targetVelocity=velocity, force=effort, maxVelocity=limit,
                                    positionGain=physics.position_gain,
                                    velocityGain=physics.velocity_gain, physicsClientId=c)
        self._setpoint, self._setpoint_velocity = targets, velocities

    @property
    def last_command(self) -> np.ndarray:
        return self._command.copy()

    def link_frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """
        Return the world pose of the URDF frame of each movable joint's child link.

        World pose (position (3,), quaternion (4,)) of the URDF frame of each movable joint's
        child link.
        """
        states = p.getLinkStates(self.arm, self.joint_indices, computeForwardKinematics=True,
                                 physicsClientId=self._client)
        return [(np.array(s[4]), np.array(s[5])) for s in states]

    def arm_capsule_links(self) -> dict:
        """
        Return the world capsules of the links modelled exactly as capsules.

        {link index: (a (3,), b (3,), radius)} world capsules of the links modelled exactly as
        capsules.
        """
        c = self._client
        result = {}
        if not self._proxies:
            return result
        states = p.getLinkStates(self.arm, list(self._proxies), computeForwardKinematics=True,
                                 physicsClientId=c)
        for (link, (_, a_local, b_local, radius)), state in zip(self._proxies.items(), states):
            position, orientation = state[:2]
            rotation = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            result[link] = (rotation @ a_local + position, rotation @ b_local + position, radius)
        return result

    def sync_proxies(self) -> None:
        """Move the capsule proxies onto their links (done before every ground-truth query)."""
        c = self._client
        for link, (a, b, _) in self.arm_capsule_links().items():
            middle, quaternion = segment_poses(a[None], b[None])
            p.resetBasePositionAndOrientation(self._proxies[link][0], middle[0].tolist(),
                                              quaternion[0].tolist(), physicsClientId=c)

    def proxy_body(self, link: int) -> int | None:
        """Body id of the exact-capsule proxy of a link, or None when the link has none."""
        entry = self._proxies.get(link)
        return None if entry is None else entry[0]

    def person_bodies(self, index: int) -> list[int]:
        """Body ids of person `index`'s capsules, PART_NAMES order, placed at the current time."""
        self.place_people()
        return list(self._person_bodies[index])

    # -- static scenery -----------------------------------------------------------------------
    def add_static_box(self, center, half_extents, rpy=(0.0, 0.0, 0.0), color=BOX_COLOR) -> int:
        """Add a static box (collides with the arm, labelled static). Returns its body id."""
        center = finite_array(center, 'box center', (3,), copy=True)
        half = finite_array(half_extents, 'box half_extents', (3,), copy=True)
        if np.any(half <= 0):
            raise ValueError(f'box half_extents must be > 0, got {half}')
        body = _create_box(self._client, center, half,
                           finite_array(rpy, 'box rpy', (3,), copy=True), color)
        self.static_bodies.append(body)
        self._extra_boxes.append((center, half, np.asarray(rpy, dtype=np.float64), color))
        self._static_version += 1
        self._label_table = None
        return body

    # -- cameras ------------------------------------------------------------------------------
    def _labels(self) -> tuple[np.ndarray, np.ndarray]:
        if self._label_table is None:
            c = self._client
            count = p.getNumBodies(physicsClientId=c)
            size = max(p.getBodyUniqueId(i, physicsClientId=c) for i in range(count)) + 2
            labels = np.full(size, LABEL_STATIC, dtype=np.uint8)  # unknown bodies count as scenery
            labels[0] = LABEL_NONE
            instances = np.zeros(size, dtype=np.int16)
            labels[self.arm + 1] = LABEL_ROBOT
            for body, _, _, _ in self._proxies.values():
                labels[body + 1] = LABEL_ROBOT
            for index, bodies in enumerate(self._person_bodies):
                for body in bodies:
                    labels[body + 1] = LABEL_PERSON
                    instances[body + 1] = index + 1
            self._label_table = (labels, instances)
        return self._label_table

    def _static_layer(self, camera: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
        """
        Depth and body ids of the static scenery alone, rendered once per camera pose.

        Rendered in a private client holding only the scenery, built in the same order, so
        its body ids are mapped back onto this world's static bodies.
        """
        key = (id(camera), camera.pose_version, self._static_version)
        layer = self._static_layers.get(key)
        if layer is None:
            client = p.connect(p.DIRECT)
            try:
                bodies = build_static_scene(client, self.config.world)
                for center, half, rpy, color in self._extra_boxes:
                    bodies.append(_create_box(client, center, half, rpy, color))
                depth, ids = camera.render_raw(client)
            finally:
                p.disconnect(client)
            mapping = np.full(max(bodies) + 2, -1, dtype=np.int32)
            for private, public in zip(bodies, self.static_bodies):
                mapping[private + 1] = public
            layer = (depth, mapping[ids + 1])
            self._static_layers = {
                k: v for k, v in self._static_layers.items() if k[0] != id(camera)}
            self._static_layers[key] = layer
        return layer

    def _labelled_static_layer(self, camera: DepthCamera) -> tuple:
        """Return the static layer (depth, ids, float32 depth, labels, instances), cached."""
        depth, ids = self._static_layer(camera)
        luts = self._labels()
        cached = self._labelled_layers.get(id(camera))
        if cached is None or cached[0] is not depth or cached[1] is not luts:
            labels_lut, instances_lut = luts
            cached = (depth, luts, (depth, ids, depth.astype(np.float32), labels_lut[ids + 1],
                                    instances_lut[ids + 1]))
            self._labelled_layers[id(camera)] = cached
        return cached[2]

    def _dynamic_boxes(self, margin: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """
        World AABBs (N, 3) min / max of everything that moves: arm links and people.

        pybullet's AABBs bound the collision shapes; `margin` (m) covers visual shapes that
        stick out of them (the package's arm and the people have identical ones).
        """
        c = self._client
        self.place_people()
        boxes = [p.getAABB(self.arm, link, physicsClientId=c)
                 for link in range(-1, p.getNumJoints(self.arm, physicsClientId=c))]
        boxes += [p.getAABB(body, -1, physicsClientId=c) for bodies in self._person_bodies
                  for body in bodies]
        lo = np.array([b[0] for b in boxes], dtype=np.float64) - margin
        hi = np.array([b[1] for b in boxes], dtype=np.float64) + margin
        return lo, hi

    def render_exact(self, camera: DepthCamera | int = 0) -> tuple[np.ndarray, np.ndarray]:
        """
        Exact depth (H, W) float64 (inf = nothing) and body ids (H, W) int32 of the scene now.

        renderer 'tiny': with the camera's static_cache on, the scenery (floor, pedestal, static
        boxes) comes from a layer rendered once per camera pose and TinyRenderer draws only the
        arm and the people, inside the image window their bounding boxes project to (culling);
        the nearer surface wins at every pixel, exactly as in one z-buffered render of everything.
        With static_cache off, one TinyRenderer pass draws the whole scene.
        renderer 'analytic': the moving bodies are ray-cast exactly (mvee_avoidance.sim.raycast).
        """
        camera = self.cameras[camera] if isinstance(camera, (int, np.integer)) else camera
        return self._render_layers(camera)[:2]

    def _render_layers(self, camera: DepthCamera):
        """(depth, body ids, labels, person instances, float32 depth or None) now: render_exact."""
        c = self._client
        if camera.renderer == 'analytic' and camera.static_cache and self._arm_visuals is not None:
            # the primitives straight over a copy of the static layer: no full-image moving layer
            labels_lut, instances_lut = self._labels()
            return raycast.render_over_layer(camera, self._moving_primitives(camera),
                                             self._labelled_static_layer(camera), labels_lut,
                                             instances_lut)
        if camera.renderer != 'analytic':
            self.place_people()
        if camera.renderer == 'analytic':
            depth, ids = self._render_analytic(camera)
        elif not camera.static_cache:
            depth, ids = camera.render_raw(c)
        else:
            window = camera.pixel_window(*self._dynamic_boxes())
            depth, ids = self._tiny_pass(camera, self.static_bodies, window)
        if camera.static_cache:
            return (*self._compose(camera, depth, ids), None)
        labels_lut, instances_lut = self._labels()
        return depth, ids, labels_lut[ids + 1], instances_lut[ids + 1], None

    def _compose(self, camera: DepthCamera, depth: np.ndarray, ids: np.ndarray):
        """Nearer of the static layer and (depth, ids) per pixel, with labels and instances."""
        static_depth, static_ids = self._static_layer(camera)
        labels_lut, instances_lut = self._labels()
        out = (np.empty_like(depth), np.empty_like(ids), np.empty(ids.shape, dtype=np.uint8),
               np.empty(ids.shape, dtype=np.int16))
        _compose(static_depth, static_ids, depth, ids, labels_lut, instances_lut, *out)
        return out

    def _tiny_pass(self, camera: DepthCamera, hidden, window) -> tuple[np.ndarray, np.ndarray]:
        """Render with TinyRenderer in `window` ('full', None or (u0, v0, w, h)), bodies hidden."""
        intrinsics = camera.intrinsics
        if window is None:
            return (np.full((intrinsics.height, intrinsics.width), np.inf),
                    np.full((intrinsics.height, intrinsics.width), -1, dtype=np.int32))
        c = self._client
        colors = [[shape[7] for shape in p.getVisualShapeData(b, physicsClientId=c)]
                  for b in hidden]
        for body in hidden:
            p.changeVisualShape(body, -1, rgbaColor=[0.0, 0.0, 0.0, 0.0], physicsClientId=c)
        try:
            return camera.render_raw(c, None if window == 'full' else window)
        finally:
            for body, color in zip(hidden, colors):
                p.changeVisualShape(body, -1, rgbaColor=list(color[0]), physicsClientId=c)

    def _moving_primitives(self, camera: DepthCamera) -> np.ndarray:
        """
        Primitive rows (N, raycast.ROW) the analytic renderer draws.

        the people, the arm when its visuals are primitives, and the static boxes when the camera
        has no static layer.
        """
        c = self._client
        rows = []
        for capsules, bodies in zip(self.people_capsules(), self._person_bodies):
            rows.append(
                raycast.capsule_primitives(capsules.a, capsules.b, capsules.radius, bodies))
        if self._arm_visuals is not None:
            rows.append(raycast.arm_primitives(c, self.arm, self._arm_visuals))
        if not camera.static_cache:
            for body in self.static_bodies:
                position, orientation = p.getBasePositionAndOrientation(body, physicsClientId=c)
                dims = p.getVisualShapeData(body, physicsClientId=c)[0][3]
                rows.append(raycast.box_primitive(position, raycast._rotation(orientation),
                                                  0.5 * np.asarray(dims), body)[None])
        return np.vstack(rows) if rows else np.zeros((0, raycast.ROW))

    def _render_analytic(self, camera: DepthCamera) -> tuple[np.ndarray, np.ndarray]:
        c = self._client
        depth, ids = raycast.render_primitives(camera, self._moving_primitives(camera))
        if self._arm_visuals is None:  # mesh visuals: TinyRenderer draws the arm alone, culled
            arm_boxes = [p.getAABB(self.arm, link, physicsClientId=c)
                         for link in range(-1, p.getNumJoints(self.arm, physicsClientId=c))]
            window = camera.pixel_window(np.array([b[0] for b in arm_boxes]) - 0.05,
                                         np.array([b[1] for b in arm_boxes]) + 0.05)
            hidden = list(self.static_bodies) + [b for bodies in self._person_bodies
                                                 for b in bodies]
            arm_depth, arm_ids = self._tiny_pass(camera, hidden, window)
            nearer = arm_depth < depth
            depth, ids = np.where(nearer, arm_depth, depth), np.where(nearer, arm_ids, ids)
        return depth, ids

    def render(self, camera: DepthCamera | int = 0) -> DepthFrame:
        """Render one depth frame of `camera` (index or object) at the current sim time."""
        index = camera if isinstance(camera, (int, np.integer)) else self.cameras.index(camera)
        camera = self.cameras[index]
        depth, ids, labels, instances, depth32 = self._render_layers(camera)
        rng = np.random.default_rng([self.seed, int(index), self._step_count])
        depth_mm, depth_m = apply_sensor_model(depth, camera.noise, rng, camera.intrinsics.fx,
                                               camera.min_range, camera.max_range)
        return DepthFrame(stamp=self.sim_time, camera=camera.name, depth_mm=depth_mm,
                          depth_m=depth_m,
                          true_depth=depth.astype(np.float32) if depth32 is None else depth32,
                          labels=labels, body_ids=ids, instances=instances)

    # -- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        client, self._client = getattr(self, '_client', -1), -1
        if client >= 0:
            try:
                p.disconnect(client)
            except p.error:
                pass

    def __enter__(self) -> 'SimWorld':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _create_box(client: int, center, half, rpy, color) -> int:
    collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(map(float, half)),
                                       physicsClientId=client)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=list(map(float, half)),
                                 rgbaColor=list(color), physicsClientId=client)
    return p.createMultiBody(0.0, collision, visual, basePosition=list(map(float, center)),
                             baseOrientation=_rpy_quaternion(rpy), physicsClientId=client)


def build_static_scene(client: int, world) -> list[int]:
    """
    Create the floor (first), the pedestal (second) and the configured static boxes.

    The floor is a box whose top face is z = floor_z; the pedestal spans floor_z .. pedestal_top_z
    under the arm's base. Returns the body ids in that order.
    """
    floor_thickness = 0.1
    extent = world.floor_half_extent
    bodies = [_create_box(client, (0.0, 0.0, world.floor_z - floor_thickness / 2),
                          (extent, extent, floor_thickness / 2), (0.0, 0.0, 0.0), FLOOR_COLOR)]
    height = world.pedestal_top_z - world.floor_z
    hx, hy = world.pedestal_half_extents
    bodies.append(_create_box(client, (0.0, 0.0, world.floor_z + height / 2), (hx, hy, height / 2),
                              (0.0, 0.0, 0.0), PEDESTAL_COLOR))
    for box in world.static_boxes:
        bodies.append(_create_box(client, box.center, box.half_extents, box.rpy, BOX_COLOR))
    return bodies


def _link_capsule(shapes) -> tuple[np.ndarray, np.ndarray, float] | None:
    """
    Return the link's single capsule in its inertial frame, or None.

    (a, b, radius) in the link's inertial frame if the collision shapes form exactly one
    capsule.

    Recognised: a single capsule; a single sphere (zero-length capsule); a cylinder with a sphere
    of the same radius centred on each end face. Anything else (meshes, boxes) returns None.
    """
    def frame(shape):
        rotation = np.array(p.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
        return np.array(shape[5], dtype=np.float64), rotation

    kinds = sorted(s[2] for s in shapes)
    if kinds == [p.GEOM_CAPSULE]:
        position, rotation = frame(shapes[0])
        length, radius = shapes[0][3][0], shapes[0][3][1]
        axis = rotation[:, 2] * (length / 2)
        return position - axis, position + axis, float(radius)
    if kinds == [p.GEOM_SPHERE]:
        position, _ = frame(shapes[0])
        return position, position.copy(), float(shapes[0][3][0])
    if kinds == [p.GEOM_SPHERE, p.GEOM_SPHERE, p.GEOM_CYLINDER]:
        cylinder = next(s for s in shapes if s[2] == p.GEOM_CYLINDER)
        spheres = [s for s in shapes if s[2] == p.GEOM_SPHERE]
        length, radius = cylinder[3][0], cylinder[3][1]
        position, rotation = frame(cylinder)
        ends = [position - rotation[:, 2] * (length / 2), position + rotation[:, 2] * (length / 2)]
        centres = [frame(s)[0] for s in spheres]
        radii = [s[3][0] for s in spheres]
        if any(abs(r - radius) > 1e-6 for r in radii):
            return None
        if np.linalg.norm(centres[0] - ends[0]) > np.linalg.norm(centres[0] - ends[1]):
            centres.reverse()
        if all(np.linalg.norm(cen - end) < 1e-6 for cen, end in zip(centres, ends)):
            return ends[0], ends[1], float(radius)
    return None
