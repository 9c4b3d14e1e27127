"""
Synthetic Kinect: projection and intrinsics, metric depth, static-layer compositing, noise model.

References are independent of the code under test: back-projection and projection are written
out here from METHOD.md section 1, surfaces are compared with their analytic distance
functions, and the sensor model's statistics with its stated formula.
"""
import math

import numpy as np
import pybullet as p
import pytest

from mvee_avoidance.sim.config import NoiseConfig, load_sim_config
from mvee_avoidance.sim.people import ScriptBuilder, Person
from mvee_avoidance.sim.kinect import (LABEL_NONE, LABEL_PERSON, LABEL_ROBOT, LABEL_STATIC,
                                       NORMAL_BANK_SIZE,
                                       DepthCamera, apply_sensor_model, axial_sigma, normal_bank,
                                       pose_from_look_at)
from mvee_avoidance.sim.world import SimWorld

SMALL_CAMERA = {'width': 200, 'height': 150,
                'intrinsics': {'fx': 190.0, 'fy': 175.0, 'cx': 97.3, 'cy': 78.6},
                'noise': {'enabled': False}}


def small_config(**camera):
    return load_sim_config(overrides={'cameras': [{**SMALL_CAMERA, **camera}]})


def back_project(depth, K, rotation, translation):
    """METHOD.md section 1: Pc = ((u - cx) d / fx, (v - cy) d / fy, d), Pw = R Pc + t."""
    v, u = np.nonzero(np.isfinite(depth))
    d = depth[v, u].astype(np.float64)
    pc = np.column_stack([(u - K[0, 2]) * d / K[0, 0], (v - K[1, 2]) * d / K[1, 1], d])
    return pc @ rotation.T + translation, v, u


def box_signed_distance(points, center, rotation, half):
    q = np.abs((points - center) @ rotation) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.where(np.all(q <= 0, axis=1), q.max(axis=1), outside)


def capsule_distance(points, a, b, radius):
    ab = b - a
    t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - radius


def standing_person(xy, yaw, reach_target=None):
    builder = ScriptBuilder(xy, yaw)
    if reach_target is not None:
        builder.reach('right', reach_target, 0.0, 1.0, 100.0, 101.0)
    return Person(builder.build(), floor_z=-0.75)


# --- geometry and intrinsics --------------------------------------------------------------------

def test_default_camera_is_kinect_v1_and_camera_info_matches():
    config = load_sim_config()
    camera = DepthCamera(config.cameras[0])
    fx = 320.0 / math.tan(math.radians(58.5 / 2))
    fy = 240.0 / math.tan(math.radians(46.6 / 2))
    info = camera.camera_info()
    assert (info['width'], info['height']) == (640, 480)
    np.testing.assert_allclose(info['k'], [fx, 0, 319.5, 0, fy, 239.5, 0, 0, 1], rtol=1e-12)
    np.testing.assert_allclose(np.reshape(info['p'], (3, 4))[:, :3], camera.K)
    np.testing.assert_allclose(camera.intrinsics.fov_deg, (58.5, 46.6), atol=1e-9)
    assert (camera.min_range, camera.max_range, camera.rate_hz) == (0.5, 4.5, 30.0)
    assert info['frame_id'] == 'camera_depth_optical_frame' and info['d'] == [0.0] * 5


def test_look_at_pose_points_the_optical_axis_at_the_target():
    rng = np.random.default_rng(1)
    for _ in range(20):
        eye, target = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        position, quaternion = pose_from_look_at(eye, target, (0, 0, 1))
        # pybullet's own (x, y, z, w)
        rotation = np.array(p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
        forward = (target - eye) / np.linalg.norm(target - eye)
        np.testing.assert_allclose(position, eye)
        np.testing.assert_allclose(rotation[:, 2], forward, atol=1e-9)   # z forward
        assert abs(rotation[:, 0] @ [0, 0, 1]) < 1e-9                      # x right, horizontal
        assert rotation[:, 1] @ [0, 0, 1] <= 1e-9                          # y down
    with pytest.raises(ValueError, match='parallel'):
        pose_from_look_at([0, 0, 0], [0, 0, 1], [0, 0, 1])


def test_K_projection_matches_the_rendered_pixels():
    """
    Thin fronto-parallel plates with edges at random sub-pixel positions.

    the rendered pixels are exactly those whose centre K-projects inside the plate, and their depth
    is the plate's.
    """
    config = small_config()
    camera = DepthCamera(config.cameras[0])
    camera.look_at([1.2, 1.0, 0.9], [0.0, 0.0, 0.3])
    fx, fy, cx, cy = 190.0, 175.0, 97.3, 78.6
    rng = np.random.default_rng(7)
    client = p.connect(p.DIRECT)
    try:
        plates = []
        for row in range(3):
            for col in range(4):
                # image rectangle inside cell (col, row) of a 4 x 3 grid, edges at random sub-pixel
                # spots
                u0, u1 = 8 + 48 * col + rng.uniform(0, 8), 8 + 48 * col + rng.uniform(24, 36)
                v0, v1 = 8 + 48 * row + rng.uniform(0, 8), 8 + 48 * row + rng.uniform(24, 36)
                z = rng.uniform(0.8, 3.0)
                corners = np.array([[(u0 - cx) * z / fx, (v0 - cy) * z / fy],
                                    [(u1 - cx) * z / fx, (v1 - cy) * z / fy]])
                centre_c = np.array([corners[:, 0].mean(), corners[:, 1].mean(), z + 5e-5])
                half = [0.5 * (corners[1, 0] - corners[0, 0]),
                        0.5 * (corners[1, 1] - corners[0, 1]), 5e-5]
                visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
                centre_w = camera.rotation @ centre_c + camera.position
                body = p.createMultiBody(0, -1, visual, basePosition=centre_w.tolist(),
                                         baseOrientation=camera.quaternion.tolist(),
                                         physicsClientId=client)
                plates.append((body, u0, u1, v0, v1, z))
        depth, ids = camera.render_raw(client)
    finally:
        p.disconnect(client)
    columns, rows = np.arange(200), np.arange(150)
    for body, u0, u1, v0, v1, z in plates:
        inside = (
            ((columns >= u0) & (columns <= u1))[None, :] & ((rows >= v0) & (rows <= v1))[:, None])
        rendered = ids == body
        # pixel centres within 0.02 px of an edge may go either way
        near_edge = ((np.abs(columns - u0) < 0.02) | (np.abs(columns - u1) < 0.02))[None, :] | \
                    ((np.abs(rows - v0) < 0.02) | (np.abs(rows - v1) < 0.02))[:, None]
        np.testing.assert_array_equal(rendered & ~near_edge, inside & ~near_edge)
        np.testing.assert_allclose(depth[rendered], z, atol=2e-5)
    # and the camera's own projection agrees with K written out
    points = rng.uniform(-1, 1, (20, 3)) + [0, 0, 0.3]
    pc = (points - camera.position) @ camera.rotation
    uv, z = camera.world_to_pixel(points)
    np.testing.assert_allclose(
        uv, np.column_stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy]))
    np.testing.assert_allclose(z, pc[:, 2])


def test_noise_free_depth_back_projects_onto_the_true_surfaces():
    config = small_config()
    person = standing_person((0.75, -0.35), math.pi, reach_target=(0.3, -0.3, 0.35))
    with SimWorld(config, people=[person], start_time=50.0) as world:
        box = ([0.3, 0.5, -0.5], [0.12, 0.2, 0.1], [0.3, 0.2, 0.5])
        box_id = world.add_static_box(*box)
        world.step(1)
        frame = world.render()
        camera = world.cameras[0]
        points, v, u = back_project(frame.depth_m, camera.K, camera.rotation, camera.position)
        ids = frame.body_ids[v, u]
        floor, pedestal = world.static_bodies[:2]
        wc = world.config.world
        pedestal_half = np.array([*wc.pedestal_half_extents, (wc.pedestal_top_z - wc.floor_z) / 2])
        box_rotation = np.array(
            p.getMatrixFromQuaternion(p.getQuaternionFromEuler(box[2]))).reshape(3, 3)
        checks = {
            floor: box_signed_distance(points, np.array([0, 0, wc.floor_z - 0.05]), np.eye(3),
                                       np.array(
                                           [wc.floor_half_extent, wc.floor_half_extent, 0.05])),
            pedestal: box_signed_distance(points, np.array([0, 0, wc.floor_z + pedestal_half[2]]),
                                          np.eye(3), pedestal_half),
            box_id: box_signed_distance(points, np.array(box[0]), box_rotation, np.array(box[1])),
        }
        capsules = person.capsules_at(world.sim_time)
        person_distance = np.min([capsule_distance(points, a, b, r) for a, b, r in zip(*capsules)],
                                 axis=0)
        for body, distance in checks.items():
            mask = ids == body
            assert mask.sum() > 100, body
            assert np.abs(distance[mask]).max() < 2e-3, (body, np.abs(distance[mask]).max())
        mask = frame.labels[v, u] == LABEL_PERSON
        assert mask.sum() > 300
        assert np.abs(person_distance[mask]).max() < 2e-3, np.abs(person_distance[mask]).max()
        # 16UC1 and 32FC1 carry the same readings; noise off keeps 32FC1 exact within range
        valid = frame.depth_mm > 0
        np.testing.assert_array_equal(valid, np.isfinite(frame.depth_m))
        # (to the nearest millimetre; float32 rounding may move a half-millimetre tie)
        np.testing.assert_allclose(frame.depth_mm[valid], frame.depth_m[valid] * 1000.0,
                                   atol=0.5 + 1e-3)
        in_range = np.isfinite(frame.true_depth) & (frame.true_depth >= 0.5) & (
            frame.true_depth <= 4.5)
        np.testing.assert_array_equal(valid, in_range)
        assert frame.depth_mm.dtype == np.uint16 and frame.depth_m.dtype == np.float32


def test_static_layer_composite_equals_one_render_and_second_camera():
    """
    Camera 0 composites a cached scenery layer with a culled render of the moving bodies.

    camera 1 (same pose, a second camera by configuration) renders everything in one pass.
    """
    cam = {**SMALL_CAMERA, 'name': 'cached'}
    full = {**SMALL_CAMERA, 'name': 'single_pass', 'static_cache': False, 'frame_id': 'cam2'}
    config = load_sim_config(overrides={'cameras': [cam, full]})
    person = standing_person((0.7, -0.4), math.pi, reach_target=(0.2, -0.3, 0.4))
    with SimWorld(config, people=[person], start_time=3.0) as world:
        world.set_joint_positions([-1.5, 0.7, 0.0, 0.8, 0.0, 0.3, 0.0])
        assert [c.name for c in world.cameras] == ['cached', 'single_pass']
        for _ in range(2):
            world.step(12)
            cached, single = world.render(0), world.render(1)
            assert (cached.camera, single.camera) == ('cached', 'single_pass')
            both = np.isfinite(cached.true_depth) & np.isfinite(single.true_depth)
            np.testing.assert_array_equal(np.isfinite(cached.true_depth),
                                          np.isfinite(single.true_depth))
            np.testing.assert_allclose(cached.true_depth[both], single.true_depth[both], atol=2e-4)
            assert np.mean(cached.body_ids != single.body_ids) < 1e-3
            assert {LABEL_STATIC, LABEL_ROBOT, LABEL_PERSON} <= set(np.unique(cached.labels))
            assert set(np.unique(cached.instances)) == {0, 1}
            np.testing.assert_array_equal(cached.instances == 1, cached.labels == LABEL_PERSON)


def test_nothing_in_view_gives_no_reading():
    config = small_config(
        pose={'eye': [0.0, 0.0, 5.0], 'target': [0.0, 0.0, 10.0], 'up': [1.0, 0.0, 0.0]})
    with SimWorld(config, people=[]) as world:
        frame = world.render()
        assert np.all(frame.labels == LABEL_NONE) and np.all(frame.depth_mm == 0)
        assert np.all(np.isnan(frame.depth_m))


def test_render_window_must_lie_in_the_image():
    camera = DepthCamera(small_config().cameras[0])
    with pytest.raises(ValueError, match='render window'):
        camera.render_raw(0, (190, 0, 20, 10))


# --- the sensor model ----------------------------------------------------------------------------

def noise(**changes):
    base = dict(enabled=True, axial=(0.0012, 0.0019, 0.4), quantize=True, edge_dropout=0.0,
                edge_jump=(0.02, 0.01), edge_width_px=1, projector_baseline=0.0)
    base.update(changes)
    return NoiseConfig(**base)


def test_axial_noise_grows_with_depth_as_the_model_says():
    model = noise()
    for z in (1.0, 2.0, 3.0, 4.0):
        depth = np.full((200, 200), z)
        _, depth_m = apply_sensor_model(depth, model, np.random.default_rng(int(z)), 570.0, 0.5,
                                        4.5 + 0.5)
        values = depth_m[np.isfinite(depth_m)].astype(np.float64)
        sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
        assert values.size > 0.99 * depth.size
        assert abs(values.std() / sigma - 1.0) < 0.05, (z, values.std(), sigma)
        assert abs(values.mean() - z) < 5 * sigma / math.sqrt(values.size) + 5e-4
        np.testing.assert_allclose(axial_sigma(z, model.axial), sigma)


def test_quantisation_to_one_millimetre_in_both_encodings():
    depth = np.random.default_rng(3).uniform(0.6, 4.4, (60, 80))
    depth_mm, depth_m = apply_sensor_model(depth, noise(), np.random.default_rng(4), 570.0, 0.5,
                                           4.5)
    valid = depth_mm > 0
    assert valid.mean() > 0.99
    np.testing.assert_array_equal(depth_m[valid],
                                  depth_mm[valid].astype(np.float32) / np.float32(1000))
    assert np.all(np.isnan(depth_m[~valid]))
    _, exact = apply_sensor_model(depth, noise(quantize=False, axial=(0, 0, 0)),
                                  np.random.default_rng(4), 570.0, 0.5, 4.5)
    np.testing.assert_array_equal(exact, depth.astype(np.float32))   # quantize off: exact metres


def test_no_reading_outside_the_range_or_without_a_surface():
    depth = np.array([[0.3, 0.49, 0.5, 2.0, 4.5, 4.51, 10.0, np.inf, np.nan, 0.0]])
    for model in (NoiseConfig.off(), noise(axial=(0.0, 0.0, 0.0))):
        depth_mm, depth_m = apply_sensor_model(depth, model, np.random.default_rng(0), 570.0, 0.5,
                                               4.5)
        np.testing.assert_array_equal(depth_mm[0], [0, 0, 500, 2000, 4500, 0, 0, 0, 0, 0])
        np.testing.assert_array_equal(np.isnan(depth_m[0]), depth_mm[0] == 0)
    with pytest.raises(ValueError, match='2-D'):
        apply_sensor_model(np.ones(5), noise(), np.random.default_rng(0), 570.0, 0.5, 4.5)


def test_missing_pixels_at_depth_discontinuities():
    depth = np.full((40, 60), 3.0)
    depth[:, :30] = 1.5                       # a vertical step between columns 29 and 30
    depth[20, 10] += 0.01                     # a 1 cm bump: below the j0 + j2 z^2 threshold
    for width, expected_columns in ((1, [29, 30]), (2, [28, 29, 30, 31])):
        depth_mm, _ = apply_sensor_model(depth, noise(axial=(0, 0, 0), edge_dropout=1.0,
                                                      edge_width_px=width),
                                         np.random.default_rng(0), 570.0, 0.5, 4.5)
        missing = np.nonzero(np.all(depth_mm == 0, axis=0))[0]
        np.testing.assert_array_equal(missing, expected_columns)
        assert np.all(depth_mm[:, [c for c in range(60) if c not in expected_columns]] > 0)
    depth_mm, _ = apply_sensor_model(depth, noise(axial=(0, 0, 0), edge_dropout=0.5),
                                     np.random.default_rng(5), 570.0, 0.5, 4.5)
    assert 0.35 < np.mean(depth_mm[:, [29, 30]] == 0) < 0.65
    assert np.all(depth_mm[:, :29] > 0) and np.all(depth_mm[:, 31:] > 0)


def shadow_reference(depth, fx, cx, baseline, fg_depth, fg_columns):
    """
    Independent geometric check.

    cast the projector ray to each background point and test whether it crosses the foreground
    plate (a fronto-parallel plate at fg_depth).
    """
    height, width = depth.shape
    u = np.arange(width, dtype=float)
    x_bg = (u - cx) * depth[0] / fx                       # background point, camera frame
    x_cross = baseline + (x_bg - baseline) * fg_depth / depth[0]  # ray hits the plate's plane here
    u_cross = fx * x_cross / fg_depth + cx
    blocked = (u_cross >= fg_columns[0] - 0.5) & (u_cross <= fg_columns[1]
                                                  + 0.5) & (depth[0] > fg_depth)
    return np.repeat(blocked[None, :], height, axis=0)


@pytest.mark.parametrize('baseline', [0.075, -0.075])
def test_projector_shadow_beside_nearer_objects(baseline):
    fx, cx = 570.0, 99.5
    depth = np.full((30, 200), 3.0)
    depth[:, 80:120] = 1.5
    depth_mm, _ = apply_sensor_model(depth, noise(axial=(0, 0, 0), projector_baseline=baseline),
                                     np.random.default_rng(0), fx, 0.5, 4.5)
    missing = depth_mm == 0
    reference = shadow_reference(depth, fx, cx, baseline, 1.5, (80, 119))
    width = fx * abs(baseline) * (1 / 1.5 - 1 / 3.0)      # 14.25 px
    assert abs(missing[0].sum() - width) <= 1.0
    side = np.nonzero(missing[0])[0]
    # +x projector: shadow on the left
    assert (side.max() < 80) if baseline > 0 else (side.min() >= 120)
    assert np.mean(missing != reference) <= 1.0 / 200 + 1e-12     # agree up to one boundary column
    assert not np.any(missing[:, 80:120])


def test_sensor_model_is_seeded_and_switchable():
    depth = np.random.default_rng(0).uniform(0.6, 4.0, (50, 70))
    depth[10:20, 10:30] = 1.0
    model = load_sim_config().cameras[0].noise
    first = apply_sensor_model(depth, model, np.random.default_rng(11), 570.0, 0.5, 4.5)
    again = apply_sensor_model(depth, model, np.random.default_rng(11), 570.0, 0.5, 4.5)
    other = apply_sensor_model(depth, model, np.random.default_rng(12), 570.0, 0.5, 4.5)
    np.testing.assert_array_equal(first[0], again[0])
    assert np.any(first[0] != other[0])
    off_mm, off_m = apply_sensor_model(depth, NoiseConfig.off(), np.random.default_rng(11), 570.0,
                                       0.5, 4.5)
    np.testing.assert_array_equal(off_mm, np.rint(depth * 1000).astype(np.uint16))
    np.testing.assert_array_equal(off_m, depth.astype(np.float32))


def test_sensor_model_draws_as_documented():
    """
    Dropout uniforms for the discontinuity pixels, then the bank offset.

    the k-th reading takes the bank's normal at offset + k, wrapping around (a bank smaller than
    the image).
    """
    depth = np.full((40, 60), 3.0)
    depth[:, :30] = 1.5                       # discontinuity pixels: columns 29 and 30
    depth[5, 40] = np.inf  # a hole: its four neighbours are discontinuity pixels too
    model = noise(edge_dropout=0.5, quantize=False)
    bank = np.random.default_rng(1).standard_normal(997).astype(np.float32)
    _, depth_m = apply_sensor_model(depth, model, np.random.default_rng(8), 570.0, 0.5, 4.5,
                                    bank=bank)
    edge = np.zeros(depth.shape, dtype=bool)
    edge[:, [29, 30]] = True
    edge[[4, 6, 5, 5], [40, 40, 39, 41]] = True
    rng = np.random.default_rng(8)
    dropped = np.zeros(depth.shape, dtype=bool)
    dropped[edge] = rng.random(edge.sum()) < 0.5      # boolean indexing is row-major
    offset = rng.integers(bank.size)
    reading = np.isfinite(depth) & ~dropped
    expected = np.full(depth.shape, np.nan)
    normals = bank[(offset + np.arange(reading.sum())) % bank.size].astype(np.float64)
    z = depth[reading]
    expected[reading] = z + (0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)) * normals
    np.testing.assert_array_equal(depth_m, expected.astype(np.float32))
    assert 0 < dropped.sum() < edge.sum() and reading.sum() > 2 * bank.size


def test_normal_bank_noise_is_independent_within_and_between_frames():
    bank = normal_bank()
    assert bank is normal_bank() and bank.dtype == np.float32 and bank.size == NORMAL_BANK_SIZE
    assert not bank.flags.writeable
    assert abs(float(bank.mean(dtype=np.float64))) < 5.0 / math.sqrt(bank.size)
    assert abs(float(bank.std(dtype=np.float64)) - 1.0) < 5.0 / math.sqrt(2.0 * bank.size)
    # frames of a static scene: standardised noise per pixel, uncorrelated with the neighbour
    # pixel and with the same pixel in the next frames
    config = small_config(noise={'enabled': True, 'quantize': False, 'edge_dropout': 0.0,
                                 'projector_baseline': 0.0})
    with SimWorld(config, people=[]) as world:
        residuals = []
        for _ in range(4):
            world.step()
            frame = world.render()
            true = frame.true_depth.astype(np.float64)
            residuals.append(
                (frame.depth_m - true) / axial_sigma(true, config.cameras[0].noise.axial))
    residuals = np.array(residuals)
    valid = np.all(np.isfinite(residuals), axis=0)
    assert valid.sum() > 10000
    r = residuals[:, valid]
    assert np.all(np.abs(r.mean(axis=1)) < 0.05) and np.all(np.abs(r.std(axis=1) - 1.0) < 0.05)
    beside = valid[:, :-1] & valid[:, 1:]
    for k in range(4):
        assert abs(
            np.corrcoef(residuals[k][:, :-1][beside], residuals[k][:, 1:][beside])[0, 1]) < 0.03
        for m in range(k):
            assert abs(np.corrcoef(r[k], r[m])[0, 1]) < 0.03


def test_world_frames_are_deterministic_per_seed_and_step():
    config = small_config(noise={'enabled': True})
    with SimWorld(config, people=[], seed=5) as a, SimWorld(config, people=[], seed=5) as b, \
            SimWorld(config, people=[], seed=6) as c:
        for world in (a, b, c):
            world.step(3)
        fa, fb, fc = a.render(), b.render(), c.render()
        np.testing.assert_array_equal(fa.depth_mm, fb.depth_mm)
        np.testing.assert_array_equal(a.render().depth_mm, fa.depth_mm)   # same step, same noise
        assert np.any(fa.depth_mm != fc.depth_mm)
        a.step(1)
        assert np.any(a.render().depth_mm != fa.depth_mm)                 # new step, new noise


# --- the analytic renderer --------------------------------------------------------------------

def sdf(kind, row, points):
    """Signed distance of points (N, 3) to one primitive row (world frame), written out here."""
    a, b, r = row[2:5], row[5:8], row[8]
    if kind == 'sphere':
        return np.linalg.norm(points - a, axis=1) - r
    if kind == 'capsule':
        return capsule_distance(points, a, b, r)
    if kind == 'cylinder':
        axis = (b - a) / np.linalg.norm(b - a)
        rel = points - 0.5 * (a + b)
        along = rel @ axis
        radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
        q = np.column_stack([radial - r, np.abs(along) - 0.5 * np.linalg.norm(b - a)])
        return np.minimum(q.max(axis=1), 0.0) + np.linalg.norm(np.maximum(q, 0.0), axis=1)
    rotation = row[9:18].reshape(3, 3)
    return box_signed_distance(points, a, rotation, row[18:21])


def sphere_trace(kind, row, origin, directions, far=6.0):
    """First hit of unit rays by sphere tracing the SDF (exact for SDFs), inf when missed."""
    t = np.zeros(len(directions))
    alive = np.arange(len(directions))
    for _ in range(400):
        distance = sdf(kind, row, origin + t[alive, None] * directions[alive])
        t[alive] += np.maximum(distance, 0.0)
        alive = alive[(distance > 1e-9) & (t[alive] < far)]
        if alive.size == 0:
            break
    return np.where(t < far, t, np.inf)


def primitive_pixel_box(kind, row, camera):
    """Pixel rectangle (u0, u1, v0, v1) holding the projection of the primitive's world AABB."""
    if kind == 'box':
        corners = row[2:5] + (np.array(list(np.ndindex(2, 2, 2))) * 2
                              - 1) * row[18:21] @ row[9:18].reshape(3, 3).T
    else:
        lo = np.minimum(row[2:5], row[5:8]) - row[8]
        hi = np.maximum(row[2:5], row[5:8]) + row[8]
        corners = np.array(
            [np.where(np.array(bits, dtype=bool), hi, lo) for bits in np.ndindex(2, 2, 2)])
    uv, _ = camera.world_to_pixel(corners)
    return (int(np.floor(uv[:, 0].min())) - 2, int(np.ceil(uv[:, 0].max())) + 2,
            int(np.floor(uv[:, 1].min())) - 2, int(np.ceil(uv[:, 1].max())) + 2)


@pytest.mark.parametrize('kind', ['sphere', 'capsule', 'cylinder', 'box'])
def test_analytic_ray_casting_matches_sphere_tracing(kind):
    from mvee_avoidance.sim import _raycast_kernels as kernels
    from mvee_avoidance.sim.raycast import render_primitives
    config = small_config()
    camera = DepthCamera(config.cameras[0])
    camera.look_at([1.2, 0.4, 0.8], [0.0, 0.0, 0.2])
    rng = np.random.default_rng({'sphere': 1, 'capsule': 2, 'cylinder': 3, 'box': 4}[kind])
    for _ in range(3):
        row = np.zeros(kernels.ROW)
        row[0] = {'sphere': kernels.SPHERE, 'capsule': kernels.CAPSULE,
                  'cylinder': kernels.CYLINDER, 'box': kernels.BOX}[kind]
        row[1] = 9
        centre = rng.uniform(-0.15, 0.15, 3) + [0, 0, 0.2]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        half = rng.uniform(0.05, 0.25)
        row[2:5], row[5:8] = centre - half * axis, centre + half * axis
        row[8] = rng.uniform(0.04, 0.15)
        if kind == 'sphere':
            row[5:8] = row[2:5]
        if kind == 'box':
            q = rng.normal(size=4)
            row[2:5] = centre
            row[9:18] = np.array(p.getMatrixFromQuaternion(q / np.linalg.norm(q)))
            row[18:21] = rng.uniform(0.03, 0.2, 3)
        depth, ids = render_primitives(camera, row[None])
        assert (ids == 9).sum() > 200
        u0, u1, v0, v1 = primitive_pixel_box(kind, row, camera)    # no hit can lie outside it
        inside = np.zeros(depth.shape, dtype=bool)
        inside[max(v0, 0):v1 + 1, max(u0, 0):u1 + 1] = True
        v, u = np.nonzero(inside)
        rays = np.column_stack([(u - 97.3) / 190.0, (v - 78.6) / 175.0, np.ones(u.size)])
        norms = np.linalg.norm(rays, axis=1)
        traced = sphere_trace(kind, row, camera.position,
                              (rays / norms[:, None]) @ camera.rotation.T)
        expected = np.full(depth.shape, np.inf)
        expected[v, u] = traced / norms  # distance along the ray -> optical z
        hit = np.isfinite(expected)
        # silhouette pixels (rays grazing the surface) may go either way
        agree = np.isfinite(depth) == hit
        assert np.mean(~agree) < 0.004, np.mean(~agree)
        both = np.isfinite(depth) & hit
        # Sphere tracing never passes the first hit, but on grazing rays and near edges it stops
        # short of it (1e-9 from the surface can be far along a grazing ray): a lower bound, tight
        # away from the silhouette.
        assert np.all(depth[both] >= expected[both] - 1e-9)
        assert np.mean(np.abs(depth[both] - expected[both]) < 1e-6) > 0.98
        # Every hit lies on the surface and is where the ray enters (just before it: outside);
        # for a convex shape that makes it the first hit.
        points, _, _ = back_project(depth, camera.K, camera.rotation, camera.position)
        assert np.abs(sdf(kind, row, points)).max() < 1e-9
        before = camera.position + (points - camera.position) * (1 - 1e-4)
        assert np.all(sdf(kind, row, before) > 0)
        np.testing.assert_array_equal(ids == 9, np.isfinite(depth))


def test_primitives_drawn_over_the_static_layer_equal_drawing_them_alone_and_composing():
    """
    The renderer's fast path draws the moving primitives straight over a copy of the static layer.

    the reference renders them alone and composes the two layers here: the nearer surface, ties
    within TIE_TOLERANCE going to the primitive.
    """
    from mvee_avoidance.sim import _raycast_kernels as kernels
    from mvee_avoidance.sim.raycast import (box_primitive, capsule_primitives, render_over_layer,
                                            render_primitives)
    camera = DepthCamera(small_config().cameras[0])
    camera.set_pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])        # optical frame = world frame
    shape = (150, 200)
    static_depth = np.full(shape, np.inf)
    static_depth[:, :120] = 1.0                                    # a wall, body 4
    static_depth[100:, :] = 2.5                                    # the floor, body 3
    static_ids = np.where(np.isfinite(static_depth), np.where(static_depth == 1.0, 4, 3),
                          -1).astype(np.int32)
    labels_lut = np.array([LABEL_NONE] + [LABEL_STATIC] * 7
                          + [LABEL_ROBOT, LABEL_PERSON, LABEL_PERSON],
                          dtype=np.uint8)                          # indexed by body id + 1
    instances_lut = np.array([0] * 9 + [1, 2], dtype=np.int16)
    rows = np.vstack([
        capsule_primitives(np.array([[-0.3, -0.2, 1.1], [0.1, 0.0, 0.9]]),
                           np.array([[0.2, 0.3, 0.8], [0.4, 0.1, 1.4]]),
                           np.array([0.08, 0.12]), [7, 8]),
        # a sphere
        capsule_primitives(np.array([[0.0, 0.2, 2.0]]), np.array([[0.0, 0.2, 2.0]]),
                           np.array([0.3]), [9]),
        # flush: a tie
        box_primitive([-0.4, -0.35, 1.0 + 0.05 + 1e-5], np.eye(3), [0.05, 0.05, 0.05], 7)[None],
        # 0.1 mm behind
        box_primitive([-0.3, 0.1, 1.0 + 0.05 + 1e-4], np.eye(3), [0.04, 0.04, 0.05], 8)[None],
    ])
    moving_depth, moving_ids = render_primitives(camera, rows)
    static_wins = static_depth < moving_depth - kernels.TIE_TOLERANCE
    depth = np.where(static_wins, static_depth, moving_depth)
    ids = np.where(static_wins, static_ids, moving_ids)
    layer = (static_depth, static_ids, static_depth.astype(np.float32), labels_lut[static_ids + 1],
             instances_lut[static_ids + 1])
    before = [a.copy() for a in layer]
    got = render_over_layer(camera, rows, layer, labels_lut, instances_lut)
    np.testing.assert_array_equal(got[0], depth)
    np.testing.assert_array_equal(got[1], ids)
    np.testing.assert_array_equal(got[2], labels_lut[ids + 1])
    np.testing.assert_array_equal(got[3], instances_lut[ids + 1])
    np.testing.assert_array_equal(got[4], depth.astype(np.float32))
    for a, b in zip(layer, before):
        np.testing.assert_array_equal(a, b)                        # the cached layer is untouched
    tie = (np.abs(moving_depth - 1.0) < kernels.TIE_TOLERANCE) & (static_ids == 4)
    behind = (moving_ids == 8) & (static_ids == 4) & (moving_depth > 1.0 + kernels.TIE_TOLERANCE)
    assert tie.sum() > 20 and np.all(got[1][tie] == 7)             # ties go to the primitive
    assert behind.sum() > 20 and np.all(got[1][behind] == 4)
    assert {3, 4, 7, 8, 9} <= set(np.unique(got[1]))


def test_analytic_renderer_is_exact_and_agrees_with_tinyrenderer():
    cameras = [{**SMALL_CAMERA, 'name': 'tiny'},
               {**SMALL_CAMERA, 'name': 'analytic', 'renderer': 'analytic'},
               {**SMALL_CAMERA, 'name': 'analytic_all', 'renderer': 'analytic',
                'static_cache': False}]
    config = load_sim_config(overrides={'cameras': cameras})
    person = standing_person((0.7, -0.4), math.pi, reach_target=(0.2, -0.3, 0.4))
    with SimWorld(config, people=[person], start_time=3.0) as world:
        world.set_joint_positions([-1.5, 0.7, 0.0, 0.8, 0.0, 0.3, 0.0])
        world.step(5)
        tiny, analytic, analytic_all = (world.render(k) for k in range(3))
        camera = world.cameras[1]
        points, v, u = back_project(analytic.true_depth, camera.K, camera.rotation,
                                    camera.position)
        labels = analytic.labels[v, u]
        capsules = person.capsules_at(world.sim_time)
        on_person = np.min([capsule_distance(points, a, b, r) for a, b, r in zip(*capsules)],
                           axis=0)
        assert np.abs(on_person[labels == LABEL_PERSON]).max() < 1e-5     # exact, no tessellation
        arm = world.arm_capsule_links()
        on_arm = np.min([capsule_distance(points, a, b, r) for a, b, r in arm.values()], axis=0)
        moving_arm = (labels == LABEL_ROBOT) & (points[:, 2] > 1e-3)          # above the base disc
        assert moving_arm.sum() > 100 and np.abs(on_arm[moving_arm]).max() < 1e-5
        # same scene as TinyRenderer up to its tessellation; the all-analytic camera too
        for other in (tiny, analytic_all):
            assert np.mean(other.body_ids != analytic.body_ids) < 0.01
            same = (other.body_ids == analytic.body_ids) & np.isfinite(analytic.true_depth)
            close = np.abs(other.true_depth[same] - analytic.true_depth[same]) < 2e-3
            assert close.mean() > 0.98
        np.testing.assert_allclose(analytic_all.true_depth[np.isfinite(analytic_all.true_depth)],
                                   analytic.true_depth[np.isfinite(analytic_all.true_depth)],
                                   atol=1e-5)


def test_analytic_renderer_with_a_mesh_arm_falls_back_to_tinyrenderer_for_the_arm():
    import pybullet_data
    cameras = [{**SMALL_CAMERA, 'name': 'tiny'},
               {**SMALL_CAMERA, 'name': 'analytic', 'renderer': 'analytic'}]
    config = load_sim_config(overrides={'cameras': cameras})
    person = standing_person((0.7, -0.4), math.pi, reach_target=(0.2, -0.3, 0.4))
    with SimWorld(config, urdf_path=pybullet_data.getDataPath() + '/kuka_iiwa/model.urdf',
                  people=[person], start_time=3.0) as world:
        tiny, analytic = world.render(0), world.render(1)
        robot = tiny.labels == LABEL_ROBOT
        assert robot.sum() > 100
        assert np.mean(analytic.labels[robot] == LABEL_ROBOT) > 0.99
        same = robot & (analytic.labels == LABEL_ROBOT)
        np.testing.assert_allclose(analytic.true_depth[same], tiny.true_depth[same], atol=1e-4)
        assert np.mean(tiny.body_ids != analytic.body_ids) < 0.01
