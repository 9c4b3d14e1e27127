"""
The MVEE control law, the APF baseline, speed and separation monitoring and the parameters.

References are independent of the kernels under test: the closed forms of METHOD.md section 7
written out below in plain numpy on top of the scalar geometry functions and the public
kinematics (``reference_step``), central finite differences for every Jacobian, and closed-loop
runs of the pure core (dt = 2 ms) against the scenario each claim is about.
"""
import dataclasses
import math

import numpy as np
import pytest

from mvee_avoidance.testing.geometry import random_rotation
from mvee_avoidance import default_urdf_path, demo_scene
from mvee_avoidance.core.geometry import distance as geometry
from mvee_avoidance.core.control.apf import ApfController, apf_step
from mvee_avoidance.core.control.parameters import (ControllerParameters, default_schema_path,
                                                    load_schema)
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.core.control.mvee import (MveeController, StepDiagnostics, mvee_step,
                                              repulsion_magnitude)
from mvee_avoidance.core.control.safety import RUNNING, ControllerState, speed_separation
from mvee_avoidance.testing import default_arm_model

PAPER_GOAL = np.array(demo_scene.PAPER_GOAL)


@pytest.fixture(scope='module')
def model():
    return default_arm_model()


@pytest.fixture(scope='module')
def params():
    return ControllerParameters()


def sphere(center, radius):
    center = np.asarray(center, dtype=float)
    return PrimitiveSet(capsule_a=center[None], capsule_b=center[None],
                        capsule_radius=np.array([radius]))


def random_scene(rng, n_capsules=4, n_boxes=3):
    """Capsules and boxes scattered through the arm's workspace (some touching or inside it)."""
    centers = rng.uniform([-0.6, -0.8, 0.0], [0.6, 0.6, 1.0], size=(n_capsules + n_boxes, 3))
    directions = rng.normal(size=(n_capsules, 3))
    half = rng.uniform(0.0, 0.2, size=(n_capsules, 1)) * directions / np.linalg.norm(
        directions, axis=1, keepdims=True)
    return PrimitiveSet(
        capsule_a=centers[:n_capsules] - half, capsule_b=centers[:n_capsules] + half,
        capsule_radius=rng.uniform(0.02, 0.12, n_capsules), box_center=centers[n_capsules:],
        box_rotation=np.array([random_rotation(rng) for _ in range(n_boxes)]),
        box_half_extents=rng.uniform(0.03, 0.15, size=(n_boxes, 3)))


# ---------------------------------------------------------------------------------------------
# the independent reference: METHOD.md section 7 written out directly
# ---------------------------------------------------------------------------------------------

def reference_step(model, p, q, qdot, goal, primitives, velocity, age, stopped, method='mvee',
                   stop_elapsed=0.0):
    """One control step computed the slow, obvious way (dict of the quantities it defines)."""
    dt = 1.0 / p.control_rate
    if velocity is None:
        velocity = np.zeros((len(primitives), 3))
    shift = velocity * min(age, p.prediction_max_age)
    nc = primitives.n_capsules
    skeleton = model.skeleton(q)
    radius = model.segment_radii
    tool = model.tool_point(q)
    rows = [(skeleton.start[i], skeleton.end[i], radius[i]) for i in range(len(radius))]
    if method == 'apf':
        rows.append((tool, tool, radius[-1]))
    table = []                                     # per row: list of (clearance, x, o, n)
    for start, end, r in rows:
        entries = []
        for j in range(nc):
            signed, x, o, n = geometry.segment_capsule(start, end,
                                                       primitives.capsule_a[j] + shift[j],
                                                       primitives.capsule_b[j] + shift[j],
                                                       primitives.capsule_radius[j],
                                                       return_normal=True)
            entries.append((signed - r, x, o, n))
        for j in range(primitives.n_boxes):
            signed, x, o, n = geometry.segment_box(start, end,
                                                   primitives.box_center[j] + shift[nc + j],
                                                   primitives.box_rotation[j],
                                                   primitives.box_half_extents[j],
                                                   return_normal=True)
            entries.append((signed - r, x, o, n))
        table.append(entries)
    n_seg = len(radius)
    nearest = [int(np.argmin([e[0] for e in table[i]])) if table[i] else -1 for i in range(n_seg)]
    # measured before assumed: nearest an assumed capsule or a box, the direction is the
    # nearest seen capsule's
    unmeasured = [bool(primitives.capsule_assumed[j]) if j < nc else True
                  for j in range(len(primitives))]
    for i in range(n_seg):
        seen = [j for j in range(len(primitives)) if not unmeasured[j]]
        if nearest[i] >= 0 and unmeasured[nearest[i]] and seen:
            k = min(seen, key=lambda j: table[i][j][0])
            c, x, o, _ = table[i][nearest[i]]
            table[i][nearest[i]] = (c, x, o, table[i][k][3])
    d = np.array([table[i][nearest[i]][0] if nearest[i] >= 0 else np.inf for i in range(n_seg)])
    # speed and separation monitoring looks at the control points the joints can move
    jacobians = np.zeros((n_seg, 3, 7))
    for i in range(n_seg):
        x = table[i][nearest[i]][1] if nearest[i] >= 0 \
            else 0.5 * (skeleton.start[i] + skeleton.end[i])
        jacobians[i] = model.point_jacobian(q, int(model.segment_link_indices[i]), x)
    moving = np.linalg.norm(jacobians, axis=(1, 2)) >= p.ssm_min_mobility
    effective = d.copy()
    if method == 'mvee' or method == 'attraction_only':
        for i in range(n_seg):
            if nearest[i] >= 0:
                v = velocity[nearest[i]] @ table[i][nearest[i]][3]
                effective[i] = d[i] - p.approach_horizon * np.clip(v, -p.recede_speed_max,
                                                                   p.approach_speed_max)
    guarded = np.minimum(effective, d)
    monitored = guarded.copy()
    if method != 'apf':
        for i in range(n_seg):
            if nearest[i] >= 0:
                own = -(jacobians[i] @ qdot) @ table[i][nearest[i]][3]   # robot speed towards it
                monitored[i] -= p.approach_horizon * max(own, 0.0)
    d_min = guarded[moving].min() if moving.any() else np.inf
    d_slowed = monitored[moving].min() if moving.any() else np.inf

    # speed and separation monitoring
    if not p.ssm_enabled:
        scale, stop = 1.0, False
    else:
        if stopped:
            stop = stop_elapsed < p.ssm_stop_dwell \
                or d_min <= p.ssm_stop_distance + p.ssm_hysteresis
        else:
            stop = d_min < p.ssm_stop_distance

        def ramp(x):
            return float(np.clip(
                (x - p.ssm_stop_distance) / (p.ssm_slow_distance - p.ssm_stop_distance), 0, 1))
        scale = 0.0 if stop else min(ramp(d_min), ramp(d_slowed))

    g = goal - tool
    g_norm = np.linalg.norm(g)
    f_max = 0.0 if method == 'attraction_only' else p.repulsion_max
    forces = np.zeros((n_seg, 3))
    magnitude = np.zeros(n_seg)
    for i in range(n_seg):
        if nearest[i] < 0:
            continue
        _, x, o, n = table[i][nearest[i]]
        if method == 'apf':
            continue
        f = f_max / (1
                     + math.exp((2 * effective[i] / p.safety_index - 1) * p.repulsion_steepness)) \
            if effective[i] < p.safety_index else 0.0
        magnitude[i] = f
        b = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(b) < 1e-3:
            b = np.cross(n, [1.0, 0.0, 0.0])
        b /= np.linalg.norm(b)
        w = g - (g @ n) * n + p.tangential_bias * g_norm * b
        t = w / max(np.linalg.norm(w), p.tangential_smoothing * g_norm) \
            if np.linalg.norm(w) > 1e-12 else b
        forces[i] = f * n + p.tangential_gain * f * min(1.0, g_norm / p.goal_tolerance) * t
    # mobility gate: how fast the joints can move each control point along x, y, z
    if p.weight_mobility_reference > 0:
        row_norm = np.linalg.norm(jacobians, axis=2)
        mobility = np.where(row_norm < 1e-9, 0.0,
                            np.minimum(1.0, row_norm / p.weight_mobility_reference))
    else:
        mobility = np.ones((n_seg, 3))
    gated = np.abs(forces) * mobility
    sums = gated.sum(axis=0)
    weights = np.divide(gated, sums, out=np.zeros_like(forces), where=sums > 0)
    force_jacobian = sum(np.diag(weights[i]) @ jacobians[i] for i in range(n_seg))
    resultant = forces.sum(axis=0)
    reaction = resultant - p.reaction_damping * force_jacobian @ qdot if np.any(resultant != 0) \
        else np.zeros(3)

    jac_e = model.point_jacobian(q, 7, tool)
    attraction = p.attraction_gain * g
    if np.linalg.norm(attraction) > p.attraction_max:
        attraction *= p.attraction_max / np.linalg.norm(attraction)
    task_force = attraction - p.task_damping * jac_e @ qdot
    pinv = jac_e.T @ np.linalg.inv(jac_e @ jac_e.T + p.posture_damping ** 2 * np.eye(3))
    tau_posture = p.posture_gain * (np.eye(7) - pinv @ jac_e) @ (np.array(p.posture) - q)
    if method == 'apf':
        rep = np.zeros(3)
        tool_entries = table[n_seg]
        if tool_entries:
            k = int(np.argmin([e[0] for e in tool_entries]))
            dt_, _, _, n_t = tool_entries[k]
            if dt_ < p.safety_index:
                dc = max(dt_, 1e-3)
                rep = min(p.apf_repulsion_gain * (1 / dc - 1 / p.safety_index) / dc ** 2,
                          p.repulsion_max) * n_t
        tau_avoid = jac_e.T @ rep
        resultant = reaction = rep
    else:
        tau_avoid = force_jacobian.T @ reaction
    tau = scale * (jac_e.T @ task_force + tau_posture) + tau_avoid

    dq_max = model.joint_limits.velocity * p.velocity_limit_scale * dt
    dq = p.step_gain * tau
    dq = dq * min(1.0, np.min(dq_max / np.maximum(np.abs(dq), 1e-300)))
    lo = model.joint_limits.lower + p.joint_limit_margin
    hi = model.joint_limits.upper - p.joint_limit_margin
    dq = np.clip(np.clip(q + dq, lo, hi) - q, -dq_max, dq_max)
    if stop and p.ssm_stop_mode == 'hold':
        dq = np.zeros(7)
    elif stop and len(primitives):
        # guarded evasion: no threatened segment (movable, inside the release distance) may come
        # nearer, no other one nearer than that distance; with none threatened, no segment in the
        # slow band may come nearer
        moved = PrimitiveSet(capsule_a=primitives.capsule_a + shift[:nc],
                             capsule_b=primitives.capsule_b + shift[:nc],
                             capsule_radius=primitives.capsule_radius,
                             box_center=primitives.box_center + shift[nc:],
                             box_rotation=primitives.box_rotation,
                             box_half_extents=primitives.box_half_extents,
                             obstacle_id=primitives.obstacle_id, box_margin=primitives.box_margin)
        # a segment nearest an assumed capsule or a box, with a seen capsule inside the band,
        # is guarded against the seen capsules only
        seen = [j for j in range(len(primitives)) if not unmeasured[j]]
        columns = [seen if nearest[i] >= 0 and unmeasured[nearest[i]] and seen
                   and min(table[i][j][0] for j in seen) < p.ssm_slow_distance
                   else list(range(len(primitives)))
                   for i in range(n_seg)]
        current = np.array([min(table[i][j][0] for j in columns[i]) for i in range(n_seg)])

        def reached(step):
            """Each segment's clearance after the step, or None when the guard refuses it."""
            after = model.skeleton(np.clip(q + step, lo, hi))
            pair = geometry.segments_vs_primitives(after.start, after.end, after.radius,
                                                   moved).clearance
            found = np.array([pair[i, columns[i]].min() for i in range(n_seg)])
            return found if np.all(found >= limit) else None

        # the push, then (MVEE) the step that separates every movable segment in the band alike
        # and each such segment's fastest retreat (every joint at its limit)
        candidates = [('push', dq)]
        movable = np.zeros(n_seg, bool)            # the APF has no per-segment rates
        if method != 'apf':
            rates = np.array([table[i][nearest[i]][3] @ jacobians[i] if nearest[i] >= 0
                              else np.zeros(7)
                              for i in range(n_seg)])
            movable = np.linalg.norm(rates, axis=1) >= p.ssm_min_mobility
            rows = (d < p.ssm_slow_distance) & movable
            if rows.any():
                g_rows = rates[rows]
                escape = g_rows.T @ np.linalg.solve(g_rows @ g_rows.T + 1e-3 * np.eye(rows.sum()),
                                                    np.ones(rows.sum()))
                candidates.append(('escape', escape / np.max(np.abs(escape) / dq_max)))
                candidates += [('retreat', np.where(np.abs(g) > 1e-6, np.sign(g), 0.0) * dq_max)
                               for g in g_rows]
        release = p.ssm_stop_distance + p.ssm_hysteresis
        band = (current < release) & movable                  # scored: the threatened segments
        reserve = release
        if not band.any():
            band, reserve = (current < p.ssm_slow_distance) & movable, p.ssm_slow_distance
        limit = np.minimum(current, reserve) - 1e-4
        evasion, dq = 'hold', np.zeros(7)
        for halving in range(4):
            scored = []
            for name, candidate in candidates:
                found = reached(candidate * 0.5 ** halving)
                if found is not None:
                    gain = (found - current)[band].min() if band.any() else 0.0
                    scored.append((gain, name, candidate * 0.5 ** halving))
            if scored:
                best = scored[0]
                for item in scored[1:]:                  # a later one must gain more than rounding
                    if item[0] > best[0] + 1e-9:
                        best = item
                dq, evasion = np.clip(q + best[2], lo, hi) - q, best[1]
                break
    return dict(q_next=q + dq,
                evasion=(evasion if stop and len(primitives) and p.ssm_stop_mode != 'hold'
                         else None),
                clearance=d, effective_distance=effective, repulsion=magnitude,
                force=forces, weight=weights, vee_jacobian=jacobians,
                force_jacobian=force_jacobian,
                resultant_force=resultant, reaction_force=reaction, task_force=task_force,
                posture_torque=tau_posture, torque=tau, speed_scale=scale, protective_stop=stop,
                goal_distance=g_norm)


# ---------------------------------------------------------------------------------------------
# closed-loop runs of the pure core
# ---------------------------------------------------------------------------------------------

def run(controller, q0, goal, primitives, steps, check_limits=None, record_every=0):
    """
    Integrate q_(k+1) = step(q_k) with qdot = dq / dt; stop when the goal is reached.

    Returns a dict: final q and diagnostics, the step the goal was reached at (None: never),
    per-segment minimum clearance over the run, the tool path and every ``record_every``-th q.
    """
    dt = controller.params.control_period
    q = np.array(q0, dtype=float)
    qdot = np.zeros(7)
    state = RUNNING
    min_clearance = np.full(controller.n_segments, np.inf)
    path = []
    configurations = []
    reached_at = None
    for k in range(steps):
        q_next, diag, state = controller.step_unchecked(q, qdot, goal, primitives, None, 0.0,
                                                        state)
        if check_limits is not None:
            check_limits(q, q_next)
        min_clearance = np.minimum(min_clearance, diag.clearance)
        path.append(diag.tool_point)
        if record_every and k % record_every == 0:
            configurations.append(q)
        qdot = (q_next - q) / dt
        q = q_next
        if diag.goal_reached:
            reached_at = k
            break
    return dict(q=q, diag=diag, reached_at=reached_at, min_clearance=min_clearance,
                path=np.array(path), configurations=configurations)


# ---------------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------------

def test_yaml_schema_matches_the_parameter_object():
    schema = load_schema()
    python = ControllerParameters.schema()
    assert list(schema) == list(python)
    for name, entry in schema.items():
        assert entry['description'].strip(), name
        assert 'unit' in entry, name
        assert entry['type'] == python[name]['type'], name
        assert entry['default_value'] == python[name]['default_value'], name
        assert (entry.get('validation') or {}) == python[name]['validation'], name
    assert ControllerParameters.from_yaml(default_schema_path()) == ControllerParameters()


def test_parameters_from_a_ros_parameter_file(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('controller_node:\n  ros__parameters:\n    safety_index: 0.4\n    method: '
                    'apf\n    posture: [0, 0.1, 0, 1, 0, 0, 0]\n')
    loaded = ControllerParameters.from_yaml(path)
    assert loaded.safety_index == 0.4 and loaded.method == 'apf'
    assert loaded.posture == (0.0, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert loaded.repulsion_max == ControllerParameters().repulsion_max
    assert ControllerParameters.from_dict(loaded.to_dict()) == loaded
    path.write_text('a:\n  ros__parameters: {safety_index: 0.4}\nb:\n  ros__parameters: '
                    '{safety_index: 0.5}\n')
    with pytest.raises(ValueError, match='node_name'):
        ControllerParameters.from_yaml(path)
    assert ControllerParameters.from_yaml(path, node_name='b').safety_index == 0.5


@pytest.mark.parametrize('name, value', [
    ('safety_index', 0.0), ('safety_index', -0.1), ('safety_index', float('nan')),
    ('repulsion_max', -1.0), ('tangential_gain', -0.5), ('reaction_damping', -1.0),
    ('attraction_gain', -1.0), ('attraction_max', 0.0), ('task_damping', -0.1),
    ('control_rate', 0.0), ('control_rate', float('inf')), ('step_gain', 0.0),
    ('repulsion_steepness', 0.0), ('velocity_limit_scale', 1.5), ('velocity_limit_scale', 0.0),
    ('goal_tolerance', 0.0), ('approach_horizon', -0.1), ('ssm_hysteresis', -0.01),
    ('input_timeout', 0.0), ('method', 'rrt'), ('posture', [0.0] * 6),
    ('posture', [0.0] * 6 + [np.nan]),
    ('safety_index', 'far'), ('safety_index', True), ('ssm_enabled', 1), ('tangential_bias', 2.0),
])
def test_bad_parameter_is_named(name, value):
    with pytest.raises(ValueError, match=name):
        ControllerParameters.from_dict({name: value})


def test_inconsistent_and_unknown_parameters():
    with pytest.raises(ValueError, match='ssm_stop_distance.*ssm_slow_distance'):
        ControllerParameters(ssm_stop_distance=0.2, ssm_slow_distance=0.1)
    with pytest.raises(ValueError, match='unknown controller parameter.*rho'):
        ControllerParameters.from_dict({'rho': 0.3})


def test_controller_rejects_a_posture_outside_the_limits_and_a_huge_margin(model):
    with pytest.raises(ValueError, match='posture'):
        MveeController(model, ControllerParameters(posture=(0, 0, 0, 3.0, 0, 0, 0)))
    with pytest.raises(ValueError, match='joint_limit_margin'):
        MveeController(model, ControllerParameters(joint_limit_margin=3.0, posture=(0,) * 7))


# ---------------------------------------------------------------------------------------------
# the law, term by term
# ---------------------------------------------------------------------------------------------

def test_repulsion_magnitude_closed_form():
    rho, f_max, alpha = 0.25, 60.0, 6.0
    d = np.linspace(-0.1, 0.4, 501)
    expected = np.array(
        [f_max / (1 + math.exp((2 * x / rho - 1) * alpha)) if x < rho else 0.0 for x in d])
    np.testing.assert_allclose(repulsion_magnitude(d, rho, f_max, alpha), expected, rtol=1e-14,
                               atol=0)
    assert repulsion_magnitude(rho / 2, rho, f_max, alpha) == pytest.approx(f_max / 2, rel=1e-15)
    assert repulsion_magnitude(rho, rho, f_max, alpha) == 0.0
    inside = repulsion_magnitude(d[d < rho], rho, f_max, alpha)
    assert np.all(np.diff(inside) < 0) and inside.max() < f_max
    with pytest.raises(ValueError, match='rho'):
        repulsion_magnitude(0.1, 0.0, f_max, alpha)
    with pytest.raises(ValueError, match='NaN'):
        repulsion_magnitude(np.nan, rho, f_max, alpha)


@pytest.mark.parametrize('method', ['mvee', 'apf', 'attraction_only'])
def test_step_matches_the_reference(model, method):
    rng = np.random.default_rng(11)
    base = ControllerParameters(method=method, ssm_slow_distance=0.4, ssm_stop_distance=0.01)
    controller = controller_for(model, base)
    checked = 0
    for trial in range(30):
        q = model.random_configuration(rng) * 0.9
        qdot = rng.normal(scale=0.5, size=7)
        goal = rng.uniform([-0.5, -0.6, 0.1], [0.5, 0.6, 0.8])
        primitives = random_scene(rng)
        if trial % 2:                    # some capsules assumed (hidden parts, shadow rungs)
            primitives = dataclasses.replace(
                primitives, capsule_assumed=rng.random(primitives.n_capsules) < 0.5)
        velocity = rng.normal(scale=0.8, size=(len(primitives), 3))
        age = float(rng.uniform(0.0, 0.15))
        stopped = bool(trial % 3 == 0)
        elapsed = float(rng.choice([0.0, 0.3, 0.6])) if stopped else 0.0
        q_next, diag, state = controller.step(q, qdot, goal, primitives, velocity, age,
                                              ControllerState(stopped, elapsed))
        ref = reference_step(model, base, q, qdot, goal, primitives, velocity, age, stopped,
                             method, elapsed)
        np.testing.assert_allclose(q_next, ref['q_next'], rtol=0, atol=1e-12)
        for key in ('clearance', 'effective_distance', 'repulsion', 'force', 'weight',
                    'force_jacobian',
                    'resultant_force', 'reaction_force', 'task_force', 'posture_torque', 'torque'):
            np.testing.assert_allclose(getattr(diag, key), ref[key], rtol=1e-9, atol=1e-9,
                                       err_msg=key)
        if method != 'apf':
            np.testing.assert_allclose(diag.vee_jacobian, ref['vee_jacobian'], rtol=0, atol=1e-12)
        assert diag.speed_scale == pytest.approx(ref['speed_scale'], abs=1e-12)
        assert diag.protective_stop == ref['protective_stop'] == state.protective_stop
        assert diag.goal_distance == pytest.approx(ref['goal_distance'], abs=1e-12)
        checked += np.count_nonzero(ref['repulsion'])
    # The scenes do exercise the repulsion (and, for attraction_only, switch it off).
    assert (checked == 0) if method in ('apf', 'attraction_only') else checked > 20


def test_no_obstacles_means_no_forces_and_nothing_undefined(model, params):
    q = np.array([0.3, 0.5, -0.2, 1.0, 0.1, 0.4, 0.0])
    q_next, diag, state = mvee_step(model, q, np.zeros(7), PAPER_GOAL, PrimitiveSet.empty(), None,
                                    params, None)
    assert np.all(np.isinf(diag.clearance)) and diag.min_clearance == np.inf
    assert np.all(diag.nearest_primitive == -1)
    for field in StepDiagnostics._fields:
        value = np.asarray(getattr(diag, field), dtype=float)
        assert not np.isnan(value).any(), field
    assert np.all(diag.force == 0) and np.all(diag.weight == 0) \
        and np.all(diag.reaction_force == 0)
    assert diag.speed_scale == 1.0 and not diag.protective_stop and state is RUNNING
    assert np.any(q_next != q)


def test_weights_sum_to_one_per_direction(model, params):
    rng = np.random.default_rng(5)
    seen = 0
    for _ in range(40):
        q = model.random_configuration(rng) * 0.8
        _, diag, _ = mvee_step(model, q, np.zeros(7), rng.uniform(-0.5, 0.5, 3) + [0, 0, 0.5],
                               random_scene(rng, 6, 4), None, params, None)
        # a direction is active where some segment that the joints can move along it has a force
        mobility = np.linalg.norm(diag.vee_jacobian, axis=2) >= 1e-9
        active = (np.abs(diag.force) * mobility).sum(axis=0) > 0
        np.testing.assert_allclose(diag.weight.sum(axis=0)[active], 1.0, rtol=0, atol=1e-14)
        assert np.all(diag.weight[:, ~active] == 0)
        assert np.all((diag.weight >= 0) & (diag.weight <= 1))
        seen += np.count_nonzero(np.count_nonzero(diag.force, axis=0) >= 2)
    assert seen > 10  # several segments sharing a direction


def _body_point_jacobian_fd(model, q, link, point, h=1e-6):
    """Central differences of a point rigidly attached to ``link``, (3, 7)."""
    local = np.linalg.solve(model.link_transform(q, link), np.append(point, 1.0))
    jac = np.empty((3, 7))
    for k in range(7):
        step = np.zeros(7)
        step[k] = h
        plus = model.link_transform(q + step, link) @ local
        minus = model.link_transform(q - step, link) @ local
        jac[:, k] = (plus[:3] - minus[:3]) / (2 * h)
    return jac


def test_every_jacobian_passes_a_finite_difference_check(model, params):
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = model.random_configuration(rng) * 0.9
        goal = rng.uniform([-0.4, -0.6, 0.2], [0.4, 0.6, 0.8])
        _, diag, _ = mvee_step(model, q, np.zeros(7), goal, random_scene(rng, 6, 4), None, params,
                               None)
        expected_jf = np.zeros((3, 7))
        for i, link in enumerate(model.segment_link_indices):
            fd = _body_point_jacobian_fd(model, q, int(link), diag.control_point[i])
            np.testing.assert_allclose(diag.vee_jacobian[i], fd, rtol=0, atol=1e-8)
            assert np.all(diag.vee_jacobian[i][:, link:] == 0)   # zero beyond the segment's link
            expected_jf += np.diag(diag.weight[i]) @ fd
        # J_F is the derivative of sum_i diag(W_i) x_i(q) with the weights held.
        np.testing.assert_allclose(diag.force_jacobian, expected_jf, rtol=0, atol=1e-8)
        # The task Jacobian, through the task force's damping term: F_a(qdot) - F_a(0) = -k_v J_e
        # qdot.
        qdot = rng.normal(size=7)
        _, moving, _ = mvee_step(model, q, qdot, goal, PrimitiveSet.empty(), None, params, None)
        _, still, _ = mvee_step(model, q, np.zeros(7), goal, PrimitiveSet.empty(), None, params,
                                None)
        fd_tool = _body_point_jacobian_fd(model, q, 7, model.tool_point(q))
        np.testing.assert_allclose(still.task_force - moving.task_force,
                                   params.task_damping * fd_tool @ qdot, rtol=0, atol=1e-8)


def test_tangential_part_breaks_exact_symmetry(model):
    """
    Goal straight behind the obstacle (g parallel to n).

    the tangential force is still there, perpendicular to n, along the fixed perpendicular n x z.
    """
    p = ControllerParameters(tangential_bias=0.0, ssm_enabled=False)
    q = np.array([0.0, 0.3, 0.0, 0.9, 0.0, 0.3, 0.0])
    skeleton = model.skeleton(q)
    x = 0.5 * (skeleton.start[2] + skeleton.end[2])            # middle of the forearm axis
    axis = skeleton.end[2] - skeleton.start[2]
    n = np.cross(axis, [0.0, 1.0, 0.0])
    n /= np.linalg.norm(n)  # perpendicular to the forearm, in plane y = 0
    center = x - (0.1 + 0.05 + model.segment_radii[2]) * n     # sphere 0.1 m below the forearm
    goal = model.tool_point(q) - 0.6 * n                       # x_g - x_e parallel to the normal
    _, diag, _ = MveeController(model, p).step(q, np.zeros(7), goal, sphere(center, 0.05))
    assert diag.nearest_primitive[2] == 0 and diag.clearance[2] == pytest.approx(0.1, abs=1e-9)
    np.testing.assert_allclose(diag.normal[2], n, atol=1e-9)
    tangential = diag.tangential_force[2]
    assert np.linalg.norm(tangential) == pytest.approx(p.tangential_gain * diag.repulsion[2],
                                                       rel=1e-9)
    b = np.cross(n, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(tangential / np.linalg.norm(tangential), b / np.linalg.norm(b),
                               atol=1e-9)


def test_approaching_obstacle_pushes_harder_than_static_than_receding(model):
    p = ControllerParameters(ssm_enabled=False)
    controller = MveeController(model, p)
    q = np.array([0.2, 0.4, 0.1, 1.0, 0.0, 0.5, 0.0])
    skeleton = model.skeleton(q)
    x = 0.5 * (skeleton.start[2] + skeleton.end[2])
    n = np.cross(skeleton.end[2] - skeleton.start[2], [0.3, 1.0, 0.2])
    n /= np.linalg.norm(n)
    results = {}
    for d0 in (0.12, 0.32):                                    # inside and outside rho = 0.25
        center = x - (d0 + 0.05 + model.segment_radii[2]) * n
        primitives = sphere(center, 0.05)
        for speed in (-3.0, -0.1, 0.0, 0.3, 1.0, 3.0, 30.0):     # along n: > 0 towards the link
            _, diag, _ = controller.step(q, np.zeros(7), PAPER_GOAL, primitives, speed * n[None],
                                         0.0)
            assert diag.nearest_primitive[2] == 0
            assert diag.approach_speed[2] == pytest.approx(speed, rel=1e-9)
            d_eff = d0 - p.approach_horizon * np.clip(speed, -p.recede_speed_max,
                                                      p.approach_speed_max)
            assert diag.effective_distance[2] == pytest.approx(d_eff, abs=1e-9)
            assert diag.repulsion[2] == pytest.approx(
                repulsion_magnitude(d_eff, p.safety_index, p.repulsion_max, p.repulsion_steepness),
                rel=1e-9)
            results[d0, speed] = diag.repulsion[2]
    inside = [results[0.12, s] for s in (-3.0, -0.1, 0.0, 0.3, 1.0, 3.0, 30.0)]
    # receding < static < approaching
    assert 0 < inside[0] < inside[1] < inside[2] < inside[3] < inside[4] < inside[5]
    assert results[0.12, -3.0] == pytest.approx(  # the receding cap: still repels
        repulsion_magnitude(0.12 + p.approach_horizon * p.recede_speed_max, p.safety_index,
                            p.repulsion_max, p.repulsion_steepness), rel=1e-9)
    assert results[0.12, 30.0] == results[0.12, 3.0] < p.repulsion_max  # bounded: the cap holds
    assert results[0.32, 0.0] == 0.0 < results[0.32, 1.0]                  # felt from beyond rho


def test_obstacles_are_predicted_to_the_control_time(model):
    rng = np.random.default_rng(3)
    p = ControllerParameters()
    controller = MveeController(model, p)
    q = np.array([0.1, 0.6, 0.0, 1.1, 0.0, 0.3, 0.0])
    primitives = random_scene(rng, 3, 2)
    velocity = rng.normal(scale=0.5, size=(5, 3))
    for age in (0.0, 0.05, 0.5):
        _, moved, _ = controller.step(q, np.zeros(7), PAPER_GOAL, primitives, velocity, age)
        shift = velocity * min(age, p.prediction_max_age)
        shifted = PrimitiveSet(capsule_a=primitives.capsule_a + shift[:3],
                               capsule_b=primitives.capsule_b + shift[:3],
                               capsule_radius=primitives.capsule_radius,
                               box_center=primitives.box_center + shift[3:],
                               box_rotation=primitives.box_rotation,
                               box_half_extents=primitives.box_half_extents)
        reference = geometry.segments_vs_primitives(model.skeleton(q).start, model.skeleton(q).end,
                                                    model.segment_radii, shifted)
        np.testing.assert_allclose(moved.pair_clearance, reference.clearance, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# speed and separation monitoring
# ---------------------------------------------------------------------------------------------

def test_speed_separation_hysteresis_sequence():
    p = ControllerParameters(ssm_slow_distance=0.15, ssm_stop_distance=0.03, ssm_hysteresis=0.02,
                             ssm_stop_dwell=0.0)
    sequence = [0.30, 0.15, 0.09, 0.031, 0.029, 0.04, 0.049, 0.0501, 0.04, 0.031, 0.02, -0.01,
                0.06, np.inf]
    expected_stop = [False, False, False, False, True, True, True, False, False, False, True, True,
                     False, False]
    state = RUNNING
    for d, stop in zip(sequence, expected_stop):
        scale, state = speed_separation(d, state, p)
        assert state.protective_stop == stop, d
        expected = 0.0 if stop else min(max((d - 0.03) / 0.12, 0.0), 1.0)
        assert scale == pytest.approx(expected, abs=1e-12), d
    scale, state = speed_separation(0.0, RUNNING, dataclasses.replace(p, ssm_enabled=False))
    assert scale == 1.0 and state is RUNNING
    with pytest.raises(ValueError, match='NaN'):
        speed_separation(np.nan, RUNNING, p)


@pytest.mark.parametrize('mode', ['hold', 'evade'])
def test_protective_stop_with_hysteresis_in_the_step(model, mode):
    p = ControllerParameters(ssm_stop_mode=mode, ssm_stop_dwell=0.0)
    controller = MveeController(model, p)
    q = np.array([0.0, 0.4, 0.0, 1.0, 0.0, 0.4, 0.0])
    tool = model.tool_point(q)
    out = tool - model.skeleton(q).start[3]
    out /= np.linalg.norm(out)                      # beyond the tool, along the wrist segment
    r_tool, r_obstacle = model.segment_radii[3], 0.04
    state = RUNNING
    sequence = [0.20, 0.10, 0.05, 0.025, 0.04, 0.049, 0.055, 0.04, 0.02]
    expected_stop = [False, False, False, True, True, True, False, False, True]
    for d, stop in zip(sequence, expected_stop):
        primitives = sphere(tool + (d + r_tool + r_obstacle) * out, r_obstacle)
        q_next, diag, state = controller.step(q, np.zeros(7), PAPER_GOAL, primitives, None, 0.0,
                                              state)
        assert diag.min_clearance == pytest.approx(d, abs=1e-9)
        assert diag.protective_stop == stop == state.protective_stop, d
        if stop and mode == 'hold':
            assert np.array_equal(q_next, q) and diag.speed_scale == 0.0
        elif stop:
            # evade: no goal-directed torque at all, only the reaction force's, and it moves
            # the threatened wrist away from the obstacle
            assert diag.speed_scale == 0.0
            np.testing.assert_allclose(diag.torque, diag.avoidance_torque, atol=1e-12)
            assert np.any(q_next != q)
            after = controller.step(q_next, np.zeros(7), PAPER_GOAL, primitives, None, 0.0,
                                    state)[1]
            assert after.min_clearance > diag.min_clearance
        else:
            assert np.any(q_next != q)
            assert diag.speed_scale == pytest.approx(min(1.0, (d - 0.03) / 0.12), abs=1e-9)


# ---------------------------------------------------------------------------------------------
# closed loop
# ---------------------------------------------------------------------------------------------

def test_reaches_reachable_goals_from_random_starts(model, params):
    rng = np.random.default_rng(2024)
    controller = MveeController(model, params)
    shoulder = model.joint_positions(np.zeros(7))[1]
    lower, upper = model.joint_limits.lower, model.joint_limits.upper
    reached = 0
    while reached < 8:
        start = rng.uniform(0.8 * lower, 0.8 * upper)
        goal = model.tool_point(rng.uniform(0.8 * lower, 0.8 * upper))  # reachable by construction
        if not (0.3 < np.linalg.norm(goal - shoulder) < 0.7 and goal[2] > 0.15):
            continue
        result = run(controller, start, goal, PrimitiveSet.empty(), 6000)
        assert result['reached_at'] is not None, (start, goal)
        assert np.linalg.norm(model.tool_point(result['q']) - goal) <= 0.01
        reached += 1


def test_elbow_obstacle_apf_touches_it_mvee_avoids_it_and_reaches(model):
    """
    Check that the APF runs the elbow into a ball that MVEE avoids on its way to the goal.

    A ball where the elbow passes on the way from the zero pose to the paper's goal, far from
    the tool's own path: the tool-only APF runs the arm into it, MVEE goes round it.
    """
    p = ControllerParameters(ssm_enabled=False)
    primitives = sphere([0.08, -0.25, 0.46], 0.05)
    free = run(MveeController(model, p), np.zeros(7), PAPER_GOAL, PrimitiveSet.empty(), 4000,
               record_every=10)
    # Without avoidance the arm's own path crosses the ball (so it is in the arm's way) ...
    assert free['reached_at'] is not None
    along = [geometry.segments_vs_primitives(model.skeleton(q).start, model.skeleton(q).end,
                                             model.segment_radii, primitives).clearance.min()
             for q in free['configurations']]
    assert min(along) < 0
    # ... but not in the tool's: the tool sphere stays clear of it.
    tool_clearance = [np.linalg.norm(x - [0.08, -0.25, 0.46]) - 0.05 - model.segment_radii[-1]
                      for x in free['path']]
    assert min(tool_clearance) > 0.05
    apf = run(ApfController(model, p), np.zeros(7), PAPER_GOAL, primitives, 4000)
    assert apf['min_clearance'].min() <= 0.0
    assert np.argmin(apf['min_clearance']) in (1, 2)           # upper arm / forearm, not the tool
    mvee = run(MveeController(model, p), np.zeros(7), PAPER_GOAL, primitives, 5000)
    assert np.all(mvee['min_clearance'] > 0.0)
    assert mvee['reached_at'] is not None and mvee['diag'].goal_distance <= 0.01
    # The same with speed and separation monitoring on (the default configuration).
    guarded = run(MveeController(model, ControllerParameters()), np.zeros(7), PAPER_GOAL,
                  primitives, 6000)
    assert np.all(guarded['min_clearance'] > 0.0) and guarded['reached_at'] is not None


def test_tangential_part_escapes_the_local_minimum_that_stalls_apf(model):
    """
    Check that the tangential part escapes the local minimum that stalls the APF.

    Ball exactly on the straight line from the tool to the goal, everything in the plane
    y = 0 of a planar arm configuration: attraction and the tool's repulsion are collinear, so
    the single-point APF stops in front of the ball; MVEE slides round it to the goal.
    """
    p = ControllerParameters(ssm_enabled=False)
    q0 = np.array([0.0, -0.089, 0.0, 0.843, 0.0, -0.721, 0.0])
    start = model.tool_point(q0)
    goal = np.array([0.6468, 0.0, 0.39])
    radius, gap = 0.05, 0.1357
    direction = (goal - start) / np.linalg.norm(goal - start)
    center = start + (gap + radius + model.segment_radii[-1]) * direction
    primitives = sphere(center, radius)
    assert abs(start[1]) < 1e-12 and abs(center[1]) < 1e-12      # the symmetric construction

    apf = run(ApfController(model, p), q0, goal, primitives, 4000)
    assert apf['reached_at'] is None
    assert apf['diag'].goal_distance > 0.3
    to_goal = np.linalg.norm(apf['path'] - goal, axis=1)
    assert to_goal[-2000] - to_goal[-1] < 0.02  # stuck: < 2 cm in its last 4 s
    assert np.all(np.abs(apf['path'][:, 1]) < 1e-9)                     # never left the plane

    mvee = run(MveeController(model, p), q0, goal, primitives, 4000)
    assert mvee['reached_at'] is not None and mvee['reached_at'] < 2000
    assert mvee['diag'].goal_distance <= 0.01
    assert np.all(mvee['min_clearance'] > 0.0)


def test_joint_position_and_velocity_limits_are_never_exceeded(model):
    rng = np.random.default_rng(99)
    p = ControllerParameters(ssm_enabled=False, joint_limit_margin=0.02, velocity_limit_scale=0.8)
    lower, upper = model.joint_limits.lower, model.joint_limits.upper
    dq_max = model.joint_limits.velocity * p.velocity_limit_scale * p.control_period
    worst = {'speed': 0.0, 'limit': np.inf}

    def check(q, q_next):
        speed = np.max(np.abs(q_next - q) / dq_max)
        assert speed <= 1.0 + 1e-12
        assert np.all(q_next >= lower) and np.all(q_next <= upper)
        worst['speed'] = max(worst['speed'], speed)
        worst['limit'] = min(worst['limit'], np.min(np.minimum(q_next - lower, upper - q_next)))

    for trial in range(8):
        # Starts near (and one just beyond) the margin band, goals anywhere (some unreachable).
        start = rng.uniform(lower + 0.005, upper - 0.005)
        if trial == 0:
            start[3] = upper[3] - 0.001                                   # inside the margin band
        goal = rng.uniform([-1.2, -1.2, -0.2], [1.2, 1.2, 1.4])
        controller = controller_for(model,
                                    dataclasses.replace(p, method=('mvee', 'apf')[trial % 2]))
        run(controller, start, goal, random_scene(rng, 3, 2), 400, check_limits=check)
    assert worst['speed'] > 0.99           # the velocity limit was actually reached
    assert worst['limit'] < 0.021          # and joints were driven to the margin


# ---------------------------------------------------------------------------------------------
# interface: validation, purity, same signature for both laws
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize('change, match', [
    (dict(q=[0.0] * 6), 'q must have shape'),
    (dict(q=[np.nan] + [0.0] * 6), 'q must be finite'),
    (dict(qdot=[np.inf] + [0.0] * 6), 'qdot must be finite'),
    (dict(goal=[0.0, np.nan, 0.0]), 'goal must be finite'),
    (dict(goal=[0.0, 0.0]), 'goal must have shape'),
    (dict(obstacles='a ball'), 'obstacles must be a PrimitiveSet'),
    (dict(obstacle_velocity=np.zeros((2, 3))), r'obstacle_velocity must have shape \(1, 3\)'),
    (dict(obstacle_velocity=np.array([[np.nan, 0.0, 0.0]])), 'obstacle_velocity must be finite'),
    (dict(obstacle_age=np.nan), 'obstacle_age'),
    (dict(obstacle_age=-0.01), 'obstacle_age'),
    (dict(state='stopped'), 'state must be a ControllerState'),
    (dict(params={'safety_index': 0.2}), 'params must be ControllerParameters'),
])
@pytest.mark.parametrize('step', [mvee_step, apf_step])
def test_bad_inputs_are_rejected(model, params, step, change, match):
    arguments = dict(q=np.zeros(7), qdot=np.zeros(7), goal=PAPER_GOAL,
                     obstacles=sphere([0.3, 0.0, 0.5], 0.1),
                     obstacle_velocity=None, params=params, state=None, obstacle_age=0.0)
    arguments.update(change)
    with pytest.raises(ValueError, match=match):
        step(model, **arguments)


def test_state_and_model_type_checks(model):
    with pytest.raises(ValueError, match='protective_stop'):
        ControllerState(1)
    with pytest.raises(ValueError, match='ArmModel'):
        MveeController(object(), ControllerParameters())


@pytest.mark.parametrize('step', [mvee_step, apf_step])
def test_steps_are_pure_and_deterministic(model, params, step):
    rng = np.random.default_rng(1)
    q = model.random_configuration(rng) * 0.5
    qdot = rng.normal(size=7) * 0.1
    primitives = random_scene(rng)
    velocity = rng.normal(size=(len(primitives), 3))
    inputs = [q.copy(), qdot.copy(), velocity.copy()]
    first = step(model, q, qdot, PAPER_GOAL, primitives, velocity, params, RUNNING,
                 obstacle_age=0.03)
    second = step(model, q, qdot, PAPER_GOAL, primitives, velocity, params, RUNNING,
                  obstacle_age=0.03)
    for before, after in zip(inputs, [q, qdot, velocity]):
        assert np.array_equal(before, after)                 # inputs untouched
    assert np.array_equal(first[0], second[0]) and first[2] == second[2]
    assert type(first[1]) is StepDiagnostics
    for field in StepDiagnostics._fields:
        assert np.array_equal(getattr(first[1], field), getattr(second[1], field)), field


def test_works_with_another_seven_joint_arm():
    """KUKA iiwa from pybullet_data (7 skeleton segments): goals reached, an obstacle handled."""
    import os

    import pybullet_data
    arm = ArmModel.from_urdf(os.path.join(pybullet_data.getDataPath(), 'kuka_iiwa', 'model.urdf'))
    controller = MveeController(arm, ControllerParameters())
    rng = np.random.default_rng(0)
    lower, upper = arm.joint_limits.lower, arm.joint_limits.upper
    shoulder = arm.joint_positions(np.zeros(7))[1]
    reached = 0
    while reached < 3:
        start = rng.uniform(0.8 * lower, 0.8 * upper)
        goal = arm.tool_point(rng.uniform(0.8 * lower, 0.8 * upper))
        if not (0.35 < np.linalg.norm(goal - shoulder) < 0.8 and goal[2] > 0.2):
            continue
        result = run(controller, start, goal, PrimitiveSet.empty(), 6000)
        assert result['reached_at'] is not None and result['diag'].goal_distance <= 0.01
        reached += 1
    q = np.array([0.3, 0.6, 0.0, -1.0, 0.0, 0.5, 0.0])
    elbow = arm.joint_positions(q)[3]
    _, diag, _ = controller.step(q, np.zeros(7), arm.tool_point(q),
                                 sphere(elbow + [0.0, 0.2, 0.0], 0.05))
    assert diag.clearance.shape == (arm.n_segments,) == (7,)
    assert np.count_nonzero(diag.repulsion) >= 1 and np.all(np.isfinite(diag.torque))


# ---------------------------------------------------------------------------------------------
# mechanisms of "safe in scenes it was never tuned on"
# ---------------------------------------------------------------------------------------------

def _settle(controller, model, goal, steps=3000):
    q, qdot, state = np.zeros(7), np.zeros(7), RUNNING
    for _ in range(steps):
        q_next, _, state = controller.step(q, qdot, goal, PrimitiveSet.empty(), None, 0.0, state)
        qdot, q = (q_next - q) / controller.params.control_period, q_next
    return q


def _hand_at_pedestal_run(model, params):
    """
    Run a hand moving in onto the upper arm of a person beside the pedestal.

    A person beside the pedestal (their bounding box overlaps the column) moves a hand in onto
    the upper arm's axis and leaves it there. Returns (smallest clearance of the moving segments
    to the hand, smallest |J_F| while the protective stop is on).
    """
    controller = MveeController(model, params)
    q = _settle(controller, model, PAPER_GOAL)
    skeleton = model.skeleton(q)
    target = 0.5 * (skeleton.start[1] + skeleton.end[1])
    offset = np.array([0.35, 0.0, 0.0])
    box = dict(box_center=[[0.28, 0.0, 0.3]], box_rotation=[np.eye(3)],
               box_half_extents=[[0.2, 0.25, 0.9]])
    qdot, state = np.zeros(7), RUNNING
    nearest, smallest_jf = np.inf, np.inf
    dt = params.control_period
    for k in range(int(1.0 / dt)):
        t = k * dt
        hand = target + offset * max(0.0, 1.0 - t / 0.5)
        hand_capsule = dict(capsule_a=[hand], capsule_b=[hand + [0.1, 0.0, 0.0]],
                            capsule_radius=[0.04])
        velocity = np.zeros((2, 3))
        velocity[0] = -offset / 0.5 if t < 0.5 else 0.0
        q_next, diag, state = controller.step(q, qdot, PAPER_GOAL,
                                              PrimitiveSet(**hand_capsule, **box),
                                              velocity, 0.0, state)
        qdot, q = (q_next - q) / dt, q_next
        if diag.protective_stop:
            smallest_jf = min(smallest_jf, float(np.linalg.norm(diag.force_jacobian)))
        moving = model.skeleton(q)
        clearance = geometry.segments_vs_primitives(moving.start[1:], moving.end[1:],
                                                    moving.radius[1:],
                                                    PrimitiveSet(**hand_capsule)).clearance
        nearest = min(nearest, float(clearance.min()))
    return nearest, smallest_jf


def test_a_person_at_the_pedestal_does_not_freeze_the_arm(model):
    """
    Check that a person at the pedestal does not freeze the arm.

    The box around a person beside the pedestal overlaps the column, whose control point lies
    on joint 1's axis (J = 0). With METHOD.md's force-only weights (reference 0, what main did)
    the weight went there, J_F collapsed and the hand reached the upper arm; with the mobility
    gate the segments that can move take the weight and the arm gets out of the way. (With the
    force-only weights the stopped arm now gets out too, 1.7 cm, by a fastest retreat instead
    of the collapsed push: the column, which no step moves, no longer decides the choice.)
    """
    gated, gated_jf = _hand_at_pedestal_run(model, ControllerParameters())
    paper, paper_jf = _hand_at_pedestal_run(model,
                                            ControllerParameters(weight_mobility_reference=0.0))
    assert paper_jf < 0.1                             # the mechanism, reproduced
    assert paper > 0.01                               # 9707367: < 0.005, the push chosen
    assert gated > 0.015 and gated_jf > 0.3


def test_mobility_gate_is_the_jacobian_row_norm_against_the_reference(model):
    rng = np.random.default_rng(21)
    params = ControllerParameters(weight_mobility_reference=0.2)
    controller = MveeController(model, params)
    for _ in range(20):
        q = model.random_configuration(rng) * 0.9
        _, diag, _ = controller.step(q, np.zeros(7), rng.uniform(-0.4, 0.4, 3) + [0, 0, 0.5],
                                     random_scene(rng, 6, 3), None, 0.0, RUNNING)
        row_norm = np.linalg.norm(diag.vee_jacobian, axis=2)
        mobility = np.where(row_norm < 1e-9, 0.0, np.minimum(1.0, row_norm / 0.2))
        gated = np.abs(diag.force) * mobility
        total = gated.sum(axis=0)
        expected = np.divide(gated, total, out=np.zeros_like(gated), where=total > 0)
        np.testing.assert_allclose(diag.weight, expected, rtol=0, atol=1e-12)
        assert np.all(diag.weight[0] == 0)             # the column's axis is joint 1's axis


def test_protective_stops_last_at_least_their_dwell_under_noise():
    """
    Check that protective stops last at least their dwell under clearance noise.

    Clearance noise around the stop distance (sensor noise on a slow reach) makes the stop
    chatter without a dwell; with it every stop lasts at least the dwell.
    """
    rng = np.random.default_rng(3)
    dt = 0.002
    clearance = 0.045 + 0.012 * rng.standard_normal(5000)       # 10 s around d_stop + hysteresis
    runs = {}
    for dwell in (0.0, 0.5):
        p = ControllerParameters(ssm_stop_dwell=dwell)
        state, lengths, current = RUNNING, [], 0
        for d in clearance:
            _, state = speed_separation(float(d), state, p)
            if state.protective_stop:
                current += 1
                assert state.stop_elapsed == pytest.approx(current * dt)
            elif current:
                lengths.append(current)
                current = 0
        runs[dwell] = lengths
    assert len(runs[0.0]) > 50 and min(runs[0.0]) < 10           # chatter without a dwell
    assert runs[0.5] and min(runs[0.5]) >= round(0.5 / dt)
    assert len(runs[0.5]) < len(runs[0.0]) / 5


def random_segment_and_side(model, rng):
    """
    Return a random pose, one of its segments and a random direction perpendicular to it.

    A random pose (0.8 of the joint ranges), one of its segments i >= 2, the segment's (start,
    end, radius), unit axis, a random unit direction perpendicular to it, and its middle.
    """
    q = model.random_configuration(rng) * 0.8
    skeleton = model.skeleton(q)
    i = int(rng.integers(2, len(model.segment_radii)))
    a, b, r = skeleton.start[i], skeleton.end[i], model.segment_radii[i]
    axis = (b - a) / np.linalg.norm(b - a)
    side = np.cross(axis, rng.normal(size=3))
    side /= np.linalg.norm(side)
    return q, skeleton, i, (a, b, r), axis, side, 0.5 * (a + b)


@pytest.mark.parametrize('envelope', ['assumed capsule', 'box'])
def test_a_segment_inside_an_assumed_capsule_is_pushed_away_from_what_is_seen(model, envelope):
    """
    Check that a segment inside an assumed capsule is pushed away from what is seen.

    A segment inside an assumed capsule (what a person may hide behind themselves, or the
    arm may hide of them) or inside a bounding box, whose axis lies on the far side from the
    person seen beside it: the envelope's normal points at the person (the box's nearest face
    is the person's side). The direction comes from the nearest seen capsule, so the push takes
    the segment away from the person; the clearance stays the envelope's. Brute force: the seen
    capsule's distance before and after the step.
    """
    params = ControllerParameters(ssm_enabled=False)
    controller = controller_for(model, params)
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(20):
        q, skeleton, i, (a, b, r), axis, side, middle = random_segment_and_side(model, rng)
        person = middle + side * (r + 0.10 + 0.03)              # seen, 10 cm beside the segment
        hidden = middle - side * 0.04                           # swallowing the segment
        if envelope == 'box':
            # the box's face on the person's side is 6 cm from the axis, its others >= 16 cm
            length = np.linalg.norm(b - a)
            third = np.cross(axis, side)
            primitives = PrimitiveSet(capsule_a=[person], capsule_b=[person],
                                      capsule_radius=[0.03], box_center=[middle - side * 0.10],
                                      box_rotation=[np.column_stack([axis, side, third])],
                                      box_half_extents=[[0.5 * length + 0.2, 0.16, 0.2]])
        else:
            primitives = PrimitiveSet(capsule_a=[person, hidden - 0.1 * axis],
                                      capsule_b=[person, hidden + 0.1 * axis],
                                      capsule_radius=[0.03, 0.12], capsule_assumed=[False, True])
        found = geometry.segments_vs_primitives(skeleton.start, skeleton.end, model.segment_radii,
                                                primitives)
        if found.clearance[i, 1] >= found.clearance[i, 0] or np.linalg.norm(
                model.point_jacobian(q, int(model.segment_link_indices[i]), middle)) < 0.1:
            continue                                            # the segment can move
        assert found.normal[i, 1] @ side > 0.9  # the envelope pushes towards the person
        goal = np.asarray(model.tool_point(q), dtype=np.float64)        # no task force
        q_next, diag, _ = controller.step(q, np.zeros(7), goal, primitives)
        assert diag.nearest_primitive[i] == 1 \
            and diag.clearance[i] == pytest.approx(found.clearance[i, 1], abs=1e-9)
        after = model.skeleton(q_next)
        before_seen = geometry.segment_capsule(a, b, person, person, 0.03)[0]
        after_seen = geometry.segment_capsule(after.start[i], after.end[i], person, person,
                                              0.03)[0]
        assert after_seen > before_seen
        checked += 1
    assert checked >= 8


def test_a_stopped_arm_inside_a_shadow_evades_from_the_person_it_sees(model):
    """
    Mechanism (campaign seed 80).

    a person at the pedestal, the arm inside their occlusion shadow (assumed capsules) with the
    person seen beside it. The direction away from the seen person goes deeper into the shadow, so
    a guard measured against the shadow rejected every step and the arm held for five seconds until
    a hidden arm came in. The guard now measures such a segment against what is seen: the stopped
    arm moves, and no segment comes nearer to the seen person than the stop's release distance,
    none inside it nearer at all (brute force, core/geometry/distance).
    """
    p = ControllerParameters(ssm_stop_dwell=10.0)
    controller = MveeController(model, p)
    rng = np.random.default_rng(23)
    moved = away = tried = 0
    for _ in range(40):
        q, skeleton, i, (a, b, r), axis, side, middle = random_segment_and_side(model, rng)
        if np.linalg.norm(
                model.point_jacobian(q, int(model.segment_link_indices[i]), middle)) < 0.1:
            continue
        person = middle + side * (r + 0.06 + 0.03)              # seen, 6 cm beside the segment
        shadow = middle - side * 0.05                           # its axis beyond the segment
        primitives = PrimitiveSet(capsule_a=[person, shadow - 0.3 * axis],
                                  capsule_b=[person, shadow + 0.3 * axis],
                                  capsule_radius=[0.03, 0.15], capsule_assumed=[False, True])
        seen = PrimitiveSet(capsule_a=[person], capsule_b=[person], capsule_radius=[0.03])
        goal = np.asarray(model.tool_point(q), dtype=np.float64)
        q_next, diag, state = controller.step(q, np.zeros(7), goal, primitives, None, 0.0,
                                              ControllerState(True, 0.0))
        assert state.protective_stop
        if diag.nearest_primitive[i] != 1:
            continue
        before = geometry.segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                                 seen).minimum()[0]
        after_skeleton = model.skeleton(q_next)
        after = geometry.segments_vs_primitives(after_skeleton.start, after_skeleton.end,
                                                after_skeleton.radius, seen).minimum()[0]
        # no segment comes nearer to the seen person than the stop's release distance, and none
        # inside it nearer at all
        release = p.ssm_stop_distance + p.ssm_hysteresis
        band = before < p.ssm_slow_distance
        assert np.all(after[band] >= np.minimum(before[band], release) - 1e-4)
        tried += 1
        moved += bool(np.any(q_next != q))
        away += bool(after[i] > before[i])
    # every stopped arm moves (before the seen-only guard: 10 of 40 moved, and away); the segment
    # beside the person moves away from them where the stop is about it, and may otherwise give
    # up some of its 6 cm while the segments deeper in the shadow get out (38 of 40 move away)
    assert tried >= 20 and moved == tried and away >= tried // 2, (moved, away, tried)


def test_stopped_arm_evades_where_the_push_alone_would_freeze(model):
    """
    Check that a stopped arm evades where the push alone would freeze.

    Mechanism: inside a crowd or an occlusion shadow every halving of the weighted push
    brought some guarded segment nearer, so the arm held while a hand came in (campaign seed
    37). Then the escape step must move the arm, no guarded segment nearer and every movable
    segment in the band farther (brute-force distances of core/geometry/distance).
    """
    p = ControllerParameters(ssm_stop_dwell=10.0)
    controller = MveeController(model, p)
    rng = np.random.default_rng(5)
    escaped = 0
    for _ in range(300):
        q = model.random_configuration(rng) * 0.9
        primitives = random_scene(rng, n_capsules=6, n_boxes=1)
        ref = reference_step(model, p, q, np.zeros(7), PAPER_GOAL, primitives, None, 0.0, True)
        if ref['evasion'] not in ('escape', 'retreat'):
            continue
        q_next, diag, state = controller.step(q, np.zeros(7), PAPER_GOAL, primitives, None, 0.0,
                                              ControllerState(True, 0.0))
        np.testing.assert_allclose(q_next, ref['q_next'], rtol=0, atol=1e-12)
        assert state.protective_stop and np.any(q_next != q)
        before, after = model.skeleton(q), model.skeleton(q_next)
        d0 = geometry.segments_vs_primitives(before.start, before.end, before.radius,
                                             primitives).minimum()[0]
        d1 = geometry.segments_vs_primitives(after.start, after.end, after.radius,
                                             primitives).minimum()[0]
        # the seen capsules (the scene's box is an envelope: measured before assumed)
        seen = PrimitiveSet(capsule_a=primitives.capsule_a, capsule_b=primitives.capsule_b,
                            capsule_radius=primitives.capsule_radius)
        s0 = geometry.segments_vs_primitives(before.start, before.end, before.radius,
                                             seen).minimum()[0]
        s1 = geometry.segments_vs_primitives(after.start, after.end, after.radius,
                                             seen).minimum()[0]
        band = d0 < p.ssm_slow_distance
        # nearest the box with a seen capsule in the band: guarded against what is seen; none
        # nearer than the stop's release distance, and none inside it nearer at all
        release = p.ssm_stop_distance + p.ssm_hysteresis
        by_seen = band & (d0 < s0) & (s0 < p.ssm_slow_distance)
        assert np.all(d1[band & ~by_seen] >= np.minimum(d0, release)[band & ~by_seen] - 1e-4)
        assert np.all(s1[by_seen] >= np.minimum(s0, release)[by_seen] - 1e-4)
        rates = np.einsum('si,sij->sj', diag.normal, diag.vee_jacobian)
        movable = band & (np.linalg.norm(rates, axis=1) >= p.ssm_min_mobility)
        # away from what is seen where something seen is near (the directions are the seen
        # capsules'); a segment only inside the box may lose a little to a capsule far off
        near_seen = movable & (s0 < p.ssm_slow_distance)
        threatened = np.where(by_seen, s0, d0) < release
        assert np.all(s1[near_seen & threatened] > s0[near_seen & threatened] - 1e-4)
        assert np.any(s1[movable] > s0[movable]) or np.any(d1[movable] > d0[movable])
        escaped += 1
    assert escaped >= 10, escaped


def test_a_stopped_link_outruns_a_person_slower_than_its_joints(model):
    """
    Mechanism (campaign seeds 137, 231, 255, ...).

    in a protective stop the weighted push took a link away at a third of what its joints allow
    (0.3 of 0.85 m/s) while a person walked into it at 0.64 m/s. A forearm-sized capsule (0.3 m,
    radius 5 cm) lying across a random side of a segment comes at it at 80 % of that point's escape
    speed (every joint at its limit in the helpful direction: the closed form the campaign judges
    contacts by) and must never touch the arm (true clearance from core/geometry/distance's brute
    force, the capsule where it really is). Before the fastest retreats one of these 25 touched (1
    cm deep); at 95 % of the escape speed 3 of 20 touched, up to 10 cm deep, and none with them.
    """
    p = ControllerParameters()
    controller = MveeController(model, p)
    dt = p.control_period
    rng = np.random.default_rng(21)
    radius, half_length = 0.05, 0.15
    trials, worst = 0, []
    while trials < 25:
        q = model.random_configuration(rng) * 0.5
        skeleton = model.skeleton(q)
        i = int(rng.integers(1, len(skeleton.radius)))
        axis = skeleton.end[i] - skeleton.start[i]
        side = np.cross(axis, rng.normal(size=3))
        side /= np.linalg.norm(side)
        point = skeleton.start[i] + rng.uniform(0.3, 1.0) * axis
        jacobian = model.point_jacobian(q, int(model.segment_link_indices[i]), point)
        escape = float(np.sum(np.abs(side @ jacobian) * model.joint_limits.velocity))
        if escape < 0.3:                               # near the base: too slow to be a fair test
            continue
        along = np.cross(side, rng.normal(size=3))
        along /= np.linalg.norm(along)
        centre = point + side * (skeleton.radius[i] + radius + 0.20)
        velocity = -0.8 * escape * side

        def capsule(t):
            c = centre + velocity * t
            return PrimitiveSet(capsule_a=(c - half_length * along)[None],
                                capsule_b=(c + half_length * along)[None],
                                capsule_radius=np.array([radius]))

        def clearance(q, t):
            s = model.skeleton(q)
            return geometry.segments_vs_primitives(s.start, s.end, s.radius,
                                                   capsule(t)).minimum()[0].min()

        if clearance(q, 0.0) < 0.15:
            continue                                   # another segment already nearer
        trials += 1
        qdot, state, lowest = np.zeros(7), RUNNING, math.inf
        for k in range(int(0.3 / np.linalg.norm(velocity) / dt)):  # until it would be 10 cm deep
            q_next, _, state = controller.step(q, qdot, PAPER_GOAL, capsule(k * dt),
                                               velocity[None], 0.0, state)
            qdot, q = (q_next - q) / dt, q_next
            lowest = min(lowest, clearance(q, (k + 1) * dt))
        worst.append(lowest)
    assert min(worst) > 0.0, np.round(worst, 3)


def test_the_kernel_outputs_are_named_in_the_order_the_diagnostics_take_them():
    from mvee_avoidance.core.control._mvee_kernels import KernelOutput
    assert KernelOutput._fields[2:28] == StepDiagnostics._fields[1:27]
    assert StepDiagnostics._fields[0] == KernelOutput._fields[1] == 'joint_step'
    # and a real step's diagnostics carry the kernel's values under those names
    model = ArmModel.from_urdf(default_urdf_path())
    params = ControllerParameters()
    controller = MveeController(model, params)
    q = np.array([0.1, 0.4, 0.0, -0.8, 0.0, 0.6, 0.0])
    obstacles = PrimitiveSet(capsule_a=[[0.3, 0.0, 0.3]], capsule_b=[[0.3, 0.0, 0.9]],
                             capsule_radius=[0.05])
    goal = model.tool_point(q) + [0.05, 0.0, 0.0]
    _, diagnostics, _ = controller.step(q, np.zeros(7), goal, obstacles)
    skeleton = model.skeleton(q)
    clearance = geometry.segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                                obstacles).clearance[:, 0]
    assert np.allclose(diagnostics.clearance, clearance)
    assert diagnostics.min_clearance == pytest.approx(clearance.min())
