"""
Median time of the batched segment-vs-primitive query against a per-pair Python loop.

Run: .venv/bin/python benchmarks/bench_distances.py [--repetitions N]

The query is 4 robot segments (an arm-like chain) against 10 primitives (6 capsules, two of
them spheres, and 4 boxes) placed around the arm so that separated, touching-close and
penetrating pairs all occur. Baselines, in the same process and on the same input:
- the public scalar functions (segment_capsule / segment_box, which validate their input) in
  a plain Python loop over the 40 pairs;
- the same loop over their unvalidated internals, so the ratio is not all input checking.
The process is pinned to one core. Target: batched query < 50 microseconds median.
"""
import argparse
import os
import time

import numpy as np

from mvee_avoidance.core.geometry import distance as geometry

TARGET_US = 50.0


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0.0:
        q[:, 0] = -q[:, 0]
    return q


def scene(seed=0):
    rng = np.random.default_rng(seed)
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.34], [0.0, -0.2, 0.65],
                       [0.0, -0.45, 0.55], [0.0, -0.6, 0.45]])
    seg_start, seg_end = joints[:-1], joints[1:]
    seg_radius = np.array([0.08, 0.07, 0.06, 0.05])
    centers = rng.uniform([-0.5, -0.9, 0.0], [0.5, 0.2, 1.0], size=(10, 3))
    directions = rng.normal(size=(6, 3))
    lengths = np.array([0.3, 0.5, 0.4, 0.2, 0.0, 0.0])        # the last two are spheres
    capsule_a = centers[:6] - 0.5 * lengths[:, None] * directions / np.linalg.norm(
        directions, axis=1, keepdims=True)
    capsule_b = 2 * centers[:6] - capsule_a
    primitives = geometry.PrimitiveSet(
        capsule_a=capsule_a, capsule_b=capsule_b, capsule_radius=rng.uniform(0.05, 0.2, 6),
        box_center=centers[6:], box_rotation=np.array([random_rotation(rng) for _ in range(4)]),
        box_half_extents=rng.uniform(0.05, 0.3, size=(4, 3)),
        obstacle_id=np.array([0, 0, 0, 1, 1, 2, 3, 3, 4, 5]))
    return seg_start, seg_end, seg_radius, primitives


def loop_public(seg_start, seg_end, seg_radius, primitives):
    n_segments, n_primitives = seg_start.shape[0], len(primitives)
    clearance = np.empty((n_segments, n_primitives))
    robot_point = np.empty((n_segments, n_primitives, 3))
    obstacle_point = np.empty((n_segments, n_primitives, 3))
    normal = np.empty((n_segments, n_primitives, 3))
    nc = primitives.n_capsules
    for i in range(n_segments):
        for j in range(n_primitives):
            if j < nc:
                d, x, y, n = geometry.segment_capsule(
                    seg_start[i], seg_end[i], primitives.capsule_a[j], primitives.capsule_b[j],
                    primitives.capsule_radius[j], return_normal=True)
            else:
                d, x, y, n = geometry.segment_box(
                    seg_start[i], seg_end[i], primitives.box_center[j - nc],
                    primitives.box_rotation[j - nc], primitives.box_half_extents[j - nc],
                    return_normal=True)
            clearance[i, j] = d - seg_radius[i]
            robot_point[i, j], obstacle_point[i, j], normal[i, j] = x, y, n
    return clearance, robot_point, obstacle_point, normal


def loop_internal(seg_start, seg_end, seg_radius, primitives):
    """Return the same loop without input validation (the reference algorithms only)."""
    n_segments, n_primitives = seg_start.shape[0], len(primitives)
    clearance = np.empty((n_segments, n_primitives))
    nc = primitives.n_capsules
    for i in range(n_segments):
        p, q = seg_start[i], seg_end[i]
        for j in range(nc):
            a, b = primitives.capsule_a[j], primitives.capsule_b[j]
            d, x, y = geometry._segment_segment(p, q, a, b)
            geometry._capsule_direction(x - y, q - p, b - a)
            clearance[i, j] = d - primitives.capsule_radius[j] - seg_radius[i]
        for j in range(primitives.n_boxes):
            c, rot = primitives.box_center[j], primitives.box_rotation[j]
            d = geometry._segment_box_local(rot.T @ (p - c), rot.T @ (q - c),
                                            primitives.box_half_extents[j])[0]
            clearance[i, nc + j] = d - seg_radius[i]
    return clearance


def median_us(function, args, repetitions):
    samples = np.empty(repetitions, dtype=np.int64)
    for k in range(repetitions):
        start = time.perf_counter_ns()
        function(*args)
        samples[k] = time.perf_counter_ns() - start
    return np.median(samples) / 1e3, np.percentile(samples, 99) / 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repetitions', type=int, default=20000,
                        help='timed calls of the batched query (the loops get 1/50 of them)')
    args = parser.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    inputs = scene()
    start = time.perf_counter()
    geometry.warm_up()
    print(f'first batched call (numba import + JIT compile, or cache load): '
          f'{time.perf_counter() - start:.2f} s')

    batched = geometry.segments_vs_primitives(*inputs)
    reference = loop_public(*inputs)
    worst = max(np.abs(batched.clearance - reference[0]).max(),
                np.abs(batched.robot_point - reference[1]).max(),
                np.abs(batched.obstacle_point - reference[2]).max(),
                np.abs(batched.normal - reference[3]).max())
    clearance = batched.clearance
    print(f'scene: 4 segments x {len(inputs[3])} primitives (6 capsules incl. 2 spheres, '
          f'4 boxes); clearances {clearance.min():.3f} .. {clearance.max():.3f} m, '
          f'{int((clearance < 0).sum())} pairs overlapping; batched vs loop max diff {worst:.1e}')

    for function, reps in ((geometry.segments_vs_primitives, 2000),
                           (loop_public, 50), (loop_internal, 50)):
        median_us(function, inputs, reps)                  # warm-up
    batched_us, batched_p99 = median_us(geometry.segments_vs_primitives, inputs, args.repetitions)
    loop_reps = max(args.repetitions // 50, 20)
    public_us, _ = median_us(loop_public, inputs, loop_reps)
    internal_us, _ = median_us(loop_internal, inputs, loop_reps)

    print(f'batched segments_vs_primitives: median {batched_us:8.1f} us   '
          f'(p99 {batched_p99:.1f} us, {args.repetitions} calls)')
    print(f'per-pair loop, public functions: median {public_us:8.1f} us   '
          f'ratio {public_us / batched_us:6.1f}x')
    print(f'per-pair loop, no validation:    median {internal_us:8.1f} us   '
          f'ratio {internal_us / batched_us:6.1f}x')
    verdict = 'met' if batched_us < TARGET_US else 'NOT met'
    print(f'target < {TARGET_US:.0f} us median for the batched query: {verdict}')


if __name__ == '__main__':
    main()
