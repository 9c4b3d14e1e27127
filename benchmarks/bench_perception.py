"""Per-frame cost of the perception pipeline on 640x480 simulated frames, one core.

Frames come from the simulator (paper scenario, one person; or three people: paper, walk and
reach), with the arm moving so that the self-filter works, and the background learned from
the scene without people. Frames are rendered first; only PerceptionPipeline.process is timed.
Prints the median and p99 of every stage and of the total, and, as a baseline in the same
process, the pixel classification done the plain numpy way (full-frame back-projection, then
the tests) against the fused kernel on the same frames.

Targets (issue "Perception"): total <= 10 ms median and <= 20 ms p99 per frame on one core.

Usage: .venv/bin/python benchmarks/bench_perception.py [--frames 150]
"""
import argparse
import os
import time

import cv2
import numpy as np

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.camera import CameraExtrinsics, CameraIntrinsics, back_project
from mvee_avoidance.core.kinematics import ArmModel
from mvee_avoidance.core.perception import STAGES, PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.segmentation import as_robot_segments, classify_pixels
from mvee_avoidance.sim.config import load_sim_config
from mvee_avoidance.sim.world import SimWorld

TARGET_MEDIAN, TARGET_P99 = 10e-3, 20e-3
Q_GOAL = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.6, 0.0])


def one_core():
    """Pin the process to one CPU and OpenCV to one thread; returns the CPU used."""
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    return cpu


def render_frames(scenarios, n_frames, start_time):
    """Background frames of the empty scene and n_frames of the scenario, with arm skeletons."""
    config = load_sim_config(overrides={'scenario': {'name': scenarios}})
    model = ArmModel.from_urdf(default_urdf_path())
    empty = SimWorld(config, people=[])
    background = []
    for _ in range(10):
        empty.step(8)
        background.append(empty.render().depth_m)
    camera = empty.cameras[0]
    intrinsics = CameraIntrinsics.from_matrix(camera.K, camera.intrinsics.width, camera.intrinsics.height)
    extrinsics = CameraExtrinsics.from_pose(camera.position, camera.quaternion)
    empty.close()
    world = SimWorld(config, start_time=start_time)
    frames = []
    for k in range(n_frames):
        world.set_joint_positions(Q_GOAL * min(1.0, k / n_frames))
        world.step(8)
        frame = world.render()
        frames.append((frame.depth_m, frame.stamp, model.skeleton(world.joint_positions()),
                       int(np.count_nonzero(frame.instances))))
    world.close()
    return intrinsics, extrinsics, background, frames


def numpy_classification(depth, intrinsics, extrinsics, params, background, robot):
    """Baseline: back-project every pixel (float64), then the same tests with numpy."""
    points = back_project(depth, intrinsics, extrinsics)
    valid = (depth >= params.min_depth) & (depth <= params.max_depth)
    foreground = valid & ~(np.isfinite(background) & (depth >= background - params.background_margin))
    lo, hi = np.array(params.workspace_min), np.array(params.workspace_max)
    inside = foreground & np.all((points >= lo) & (points <= hi), axis=2)
    start, end, radius = as_robot_segments(robot)
    candidates = points[inside]
    keep = np.ones(len(candidates), dtype=bool)
    for a, b, r in zip(start, end, radius):
        axis = b - a
        t = np.clip((candidates - a) @ axis / (axis @ axis), 0.0, 1.0)
        near = np.linalg.norm(candidates - a - t[:, None] * axis, axis=1) <= r + params.self_filter_margin
        keep &= ~near
    mask = np.zeros(depth.shape, dtype=bool)
    mask[inside] = keep
    return mask


def percentile_row(name, values):
    values = np.asarray(values) * 1e3
    return f'  {name:<13} median {np.median(values):7.3f} ms   p99 {np.percentile(values, 99):7.3f} ms'


def run(label, scenarios, n_frames, start_time):
    intrinsics, extrinsics, background, frames = render_frames(scenarios, n_frames, start_time)
    params = PerceptionParameters.defaults()
    pipeline = PerceptionPipeline(intrinsics, extrinsics, params)
    for depth in background:
        pipeline.process(depth, 0.0)
    for depth, stamp, skeleton, _ in frames[:5]:           # warm-up (numba cache load)
        pipeline.process(depth, stamp - 1000.0, skeleton)
    pipeline.reset_tracks()
    timings, wall, obstacles, capsules = [], [], [], []
    for depth, stamp, skeleton, _ in frames:
        t0 = time.perf_counter()
        result = pipeline.process(depth, stamp, skeleton)
        wall.append(time.perf_counter() - t0)
        timings.append(result.timings)
        obstacles.append(len(result.obstacles))
        capsules.append(result.primitives.n_capsules)
    person_px = np.median([f[3] for f in frames])
    print(f'{label}: {len(frames)} frames 640x480, median {person_px:.0f} person pixels, '
          f'median {np.median(obstacles):.0f} obstacles, {np.median(capsules):.0f} capsules '
          f'(max {max(capsules)})')
    for stage in STAGES:
        print(percentile_row(stage, [t[stage] for t in timings]))
    print(percentile_row('total', [t['total'] for t in timings]))
    print(percentile_row('process()', wall))
    median, p99 = np.median(wall), np.percentile(wall, 99)
    print(f'  targets: median <= 10 ms: {"met" if median <= TARGET_MEDIAN else "MISSED"} '
          f'({median / TARGET_MEDIAN:.2f} of it); p99 <= 20 ms: '
          f'{"met" if p99 <= TARGET_P99 else "MISSED"} ({p99 / TARGET_P99:.2f} of it)')
    # Baseline: the pixel tests the plain numpy way vs the fused kernel, same frames.
    bg = pipeline.background.depth
    fused, plain = [], []
    for depth, _, skeleton, _ in frames[:40]:
        t0 = time.perf_counter()
        classify_pixels(depth, intrinsics, extrinsics, params.min_depth, params.max_depth,
                        params.workspace_min, params.workspace_max, bg, params.background_margin,
                        skeleton, params.self_filter_margin, params.depth_edge_threshold)
        t1 = time.perf_counter()
        numpy_classification(depth, intrinsics, extrinsics, params, bg, skeleton)
        t2 = time.perf_counter()
        fused.append(t1 - t0)
        plain.append(t2 - t1)
    print(f'  pixel tests: fused kernel median {np.median(fused) * 1e3:.3f} ms, numpy baseline '
          f'{np.median(plain) * 1e3:.3f} ms (without depth edges): {np.median(plain) / np.median(fused):.1f}x')
    return median, p99


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=150)
    args = parser.parse_args()
    cpu = one_core()
    print(f'bench_perception: pinned to CPU {cpu}, OpenCV threads 1, numba single-threaded')
    run('one person (paper scenario from 22 s)', ['paper'], args.frames, 22.0)
    run('three people (paper, walk, reach from 22 s)', ['paper', 'walk', 'reach'], args.frames, 22.0)


if __name__ == '__main__':
    main()
