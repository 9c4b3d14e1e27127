"""
numba kernels of one control step (MVEE and the APF baseline).

see core/control/mvee.py for the law.

Every njit function a kernel calls lives in this file: numba's on-disk cache only checks the
file a function is defined in, so a callee in another module could leave a stale cache behind.
Inputs are trusted (checked by the callers in core/control/mvee.py and core/control/apf.py).
Parameters come in
as one float64 vector indexed by the constants below, built by ``parameter_vector``.
"""
import math

from typing import NamedTuple

import numpy as np
from numba import njit

# Indices into the parameter vector.
RHO, F_MAX, ALPHA, K_T, T_BIAS, DAMPING = 0, 1, 2, 3, 4, 5
K_A, FA_MAX, K_V, K_P, LAMBDA, ETA = 6, 7, 8, 9, 10, 11
GOAL_TOL, STILL, HORIZON, V_APPROACH, V_RECEDE = 12, 13, 14, 15, 16
SSM_ON, D_SLOW, D_STOP, HYSTERESIS, APF_GAIN = 17, 18, 19, 20, 21
T_SMOOTH, STOP_HOLD, MOBILITY_REF, STOP_DWELL, DT, SSM_MOBILITY = 22, 23, 24, 25, 26, 27
N_PARAMETERS = 28

# Below this norm a direction (metres, or newtons) counts as zero.
_TINY = 1e-12
# Below this Jacobian row norm (m/rad) a control point cannot move along that axis.
_NO_MOBILITY = 1e-9
# Closest approach used by the APF's 1/d law (metres): keeps it finite on contact.
APF_MIN_DISTANCE = 1e-3


def parameter_vector(params, repulsion_enabled=True):
    """Return the float64 vector the kernels read, from a ControllerParameters."""
    v = np.empty(N_PARAMETERS)
    v[RHO] = params.safety_index
    v[F_MAX] = params.repulsion_max if repulsion_enabled else 0.0
    v[ALPHA] = params.repulsion_steepness
    v[K_T] = params.tangential_gain
    v[T_BIAS] = params.tangential_bias
    v[T_SMOOTH] = params.tangential_smoothing
    v[DAMPING] = params.reaction_damping
    v[K_A] = params.attraction_gain
    v[FA_MAX] = params.attraction_max
    v[K_V] = params.task_damping
    v[K_P] = params.posture_gain
    v[LAMBDA] = params.posture_damping
    v[ETA] = params.step_gain
    v[GOAL_TOL] = params.goal_tolerance
    v[STILL] = params.still_velocity
    v[HORIZON] = params.approach_horizon
    v[V_APPROACH] = params.approach_speed_max
    v[V_RECEDE] = params.recede_speed_max
    v[SSM_ON] = 1.0 if params.ssm_enabled else 0.0
    v[D_SLOW] = params.ssm_slow_distance
    v[D_STOP] = params.ssm_stop_distance
    v[HYSTERESIS] = params.ssm_hysteresis
    v[APF_GAIN] = params.apf_repulsion_gain if repulsion_enabled else 0.0
    v[STOP_HOLD] = 1.0 if params.ssm_stop_mode == 'hold' else 0.0
    v[MOBILITY_REF] = params.weight_mobility_reference
    v[STOP_DWELL] = params.ssm_stop_dwell
    v[DT] = params.control_period
    v[SSM_MOBILITY] = params.ssm_min_mobility
    return v


# ---------------------------------------------------------------------------------------------
# small pieces, each also callable from Python (tests compare them with closed forms)
# ---------------------------------------------------------------------------------------------


class KernelOutput(NamedTuple):
    """
    Outputs of :func:`mvee_kernel` and :func:`apf_kernel`, by name.

    What :func:`mvee_kernel` and :func:`apf_kernel` return, by name (S segments, 7 joints;
    units as :class:`~mvee_avoidance.core.control.mvee.StepDiagnostics`, whose fields from
    ``nearest_primitive`` to ``goal_reached`` are these in the same order).
    """

    q_next: np.ndarray               # (7,) rad
    joint_step: np.ndarray           # (7,) rad
    nearest_primitive: np.ndarray    # (S,) int
    clearance: np.ndarray            # (S,) m
    effective_distance: np.ndarray   # (S,) m
    approach_speed: np.ndarray       # (S,) m/s
    control_point: np.ndarray        # (S, 3) m
    obstacle_point: np.ndarray       # (S, 3) m
    normal: np.ndarray               # (S, 3)
    repulsion: np.ndarray            # (S,) N
    radial_force: np.ndarray         # (S, 3) N
    tangential_force: np.ndarray     # (S, 3) N
    force: np.ndarray                # (S, 3) N
    weight: np.ndarray               # (S, 3)
    vee_jacobian: np.ndarray         # (S, 3, 7) m/rad
    force_jacobian: np.ndarray       # (3, 7)
    resultant_force: np.ndarray      # (3,) N
    reaction_force: np.ndarray       # (3,) N
    task_force: np.ndarray           # (3,) N
    task_torque: np.ndarray          # (7,) N m
    posture_torque: np.ndarray       # (7,) N m
    avoidance_torque: np.ndarray     # (7,) N m
    torque: np.ndarray               # (7,) N m
    min_clearance: float             # m
    speed_scale: float
    protective_stop: bool
    goal_distance: float             # m
    goal_reached: bool
    stop_elapsed: float              # s


@njit(cache=True)
def repulsion_magnitude(d, rho, f_max, alpha):
    """f(d) = F_max / (1 + exp((2 d / rho - 1) alpha)) for d < rho, else 0 (newtons)."""
    if not d < rho:
        return 0.0
    # d < rho bounds the exponent above by alpha, so exp cannot overflow.
    return f_max / (1.0 + math.exp((2.0 * d / rho - 1.0) * alpha))


@njit(cache=True)
def speed_separation(min_clearance, stopped, elapsed, ssm_on, d_slow, d_stop, hysteresis, dwell):
    """
    (speed scale in [0, 1], protective stop) from the minimum clearance and the last stop state.

    The stop starts when the clearance drops below d_stop and ends only once it exceeds
    d_stop + hysteresis *and* it has lasted ``dwell`` seconds (``elapsed``: how long the
    current stop has lasted before this step); in between the previous state holds. Outside a
    stop the scale ramps linearly from 0 at d_stop to 1 at d_slow.
    """
    if ssm_on == 0.0:
        return 1.0, False
    if stopped:
        stop = elapsed < dwell or not min_clearance > d_stop + hysteresis
    else:
        stop = min_clearance < d_stop
    if stop:
        return 0.0, True
    scale = (min_clearance - d_stop) / (d_slow - d_stop)
    return min(max(scale, 0.0), 1.0), False


@njit(cache=True)
def fixed_perpendicular(n):
    """
    Return a unit vector perpendicular to the unit n.

    horizontal n x z, or n x x when n is vertical.
    """
    b = np.empty(3)
    b[0], b[1], b[2] = n[1], -n[0], 0.0                       # n x (0, 0, 1)
    norm = math.sqrt(b[0] * b[0] + b[1] * b[1])
    if norm < 1e-3:
        b[0], b[1], b[2] = 0.0, n[2], -n[1]                   # n x (1, 0, 0)
        norm = math.sqrt(b[1] * b[1] + b[2] * b[2])
        if norm < _TINY:                                      # n = 0: no direction to keep off
            b[0], b[1], b[2] = 1.0, 0.0, 0.0
            return b
    for k in range(3):
        b[k] /= norm
    return b


@njit(cache=True)
def tangent_direction(n, g, bias, smoothing):
    """
    Direction t of the tangential force (|t| <= 1).

    v = (I - n n^T) g + bias |g| b with b = fixed_perpendicular(n), and t = v / max(|v|, smoothing
    |g|):
    the unit vector of METHOD.md's rule wherever the projection is not small against |g|,
    shrinking continuously to the fixed-perpendicular push bias / smoothing where it vanishes
    (a plain unit() would flip direction from one step to the next there and make the arm
    chatter). With bias = 0, t falls back to b exactly where the projection is zero.
    """
    b = fixed_perpendicular(n)
    gn = g[0] * n[0] + g[1] * n[1] + g[2] * n[2]
    g_norm = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    t = np.empty(3)
    for k in range(3):
        t[k] = g[k] - gn * n[k] + bias * g_norm * b[k]
    t_norm = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    if t_norm <= _TINY * (1.0 + g_norm):
        return b
    scale = 1.0 / max(t_norm, smoothing * g_norm)
    for k in range(3):
        t[k] *= scale
    return t


@njit(cache=True)
def point_jacobian(joint_pos, joint_axes, point, link):
    """J (3, 7): column k is z_k x (point - p_k) for joints k + 1 <= link, zero beyond."""
    jac = np.zeros((3, joint_pos.shape[0]))
    for k in range(min(link, joint_pos.shape[0])):
        dx = point[0] - joint_pos[k, 0]
        dy = point[1] - joint_pos[k, 1]
        dz = point[2] - joint_pos[k, 2]
        zx, zy, zz = joint_axes[k, 0], joint_axes[k, 1], joint_axes[k, 2]
        jac[0, k] = zy * dz - zz * dy
        jac[1, k] = zz * dx - zx * dz
        jac[2, k] = zx * dy - zy * dx
    return jac


@njit(cache=True)
def predict_primitives(capsule_a, capsule_b, box_center, velocity, age):
    """Capsule endpoints and box centers moved by velocity * age (rotations unchanged)."""
    n_capsules = capsule_a.shape[0]
    a = np.empty_like(capsule_a)
    b = np.empty_like(capsule_b)
    c = np.empty_like(box_center)
    for j in range(n_capsules):
        for k in range(3):
            shift = velocity[j, k] * age
            a[j, k] = capsule_a[j, k] + shift
            b[j, k] = capsule_b[j, k] + shift
    for j in range(box_center.shape[0]):
        for k in range(3):
            c[j, k] = box_center[j, k] + velocity[n_capsules + j, k] * age
    return a, b, c


@njit(cache=True)
def mobility_gate(vee_jacobian, reference):
    """
    (S, 3) factors in [0, 1]: min(1, |J_i[l, :]| / reference) per segment i and direction l.

    |J_i[l, :]| (m/rad) is how fast the joints can move control point i along world axis l; a
    point on or next to a joint axis (the column on its pedestal, the root of the upper arm)
    cannot be pushed away there, so its share of the priority weights goes to the segments
    that can. Row norms below 1e-9 m/rad count as 0. reference = 0 gives factors of 1
    (METHOD.md's force-only weights).
    """
    n_segments, _, n_joints = vee_jacobian.shape
    gate = np.ones((n_segments, 3))
    if reference <= 0.0:
        return gate
    for i in range(n_segments):
        for k in range(3):
            s = 0.0
            for j in range(n_joints):
                s += vee_jacobian[i, k, j] * vee_jacobian[i, k, j]
            norm = math.sqrt(s)
            # rounding leaves ~1e-16 m/rad on a joint axis: that is no mobility at all
            gate[i, k] = 0.0 if norm < _NO_MOBILITY else min(1.0, norm / reference)
    return gate


@njit(cache=True)
def _moving_clearance(distance, vee_jacobian, min_mobility):
    """
    Smallest clearance over the segments whose control point the joints can move.

    A control point whose Jacobian (Frobenius) norm is below ``min_mobility`` (m/rad) cannot
    approach anything (the column turning on its own axis, the shoulder sphere): speed and
    separation monitoring, which limits how fast the arm comes at a person, ignores it, so that
    someone standing at the pedestal does not stop the arm's task. 0 counts every segment.
    """
    best = np.inf
    for i in range(distance.shape[0]):
        if min_mobility > 0.0:
            s = 0.0
            for k in range(vee_jacobian.shape[1]):
                for j in range(vee_jacobian.shape[2]):
                    s += vee_jacobian[i, k, j] * vee_jacobian[i, k, j]
            if math.sqrt(s) < min_mobility:
                continue
        best = min(best, distance[i])
    return best


@njit(cache=True)
def _nearest(clearance, robot_point, obstacle_point, normal, seg_start, seg_end):
    """Per segment: nearest primitive (-1: none), its clearance (inf: none), x_i, o_i, n_i."""
    n_segments, n_primitives = clearance.shape
    index = np.full(n_segments, -1, np.int64)
    distance = np.full(n_segments, np.inf)
    x = np.empty((n_segments, 3))
    o = np.empty((n_segments, 3))
    n = np.zeros((n_segments, 3))
    for i in range(n_segments):
        best = -1
        for j in range(n_primitives):
            if best < 0 or clearance[i, j] < clearance[i, best]:
                best = j
        if best < 0:
            for k in range(3):
                x[i, k] = 0.5 * (seg_start[i, k] + seg_end[i, k])
                o[i, k] = x[i, k]
            continue
        index[i] = best
        distance[i] = clearance[i, best]
        for k in range(3):
            x[i, k] = robot_point[i, best, k]
            o[i, k] = obstacle_point[i, best, k]
            n[i, k] = normal[i, best, k]
    return index, distance, x, o, n


@njit(cache=True)
def _task(joint_pos, joint_axes, tool, qdot, goal, prm):
    """
    Return the tool Jacobian, the attraction force and the goal distance.

    Tool Jacobian J_e (3, 7), F_a = sat(k_a (x_g - x_e), F_a,max) - k_v J_e qdot, |x_g - x_e|.
    """
    n_joints = joint_pos.shape[0]
    jac_e = point_jacobian(joint_pos, joint_axes, tool, n_joints)
    f_a = np.empty(3)
    err = 0.0
    for k in range(3):
        f_a[k] = prm[K_A] * (goal[k] - tool[k])
        err += (goal[k] - tool[k]) ** 2
    err = math.sqrt(err)
    f_norm = prm[K_A] * err
    if f_norm > prm[FA_MAX]:
        ratio = prm[FA_MAX] / f_norm
        for k in range(3):
            f_a[k] *= ratio
    for k in range(3):
        xdot = 0.0
        for j in range(n_joints):
            xdot += jac_e[k, j] * qdot[j]
        f_a[k] -= prm[K_V] * xdot
    return jac_e, f_a, err


@njit(cache=True)
def _posture_torque(jac_e, q, posture, prm):
    """k_p (I - J_e^+ J_e)(q_rest - q), J_e^+ = J_e^T (J_e J_e^T + lambda^2 I)^-1 (damped)."""
    n_joints = q.shape[0]
    tau = np.zeros(n_joints)
    if prm[K_P] == 0.0:
        return tau
    e = np.empty(n_joints)
    for j in range(n_joints):
        e[j] = prm[K_P] * (posture[j] - q[j])
    # A = J J^T + lambda^2 I is symmetric positive definite: its adjugate / determinant is safe.
    a = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            s = 0.0
            for j in range(n_joints):
                s += jac_e[r, j] * jac_e[c, j]
            a[r, c] = s
        a[r, r] += prm[LAMBDA] * prm[LAMBDA]
    je = np.zeros(3)
    for r in range(3):
        for j in range(n_joints):
            je[r] += jac_e[r, j] * e[j]
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    inv = np.empty((3, 3))
    inv[0, 0], inv[0, 1], inv[0, 2] = (c00, a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2],
                                       a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1])
    inv[1, 0], inv[1, 1], inv[1, 2] = (c01, a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0],
                                       a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2])
    inv[2, 0], inv[2, 1], inv[2, 2] = (c02, a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1],
                                       a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0])
    y = np.zeros(3)
    for r in range(3):
        for c in range(3):
            y[r] += inv[r, c] * je[c]
        y[r] /= det
    for j in range(n_joints):
        s = 0.0
        for r in range(3):
            s += jac_e[r, j] * y[r]
        tau[j] = e[j] - s
    return tau


@njit(cache=True)
def _update(q, tau, q_lo, q_hi, dq_max, eta, stop):
    """
    q_next = q + eta tau scaled so that every |dq_j| <= dq_max_j, clamped inside [q_lo, q_hi].

    The whole step is scaled (not clipped per joint) so that it keeps the torque's direction;
    q_next = q when ``stop`` (a protective stop in 'hold' mode).
    """
    n_joints = q.shape[0]
    dq = np.zeros(n_joints)
    q_next = q.copy()
    if stop:
        return q_next, dq
    ratio = 1.0
    for j in range(n_joints):
        wanted = abs(eta * tau[j])
        if wanted * ratio > dq_max[j]:
            ratio = dq_max[j] / wanted
    for j in range(n_joints):
        target = min(max(q[j] + ratio * eta * tau[j], q_lo[j]), q_hi[j])
        # From outside the band the clamp may ask for more than one step: limit it again.
        step = min(max(target - q[j], -dq_max[j]), dq_max[j])
        dq[j] = step
        q_next[j] = q[j] + step
    return q_next, dq


@njit(cache=True)
def _is_still(qdot, limit):
    for j in range(qdot.shape[0]):
        if abs(qdot[j]) > limit:
            return False
    return True


# ---------------------------------------------------------------------------------------------
# the two control laws
# ---------------------------------------------------------------------------------------------

@njit(cache=True)
def mvee_kernel(joint_pos, joint_axes, tool, seg_start, seg_end, seg_link,
                clearance, robot_point, obstacle_point, normal, velocity, seg_approach, age,
                q, qdot, goal, q_lo, q_hi, dq_max, posture, prm, stopped, stop_elapsed):
    """
    One MVEE step from the distances of every segment to every primitive (S, P).

    ``seg_approach`` (S,): how fast each segment's clearance has been shrinking through the
    obstacles' own motion (m/s, measured by the caller from successive obstacle frames); the
    approach speed of segment i is the larger of it and its nearest primitive's velocity
    along n_i, and what it adds is extrapolated over ``age`` (s since the image, capped).
    """
    n_segments = seg_start.shape[0]
    n_joints = q.shape[0]
    index, distance, x, o, n = _nearest(clearance, robot_point, obstacle_point, normal,
                                        seg_start, seg_end)
    vee_jacobian = np.zeros((n_segments, 3, n_joints))
    for i in range(n_segments):
        vee_jacobian[i] = point_jacobian(joint_pos, joint_axes, x[i], seg_link[i])
    min_clearance = np.inf
    for i in range(n_segments):
        min_clearance = min(min_clearance, distance[i])

    approach = np.zeros(n_segments)
    effective = distance.copy()
    for i in range(n_segments):
        j = index[i]
        if j < 0:
            continue
        v = velocity[j, 0] * n[i, 0] + velocity[j, 1] * n[i, 1] + velocity[j, 2] * n[i, 2]
        if seg_approach[i] > v and seg_approach[i] > 0.0:    # a measured approach only ever adds
            # the primitives were moved by their velocity over the data's age; what the measured
            # approach adds to that has happened since the image too
            effective[i] -= (seg_approach[i] - max(v, 0.0)) * age
            v = seg_approach[i]
        approach[i] = v
        effective[i] -= prm[HORIZON] * min(max(v, -prm[V_RECEDE]), prm[V_APPROACH])
    # Speed and separation monitoring (ISO/TS 15066's protective separation distance counts
    # the person's speed, and for the speed limit also the robot's own speed towards them,
    # times the reaction and stopping time, here the approach horizon): the protective stop
    # on the approach-corrected distance, the speed scale on that minus the robot's approach.
    guarded = np.minimum(effective, distance)
    monitored = guarded.copy()
    for i in range(n_segments):
        if index[i] < 0:
            continue
        own = 0.0
        for k in range(3):
            xdot = 0.0
            for j in range(n_joints):
                xdot += vee_jacobian[i, k, j] * qdot[j]
            own -= xdot * n[i, k]
        if own > 0.0:
            monitored[i] -= prm[HORIZON] * own
    scale, stop = speed_separation(_moving_clearance(guarded, vee_jacobian, prm[SSM_MOBILITY]),
                                   stopped,
                                   stop_elapsed, prm[SSM_ON], prm[D_SLOW], prm[D_STOP],
                                   prm[HYSTERESIS], prm[STOP_DWELL])
    if not stop and prm[SSM_ON] != 0.0:
        slowed = _moving_clearance(monitored, vee_jacobian, prm[SSM_MOBILITY])
        scale = min(scale,
                    min(max((slowed - prm[D_STOP]) / (prm[D_SLOW] - prm[D_STOP]), 0.0), 1.0))
    elapsed_next = stop_elapsed + prm[DT] if stop and stopped else (prm[DT] if stop else 0.0)

    g = np.empty(3)
    for k in range(3):
        g[k] = goal[k] - tool[k]
    g_norm = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    # The tangential part fades out inside the goal tolerance: at the goal there is nowhere to
    # slide.
    fade = min(1.0, g_norm / prm[GOAL_TOL])

    magnitude = np.zeros(n_segments)
    f_radial = np.zeros((n_segments, 3))
    f_tangential = np.zeros((n_segments, 3))
    force = np.zeros((n_segments, 3))
    for i in range(n_segments):
        j = index[i]
        if j < 0:
            continue
        f = repulsion_magnitude(effective[i], prm[RHO], prm[F_MAX], prm[ALPHA])
        magnitude[i] = f
        if f == 0.0:
            continue
        t = tangent_direction(n[i], g, prm[T_BIAS], prm[T_SMOOTH])
        for k in range(3):
            f_radial[i, k] = f * n[i, k]
            f_tangential[i, k] = prm[K_T] * f * fade * t[k]
            force[i, k] = f_radial[i, k] + f_tangential[i, k]

    mobility = mobility_gate(vee_jacobian, prm[MOBILITY_REF])
    weight = np.zeros((n_segments, 3))
    for k in range(3):
        total = 0.0
        for i in range(n_segments):
            total += abs(force[i, k]) * mobility[i, k]
        if total > 0.0:
            for i in range(n_segments):
                weight[i, k] = abs(force[i, k]) * mobility[i, k] / total

    force_jacobian = np.zeros((3, n_joints))
    resultant = np.zeros(3)
    for i in range(n_segments):
        for k in range(3):
            resultant[k] += force[i, k]
            for j in range(n_joints):
                force_jacobian[k, j] += weight[i, k] * vee_jacobian[i, k, j]

    reaction = np.zeros(3)
    if resultant[0] != 0.0 or resultant[1] != 0.0 or resultant[2] != 0.0:
        for k in range(3):
            xdot = 0.0
            for j in range(n_joints):
                xdot += force_jacobian[k, j] * qdot[j]
            reaction[k] = resultant[k] - prm[DAMPING] * xdot

    jac_e, f_task, goal_distance = _task(joint_pos, joint_axes, tool, qdot, goal, prm)
    tau_posture = _posture_torque(jac_e, q, posture, prm)
    tau_task = np.zeros(n_joints)
    tau_avoid = np.zeros(n_joints)
    tau = np.empty(n_joints)
    for j in range(n_joints):
        for k in range(3):
            tau_task[j] += jac_e[k, j] * f_task[k]
            tau_avoid[j] += force_jacobian[k, j] * reaction[k]
        tau[j] = scale * (tau_task[j] + tau_posture[j]) + tau_avoid[j]
    q_next, dq = _update(q, tau, q_lo, q_hi, dq_max, prm[ETA], stop and prm[STOP_HOLD] > 0.5)
    reached = goal_distance <= prm[GOAL_TOL] and _is_still(qdot, prm[STILL])
    return (q_next, dq, index, distance, effective, approach, x, o, n, magnitude, f_radial,
            f_tangential, force, weight, vee_jacobian, force_jacobian, resultant, reaction,
            f_task, tau_task, tau_posture, tau_avoid, tau, min_clearance, scale, stop,
            goal_distance, reached, elapsed_next)


@njit(cache=True)
def apf_kernel(joint_pos, joint_axes, tool, seg_start, seg_end, seg_link,
               clearance, robot_point, obstacle_point, normal, velocity, seg_approach, age,
               q, qdot, goal, q_lo, q_hi, dq_max, posture, prm, stopped, stop_elapsed):
    """
    One single-point APF step.

    Row S of the distance arrays is the tool sphere; rows 0..S-1 are the robot segments (monitoring
    and speed/separation only).
    """
    n_segments = seg_start.shape[0]
    n_joints = q.shape[0]
    index, distance, x, o, n = _nearest(clearance[:n_segments], robot_point[:n_segments],
                                        obstacle_point[:n_segments], normal[:n_segments],
                                        seg_start, seg_end)
    vee_jacobian = np.zeros((n_segments, 3, n_joints))
    for i in range(n_segments):
        vee_jacobian[i] = point_jacobian(joint_pos, joint_axes, x[i], seg_link[i])
    min_clearance = np.inf
    for i in range(n_segments):
        min_clearance = min(min_clearance, distance[i])
    ssm_clearance = _moving_clearance(distance, vee_jacobian, prm[SSM_MOBILITY])
    scale, stop = speed_separation(ssm_clearance, stopped, stop_elapsed, prm[SSM_ON], prm[D_SLOW],
                                   prm[D_STOP], prm[HYSTERESIS], prm[STOP_DWELL])
    elapsed_next = stop_elapsed + prm[DT] if stop and stopped else (prm[DT] if stop else 0.0)

    # Khatib's FIRAS at the tool: eta_r (1/d - 1/rho) / d^2 along the normal, capped at F_max.
    repulsion = np.zeros(3)
    n_primitives = clearance.shape[1]
    best = -1
    for j in range(n_primitives):
        if best < 0 or clearance[n_segments, j] < clearance[n_segments, best]:
            best = j
    if best >= 0 and clearance[n_segments, best] < prm[RHO]:
        d = max(clearance[n_segments, best], APF_MIN_DISTANCE)
        f = min(prm[APF_GAIN] * (1.0 / d - 1.0 / prm[RHO]) / (d * d), prm[F_MAX])
        for k in range(3):
            repulsion[k] = f * normal[n_segments, best, k]

    jac_e, f_task, goal_distance = _task(joint_pos, joint_axes, tool, qdot, goal, prm)
    tau_posture = _posture_torque(jac_e, q, posture, prm)
    tau_task = np.zeros(n_joints)
    tau_avoid = np.zeros(n_joints)
    tau = np.empty(n_joints)
    for j in range(n_joints):
        for k in range(3):
            tau_task[j] += jac_e[k, j] * f_task[k]
            tau_avoid[j] += jac_e[k, j] * repulsion[k]
        tau[j] = scale * (tau_task[j] + tau_posture[j]) + tau_avoid[j]
    q_next, dq = _update(q, tau, q_lo, q_hi, dq_max, prm[ETA], stop and prm[STOP_HOLD] > 0.5)
    reached = goal_distance <= prm[GOAL_TOL] and _is_still(qdot, prm[STILL])
    zeros_s = np.zeros(n_segments)
    zeros_s3 = np.zeros((n_segments, 3))
    return (q_next, dq, index, distance, distance.copy(), zeros_s, x, o, n, zeros_s.copy(),
            zeros_s3, zeros_s3.copy(), zeros_s3.copy(), zeros_s3.copy(),
            np.zeros((n_segments, 3, n_joints)), np.zeros((3, n_joints)), repulsion,
            repulsion.copy(), f_task, tau_task, tau_posture, tau_avoid, tau, min_clearance,
            scale, stop, goal_distance, reached, elapsed_next)
