"""Simulation speed: physics step, 640x480 depth render, and the real-time factor on one core.

    .venv/bin/python benchmarks/bench_sim.py [--seconds 6] [--quick]

Prints medians (and p99) of
  * one physics step (240 Hz) with the people moved to the new time, for 0 / 1 / 3 people;
  * one 640x480 depth frame, split into its parts: the TinyRenderer pass of the moving bodies
    (static scenery cached, culled to the window they project to), the same with the analytic
    ray-casting renderer, and the Kinect sensor model; and, as the baseline in the same
    process, one single-pass TinyRenderer render of the whole scene;
  * the real-time factor of the paper scenario (person in view, arm moving) with one 640x480
    camera at 30 Hz and 240 Hz physics: simulated seconds per wall-clock second (target >= 2),
    for the TinyRenderer path (config default), the analytic renderer and the single-pass
    TinyRenderer baseline.
The process is pinned to one CPU and numba/BLAS to one thread, so the figures are per core.
"""
import os

os.environ.setdefault('NUMBA_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from mvee_avoidance.sim.config import load_sim_config  # noqa: E402
from mvee_avoidance.sim.human import people_from_config  # noqa: E402
from mvee_avoidance.sim.kinect import apply_sensor_model  # noqa: E402
from mvee_avoidance.sim.world import SimWorld  # noqa: E402

GOAL_POSTURE = np.array([-1.5708, 0.6849, 0.0, 0.785, 0.0, 0.0, 0.0])


def stats(samples):
    samples = np.asarray(samples) * 1e3
    return np.median(samples), np.percentile(samples, 99)


def timed(fn, repeats):
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return samples


def bench_physics(config, repeats):
    print('physics step (240 Hz, arm tracking a moving command):')
    for names in ([], ['paper'], ['paper', 'random']):
        people = people_from_config(config.scenario, config.world.floor_z, names=names) if names else []
        with SimWorld(config, people=people, start_time=15.0) as world:
            phase = [0.0]

            def step():
                phase[0] += world.dt
                world.command_positions(GOAL_POSTURE + 0.3 * np.sin(phase[0]))
                world.step()
            timed(step, 50)
            median, p99 = stats(timed(step, repeats))
        print(f'  {len(people)} people: median {median * 1e3:7.1f} us   p99 {p99 * 1e3:7.1f} us')


def bench_render(config, repeats):
    print('one 640x480 depth frame, paper person reaching toward the arm (t = 26 s):')
    cameras = load_sim_config(overrides={'cameras': [{}, {'name': 'single_pass', 'static_cache': False},
                                                     {'name': 'analytic', 'renderer': 'analytic'}]})
    with SimWorld(cameras, start_time=26.0) as world:
        world.set_joint_positions(GOAL_POSTURE)
        tiny, single, analytic = world.cameras
        for camera in world.cameras:               # static layers, numba kernels, caches warm
            world.render(camera)
        depth, _ = world.render_exact(tiny)
        parts = {
            'TinyRenderer pass (moving bodies, culled window)': lambda: world.render_exact(tiny),
            'analytic pass (moving bodies ray-cast)': lambda: world.render_exact(analytic),
            'sensor model (shadows, edges, noise, range, 1 mm)':
                lambda: apply_sensor_model(depth, tiny.noise, np.random.default_rng(0), tiny.intrinsics.fx,
                                           tiny.min_range, tiny.max_range),
            'whole frame, TinyRenderer path (config default)': lambda: world.render(tiny),
            'whole frame, analytic renderer': lambda: world.render(analytic),
            'baseline: single-pass TinyRenderer of the whole scene': lambda: single.render_raw(world.client),
            'baseline: whole frame with the single-pass render': lambda: world.render(single),
        }
        results = {}
        for name, fn in parts.items():
            results[name] = stats(timed(fn, repeats))
            median, p99 = results[name]
            print(f'  {name:55s} median {median:6.2f} ms   p99 {p99:6.2f} ms')
        window = tiny.pixel_window(*world._dynamic_boxes())
        frame = world.render(tiny)
        share = np.bincount(frame.labels.ravel(), minlength=4) / frame.labels.size
        print(f'  culled window {window}: {window[2] * window[3] / frame.labels.size:.0%} of the image; '
              f'pixels: robot {share[2]:.1%}, person {share[3]:.1%}, scenery {share[1]:.1%}')
        base = results['baseline: whole frame with the single-pass render'][0]
        for name in ('whole frame, TinyRenderer path (config default)', 'whole frame, analytic renderer'):
            print(f'  {name}: {base / results[name][0]:.2f}x faster than the single-pass baseline')


def run_scenario(config, camera, seconds, start=18.0):
    """Wall time of `seconds` of the paper scenario with one camera at its rate."""
    with SimWorld(config, start_time=start) as world:
        world.set_joint_positions(GOAL_POSTURE)
        every = int(round(world.rate_hz / world.cameras[camera].rate_hz))
        world.render(camera)
        steps = int(round(seconds * world.rate_hz))
        frames = 0
        begin = time.perf_counter()
        for k in range(steps):
            world.command_positions(GOAL_POSTURE + 0.2 * np.sin(0.5 * k * world.dt))
            world.step()
            if k % every == every - 1:
                world.render(camera)
                frames += 1
        wall = time.perf_counter() - begin
    return steps / world.rate_hz, wall, frames


def bench_real_time(config, seconds):
    print(f'real-time factor, paper scenario t = 18 .. {18 + seconds:.0f} s (person walking in and reaching), '
          '240 Hz physics + one 640x480 camera at 30 Hz:')
    variants = (('TinyRenderer path (default)', config),
                ('analytic renderer', load_sim_config(overrides={'cameras': [{'renderer': 'analytic'}]})),
                ('baseline single-pass render', load_sim_config(overrides={'cameras': [{'static_cache': False}]})))
    results = {}
    for name, cfg in variants:
        sim, wall, frames = run_scenario(cfg, 0, seconds)
        results[name] = sim / wall
        print(f'  {name:28s} {sim:5.1f} sim s in {wall:6.2f} s wall ({frames} frames): '
              f'real-time factor {sim / wall:5.2f}  (target >= 2)')
    base = results['baseline single-pass render']
    print('  ratios to the baseline: ' + ', '.join(f'{name} {value / base:.2f}x' for name, value in results.items()
                                                   if name != 'baseline single-pass render'))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=6.0, help='simulated seconds for the real-time factor')
    parser.add_argument('--quick', action='store_true', help='fewer repetitions')
    args = parser.parse_args()
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        pinned = 'pinned to one CPU'
    except (AttributeError, OSError):
        pinned = 'not pinned (no sched_setaffinity)'
    print(f'bench_sim: {pinned}; load average {os.getloadavg()[0]:.2f} at start')
    config = load_sim_config()
    bench_physics(config, 300 if args.quick else 2000)
    bench_render(config, 10 if args.quick else 40)
    bench_real_time(config, args.seconds)


if __name__ == '__main__':
    main()
