"""
The MVEE reaction motion (METHOD.md section 7): one pure, deterministic control step.

Per step, for the arm at ``q`` and obstacle primitives predicted to the control time:

1. Virtual end-effectors: on every robot segment i, x_i = the point of its axis closest to its
   nearest primitive, o_i the obstacle point, n_i = unit(x_i - o_i) (from obstacle to robot),
   d_i the clearance (axis distance minus both radii). **choice** (measured before assumed,
   :func:`measured_directions`): where the nearest primitive is an assumed capsule (an
   occlusion-shadow rung, or what the arm may hide of a person) or a bounding box, n_i is the
   normal of the nearest *seen* capsule instead; d_i stays the assumed or enclosing one.
2. Moving obstacles (**choice**, after Flacco et al. 2012's velocity-dependent repulsion): each
   primitive is first moved to the control time by its velocity times the age of the obstacle
   data (at most ``prediction_max_age``). Then the repulsion sees an *effective* distance
   shortened by what the obstacle would cover towards the link within a time horizon T_h:

       v_i = v_obstacle . n_i                      (> 0 approaching, < 0 receding)
       d_eff,i = d_i - T_h clip(v_i, -v_recede,max, v_approach,max)

   So an approaching obstacle pushes harder and from further away, a receding one softer, and
   the push stays bounded (f <= F_max, the effect capped by the two speed limits; a smaller cap
   for receding keeps a close, slowly receding person repulsive). The robot's own velocity is
   not counted here: the reaction damping below already acts on it.
3. Repulsive magnitude f(d) = F_max / (1 + exp((2 d / rho - 1) alpha)) for d < rho, else 0,
   evaluated at d_eff,i.
4. F_i = f n_i + k_t f t_i with t_i = v_i / max(|v_i|, sigma |g|), g = x_g - x_e,
   v_i = (I - n_i n_i^T) g + beta |g| b_i and b_i a fixed perpendicular of n_i (n_i x z, or
   n_i x x when n_i is vertical). **choice**: with beta = sigma = 0 this is METHOD.md's
   t_i = unit((I - n_i n_i^T) g) with the fixed perpendicular only where the projection is
   exactly zero. A small beta (``tangential_bias``) makes the symmetry breaking continuous, and
   sigma (``tangential_smoothing``) lets t_i shrink instead of flipping from one step to the
   next where g is (nearly) parallel to n_i (a plain unit vector there makes the arm chatter at
   the equilibrium between attraction and repulsion). The tangential part fades linearly to
   zero within ``goal_tolerance`` of the goal, where there is nowhere left to slide to.
5. VEE Jacobians J_i (3, 7): column k = z_k x (x_i - p_k) up to the segment's link, zero beyond.
6. Weights per direction l (**choice**, a mobility gate on METHOD.md's W_i^l = |F_i^l| / sum_j
   |F_j^l|): W_i^l = |F_i^l| m_i^l / sum_j |F_j^l| m_j^l (0 where the sum is 0) with
   m_i^l = min(1, |J_i[l, :]| / m_ref). A control point on or next to a joint axis (the column
   standing on its pedestal has J = 0 on its whole axis) cannot be moved along l; with the
   force-only weights a person beside the pedestal put almost all the weight there, J_F
   collapsed and the arm froze while a hand came in. m_ref = ``weight_mobility_reference``;
   0 gives the force-only weights exactly.
   Force Jacobian J_F = sum_i diag(W_i) J_i; resultant F_R = sum_i F_i;
   F_react = F_R - D J_F qdot while F_R != 0, else 0.
7. Task force F_a = sat(k_a (x_g - x_e), F_a,max) - k_v J_e qdot.
8. tau = s (J_e^T F_a + tau_posture) + J_F^T F_react, with the optional null-space posture
   term tau_posture = k_p (I - J_e^+ J_e)(q_rest - q) and the speed scale s of the speed and
   separation monitoring (core/control/safety.py).
9. q_next = q + eta tau with the whole step scaled down (keeping its direction) until every
   |dq_j| <= qdot_max,j * velocity_limit_scale * dt, then clamped inside the joint limits
   shrunk by ``joint_limit_margin`` (from outside that band it returns at most one velocity-
   limited step per cycle); q_next = q during a protective stop in 'hold' mode.
   **Guarded evasion** (**choice**): during a protective stop in 'evade' mode the arm takes,
   of a few candidate steps (the push above; the escape step, which moves every movable segment
   in the band away from its nearest obstacle by the same amount to first order; and for each
   such segment its fastest retreat, every joint at its speed limit) the one whose smallest
   gain in clearance over the *threatened* segments is largest, among those that bring no
   threatened segment nearer to an obstacle and no other segment nearer than the release
   distance ``ssm_stop_distance + ssm_hysteresis``; when none qualifies all are halved, up to
   three times, and only then does the arm hold. Threatened: the movable segments inside the
   release distance, the ones the stop is about (with none movable there, every movable
   segment in ``ssm_slow_distance``, and then no segment may come nearer within it). The push
   alone retreated at a fraction of the joints' speed while a person walked in faster; and deep
   inside perceived obstacles (a crowd, the occlusion shadow of a person in front of the camera)
   the normals disagree and the push can take one link into a person while freeing another:
   the guard keeps the evasion from trading one threat for another. A segment 6-11 cm from an
   obstacle is no threat yet: guarding it as one (every segment in the band, before) held the
   retreat of link 2 from a hand to 0-0.2 m/s where its joints allowed 0.35 (campaign seed
   174). A segment whose nearest primitive is assumed or a box, with a seen capsule inside the
   band, is guarded against the seen capsules, where its direction comes from
   (:func:`guarded_columns`).
10. Goal reached when |x_e - x_g| <= goal_tolerance and every |qdot_j| <= still_velocity.

Note that J_F^T F_react equals sum_i J_i^T F_i only while the forces on different segments have
the same sign in each direction; two segments pushed in opposite directions (an obstacle on
either side) partly cancel in F_R, as in the paper's formulation.

The posture term also takes the arm out of the stretched zero pose: there the tool can only move
along x, so J_e^T F_a is exactly zero for the paper's goal (0, -0.65, 0.45) m.

API: :func:`mvee_step` (validated, pure), or a :class:`MveeController` built once with
:meth:`MveeController.step` (validated) and :meth:`MveeController.step_unchecked` (the node's
fast path: float64 arrays of the right shapes assumed). The numba kernels are in
core/control/_mvee_kernels.py.
"""
from __future__ import annotations

import math
import numbers
from typing import NamedTuple

import numpy as np

from mvee_avoidance.core.control import _mvee_kernels as kernels
from mvee_avoidance.core.geometry import _distance_kernels
from mvee_avoidance.core.control.cache import cached_controller
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry.distance import PrimitiveSet, cap_boxes
from mvee_avoidance.core.control.safety import RUNNING, ControllerState
from mvee_avoidance.core.validation import finite_array

#: An evasion step may bring a guarded segment this much nearer (m), for rounding only.
_GUARD_SLACK = 1e-4
#: How often an evasion step that would bring a segment nearer is halved before the arm holds.
_GUARD_HALVINGS = 3
#: A later evasion candidate replaces an earlier one only when it gains this much more (m), so
#: that rounding never decides between equals.
_GAIN_RESOLUTION = 1e-9
#: A joint that moves a segment's clearance less than this (m/rad) stays still in its fastest
#: retreat: it would not help, and rounding would pick its direction.
_IDLE_RATE = 1e-6

__all__ = ['MveeController', 'StepDiagnostics', 'guarded_columns', 'measured_directions',
           'mvee_step', 'repulsion_magnitude']


class StepDiagnostics(NamedTuple):
    """
    What one control step computed (S robot segments, P primitives, 7 joints).

    Forces are virtual newtons, torques N m, distances metres, world frame. A segment with no
    obstacle has clearance +inf, primitive -1, control and obstacle point at its midpoint and a
    zero normal. For the APF baseline the per-segment forces, weights and Jacobians are zero
    and ``resultant_force`` = ``reaction_force`` = the repulsion at the tool.
    """

    joint_step: np.ndarray          # (7,) q_next - q, rad
    nearest_primitive: np.ndarray   # (S,) int, index into the PrimitiveSet, -1 none
    clearance: np.ndarray           # (S,) d_i, m (predicted obstacles)
    effective_distance: np.ndarray  # (S,) d_eff,i after the approach-speed correction, m
    approach_speed: np.ndarray      # (S,) v_obstacle . n_i, m/s (> 0 approaching)
    control_point: np.ndarray       # (S, 3) x_i on the segment axis
    obstacle_point: np.ndarray      # (S, 3) o_i on the primitive
    normal: np.ndarray              # (S, 3) n_i, from obstacle to robot
    repulsion: np.ndarray           # (S,) f(d_eff,i), N
    radial_force: np.ndarray        # (S, 3) f n_i
    tangential_force: np.ndarray    # (S, 3) k_t f t_i
    force: np.ndarray               # (S, 3) F_i
    weight: np.ndarray              # (S, 3) W_i per x, y, z
    vee_jacobian: np.ndarray        # (S, 3, 7) J_i
    force_jacobian: np.ndarray      # (3, 7) J_F
    resultant_force: np.ndarray     # (3,) F_R
    reaction_force: np.ndarray      # (3,) F_react
    task_force: np.ndarray          # (3,) F_a
    task_torque: np.ndarray         # (7,) J_e^T F_a
    posture_torque: np.ndarray      # (7,) null-space posture term
    avoidance_torque: np.ndarray    # (7,) J_F^T F_react
    torque: np.ndarray              # (7,) tau
    min_clearance: float            # min_i d_i, m (+inf: no obstacles)
    speed_scale: float              # s in [0, 1]
    protective_stop: bool           # the arm holds position
    goal_distance: float            # |x_e - x_g|, m
    goal_reached: bool              # goal_distance <= tolerance and the arm still
    tool_point: np.ndarray          # (3,) x_e
    pair_clearance: np.ndarray      # (S, P) every segment against every primitive, m
    stop_elapsed: float = 0.0       # how long the protective stop has lasted after this step, s


def repulsion_magnitude(d, rho: float, f_max: float, alpha: float) -> np.ndarray:
    """
    Return the repulsive magnitude f(d) of the distances ``d``.

    The repulsive magnitude f(d) = F_max / (1 + exp((2 d / rho - 1) alpha)), 0 for d >= rho.

    Parameters
    ----------
    d : array_like
        Distances, metres.
    rho, f_max, alpha : float
        Safety index (m, > 0), maximum force (N, >= 0), steepness (> 0).

    Returns
    -------
    numpy.ndarray
        f(d), same shape as ``d``, newtons.

    """
    d = np.asarray(d, dtype=np.float64)
    if np.isnan(d).any():
        raise ValueError('d must not be NaN')
    for name, value, positive in (('rho', rho, True), ('f_max', f_max, False),
                                  ('alpha', alpha, True)):
        if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
            raise ValueError(f'{name} must be finite and {"> 0" if positive else ">= 0"}, got '
                             f'{value}')
    flat = np.array([kernels.repulsion_magnitude(float(v), rho, f_max, alpha) for v in d.ravel()])
    return flat.reshape(d.shape)


class MveeController:
    """
    The MVEE control law for one arm and one parameter set; see the module docstring.

    Parameters
    ----------
    model : ArmModel
        The arm (core/geometry/kinematics.py).
    params : ControllerParameters
    repulsion : bool
        False switches every repulsion off (method ``attraction_only``): the same task motion
        with no avoidance, for showing what the avoidance prevents.

    Raises
    ------
    ValueError
        Not an ArmModel / ControllerParameters, a posture outside the joint limits, or a joint
        limit margin that leaves no room between the limits.

    """

    _kernel = staticmethod(kernels.mvee_kernel)
    _tool_row = False

    def __init__(self, model, params: ControllerParameters, repulsion: bool = True):
        if not isinstance(params, ControllerParameters):
            raise ValueError(f'params must be ControllerParameters, got {type(params).__name__}')
        for attribute in ('forward', 'skeleton', 'joint_limits', 'segment_link_indices',
                          'segment_radii'):
            if not hasattr(model, attribute):
                raise ValueError(f'model must be an ArmModel (missing {attribute!r}), got '
                                 f'{type(model).__name__}')
        self.model = model
        self.params = params
        limits = model.joint_limits
        self.n_joints = len(limits.lower)
        lower = np.asarray(limits.lower, dtype=np.float64)
        upper = np.asarray(limits.upper, dtype=np.float64)
        margin = params.joint_limit_margin
        self._q_lo = np.ascontiguousarray(lower + margin)
        self._q_hi = np.ascontiguousarray(upper - margin)
        tight = np.flatnonzero(self._q_lo > self._q_hi)
        if tight.size:
            raise ValueError(f'joint_limit_margin {margin} rad leaves no range for joint(s) '
                             f'{tight.tolist()}')
        self._posture = np.array(params.posture, dtype=np.float64)
        if self._posture.shape != (self.n_joints,):
            raise ValueError(f'posture must have {self.n_joints} elements, got '
                             f'{self._posture.shape[0]}')
        outside = np.flatnonzero((self._posture < lower) | (self._posture > upper))
        if outside.size:
            raise ValueError(f'posture is outside the joint limits at joint(s) {outside.tolist()}')
        self._dq_max = np.ascontiguousarray(
            np.asarray(limits.velocity,
                       dtype=np.float64) * params.velocity_limit_scale * params.control_period)
        self._seg_link = np.ascontiguousarray(model.segment_link_indices, dtype=np.int64)
        radius = np.asarray(model.segment_radii, dtype=np.float64)
        self.n_segments = radius.shape[0]
        # The APF baseline appends the tool as a sphere of the last segment's radius.
        self._radius = np.ascontiguousarray(np.append(radius, radius[-1]) if self._tool_row
                                            else radius)
        self._prm = kernels.parameter_vector(params, repulsion_enabled=repulsion)
        self._max_age = params.prediction_max_age
        self._zero_velocity = {}
        self._zero_approach = np.zeros(self.n_segments)

    # ------------------------------------------------------------------ API
    def step(self, q, qdot, goal, obstacles, obstacle_velocity=None, obstacle_age=0.0,
             state: ControllerState | None = None, segment_approach=None):
        """
        One validated control step.

        Parameters
        ----------
        q, qdot : array_like, shape (7,)
            Joint positions (rad) and velocities (rad/s), as measured.
        goal : array_like, shape (3,)
            Goal of the tool point, metres.
        obstacles : PrimitiveSet
            The obstacle primitives, as perceived ``obstacle_age`` seconds ago.
        obstacle_velocity : array_like, shape (P, 3), optional
            Velocity of each primitive (capsules first, then boxes), m/s; None = static.
        obstacle_age : float
            Age of the obstacle data at the control time, seconds (>= 0).
        state : ControllerState, optional
            Returned by the previous step (default: no protective stop).
        segment_approach : array_like, shape (S,), optional
            How fast each robot segment's clearance shrinks through the obstacles' own motion,
            m/s (measured from successive obstacle frames, see core/control/supervisor.py); the
            approach
            speed of segment i is the larger of this and its nearest primitive's velocity along
            n_i. None: zeros.

        Returns
        -------
        q_next : numpy.ndarray, shape (7,)
            The joint position command, rad.
        diagnostics : StepDiagnostics
        state_next : ControllerState

        """
        q = finite_array(q, 'q', (self.n_joints,), copy=True)
        qdot = finite_array(qdot, 'qdot', (self.n_joints,), copy=True)
        goal = finite_array(goal, 'goal', (3,), copy=True)
        if not isinstance(obstacles, PrimitiveSet):
            raise ValueError(f'obstacles must be a PrimitiveSet, got {type(obstacles).__name__}')
        n_primitives = len(obstacles)
        if obstacle_velocity is not None:
            try:
                obstacle_velocity = np.array(obstacle_velocity, dtype=np.float64, order='C',
                                             copy=True)
            except (TypeError, ValueError):
                raise ValueError('obstacle_velocity must be a numeric array of shape '
                                 f'({n_primitives}, 3)') from None
            if obstacle_velocity.shape != (n_primitives, 3):
                raise ValueError(f'obstacle_velocity must have shape ({n_primitives}, 3) (one row '
                                 'per primitive), '
                                 f'got {obstacle_velocity.shape}')
            if not np.isfinite(obstacle_velocity).all():
                raise ValueError('obstacle_velocity must be finite, got NaN or infinity')
        if not isinstance(obstacle_age, numbers.Real) or isinstance(obstacle_age, bool) \
                or not math.isfinite(obstacle_age) or obstacle_age < 0.0:
            raise ValueError('obstacle_age must be a finite number of seconds >= 0, got '
                             f'{obstacle_age!r}')
        if state is None:
            state = RUNNING
        elif not isinstance(state, ControllerState):
            raise ValueError(f'state must be a ControllerState, got {type(state).__name__}')
        if segment_approach is not None:
            segment_approach = finite_array(segment_approach, 'segment_approach',
                                            (self.n_segments,), copy=True)
        return self.step_unchecked(q, qdot, goal, obstacles, obstacle_velocity,
                                   float(obstacle_age), state, segment_approach)

    def step_unchecked(self, q, qdot, goal, obstacles, obstacle_velocity, obstacle_age, state,
                       segment_approach=None):
        """
        :meth:`step` without input checks, for a node's control loop.

        q, qdot (7,) and goal (3,) must be writable C-contiguous float64 arrays (another array
        type makes numba compile a second specialisation on first use), obstacle_velocity a
        (P, 3) array of the same kind or None, obstacle_age a float >= 0, state a
        ControllerState, segment_approach None or an (S,) float64 array. Nothing is validated;
        results are as :meth:`step`.
        """
        fk = self.model.forward(q)
        skeleton = self.model.skeleton(fk)
        # Writable C copies (a few hundred ns each) keep the kernels' argument types fixed,
        # whatever views the kinematics hands out.
        joint_pos = np.array(fk.joint_positions)
        joint_axes = np.array(fk.joint_axes)
        tool = np.array(fk.tool_point)
        seg_start = np.array(skeleton.start)
        seg_end = np.array(skeleton.end)
        if self._tool_row:
            rows_start = np.concatenate((seg_start, tool[None]))
            rows_end = np.concatenate((seg_end, tool[None]))
        else:
            rows_start, rows_end = seg_start, seg_end
        n_rows = rows_start.shape[0]
        n_primitives = len(obstacles)
        if obstacle_velocity is None:
            velocity = self._zero_velocity.get(n_primitives)
            if velocity is None:
                velocity = self._zero_velocity.setdefault(n_primitives,
                                                          np.zeros((n_primitives, 3)))
        else:
            velocity = obstacle_velocity
        # Always through the prediction (a copy when the age is 0), made read-only like a
        # PrimitiveSet's arrays: the geometry kernel then sees the array types it is compiled
        # (and cached) for by geometry.warm_up, not a second specialisation.
        age = min(obstacle_age, self._max_age) if obstacle_velocity is not None else 0.0
        capsule_a, capsule_b, box_center = kernels.predict_primitives(
            obstacles.capsule_a, obstacles.capsule_b, obstacles.box_center, velocity, age)
        capsule_a.flags.writeable = capsule_b.flags.writeable = box_center.flags.writeable = False
        clearance = np.empty((n_rows, n_primitives))
        robot_point = np.empty((n_rows, n_primitives, 3))
        obstacle_point = np.empty((n_rows, n_primitives, 3))
        normal = np.empty((n_rows, n_primitives, 3))
        if n_primitives:
            status = _distance_kernels.segments_vs_primitives_kernel(
                rows_start, rows_end, self._radius,
                capsule_a, capsule_b, obstacles.capsule_radius, box_center, obstacles.box_rotation,
                obstacles.box_half_extents, clearance, robot_point, obstacle_point, normal)
            if status:
                raise ValueError(f'robot segments are not finite (geometry status {status})')
            cap_boxes(obstacles, clearance, robot_point, obstacle_point, normal)
            if obstacles.n_boxes or obstacles.capsule_assumed.any():
                measured_directions(clearance[:self.n_segments], normal[:self.n_segments],
                                    obstacles.capsule_assumed)
        if segment_approach is None:
            segment_approach = self._zero_approach
        out = kernels.KernelOutput._make(self._kernel(
            joint_pos, joint_axes, tool, seg_start, seg_end, self._seg_link, clearance,
            robot_point,
            obstacle_point, normal, velocity, segment_approach, age, q, qdot, goal, self._q_lo,
            self._q_hi,
            self._dq_max, self._posture, self._prm, state.protective_stop, state.stop_elapsed))
        stop, elapsed = out.protective_stop, out.stop_elapsed
        q_next = out.q_next
        if stop and n_primitives and self.params.ssm_stop_mode == 'evade':
            q_next = self._guarded(q, q_next, out.clearance[:self.n_segments],
                                   clearance[:self.n_segments],
                                   capsule_a, capsule_b, box_center, obstacles,
                                   out.normal[:self.n_segments],
                                   out.vee_jacobian[:self.n_segments])
        # the diagnostics' fields nearest_primitive .. goal_reached are the kernel's, in order
        diagnostics = StepDiagnostics(q_next - q, *out[2:28], tool_point=tool,
                                      pair_clearance=clearance[:self.n_segments],
                                      stop_elapsed=elapsed)
        return q_next, diagnostics, (ControllerState(True, elapsed) if stop else RUNNING)

    def _guarded(self, q, q_next, clearance, pair_clearance, capsule_a, capsule_b, box_center,
                 obstacles, normal, jacobian):
        """
        Return the evasion step of a protective stop (see the module docstring).

        of the candidate steps (:meth:`_evasion_candidates`), among those that bring no threatened
        segment nearer to an obstacle and no other segment nearer than the release distance, the
        one whose smallest gain in clearance over the threatened segments is largest; when none
        qualifies, the same with every candidate halved (up to three times); q when none ever
        qualifies. Threatened: the movable segments inside the release distance
        (``ssm_stop_distance + ssm_hysteresis``); with none there, the movable segments inside
        ``ssm_slow_distance``, and the guard band is ``ssm_slow_distance``.

        A segment whose nearest primitive is an assumed capsule or a box, with a seen capsule
        inside the band, is guarded against the seen capsules only (:func:`guarded_columns`).
        """
        band = self.params.ssm_slow_distance
        counted = guarded_columns(pair_clearance, obstacles.capsule_assumed, band)
        current = np.where(counted, pair_clearance, np.inf).min(axis=1) if counted is not None \
            else clearance
        steps, movable = self._evasion_candidates(q_next - q, clearance, normal, jacobian)
        # guarded and scored: the movable segments the stop is about (inside its release
        # distance); every other segment may come nearer down to that distance, no further.
        # With no movable segment there: every movable segment in the band scored, none in the
        # band nearer. Movable only: a column turning on its own axis gains nothing from any
        # step and would make every candidate score the same
        release = self.params.ssm_stop_distance + self.params.ssm_hysteresis
        threatened = (current < release) & movable
        if threatened.any():
            scored, reserve = threatened, release
        else:
            scored, reserve = (current < band) & movable, band
        limit = np.minimum(current, reserve) - _GUARD_SLACK
        for _ in range(_GUARD_HALVINGS + 1):
            best, best_gain = None, -np.inf
            for step in steps:
                candidate = np.clip(q + step, self._q_lo, self._q_hi)
                found = self._pair_clearance(candidate, capsule_a, capsule_b, box_center,
                                             obstacles)
                reached = np.where(counted, found, np.inf).min(axis=1) if counted is not None \
                    else found.min(axis=1)
                if not np.all(reached >= limit):
                    continue
                gain = float((reached - current)[scored].min()) if scored.any() else 0.0
                if gain > best_gain + _GAIN_RESOLUTION:
                    best, best_gain = candidate, gain
            if best is not None:
                return best
            steps = [0.5 * step for step in steps]
        return q.copy()

    def _evasion_candidates(self, push, clearance, normal, jacobian):
        """
        Return the evasion candidates of a protective stop and which segments can move.

        The joint steps a protective stop chooses its evasion from (**choice**), (7,) each,
        and which segments the joints can move at all ((S,) bool: at least ``ssm_min_mobility``
        m/rad of clearance per radian):

        - ``push``, the step of the control law (the weighted reaction force);
        - the escape step (:meth:`_escape_step`), which separates every threatened segment by
          the same amount to first order;
        - for each threatened segment (inside ``ssm_slow_distance``, at least
          ``ssm_min_mobility`` m/rad of clearance per radian), its fastest retreat: every joint
          at its speed limit in the direction that increases that segment's clearance.

        The push alone took a link away at a third of what the joints allow (0.3 of 0.85 m/s)
        while a person walked into it at 0.64 m/s; the fastest retreats are what lets the arm
        outrun anyone slower than its joints, the others keep the gentler step where it is as
        good.
        """
        gradient = np.einsum('si,sij->sj', normal, jacobian)
        movable = np.linalg.norm(gradient, axis=1) >= self.params.ssm_min_mobility
        threatened = gradient[(clearance < self.params.ssm_slow_distance) & movable]
        if not len(threatened):
            return [push], movable
        escape = self._escape_step(threatened)
        retreats = [np.where(np.abs(g) > _IDLE_RATE, np.sign(g), 0.0) * self._dq_max
                    for g in threatened]
        return [push] + ([escape] if escape is not None else []) + retreats, movable

    def _pair_clearance(self, q, capsule_a, capsule_b, box_center, obstacles):
        """
        Return each robot segment's clearance to each obstacle primitive at ``q``.

        (S, P) each robot segment's clearance to each (predicted) obstacle primitive at ``q``,
        metres.
        """
        skeleton = self.model.skeleton(q)
        found = np.empty((self.n_segments, len(obstacles)))
        scratch = np.empty((self.n_segments, len(obstacles), 3))
        _distance_kernels.segments_vs_primitives_kernel(
            np.array(skeleton.start), np.array(skeleton.end), self._radius[:self.n_segments],
            capsule_a, capsule_b, obstacles.capsule_radius, box_center, obstacles.box_rotation,
            obstacles.box_half_extents, found, scratch, scratch.copy(), scratch.copy())
        cap_boxes(obstacles, found, scratch, scratch.copy(), scratch.copy())
        return found

    def _escape_step(self, gradient):
        """
        Return the joint step that moves every threatened segment away equally, or None.

        (7,) the joint step that moves every threatened segment away from its nearest obstacle
        by the same amount to first order, at the joint speed limits, or None (**choice**).

        ``gradient`` (K, 7) holds the threatened segments' rows n_i^T J_i (the rate of segment
        i's clearance per joint, m/rad); the step solves G dq = 1 (damped least squares) and is
        scaled to the joint speed limits. Where the weighted push can free one link by taking
        another deeper (normals that disagree inside a crowd or an occlusion shadow), this
        separates them all.
        """
        damping = 1e-3
        step = gradient.T @ np.linalg.solve(gradient @ gradient.T
                                            + damping * np.eye(gradient.shape[0]),
                                            np.ones(gradient.shape[0]))
        scale = np.max(np.abs(step) / self._dq_max)
        return step / scale if scale > 0.0 else None

    def warm_up(self):
        """Compile (or load from numba's cache) every kernel now, e.g. when a node starts."""
        primitives = PrimitiveSet(capsule_a=np.zeros((1, 3)) + 5.0,
                                  capsule_b=np.ones((1, 3)) + 5.0, capsule_radius=np.ones(1) * 0.1)
        q = np.zeros(self.n_joints)
        goal = np.asarray(self.model.tool_point(q), dtype=np.float64)
        self.step(q, q, goal, primitives, np.zeros((1, 3)), 0.01)
        self.step(q, q, goal, PrimitiveSet.empty())


def _unmeasured(n_primitives: int, assumed) -> np.ndarray:
    """
    Return which primitives are unmeasured: the assumed capsules and every box.

    (P,) bool: True for the assumed capsules and for every box (the primitives after the Nc
    capsules): what says a person may be there, not where their surface is.
    """
    flags = np.ones(n_primitives, dtype=bool)
    flags[:assumed.size] = assumed
    return flags


def measured_directions(clearance, normal, assumed) -> None:
    """
    Measured before assumed (**choice**).

    where a segment's nearest primitive is an assumed capsule (what an obstacle may hide behind
    itself or the arm may hide of it) or a bounding box (an envelope), its normal is replaced, in
    place, by the normal of the segment's nearest seen capsule; the clearance stays the assumed or
    enclosing one.

    Inside an occlusion shadow the nearest rung says only that the arm may be close to a
    person, not on which side they are: its normal points anywhere. A box says the same of the
    space it encloses; capped by its obstacle's nearest capsule it also carries that capsule's
    normal, an assumed one too where that capsule is. The seen surface nearest to the segment
    does say where the person is. With no seen capsule at all nothing changes.

    Parameters
    ----------
    clearance : numpy.ndarray, shape (S, P)
        Every segment against every primitive (capsules first, then boxes), metres.
    normal : numpy.ndarray, shape (S, P, 3)
        Unit normals from each primitive to each segment; rows changed in place.
    assumed : numpy.ndarray of bool, shape (Nc,)
        Per capsule (the first Nc primitives); every primitive after them is a box.

    """
    n_primitives = clearance.shape[1]
    unmeasured = _unmeasured(n_primitives, assumed)
    if unmeasured.all():
        return
    nearest = np.argmin(clearance, axis=1)
    inside = unmeasured[nearest]
    if not inside.any():
        return
    seen = np.argmin(np.where(unmeasured, np.inf, clearance), axis=1)
    rows = np.flatnonzero(inside)
    normal[rows, nearest[rows]] = normal[rows, seen[rows]]


def guarded_columns(clearance, assumed, band):
    """
    Return the primitives the protective stop's guard measures each segment against.

    (S, P) bool: the primitives the protective stop's guard measures each segment against,
    or None for all of them (**choice**).

    A segment whose nearest primitive is an assumed capsule or a box while a seen capsule lies
    within ``band`` of it is guarded against the seen capsules only: its direction comes from
    them (:func:`measured_directions`), and inside a person's shadow any motion takes it
    deeper into some rung, so a guard against the rungs freezes it beside the person it sees.
    Where nothing seen is within the band the assumed geometry is the only threat there is,
    and every primitive counts: the arm does not move deeper into what may hide a person on
    the strength of a seen surface far away. Every other segment is guarded against every
    primitive.

    Parameters
    ----------
    clearance : numpy.ndarray, shape (S, P)
        Every segment against every primitive (capsules first, then boxes), metres.
    assumed : numpy.ndarray of bool, shape (Nc,)
        Per capsule; every primitive after them is a box.
    band : float
        The guard band (``ssm_slow_distance``), metres.

    """
    n_primitives = clearance.shape[1]
    unmeasured = _unmeasured(n_primitives, assumed)
    if unmeasured.all() or not n_primitives:
        return None
    seen_near = np.where(unmeasured, np.inf, clearance).min(axis=1) < band
    inside = unmeasured[np.argmin(clearance, axis=1)] & seen_near
    if not inside.any():
        return None
    counted = np.ones(clearance.shape, dtype=bool)
    counted[inside] = ~unmeasured
    return counted


def mvee_step(model, q, qdot, goal, obstacles, obstacle_velocity, params, state, obstacle_age=0.0):
    """
    One MVEE control step: pure and deterministic (see the module docstring).

    Parameters
    ----------
    model : ArmModel
        The arm.
    q, qdot : array_like, shape (7,)
        Measured joint positions (rad) and velocities (rad/s).
    goal : array_like, shape (3,)
        Tool goal, metres.
    obstacles : PrimitiveSet
        The obstacle primitives, world frame.
    obstacle_velocity : array_like (P, 3) or None
        Primitive velocities, m/s (None: static).
    params : ControllerParameters
        The control law's parameters.
    state : ControllerState or None
        From the previous step (None: no protective stop).
    obstacle_age : float
        Age of the obstacle data at the control time, seconds.

    Returns
    -------
    q_next : numpy.ndarray (7,), diagnostics : StepDiagnostics, state_next : ControllerState

    Raises
    ------
    ValueError
        Bad shapes, NaN or infinite inputs, a negative age, wrong types.

    """
    if not isinstance(params, ControllerParameters):
        raise ValueError(f'params must be ControllerParameters, got {type(params).__name__}')
    return cached_controller(MveeController, model, params).step(q, qdot, goal, obstacles,
                                                                 obstacle_velocity,
                                                                 obstacle_age, state)
