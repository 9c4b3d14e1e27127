"""
Foundation benchmark (issue "Foundation"): the per-control-step geometry of the default arm.

Times, on one core, in one process:
  1. forward kinematics + the robot skeleton + every control-point Jacobian (one per segment,
     plus the tool) -- what the controller needs each step;
  2. the batched query "all 4 robot segments vs 10 primitives" (numba kernel);
  3. the same query as a plain per-pair Python loop over the scalar functions (the baseline);
and prints medians, p99 and the ratio of 3 to 2. Target: 2 under 50 microseconds median.

Usage: .venv/bin/python benchmarks/bench_foundation.py [--repeats N]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry import distance as geometry
from mvee_avoidance.core.geometry.kinematics import ArmModel


def timings_us(function, repeats: int) -> np.ndarray:
    for _ in range(min(200, repeats)):
        function()
    out = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter_ns()
        function()
        out[i] = (time.perf_counter_ns() - start) / 1e3
    return out


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def scene(rng, n_capsules: int = 6, n_boxes: int = 4) -> geometry.PrimitiveSet:
    """10 primitives around the arm's workspace, as a person would be modelled."""
    a = rng.uniform([-0.6, -0.9, -0.2], [0.6, 0.1, 1.0], size=(n_capsules, 3))
    b = a + rng.normal(scale=0.2, size=(n_capsules, 3))
    return geometry.PrimitiveSet(
        capsule_a=a, capsule_b=b, capsule_radius=rng.uniform(0.04, 0.15, n_capsules),
        box_center=rng.uniform([-0.6, -0.9, -0.2], [0.6, 0.1, 1.0], size=(n_boxes, 3)),
        box_rotation=np.array([random_rotation(rng) for _ in range(n_boxes)]),
        box_half_extents=rng.uniform(0.05, 0.3, size=(n_boxes, 3)),
        obstacle_id=np.r_[np.zeros(n_capsules, int), np.arange(n_boxes) + 1])


def per_pair_loop(start, end, radius, primitives: geometry.PrimitiveSet) -> np.ndarray:
    """Compute the baseline: the clearances with one scalar call per (segment, primitive) pair."""
    out = np.empty((len(radius), len(primitives)))
    for i in range(len(radius)):
        for j in range(primitives.n_capsules):
            out[i, j] = geometry.segment_capsule(start[i], end[i], primitives.capsule_a[j],
                                                 primitives.capsule_b[j],
                                                 primitives.capsule_radius[j])[0] - radius[i]
        for j in range(primitives.n_boxes):
            out[i, primitives.n_capsules + j] = geometry.segment_box(
                start[i], end[i], primitives.box_center[j], primitives.box_rotation[j],
                primitives.box_half_extents[j])[0] - radius[i]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repeats', type=int, default=20000)
    options = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    rng = np.random.default_rng(0)
    model = ArmModel.from_urdf(default_urdf_path())
    q = model.random_configuration(rng)
    primitives = scene(rng)
    skeleton = model.skeleton(q)
    geometry.warm_up()

    def kinematics_step():
        fk = model.forward(q)
        sk = model.skeleton(fk)
        points = np.vstack([0.5 * (sk.start + sk.end), fk.tool_point[None]])
        links = np.r_[sk.link_index, 7]
        return model.point_jacobians(fk, links, points)

    def batched():
        return geometry.segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                               primitives)

    def looped():
        return per_pair_loop(skeleton.start, skeleton.end, skeleton.radius, primitives)

    np.testing.assert_allclose(batched().clearance, looped(), atol=1e-12)
    kin = timings_us(kinematics_step, options.repeats)
    fast = timings_us(batched, options.repeats)
    slow = timings_us(looped, max(200, options.repeats // 50))
    both = timings_us(lambda: (kinematics_step(), batched()), options.repeats)
    n_seg, n_prim = len(skeleton.radius), len(primitives)
    print(f'default arm: {n_seg} segments x {n_prim} primitives '
          f'({primitives.n_capsules} capsules, {primitives.n_boxes} boxes), one core')
    print(f'{"what":<52}{"median us":>11}{"p99 us":>9}')
    for name, t in [('FK + skeleton + all 5 control-point Jacobians', kin),
                    ('batched segments_vs_primitives (numba)', fast),
                    ('FK + Jacobians + batched query (one step)', both),
                    ('per-pair Python loop (baseline)', slow)]:
        print(f'{name:<52}{np.median(t):>11.1f}{np.percentile(t, 99):>9.1f}')
    ratio = np.median(slow) / np.median(fast)
    print(f'speed-up of the batched query over the per-pair loop: {ratio:.0f}x')
    target = 50.0
    verdict = 'met' if np.median(fast) < target else 'NOT met'
    print(f'target: batched query < {target:.0f} us median -> {verdict}')


if __name__ == '__main__':
    main()
