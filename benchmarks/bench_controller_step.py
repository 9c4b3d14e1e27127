"""
Median and p99 of one full control step (FK, all distances, forces, Jacobians, update).

Run: .venv/bin/python benchmarks/bench_controller_step.py [--repetitions N]

Scene: the default arm (4 skeleton segments) against 10 moving primitives (6 capsules, two of
them spheres, and 4 boxes) around it, some within the safety index, obstacle data 20 ms old (so
every step predicts the primitives), joint velocities non-zero. Timed in the same process:

- the MVEE step three ways: ``mvee_step`` (pure function, validated), ``MveeController.step``
  (validated) and ``MveeController.step_unchecked`` (the node's fast path);
- its parts: forward kinematics, skeleton, prediction + batched distances, the control kernel;
- the APF baseline's step (same interface);
- a baseline written without the kernels: the same law in plain numpy with the distances from
  a per-pair Python loop over the scalar geometry functions (checked to give the same q_next).

The process is pinned to one core. Target: one step <= 100 us median.
"""
import argparse
import gc
import os
import time

import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.demo_scene import PAPER_GOAL
from mvee_avoidance.core.control import _mvee_kernels as kernels
from mvee_avoidance.core.geometry import _distance_kernels as _geometry_kernels
from mvee_avoidance.core.geometry import distance as geometry
from mvee_avoidance.core.control.apf import ApfController
from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.control.mvee import MveeController, mvee_step
from mvee_avoidance.core.control.safety import RUNNING

TARGET_US = 100.0


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0.0:
        q[:, 0] = -q[:, 0]
    return q


def scene(model, seed=0):
    """
    Arm state, goal and 10 moving primitives with the nearest 5 ..

    15 cm from the arm: inside the safety index and the slow-down band, outside the protective
    stop.
    """
    rng = np.random.default_rng(seed)
    q = np.array([-0.9, 0.5, -0.6, 1.0, 0.1, 0.3, 0.0])
    qdot = rng.normal(scale=0.3, size=7)
    goal = np.array(PAPER_GOAL)
    skeleton = model.skeleton(q)
    while True:
        anchors = skeleton.points[rng.integers(1, len(skeleton.points), size=10)]
        directions = rng.normal(size=(10, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        centers = anchors + rng.uniform(0.2, 0.6, size=(10, 1)) * directions
        axes = rng.normal(size=(6, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        lengths = np.array([0.3, 0.5, 0.4, 0.2, 0.0, 0.0])[:, None]      # the last two are spheres
        primitives = geometry.PrimitiveSet(
            capsule_a=centers[:6] - 0.5 * lengths * axes,
            capsule_b=centers[:6] + 0.5 * lengths * axes,
            capsule_radius=rng.uniform(0.04, 0.12, 6), box_center=centers[6:],
            box_rotation=np.array([random_rotation(rng) for _ in range(4)]),
            box_half_extents=rng.uniform(0.03, 0.12, size=(4, 3)))
        clearance = geometry.segments_vs_primitives(skeleton.start, skeleton.end,
                                                    model.segment_radii, primitives).clearance
        if 0.05 <= clearance.min() <= 0.15 and np.count_nonzero(clearance.min(axis=1) < 0.25) >= 2:
            break
    velocity = rng.normal(scale=0.3, size=(10, 3))
    return q, qdot, goal, primitives, velocity, 0.02


def plain_step(model, p, q, qdot, goal, primitives, velocity, age):
    """Run the MVEE step without the kernels: numpy, a per-pair Python loop for the distances."""
    dt = 1.0 / p.control_rate
    shift = velocity * min(age, p.prediction_max_age)
    nc = primitives.n_capsules
    fk = model.forward(q)
    skeleton = model.skeleton(fk)
    tool = fk.tool_point
    n_seg = skeleton.start.shape[0]
    nearest = []
    for i in range(n_seg):
        best = None
        for j in range(len(primitives)):
            if j < nc:
                d, x, o, n = geometry.segment_capsule(skeleton.start[i], skeleton.end[i],
                                                      primitives.capsule_a[j] + shift[j],
                                                      primitives.capsule_b[j] + shift[j],
                                                      primitives.capsule_radius[j],
                                                      return_normal=True)
            else:
                d, x, o, n = geometry.segment_box(skeleton.start[i], skeleton.end[i],
                                                  primitives.box_center[j - nc] + shift[j],
                                                  primitives.box_rotation[j - nc],
                                                  primitives.box_half_extents[j - nc],
                                                  return_normal=True)
            d -= model.segment_radii[i]
            if best is None or d < best[0]:
                best = (d, x, n, j)
        nearest.append(best)
    d = np.array([entry[0] for entry in nearest])
    x = np.array([entry[1] for entry in nearest])
    n = np.array([entry[2] for entry in nearest])
    v = np.einsum('ij,ij->i', velocity[[entry[3] for entry in nearest]], n)
    d_eff = d - p.approach_horizon * np.clip(v, -p.recede_speed_max, p.approach_speed_max)
    with np.errstate(over='ignore'):
        f = np.where(d_eff < p.safety_index,
                     p.repulsion_max / (1 + np.exp(
                         (2 * d_eff / p.safety_index - 1) * p.repulsion_steepness)), 0.0)
    g = goal - tool
    g_norm = np.linalg.norm(g)
    b = np.cross(n, [0.0, 0.0, 1.0])
    vertical = np.linalg.norm(b, axis=1) < 1e-3
    b[vertical] = np.cross(n[vertical], [1.0, 0.0, 0.0])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    w = g - np.einsum('ij,j->i', n, g)[:, None] * n + p.tangential_bias * g_norm * b
    t = w / np.maximum(np.linalg.norm(w, axis=1), p.tangential_smoothing * g_norm)[:, None]
    force = f[:, None] * n + p.tangential_gain * min(1.0,
                                                     g_norm / p.goal_tolerance) * f[:, None] * t
    sums = np.abs(force).sum(axis=0)
    weight = np.divide(np.abs(force), sums, out=np.zeros_like(force), where=sums > 0)
    jac = model.point_jacobians(fk, model.segment_link_indices, x)
    force_jacobian = np.einsum('il,ilk->lk', weight, jac)
    resultant = force.sum(axis=0)
    reaction = resultant - p.reaction_damping * force_jacobian @ qdot if np.any(resultant) \
        else np.zeros(3)
    jac_e = model.tool_jacobian(fk)
    attraction = p.attraction_gain * g
    norm = np.linalg.norm(attraction)
    if norm > p.attraction_max:
        attraction *= p.attraction_max / norm
    task = attraction - p.task_damping * jac_e @ qdot
    pinv = jac_e.T @ np.linalg.inv(jac_e @ jac_e.T + p.posture_damping ** 2 * np.eye(3))
    posture = p.posture_gain * (np.eye(7) - pinv @ jac_e) @ (np.array(p.posture) - q)
    d_min = d.min()
    scale = min(
        max((d_min - p.ssm_stop_distance) / (p.ssm_slow_distance - p.ssm_stop_distance), 0.0), 1.0)
    if d_min < p.ssm_stop_distance:                 # protective stop (from a running state)
        return q.copy()
    tau = scale * (jac_e.T @ task + posture) + force_jacobian.T @ reaction
    dq_max = model.joint_limits.velocity * p.velocity_limit_scale * dt
    dq = p.step_gain * tau
    dq *= min(1.0, float(np.min(dq_max / np.maximum(np.abs(dq), 1e-300))))
    lo, hi = (model.joint_limits.lower + p.joint_limit_margin,
              model.joint_limits.upper - p.joint_limit_margin)
    return q + np.clip(np.clip(q + dq, lo, hi) - q, -dq_max, dq_max)


def timed(function, repetitions):
    samples = np.empty(repetitions, dtype=np.int64)
    gc.disable()
    try:
        for k in range(repetitions):
            start = time.perf_counter_ns()
            function()
            samples[k] = time.perf_counter_ns() - start
    finally:
        gc.enable()
    return np.median(samples) / 1e3, np.percentile(samples, 99) / 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repetitions', type=int, default=20000, help='timed calls per variant')
    args = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    model = ArmModel.from_urdf(default_urdf_path())
    params = ControllerParameters()
    controller = MveeController(model, params)
    apf = ApfController(model, params)
    start = time.perf_counter()
    controller.warm_up()
    apf.warm_up()
    print(f'warm-up (numba compile or cache load): {time.perf_counter() - start:.2f} s')

    q, qdot, goal, primitives, velocity, age = scene(model)
    q_next, diag, _ = controller.step(q, qdot, goal, primitives, velocity, age)
    reference = plain_step(model, params, q, qdot, goal, primitives, velocity, age)
    difference = np.abs(q_next - reference).max()
    print(f'scene: {model.n_segments} segments x {len(primitives)} primitives (6 capsules incl. 2 '
          'spheres, 4 boxes), '
          f'moving, data {age * 1e3:.0f} ms old; clearances {diag.clearance.round(3).tolist()} m, '
          f'{int(np.count_nonzero(diag.repulsion))} segments repelled; speed scale '
          f'{diag.speed_scale:.2f}; kernel vs plain numpy q_next max diff {difference:.1e} rad')
    assert difference < 1e-12, difference

    # The parts of the fast path, with the inputs each one needs.
    fk = model.forward(q)
    skeleton = model.skeleton(fk)
    seg_start, seg_end = np.array(skeleton.start), np.array(skeleton.end)
    radius = np.array(model.segment_radii)
    shape = (model.n_segments, len(primitives))
    outputs = [np.empty(shape), np.empty(shape + (3,)), np.empty(shape + (3,)),
               np.empty(shape + (3,))]

    def distances():
        a, b, c = kernels.predict_primitives(primitives.capsule_a, primitives.capsule_b,
                                             primitives.box_center, velocity, age)
        _geometry_kernels.segments_vs_primitives_kernel(
            seg_start, seg_end, radius, a, b, primitives.capsule_radius, c,
            primitives.box_rotation, primitives.box_half_extents, *outputs)

    distances()
    # the kernel's arguments as step_unchecked passes them (segment approach speeds zero, the
    # obstacle age, no protective stop running)
    kernel_args = (np.array(fk.joint_positions), np.array(fk.joint_axes), np.array(fk.tool_point),
                   seg_start,
                   seg_end, np.asarray(model.segment_link_indices, dtype=np.int64), *outputs,
                   velocity,
                   np.zeros(len(model.segment_link_indices)), float(age), q, qdot, goal,
                   controller._q_lo,
                   controller._q_hi, controller._dq_max, controller._posture, controller._prm,
                   False, 0.0)

    variants = [
        ('mvee_step (pure function, validated)',
         lambda: mvee_step(model, q, qdot, goal, primitives, velocity, params, RUNNING, age)),
        ('MveeController.step (validated)',
         lambda: controller.step(q, qdot, goal, primitives, velocity, age, RUNNING)),
        ('MveeController.step_unchecked (node path)',
         lambda: controller.step_unchecked(q, qdot, goal, primitives, velocity, age, RUNNING)),
        ('  part: forward kinematics', lambda: model.forward(q)),
        ('  part: skeleton', lambda: model.skeleton(fk)),
        ('  part: prediction + batched distances', distances),
        ('  part: control kernel (forces, Jacobians, torque, update)',
         lambda: kernels.mvee_kernel(*kernel_args)),
        ('ApfController.step_unchecked (baseline law)',
         lambda: apf.step_unchecked(q, qdot, goal, primitives, velocity, age, RUNNING)),
    ]
    results = {}
    for name, function in variants:
        timed(function, 500)                                   # warm-up
        results[name] = timed(function, args.repetitions)
    plain_reps = max(args.repetitions // 100, 30)
    timed(lambda: plain_step(model, params, q, qdot, goal, primitives, velocity, age), 10)
    plain = timed(lambda: plain_step(model, params, q, qdot, goal, primitives, velocity, age),
                  plain_reps)

    fast = results['MveeController.step_unchecked (node path)'][0]
    print(f'{"variant":60s} {"median us":>10s} {"p99 us":>10s}')
    for name, (median, p99) in results.items():
        print(f'{name:60s} {median:10.1f} {p99:10.1f}')
    print(f'{"plain numpy + per-pair Python distance loop (baseline)":60s} {plain[0]:10.1f} '
          f'{plain[1]:10.1f}   ({plain_reps} calls)')
    print(f'speed-up of the node path over the plain baseline: {plain[0] / fast:.1f}x; '
          'APF / MVEE step: '
          f'{results["ApfController.step_unchecked (baseline law)"][0] / fast:.2f}')
    validated = results['mvee_step (pure function, validated)'][0]
    verdict = 'met' if validated <= TARGET_US else 'MISSED'
    print(f'target one step <= {TARGET_US:.0f} us median: {verdict} '
          f'(validated {validated:.1f} us, node path {fast:.1f} us; {1e6 / fast:.0f} steps/s '
          'possible)')


if __name__ == '__main__':
    main()
