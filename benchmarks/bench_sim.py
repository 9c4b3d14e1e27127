"""
Simulation speed: physics step, 640x480 depth frame, and the real-time factor on one core.

    .venv/bin/python benchmarks/bench_sim.py [--seconds 6] [--quick]

Prints medians (and p99) of
  * one physics step with the people moved to the new time, for 0 / 1 / 3 people at 240 Hz and
    1 person at 500 Hz (the campaign's rate), against the same step with the reference servo
    update (numpy on the 7 joints, the implementation before the per-joint float loop);
  * one 640x480 depth frame (analytic renderer, the default), split into its parts: the
    moving bodies drawn over the static layer, against the reference (a per-pixel intersection
    kernel into full-image moving layers, composed with the static layer, then a float32 copy),
    both compared bit for bit; the Kinect sensor model against the reference (the two-pass
    kernels before, with normals drawn per frame: `rng.standard_normal` for every surface
    pixel), compared bit for bit where no noise is drawn; the TinyRenderer passes; and, as
    the oldest baseline, one single-pass TinyRenderer render of the whole scene;
  * the real-time factor of the paper scenario (person in view, arm moving) with one 640x480
    camera at 30 Hz: simulated seconds per wall-clock second (target >= 2), at 240 Hz and
    500 Hz physics, for the default path, the same world with the reference render, sensor
    model and servo swapped in, the TinyRenderer path and the single-pass TinyRenderer.
The process is pinned to one CPU and numba/BLAS to one thread, so the figures are per core.
"""
import os

os.environ.setdefault('NUMBA_NUM_THREADS', '1')
os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402

import numpy as np  # noqa: E402
import pybullet as p  # noqa: E402
from numba import njit  # noqa: E402

from mvee_avoidance.sim import world as world_module  # noqa: E402
from mvee_avoidance.sim._raycast_kernels import (  # noqa: E402
    BOX, CAPSULE, CYLINDER, SPHERE, _capsule, _sphere, compose)
from mvee_avoidance.sim.config import load_sim_config  # noqa: E402
from mvee_avoidance.sim.people import people_from_config  # noqa: E402
from mvee_avoidance.sim.kinect import apply_sensor_model  # noqa: E402
from mvee_avoidance.sim.world import SimWorld  # noqa: E402

GOAL_POSTURE = np.array([-1.5708, 0.6849, 0.0, 0.785, 0.0, 0.0, 0.0])


# -- the reference implementations (before the per-frame work was cut), for the baselines ------

_NO_SURFACE, _SURFACE, _SHADOW, _EDGE = 0, 1, 2, 3


@njit(cache=True)
def _reference_classify(z, fx, baseline, edge_j0, edge_j2, edge_width, detect_edges, state):
    height, width = z.shape
    for v in range(height):
        for u in range(width):
            value = z[v, u]
            state[v, u] = _SURFACE if (value > 0.0 and value < np.inf) else _NO_SURFACE
    if detect_edges:
        edge = np.zeros((height, width), dtype=np.bool_)
        for v in range(height):
            for u in range(width):
                if state[v, u] == _NO_SURFACE:
                    continue
                here = z[v, u]
                for dv, du in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                    vv, uu = v + dv, u + du
                    if vv < 0 or vv >= height or uu < 0 or uu >= width:
                        continue
                    if state[vv, uu] == _NO_SURFACE:
                        edge[v, u] = True
                        break
                    other = z[vv, uu]
                    near = min(here, other)
                    if abs(here - other) > edge_j0 + edge_j2 * near * near:
                        edge[v, u] = True
                        break
        for _ in range(edge_width - 1):
            grown = edge.copy()
            for v in range(height):
                for u in range(width):
                    if edge[v, u]:
                        if v > 0:
                            grown[v - 1, u] = True
                        if v + 1 < height:
                            grown[v + 1, u] = True
                        if u > 0:
                            grown[v, u - 1] = True
                        if u + 1 < width:
                            grown[v, u + 1] = True
            edge = grown
        for v in range(height):
            for u in range(width):
                if edge[v, u] and state[v, u] == _SURFACE:
                    state[v, u] = _EDGE
    if baseline != 0.0:
        shift = fx * baseline
        for v in range(height):
            if baseline > 0.0:
                running = np.inf
                for u in range(width - 1, -1, -1):
                    if state[v, u] == _NO_SURFACE:
                        continue
                    column = u - shift / z[v, u]
                    if column >= running:
                        state[v, u] = _SHADOW
                    else:
                        running = column
            else:
                running = -np.inf
                for u in range(width):
                    if state[v, u] == _NO_SURFACE:
                        continue
                    column = u - shift / z[v, u]
                    if column <= running:
                        state[v, u] = _SHADOW
                    else:
                        running = column


@njit(cache=True)
def _reference_finalize(z, state, normals, axial_a, axial_b, axial_z0, min_range, max_range,
                        quantize, depth_mm, depth_m):
    height, width = z.shape
    noisy = normals.size > 0
    k = 0
    for v in range(height):
        for u in range(width):
            s = state[v, u]
            if s != _SURFACE and s != _EDGE:
                depth_mm[v, u] = 0
                depth_m[v, u] = np.nan
                continue
            value = z[v, u]
            if noisy:
                offset = value - axial_z0
                value = value + (axial_a + axial_b * offset * offset) * normals[k]
                k += 1
            millimetres = math.floor(value * 1000.0 + 0.5)
            if value < min_range or value > max_range or millimetres <= 0 or millimetres > 65535:
                depth_mm[v, u] = 0
                depth_m[v, u] = np.nan
                continue
            depth_mm[v, u] = millimetres
            depth_m[v, u] = millimetres / 1000.0 if quantize else value


def _reference_sensor_model(true_depth, noise, rng, fx, min_range, max_range):
    """apply_sensor_model before: uniforms, then one fresh standard normal per surface pixel."""
    z = np.ascontiguousarray(true_depth, dtype=np.float64)
    state = np.empty(z.shape, dtype=np.uint8)
    enabled = noise.enabled
    _reference_classify(z, float(fx), float(noise.projector_baseline) if enabled else 0.0,
                        float(noise.edge_jump[0]), float(noise.edge_jump[1]),
                        int(noise.edge_width_px),
                        bool(enabled and noise.edge_dropout > 0.0), state)
    if enabled and noise.edge_dropout > 0.0:
        edges = np.flatnonzero(state == _EDGE)
        state.flat[edges[rng.random(edges.size) < noise.edge_dropout]] = _NO_SURFACE
    a, b, z0 = noise.axial
    if enabled and (a > 0.0 or b > 0.0):
        count = int(np.count_nonzero((state == _SURFACE) | (state == _EDGE)))
        normals = rng.standard_normal(count, dtype=np.float32)
    else:
        normals = np.empty(0, dtype=np.float32)
    depth_mm = np.empty(z.shape, dtype=np.uint16)
    depth_m = np.empty(z.shape, dtype=np.float32)
    _reference_finalize(z, state, normals, float(a), float(b), float(z0), float(min_range),
                        float(max_range), bool(enabled and noise.quantize), depth_mm, depth_m)
    return depth_mm, depth_m


@njit(cache=True)
def _reference_box(dx, dy, cx, cy, cz, rot, hx, hy, hz):
    t_near, t_far = -np.inf, np.inf
    half = (hx, hy, hz)
    for i in range(3):
        o = -(rot[0, i] * cx + rot[1, i] * cy + rot[2, i] * cz)
        direction = rot[0, i] * dx + rot[1, i] * dy + rot[2, i]
        if abs(direction) < 1e-300:
            if abs(o) > half[i]:
                return np.inf
            continue
        t1 = (-half[i] - o) / direction
        t2 = (half[i] - o) / direction
        if t1 > t2:
            t1, t2 = t2, t1
        t_near = max(t_near, t1)
        t_far = min(t_far, t2)
        if t_near > t_far:
            return np.inf
    return t_near if t_near > 0.0 else np.inf


@njit(cache=True)
def _reference_raycast(prims, fx, fy, cx, cy, rotation_wc, translation_wc, near, far, depth, ids):
    """
    Return the intersection kernel before.

    every primitive's every pixel through _sphere / _capsule / _box.
    """
    height, width = depth.shape
    rot = np.empty((3, 3))
    for k in range(prims.shape[0]):
        kind = int(prims[k, 0])
        body = int(prims[k, 1])
        pts = np.empty((2, 3))
        for e in range(2):
            wx = prims[k, 2 + 3 * e] - translation_wc[0]
            wy = prims[k, 3 + 3 * e] - translation_wc[1]
            wz = prims[k, 4 + 3 * e] - translation_wc[2]
            for i in range(3):
                pts[e, i] = (rotation_wc[0, i] * wx + rotation_wc[1, i] * wy
                             + rotation_wc[2, i] * wz)
        radius = prims[k, 8]
        lo = np.empty(3)
        hi = np.empty(3)
        if kind == BOX:
            for i in range(3):
                for j in range(3):
                    rot[i, j] = 0.0
                    for m in range(3):
                        rot[i, j] += rotation_wc[m, i] * prims[k, 9 + 3 * m + j]
            for i in range(3):
                extent = (abs(rot[i, 0]) * prims[k, 18] + abs(rot[i, 1]) * prims[k, 19]
                          + abs(rot[i, 2]) * prims[k, 20])
                lo[i] = pts[0, i] - extent
                hi[i] = pts[0, i] + extent
        else:
            for i in range(3):
                lo[i] = min(pts[0, i], pts[1, i]) - radius
                hi[i] = max(pts[0, i], pts[1, i]) + radius
        if hi[2] <= near or lo[2] >= far:
            continue
        lo[2] = max(lo[2], near)
        umin, umax, vmin, vmax = np.inf, -np.inf, np.inf, -np.inf
        for corner in range(8):
            x = hi[0] if corner & 1 else lo[0]
            y = hi[1] if corner & 2 else lo[1]
            z = hi[2] if corner & 4 else lo[2]
            u = fx * x / z + cx
            v = fy * y / z + cy
            umin, umax, vmin, vmax = min(umin, u), max(umax, u), min(vmin, v), max(vmax, v)
        u0, u1 = max(0, int(math.floor(umin))), min(width - 1, int(math.ceil(umax)))
        v0, v1 = max(0, int(math.floor(vmin))), min(height - 1, int(math.ceil(vmax)))
        for v in range(v0, v1 + 1):
            dy = (v - cy) / fy
            for u in range(u0, u1 + 1):
                dx = (u - cx) / fx
                dd = dx * dx + dy * dy + 1.0
                if kind == SPHERE:
                    t = _sphere(dx, dy, dd, pts[0, 0], pts[0, 1], pts[0, 2], radius)
                elif kind == CAPSULE or kind == CYLINDER:
                    t = _capsule(dx, dy, dd, pts[0, 0], pts[0, 1], pts[0, 2], pts[1, 0], pts[1, 1],
                                 pts[1, 2], radius, kind == CYLINDER)
                else:
                    t = _reference_box(dx, dy, pts[0, 0], pts[0, 1], pts[0, 2], rot, prims[k, 18],
                                       prims[k, 19], prims[k, 20])
                if near <= t <= far and t < depth[v, u]:
                    depth[v, u] = t
                    ids[v, u] = body


def _reference_render_layers(world, camera):
    """
    Run SimWorld._render_layers as before (analytic, static cache).

    Full-image moving layers, composed.
    """
    intrinsics = camera.intrinsics
    depth = np.full((intrinsics.height, intrinsics.width), np.inf)
    ids = np.full((intrinsics.height, intrinsics.width), -1, dtype=np.int32)
    _reference_raycast(world._moving_primitives(camera), intrinsics.fx, intrinsics.fy,
                       intrinsics.cx, intrinsics.cy,
                       np.ascontiguousarray(camera.rotation),
                       np.ascontiguousarray(camera.position), camera.near, camera.far, depth, ids)
    static_depth, static_ids = world._static_layer(camera)
    labels_lut, instances_lut = world._labels()
    out = (np.empty_like(depth), np.empty_like(ids), np.empty(ids.shape, dtype=np.uint8),
           np.empty(ids.shape, dtype=np.int16))
    compose(static_depth, static_ids, depth, ids, labels_lut, instances_lut, *out)
    return (*out, None)            # render() then makes the float32 copy


def _reference_drive_servos(self):
    """SimWorld._drive_servos before: the servo law on numpy arrays of the 7 joints."""
    dt = self.dt
    accel = self.config.physics.max_joint_acceleration
    setpoint, previous = np.asarray(self._setpoint), np.asarray(self._setpoint_velocity)
    error = self._command - setpoint
    if math.isinf(accel):
        step = np.clip(error, -self.velocity_limits * dt, self.velocity_limits * dt)
        setpoint, velocity = setpoint + step, step / dt
    else:
        reachable = np.sqrt(2.0 * accel * np.abs(error))
        wanted = np.sign(error) * np.minimum(self.velocity_limits, reachable)
        velocity = np.clip(wanted, previous - accel * dt, previous + accel * dt)
        step = velocity * dt
        arrive = np.abs(error) <= np.maximum(np.abs(step), accel * dt * dt)
        setpoint = np.clip(np.where(arrive, self._command, setpoint + step), self.lower_limits,
                           self.upper_limits)
        velocity = np.where(arrive, 0.0, velocity)
    physics = self.config.physics
    c = self._client
    for index, target, target_velocity, effort, limit in zip(
            self.joint_indices, setpoint.tolist(), velocity.tolist(), self._efforts_list,
            self._velocity_limits_list):
        p.setJointMotorControl2(self.arm, index, p.POSITION_CONTROL, targetPosition=target,
                                targetVelocity=target_velocity, force=effort, maxVelocity=limit,
                                positionGain=physics.position_gain,
                                velocityGain=physics.velocity_gain, physicsClientId=c)
    self._setpoint, self._setpoint_velocity = setpoint.tolist(), velocity.tolist()


def use_reference(world):
    """Swap the reference render, sensor model and servo update into `world` (undo: restore)."""
    world._render_layers = lambda camera: _reference_render_layers(world, camera)
    world._drive_servos = types.MethodType(_reference_drive_servos, world)
    world_module.apply_sensor_model = _reference_sensor_model


def restore_package(world):
    del world._render_layers, world._drive_servos
    world_module.apply_sensor_model = apply_sensor_model


# -- measurements ---------------------------------------------------------------------------------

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


def interleaved(fns, repeats, rounds=5):
    """Sample of each of `fns` ({name: fn}), run in alternating rounds so load changes hit all."""
    samples = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            samples[name] += timed(fn, max(1, repeats // rounds))
    return {name: stats(s) for name, s in samples.items()}


def bench_physics(repeats):
    print('physics step (arm tracking a moving command); reference = the numpy servo update:')
    cases = [(240.0, []), (240.0, ['paper']), (240.0, ['paper', 'random']), (500.0, ['paper'])]
    for rate, names in cases:
        cfg = load_sim_config(overrides={'physics': {'rate_hz': rate}})
        people = people_from_config(cfg.scenario, cfg.world.floor_z, names=names) if names else []
        with SimWorld(cfg, people=people, start_time=15.0) as world, \
                SimWorld(cfg, people=people, start_time=15.0) as reference:
            reference._drive_servos = types.MethodType(_reference_drive_servos, reference)
            steps = {}
            for name, w in (('new', world), ('reference', reference)):
                def step(w=w, phase=[0.0]):
                    phase[0] += w.dt
                    w.command_positions(GOAL_POSTURE + 0.3 * np.sin(phase[0]))
                    w.step()
                timed(step, 50)
                steps[name] = step
            result = interleaved(steps, repeats)
        (median, p99), (ref_median, ref_p99) = result['new'], result['reference']
        print(f'  {rate:3.0f} Hz, {len(people)} people: median {median * 1e3:6.1f} us (p99 '
              f'{p99 * 1e3:6.1f}); '
              f'reference {ref_median * 1e3:6.1f} us (p99 {ref_p99 * 1e3:6.1f}): '
              f'{ref_median / median:.2f}x')


def bench_render(repeats):
    print('one 640x480 depth frame, paper person reaching toward the arm (t = 26 s):')
    cameras = load_sim_config(overrides={'cameras': [{}, {'name': 'tiny', 'renderer': 'tiny'},
                                                     {'name': 'single_pass', 'renderer': 'tiny',
                                                      'static_cache': False}]})
    with SimWorld(cameras, start_time=26.0) as world:
        world.set_joint_positions(GOAL_POSTURE)
        analytic, tiny, single = world.cameras
        for camera in world.cameras:               # static layers, numba kernels, caches warm
            world.render(camera)
        _reference_render_layers(world, analytic)
        new, old = world._render_layers(analytic), _reference_render_layers(world, analytic)
        same = all(np.array_equal(a, b) for a, b in zip(new[:4], old[:4])) and np.array_equal(
            new[4], old[0].astype(np.float32))
        depth = new[0]
        noise, fx = analytic.noise, analytic.intrinsics.fx
        lo, hi = analytic.min_range, analytic.max_range
        quiet = dataclasses.replace(noise, axial=(0.0, 0.0, 0.0))
        same_model = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(
            apply_sensor_model(depth, quiet, np.random.default_rng(3), fx, lo, hi),
            _reference_sensor_model(depth, quiet, np.random.default_rng(3), fx, lo, hi)))
        _reference_sensor_model(depth, noise, np.random.default_rng(0), fx, lo, hi)
        groups = [
            {'render: moving bodies drawn over the static layer':
             lambda: world._render_layers(analytic),
             'reference: full-image layers, composed, float32 copy':
             lambda: _reference_render_layers(world, analytic)},
            {'sensor model (shadows, edges, noise bank, range, 1 mm)':
                lambda: apply_sensor_model(depth, noise, np.random.default_rng(0), fx, lo, hi),
             'reference: normals drawn per frame': lambda: _reference_sensor_model(
                 depth, noise, np.random.default_rng(0), fx, lo, hi)},
            {'whole frame, analytic renderer (default)': lambda: world.render(analytic),
             'whole frame, reference render + sensor model': lambda: reference_frame(world,
                                                                                     analytic)},
            {'TinyRenderer pass (moving bodies, culled window)': lambda: world.render_exact(tiny),
             'whole frame, TinyRenderer path': lambda: world.render(tiny),
             'baseline: single-pass TinyRenderer of the whole scene': lambda: single.render_raw(
                 world.client),
             'baseline: whole frame with the single-pass render': lambda: world.render(single)},
        ]
        results = {}
        for group in groups:
            results.update(interleaved(group, repeats))
            for name in group:
                median, p99 = results[name]
                print(f'  {name:55s} median {median:6.2f} ms   p99 {p99:6.2f} ms')
        print(f'  render identical to the reference: {same}; sensor model identical where no '
              'noise is drawn: '
              f'{same_model}')
        frame = world.render(analytic)
        share = np.bincount(frame.labels.ravel(), minlength=4) / frame.labels.size
        print(f'  pixels: robot {share[2]:.1%}, person {share[3]:.1%}, scenery {share[1]:.1%}')
        for new_name, old_name in (('render: moving bodies drawn over the static layer',
                                    'reference: full-image layers, composed, float32 copy'),
                                   ('sensor model (shadows, edges, noise bank, range, 1 mm)',
                                    'reference: normals drawn per frame'),
                                   ('whole frame, analytic renderer (default)',
                                    'whole frame, reference render + sensor model'),
                                   ('whole frame, analytic renderer (default)',
                                    'baseline: whole frame with the single-pass render')):
            print(f'  {new_name}: {results[old_name][0] / results[new_name][0]:.2f}x faster than '
                  f'{old_name}')


def reference_frame(world, camera):
    use_reference(world)
    try:
        return world.render(camera)
    finally:
        restore_package(world)


def run_scenario(config, camera, seconds, start=18.0, reference=False):
    """Wall time of `seconds` of the paper scenario with one camera at its rate."""
    with SimWorld(config, start_time=start) as world:
        world.set_joint_positions(GOAL_POSTURE)
        if reference:
            use_reference(world)
        try:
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
        finally:
            if reference:
                restore_package(world)
    return steps / world.rate_hz, wall, frames


def bench_real_time(seconds):
    print(f'real-time factor, paper scenario t = 18 .. {18 + seconds:.0f} s (person walking in '
          'and reaching), one 640x480 camera at 30 Hz:')
    variants = []
    for rate in (240.0, 500.0):
        physics = {'physics': {'rate_hz': rate}}
        variants += [(f'{rate:.0f} Hz, analytic renderer (default)',
                      load_sim_config(overrides=physics), False),
                     (f'{rate:.0f} Hz, reference render/model/servo',
                      load_sim_config(overrides=physics), True)]
    variants += [('240 Hz, TinyRenderer path',
                  load_sim_config(overrides={'cameras': [{'renderer': 'tiny'}]}), False),
                 ('240 Hz, baseline single-pass TinyRenderer',
                  load_sim_config(overrides={
                      'cameras': [{'renderer': 'tiny', 'static_cache': False}]}), False)]
    results = {}
    for name, cfg, reference in variants:
        sim, wall, frames = run_scenario(cfg, 0, seconds, reference=reference)
        results[name] = sim / wall
        print(f'  {name:42s} {sim:5.1f} sim s in {wall:6.2f} s wall ({frames} frames): '
              f'real-time factor {sim / wall:5.2f}  (target >= 2)')
    for rate in (240, 500):
        new = results[f'{rate} Hz, analytic renderer (default)']
        old = results[f'{rate} Hz, reference render/model/servo']
        print(f'  {rate} Hz: default / reference {new / old:.2f}x')
    base = results['240 Hz, baseline single-pass TinyRenderer']
    print('  240 Hz: default / single-pass baseline '
          f'{results["240 Hz, analytic renderer (default)"] / base:.2f}x, '
          f'TinyRenderer path / baseline {results["240 Hz, TinyRenderer path"] / base:.2f}x')


def main():
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seconds', type=float, default=6.0,
                        help='simulated seconds for the real-time factor')
    parser.add_argument('--quick', action='store_true', help='fewer repetitions')
    args = parser.parse_args()
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        pinned = 'pinned to one CPU'
    except (AttributeError, OSError):
        pinned = 'not pinned (no sched_setaffinity)'
    print(f'bench_sim: {pinned}; load average {os.getloadavg()[0]:.2f} at start')
    bench_physics(300 if args.quick else 2000)
    bench_render(10 if args.quick else 40)
    bench_real_time(args.seconds)


if __name__ == '__main__':
    main()
