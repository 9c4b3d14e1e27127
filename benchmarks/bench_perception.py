"""
Time the perception pipeline per frame on one core, against a baseline in the same process.

Real 640x480 sensor frames and simulator frames, each processed by this tree's pipeline and by
the pipeline of a baseline commit, interleaved.

Baseline: the package as of commit c836b88 by default (``--baseline COMMIT``; before the
"fastperc" work; 5b0cd51 was the baseline of the earlier rows of docs/benchmarks.md):
``git archive COMMIT mvee_avoidance config urdf``,
extracted into a temporary folder with every ``mvee_avoidance`` import rewritten to
``mvee_baseline``, so that both import side by side). Both pipelines get the same frames,
interleaved frame by frame so that the load of the shared machine hits both alike.

* Real frames: test/data/real_depth (README there): the five tue_people frames and the
  pcl_five_people frame, loaded and configured as in test/test_perception_real_depth.py (no
  background model, camera frame = world frame), processed ``--passes`` times over.
* Simulator frames: the paper scenario from 22 s (the person approaching and reaching for
  the arm), physics at 500 Hz, one frame every 1/30 s with the arm moving towards its goal
  posture, ``world.render(0).depth_m``; the background is learned from the same scene without
  people; the pipeline is built as mvee_avoidance/campaign/closed_loop.py builds it (a
  baseline without the ``arm`` argument, such as 5b0cd51, is built without it).

Printed per stage (core/perception/pipeline.STAGES): median and p99 per frame, new and baseline,
and their ratio. The 'primitives' stage of process() also holds what process() does after the
obstacles are modelled (it is not all model_obstacle's); the model_obstacle rows time
only model_obstacle (thinning, graph, lift, primitives) on identical crops, the two versions
interleaved, the fastest of three runs per crop. Capsules: per obstacle, the largest
obstacle of each frame (the person).

Targets (issue "Real time on real sensor data"): <= 8 ms median and <= 16 ms p99 per frame on
one core.

Usage: .venv/bin/python benchmarks/bench_perception.py [--passes 40] [--frames 150]
[--baseline c836b88]
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from mvee_avoidance.core.perception import pipeline as perception  # noqa: E402
from mvee_avoidance.testing import load_depth_mm  # noqa: E402
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics  # noqa: E402
from mvee_avoidance.core.geometry.kinematics import ArmModel  # noqa: E402
from mvee_avoidance.core.perception import (  # noqa: E402
    STAGES, PerceptionParameters, PerceptionPipeline)

BASELINE_COMMIT = 'c836b88'
TARGET_MEDIAN, TARGET_P99 = 8e-3, 16e-3
REPO = Path(__file__).resolve().parents[1]
REAL_PARAMS = dict(background_frames=0, workspace_min=[-3.0, -3.0, 0.5],
                   workspace_max=[3.0, 0.9, 3.5], track_max_gap=60.0)
Q_GOAL = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.6, 0.0])


def one_core():
    """Pin the process to one CPU and OpenCV to one thread; returns the CPU used."""
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    return cpu


def import_baseline(commit=BASELINE_COMMIT):
    """
    Import the package at ``commit`` as ``mvee_baseline``.

    It is extracted once into the temp folder; its numba cache lives there too.
    """
    root = Path(tempfile.gettempdir()) / f'mvee_baseline_{commit}'
    package = root / 'mvee_baseline'
    if not (root / 'complete').is_file():
        root.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(['git', '-C', str(REPO), 'archive', commit, 'mvee_avoidance',
                                  'config', 'urdf'],
                                 check=True, capture_output=True).stdout
        subprocess.run(['tar', '-x', '-C', str(root)], input=archive, check=True)
        (root / 'mvee_avoidance').rename(package)
        for path in package.rglob('*.py'):
            text = path.read_text(encoding='utf-8')
            path.write_text(re.sub(r'\bmvee_avoidance\b', 'mvee_baseline', text), encoding='utf-8')
        (root / 'complete').write_text(commit)
    sys.path.insert(0, str(root))
    import mvee_baseline.core.perception as base_perception
    try:
        import mvee_baseline.core.geometry.camera as camera
    except ImportError:                                   # before the restructuring (5b0cd51)
        import mvee_baseline.core.camera as camera
    return base_perception, camera


# --- frames -------------------------------------------------------------------------------------

#: Real sensor frames of people kept with the tests (README and licences there).
REAL_DEPTH = REPO / 'test' / 'data' / 'real_depth'


def real_frames():
    """[(name, intrinsics (fx, fy, cx, cy, w, h), depth)] of the real frames."""
    folder = REAL_DEPTH
    info = json.loads((folder / 'tue_people' / 'camera_info.json').read_text())
    k = np.asarray(info['K'], dtype=np.float64).reshape(3, 3)
    tue = (k[0, 0], k[1, 1], k[0, 2], k[1, 2], info['width'], info['height'])
    frames = [('tue', tue, load_depth_mm(p))
              for p in sorted((folder / 'tue_people').glob('*_depth_mm.png'))]
    frames.append(('pcl', (525.0, 525.0, 319.5, 239.5, 640, 480),
                   load_depth_mm(folder / 'pcl_five_people' / 'five_people_depth_mm.png')))
    return frames


def sim_frames(n_frames):
    """Background frames, (intrinsics, camera pose), and [(depth, stamp, arm skeleton)]."""
    from mvee_avoidance.sim.config import load_sim_config
    from mvee_avoidance.sim.world import SimWorld
    config = load_sim_config(None, {'physics': {'rate_hz': 500.0}})
    steps = int(round(config.physics.rate_hz / 30.0))
    empty = SimWorld(config, people=[])
    background = []
    for _ in range(PerceptionParameters.defaults().background_frames):
        empty.step(steps)
        background.append(empty.render(0).depth_m)
    empty.close()
    world = SimWorld(config, start_time=22.0)
    model = ArmModel.from_urdf(world.urdf_path)
    camera = world.cameras[0]
    k = camera.intrinsics
    frames = []
    for _ in range(n_frames):
        world.set_joint_positions(Q_GOAL * min(1.0, (world.sim_time - 22.0) / 7.5))
        world.step(steps)
        skeleton = model.skeleton(world.joint_positions())
        frames.append((world.render(0).depth_m, world.sim_time,
                       (skeleton.start, skeleton.end, skeleton.radius)))
    pose = (np.asarray(camera.position), np.asarray(camera.quaternion))
    world.close()
    intrinsics = (k.fx, k.fy, k.cx, k.cy, k.width, k.height)
    return background, intrinsics, pose, model, frames, world.urdf_path


# --- timing --------------------------------------------------------------------------------------

class Recorder:
    """Wraps a module's model_obstacle to keep every crop it models, per frame."""

    def __init__(self, module):
        self.module, self.inner, self.crops = module, module.model_obstacle, []

    def __enter__(self):
        def recording(crop, intrinsics, extrinsics, params, timings=None):
            self.crops[-1].append((crop, intrinsics, extrinsics, params))
            return self.inner(crop, intrinsics, extrinsics, params, timings)
        self.module.model_obstacle = recording
        return self

    def new_frame(self):
        self.crops.append([])

    def __exit__(self, *exc):
        self.module.model_obstacle = self.inner


def run_interleaved(new, base, frames):
    """
    Process every (depth, stamp, robot) with both pipelines, alternating which goes first.

    Returns per frame (timings, wall seconds, largest obstacle's capsules) for each.
    """
    out = {'new': [], 'base': [], 'same': []}
    with Recorder(perception) as recorder:
        for k, (depth, stamp, robot) in enumerate(frames):
            recorder.new_frame()
            order = ((('new', new), ('base', base)) if k % 2 == 0
                     else (('base', base), ('new', new)))
            primitives = {}
            for name, pipeline in order:
                t0 = time.perf_counter()
                result = pipeline.process(depth, stamp, robot)
                wall = time.perf_counter() - t0
                sizes = [m.capsule_a.shape[0] for m in result.obstacles]
                out[name].append((result.timings, wall, max(sizes, default=0), len(sizes),
                                  sum(sizes)))
                primitives[name] = result.primitives
            out['same'].append(all(
                np.array_equal(getattr(primitives['new'], field),
                               getattr(primitives['base'], field))
                for field in ('capsule_a', 'capsule_b', 'capsule_radius', 'box_center',
                              'box_half_extents', 'obstacle_id', 'capsule_assumed')))
    return out, recorder


def model_obstacle_times(new_fn, base_fn, crops_per_frame, reps=3):
    """Per frame, per version: summed fastest-of-``reps`` model_obstacle seconds per stage."""
    stages = ('thinning', 'graph', 'lift', 'primitives')
    result = {'new': [], 'base': []}
    for crops in crops_per_frame:
        sums = {'new': dict.fromkeys(stages, 0.0), 'base': dict.fromkeys(stages, 0.0)}
        for crop, intrinsics, extrinsics, params in crops:
            for name, fn in (('new', new_fn), ('base', base_fn)):
                best = None
                for _ in range(reps):
                    timings = {}
                    fn(crop, intrinsics, extrinsics, params, timings)
                    if best is None or sum(timings.values()) < sum(best.values()):
                        best = timings
                for stage in stages:
                    sums[name][stage] += best.get(stage, 0.0)
        for name in sums:
            result[name].append(sums[name])
    return result


def stats(values):
    values = np.asarray(values, dtype=np.float64) * 1e3
    return np.median(values), np.percentile(values, 99)


def report(label, runs, mo):
    new, base = runs['new'], runs['base']
    print(f'\n{label}: {len(new)} frames')
    print(f'  {"stage":<26}{"new median":>11}{"p99":>8}{"base median":>13}{"p99":>8}'
          f'{"ratio":>8}{"p99 ratio":>10}   (ms)')

    def row(name, a, b):
        (am, ap), (bm, bp) = stats(a), stats(b)
        ratio = am / bm if bm > 0 else np.nan
        ratio99 = ap / bp if bp > 0 else np.nan
        print(f'  {name:<26}{am:11.3f}{ap:8.3f}{bm:13.3f}{bp:8.3f}{ratio:8.2f}{ratio99:10.2f}')

    for stage in STAGES:
        row(stage, [t[0][stage] for t in new], [t[0][stage] for t in base])
    row('total (timings)', [t[0]['total'] for t in new], [t[0]['total'] for t in base])
    row('process() wall', [t[1] for t in new], [t[1] for t in base])
    for stage in ('thinning', 'graph', 'lift', 'primitives'):
        row(f'model_obstacle {stage}', [t[stage] for t in mo['new']],
            [t[stage] for t in mo['base']])
    row('model_obstacle sum', [sum(t.values()) for t in mo['new']],
        [sum(t.values()) for t in mo['base']])
    for index, what in ((2, 'capsules of the largest obstacle'), (3, 'obstacles per frame'),
                        (4, 'capsules per frame (seen)')):
        a, b = [t[index] for t in new], [t[index] for t in base]
        print(f'  {what}: new median {np.median(a):.0f} (max {max(a)}), '
              f'baseline median {np.median(b):.0f} (max {max(b)})')
    print(f'  primitives identical to the baseline\'s in {sum(runs["same"])} of '
          f'{len(runs["same"])} frames')
    median, p99 = stats([t[1] for t in new])
    print(f'  targets: median <= 8 ms: {"met" if median <= TARGET_MEDIAN * 1e3 else "MISSED"} '
          f'({median:.2f} ms); p99 <= 16 ms: {"met" if p99 <= TARGET_P99 * 1e3 else "MISSED"} '
          f'({p99:.2f} ms)')


def bench_real(base_perception, base_camera, passes):
    frames = real_frames()
    new_pipes, base_pipes = {}, {}
    for name, k, _ in frames:
        if name in new_pipes:
            continue
        new_pipes[name] = PerceptionPipeline(CameraIntrinsics(*k[:4], int(k[4]), int(k[5])),
                                             CameraExtrinsics.identity(),
                                             PerceptionParameters.from_dict(REAL_PARAMS))
        base_pipes[name] = base_perception.PerceptionPipeline(
            base_camera.CameraIntrinsics(*k[:4], int(k[4]), int(k[5])),
            base_camera.CameraExtrinsics.identity(),
            base_perception.PerceptionParameters.from_dict(REAL_PARAMS))

    class Switch:
        """One pipeline per camera (the two real sources have different intrinsics)."""

        def __init__(self, pipes):
            self.pipes = pipes

        def process(self, depth, stamp, name):
            return self.pipes[name].process(depth, stamp)

    sequence = [(depth, 1000.0 * p + 10.0 * i, name) for p in range(passes)
                for i, (name, _, depth) in enumerate(frames)]
    warm = [(depth, -1000.0 + i, name) for i, (name, _, depth) in enumerate(frames)]
    run_interleaved(Switch(new_pipes), Switch(base_pipes), warm)
    runs, recorder = run_interleaved(Switch(new_pipes), Switch(base_pipes), sequence)
    mo = model_obstacle_times(recorder.inner, base_perception.model_obstacle,
                              recorder.crops[:len(frames) * 5])
    report(f'real frames (5 tue_people + 1 pcl_five_people, {passes} passes)', runs, mo)


def bench_sim(base_perception, base_camera, n_frames):
    background, k, (position, quaternion), model, frames, urdf_path = sim_frames(n_frames + 5)
    new = PerceptionPipeline(CameraIntrinsics(*k[:4], int(k[4]), int(k[5])),
                             CameraExtrinsics.from_pose(position, quaternion), None, arm=model)
    base_args = (base_camera.CameraIntrinsics(*k[:4], int(k[4]), int(k[5])),
                 base_camera.CameraExtrinsics.from_pose(position, quaternion))
    try:
        base_model = _baseline_arm(urdf_path)
        base = base_perception.PerceptionPipeline(*base_args, None, arm=base_model)
    except (TypeError, ImportError):                      # a baseline without the arm argument
        base = base_perception.PerceptionPipeline(*base_args)
    for i, depth in enumerate(background):
        new.process(depth, 0.01 * i)
        base.process(depth, 0.01 * i)
    run_interleaved(new, base, [(d, s - 100.0, r) for d, s, r in frames[:5]])   # warm-up
    new.reset_tracks()
    base.reset_tracks()
    runs, recorder = run_interleaved(new, base, frames[5:])
    mo = model_obstacle_times(recorder.inner, base_perception.model_obstacle, recorder.crops)
    report('simulator frames (paper scenario from 22 s, the person near the arm)', runs, mo)


def _baseline_arm(urdf_path):
    """Load the baseline's own ArmModel of the URDF (its classes, not the new ones)."""
    import importlib
    kinematics = importlib.import_module('mvee_baseline.core.geometry.kinematics')
    return kinematics.ArmModel.from_urdf(urdf_path)


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--passes', type=int, default=40, help='passes over the 6 real frames')
    parser.add_argument('--frames', type=int, default=150, help='simulator frames')
    parser.add_argument('--baseline', default=BASELINE_COMMIT, help='baseline commit')
    args = parser.parse_args()
    cpu = one_core()
    base_perception, base_camera = import_baseline(args.baseline)
    print(f'bench_perception: pinned to CPU {cpu}, OpenCV threads 1; baseline: commit '
          f'{args.baseline} as mvee_baseline; load average {os.getloadavg()[0]:.2f} at the start')
    bench_real(base_perception, base_camera, args.passes)
    bench_sim(base_perception, base_camera, args.frames)


if __name__ == '__main__':
    main()
