"""
Tests of the perception pipeline and its accuracy against the ground truth.

core/perception/pipeline (the pipeline), core/perception/tracking,
core/perception/joint_history,
the parameters, and the accuracy of the whole chain against the simulator's ground truth.
"""
import math

import numpy as np
import pytest
import yaml

from mvee_avoidance.testing.scenes import distance_to_capsules, render_capsules
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics, back_project
from mvee_avoidance.core.perception.joint_history import JointHistory
from mvee_avoidance.core.perception import STAGES, PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.perception.parameters import default_config_path, parameter_schema
from mvee_avoidance.core.perception.tracking import ObstacleTracker

KINECT = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
IDENTITY = CameraExtrinsics.identity()


def synthetic_params(**values):
    base = dict(background_frames=0, workspace_min=[-5, -5, 0.1], workspace_max=[5, 5, 6])
    base.update(values)
    return PerceptionParameters.from_dict(base)


# --- parameters ------------------------------------------------------------------------------

def test_parameter_file_lists_every_parameter_with_unit_range_and_description():
    with open(default_config_path(), encoding='utf-8') as stream:
        entries = yaml.safe_load(stream)['perception']
    defaults = PerceptionParameters.defaults().as_dict()
    assert set(entries) == set(defaults)
    for name, entry in entries.items():
        assert entry['unit'] and len(entry['description']) > 20, name
        rules = entry.get('validation') or {}
        if entry['type'] == 'string':
            assert 'one_of<>' in rules, name
        elif entry['type'] in ('double', 'int'):
            assert 'bounds<>' in rules, name
        elif entry['type'] == 'double_array':
            assert 'fixed_size<>' in rules and 'element_bounds<>' in rules, name
        expected = entry['default_value']
        assert defaults[name] == (list(map(float, expected)) if isinstance(expected, list)
                                  else expected)
    assert [spec.name for spec in parameter_schema()] == list(entries)


@pytest.mark.parametrize('name, value, message', [
    ('min_depth', -1.0, r"'min_depth' = -1.0 violates bounds<>: \[0.0, 20.0\]"),
    ('max_depth', math.nan, "'max_depth'"),
    ('opening_kernel', 2.5, "'opening_kernel' = 2.5 violates type: int"),
    ('min_component_area', 0, "'min_component_area' = 0 violates bounds<>"),
    ('emit_bounding_boxes', 1, "'emit_bounding_boxes' = 1 violates type: bool"),
    ('workspace_min', [0.0, 0.0], r"'workspace_min' = \[0.0, 0.0\] violates fixed_size<>: \[3\]"),
    ('workspace_max', [1.0, 1.0, 1e9], "'workspace_max'.*violates element_bounds<>"),
    ('radius_model', 'round',
     r"'radius_model' = 'round' violates one_of<>: \[\[silhouette, paper\]\]"),
    ('velocity_smoothing', 1.5, "'velocity_smoothing'"),
    ('background_margin', 'a', "'background_margin' = 'a' violates type: double"),
    ('no_such_parameter', 1, 'unknown perception parameter'),
])
def test_bad_parameter_raises_naming_it(name, value, message):
    with pytest.raises(ValueError, match=message):
        PerceptionParameters.from_dict({name: value})


def test_parameter_relations_and_conversions(tmp_path):
    with pytest.raises(ValueError, match="'max_depth'.*must exceed"):
        PerceptionParameters.from_dict({'min_depth': 2.0, 'max_depth': 1.0})
    with pytest.raises(ValueError, match="'workspace_max'"):
        PerceptionParameters.from_dict({'workspace_min': [0, 0, 0], 'workspace_max': [1, 0, 1]})
    with pytest.raises(ValueError, match='mapping'):
        PerceptionParameters.from_dict([('min_depth', 1.0)])
    params = PerceptionParameters.from_dict({'opening_kernel': 5.0, 'workspace_min': (0, 0, 0)})
    assert params.opening_kernel == 5 and isinstance(params.opening_kernel, int)
    assert params.workspace_min == (0.0, 0.0, 0.0)
    assert params.replace(max_obstacles=3).max_obstacles == 3
    with pytest.raises(ValueError, match="'max_obstacles'"):
        params.replace(max_obstacles=0)
    overrides = tmp_path / 'overrides.yaml'
    overrides.write_text('min_depth: 0.8\nbackground_frames: 0\n')
    loaded = PerceptionParameters.from_yaml(overrides)
    assert loaded.min_depth == 0.8 and loaded.background_frames == 0
    ros_file = tmp_path / 'ros.yaml'
    ros_file.write_text('perception_node:\n  ros__parameters:\n    max_obstacles: 4\n')
    assert PerceptionParameters.from_yaml(ros_file).max_obstacles == 4
    bad = tmp_path / 'bad.yaml'
    bad.write_text('min_depth: -3\n')
    with pytest.raises(ValueError, match="'min_depth'"):
        PerceptionParameters.from_yaml(bad)
    assert PerceptionParameters.from_yaml(default_config_path()) == PerceptionParameters.defaults()


# --- joint history -----------------------------------------------------------------------------

def test_joint_history_nearest_stamp():
    history = JointHistory(capacity=5)
    with pytest.raises(ValueError, match='empty'):
        history.nearest(0.0)
    for k in range(8):                               # capacity 5: 3..7 stay
        history.add(0.1 * k, np.full(7, float(k)))
    assert len(history) == 5 and history.latest_stamp == pytest.approx(0.7)
    for query, expected in [(0.0, 3), (0.33, 3), (0.36, 4), (0.45, 4), (0.651, 7), (9.0, 7)]:
        stamp, q = history.nearest(query)
        assert q[0] == expected and stamp == pytest.approx(0.1 * expected)
    stamp, _ = history.nearest(0.45)                 # a tie goes to the earlier state
    assert stamp == pytest.approx(0.4)
    q = history.nearest(0.5)[1]
    q[:] = -1
    assert history.nearest(0.5)[1][0] == 5, 'nearest returns a copy'


def test_joint_history_rejects_out_of_order_stale_and_bad():
    history = JointHistory(capacity=3)
    history.add(1.0, np.zeros(7))
    with pytest.raises(ValueError, match='out of order'):
        history.add(0.5, np.zeros(7))
    with pytest.raises(ValueError, match='out of order'):
        history.add(1.0, np.zeros(7))
    with pytest.raises(ValueError, match='7'):
        history.add(2.0, np.zeros(6))
    with pytest.raises(ValueError, match='NaN'):
        history.add(2.0, np.full(7, np.nan))
    with pytest.raises(ValueError, match='finite'):
        history.add(math.inf, np.zeros(7))
    with pytest.raises(ValueError, match='stale'):
        history.nearest(1.2, tolerance=0.1)
    assert history.nearest(1.05, tolerance=0.1)[0] == 1.0
    with pytest.raises(ValueError, match='capacity'):
        JointHistory(0)
    history.clear()
    assert len(history) == 0
    history.add(0.1, np.ones(7))                     # after clear, earlier stamps are fine
    assert history.nearest(0.0)[0] == pytest.approx(0.1)


# --- tracking --------------------------------------------------------------------------------

def test_tracker_keeps_ids_and_estimates_velocity():
    tracker = ObstacleTracker(gate=0.3, smoothing=0.5, max_gap=0.5)
    velocity = np.array([[1.0, 0.0, 0.0], [0.0, -0.5, 0.2]])
    start = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 1.0]])
    first = tracker.update(0.0, start)
    assert first.ids.tolist() == [0, 1] and np.all(first.velocities == 0)
    for k in range(1, 6):
        t = k / 30
        order = [1, 0] if k % 2 else [0, 1]          # the detections come in any order
        update = tracker.update(t, (start + velocity * t)[order])
        assert update.updated and update.ids.tolist() == order
        np.testing.assert_allclose(update.velocities, velocity[order], atol=1e-9)
    new = tracker.update(6 / 30, np.vstack([start + velocity * 6 / 30, [[3.0, 3.0, 3.0]]]))
    assert new.ids.tolist() == [0, 1, 2] and np.all(new.velocities[2] == 0)


def test_tracker_ignores_out_of_order_and_resets_after_a_gap():
    tracker = ObstacleTracker(gate=0.3, smoothing=1.0, max_gap=0.5)
    tracker.update(1.0, [[0.0, 0.0, 1.0]])
    tracker.update(1.1, [[0.1, 0.0, 1.0]])
    stale = tracker.update(1.05, [[0.05, 0.0, 1.0], [2.0, 2.0, 2.0]])
    assert not stale.updated and stale.ids.tolist() == [0, -1]
    np.testing.assert_allclose(stale.velocities[0], [1.0, 0.0, 0.0])
    assert tracker.stamp == 1.1 and tracker.track_ids == [0]
    later = tracker.update(2.0, [[0.2, 0.0, 1.0]])   # 0.9 s later: the track is gone
    assert later.ids.tolist() == [1] and np.all(later.velocities == 0)
    far = tracker.update(2.1, [[1.0, 0.0, 1.0]])     # beyond the gate: a new obstacle
    assert far.ids.tolist() == [2]
    with pytest.raises(ValueError, match='NaN'):
        tracker.update(3.0, [[np.nan, 0.0, 0.0]])
    with pytest.raises(ValueError, match='gate'):
        ObstacleTracker(gate=0.0)


# --- the pipeline on analytic scenes ------------------------------------------------------------

def test_pipeline_primitives_cover_a_rendered_capsule_scene():
    capsules = [((-0.6, -0.2, 2.2), (-0.5, 0.4, 2.3), 0.1),
                ((0.3, -0.3, 1.8), (0.6, 0.2, 1.9), 0.07)]
    depth, hit = render_capsules(KINECT, IDENTITY, capsules)
    pipeline = PerceptionPipeline(KINECT, IDENTITY, synthetic_params())
    result = pipeline.process(depth, 5.0)
    assert len(result.obstacles) == 2 and result.obstacle_ids.tolist() == [0, 1]
    primitives = result.primitives
    assert primitives.n_boxes == 2
    assert sorted(set(primitives.obstacle_id.tolist())) == [0, 1]
    surface = back_project(depth, KINECT)[hit >= 0]
    caps = list(zip(primitives.capsule_a, primitives.capsule_b, primitives.capsule_radius))
    assert np.mean(distance_to_capsules(surface, caps) <= 0.003) > 0.99
    for box_center, rotation, half in zip(primitives.box_center, primitives.box_rotation,
                                          primitives.box_half_extents):
        inside = np.all(np.abs((surface - box_center) @ rotation) <= half + 0.003, axis=1)
        assert inside.any()
    assert set(result.timings) == set(STAGES) | {'total'}
    assert result.timings['total'] >= sum(result.timings[s] for s in STAGES) * 0.999
    segments = result.skeleton_segments
    own = sum(o.capsule_a.shape[0] for o in result.obstacles)
    assert segments.shape == (own, 2, 3)
    assert result.skeleton_segment_ids.shape == (own,)
    assert result.skeleton_image().sum() == sum(len(o.skeleton_pixels) for o in result.obstacles)
    assert len(result.capsules) == own
    # the rest of the primitive capsules are the occlusion-shadow rungs, behind the capsules
    assert primitives.n_capsules > own
    no_boxes = PerceptionPipeline(KINECT, IDENTITY, synthetic_params(emit_bounding_boxes=False))
    assert no_boxes.process(depth, 0.0).primitives.n_boxes == 0


def test_pipeline_recovers_the_velocity_of_a_moving_capsule():
    velocity = np.array([0.8, -0.1, 0.3])
    pipeline = PerceptionPipeline(KINECT, IDENTITY, synthetic_params(velocity_smoothing=0.5))
    a0, b0 = np.array([-0.5, -0.3, 2.0]), np.array([-0.4, 0.3, 2.1])
    for k in range(12):
        t = 10.0 + k / 30.0
        depth, _ = render_capsules(KINECT, IDENTITY,
                                   [(a0 + velocity * (t - 10), b0 + velocity * (t - 10), 0.08)])
        result = pipeline.process(depth, t)
        assert result.obstacle_ids.tolist() == [0], 'one obstacle, one stable id'
    np.testing.assert_allclose(result.velocities[0], velocity, atol=0.04)


def test_pipeline_background_learning_and_relearning():
    wall = np.full((480, 640), 3.0, np.float32)
    params = synthetic_params(background_frames=3)
    pipeline = PerceptionPipeline(KINECT, IDENTITY, params)
    scene, _ = render_capsules(KINECT, IDENTITY, [((0.0, -0.3, 2.0), (0.1, 0.3, 2.0), 0.08)],
                               background=3.0)
    for stamp in (0.0, 0.1, 0.2):
        result = pipeline.process(wall, stamp)
    assert result.background_ready and len(result.obstacles) == 0
    assert len(pipeline.process(scene, 0.3).obstacles) == 1
    pipeline.relearn_background()
    learning = pipeline.process(scene, 0.4)
    assert not learning.background_ready and len(learning.primitives) == 0
    for stamp in (0.5, 0.6):
        pipeline.process(scene, stamp)           # the capsule is now part of the background
    assert pipeline.background.ready and len(pipeline.process(scene, 0.7).obstacles) == 0
    with pytest.raises(ValueError, match='background_frames is 0'):
        PerceptionPipeline(KINECT, IDENTITY, synthetic_params()).relearn_background()


def test_pipeline_rejects_bad_input_and_handles_empty_frames():
    pipeline = PerceptionPipeline(KINECT, IDENTITY, synthetic_params())
    with pytest.raises(ValueError, match='camera gives'):
        pipeline.process(np.ones((10, 10), np.float32), 0.0)
    with pytest.raises(ValueError, match='float metres'):
        pipeline.process(np.ones((480, 640), np.uint16), 0.0)
    with pytest.raises(ValueError, match='stamp'):
        pipeline.process(np.ones((480, 640), np.float32), math.nan)
    with pytest.raises(ValueError, match='intrinsics'):
        PerceptionPipeline(None, IDENTITY)
    empty = pipeline.process(np.full((480, 640), np.nan, np.float32), 1.0)
    assert len(empty.primitives) == 0 and empty.centroids.shape == (0, 3)
    assert empty.skeleton_segments.shape == (0, 2, 3)


# --- accuracy against the simulator's ground truth -----------------------------------------------

def sphere_overhang(model):
    """
    Return how far the worst lifted skeleton sphere sticks out of the obstacle's capsules.

    How far the worst lifted skeleton sphere sticks out of the obstacle's capsules (<= 0:
    every sphere inside one of them), brute force.
    """
    capsules = list(zip(model.capsule_a, model.capsule_b, model.capsule_radius))
    return float(
        np.max(distance_to_capsules(model.skeleton_points, capsules) + model.skeleton_radii))


@pytest.fixture(scope='module')
def sim_run():
    """
    Run the paper's scenario from 22 s; return perception next to the ground truth per frame.

    The paper's scenario from 22 s (approach, reach, withdrawal) at 30 Hz, the arm moving
    towards its goal posture; per frame the perception result next to the ground truth.
    """
    from mvee_avoidance import default_urdf_path
    from mvee_avoidance.core.geometry import segments_vs_primitives
    from mvee_avoidance.core.geometry.kinematics import ArmModel
    from mvee_avoidance.core.perception.segmentation import (PIXEL_BACKGROUND, PIXEL_DEPTH_EDGE,
                                                             PIXEL_NO_READING,
                                                             PIXEL_OUTSIDE_WORKSPACE, PIXEL_ROBOT)
    from mvee_avoidance.sim.ground_truth import true_clearance
    from mvee_avoidance.sim.kinect import LABEL_PERSON, LABEL_ROBOT
    from mvee_avoidance.sim.world import SimWorld

    model = ArmModel.from_urdf(default_urdf_path())
    empty = SimWorld(people=[])
    camera = empty.cameras[0]
    intrinsics = CameraIntrinsics.from_matrix(camera.K, camera.intrinsics.width,
                                              camera.intrinsics.height)
    extrinsics = CameraExtrinsics.from_pose(camera.position, camera.quaternion)
    params = PerceptionParameters.defaults()
    pipeline = PerceptionPipeline(intrinsics, extrinsics, params)
    for _ in range(params.background_frames):        # the background: the scene without people
        empty.step(8)
        frame = empty.render()
        pipeline.process(frame.depth_m, frame.stamp)
    empty.close()
    world = SimWorld(start_time=22.0)
    q_goal = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.6, 0.0])
    rows = []
    not_filtered = (PIXEL_NO_READING, PIXEL_BACKGROUND, PIXEL_DEPTH_EDGE, PIXEL_OUTSIDE_WORKSPACE)
    k = 0
    while world.sim_time < 29.5:
        world.set_joint_positions(q_goal * min(1.0, (world.sim_time - 22.0) / 7.5))
        world.step(8)
        frame = world.render()
        skeleton = model.skeleton(world.joint_positions())
        result = pipeline.process(frame.depth_m, frame.stamp, skeleton)
        capsules = result.capsules
        truth = true_clearance(world).minimum
        perceived = (segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                            capsules)
                     .minimum()[0].min() if len(capsules) else math.inf)
        codes = result.segmentation.codes
        reached = ~np.isin(codes, not_filtered)        # pixels the self-filter decided on
        robot = (frame.labels == LABEL_ROBOT) & reached
        person = (frame.labels == LABEL_PERSON) & reached
        row = dict(t=frame.stamp, truth=truth, perceived=perceived,
                   robot=robot.sum(), robot_removed=(codes[robot] == PIXEL_ROBOT).sum(),
                   person=person.sum(), person_removed=(codes[person] == PIXEL_ROBOT).sum(),
                   coverage=math.nan, capsules=[o.capsule_a.shape[0] for o in result.obstacles],
                   hidden=result.hidden_pixels, occluded=arm_hides_person(frame),
                   sphere_out=max([sphere_overhang(o) for o in result.obstacles],
                                  default=-math.inf))
        visible = (frame.labels == LABEL_PERSON) & np.isfinite(frame.true_depth)
        if k % 3 == 0 and visible.sum() > 500 and len(capsules):
            points = back_project(np.where(visible, frame.true_depth, np.nan), intrinsics,
                                  extrinsics)[visible]
            distance = segments_vs_primitives(points, points, np.zeros(len(points)),
                                              capsules).minimum()[0]
            row['coverage'] = float(np.mean(distance <= 0.01))
        rows.append(row)
        k += 1
    world.close()
    return rows


def arm_hides_person(frame, gap=0.02):
    """
    Say whether the rendered arm may hide part of the person (the simulator's truth).

    True when an arm pixel within ``occlusion_margin`` pixels of a person pixel (where the
    model takes occluders to hide part of an obstacle's width) is nearer to the camera than
    that person pixel by more than ``gap`` metres (labels and true depth of the frame).
    """
    import cv2
    from mvee_avoidance.sim.kinect import LABEL_PERSON, LABEL_ROBOT
    near_px = PerceptionParameters.defaults().occlusion_margin
    person = frame.labels == LABEL_PERSON
    robot = frame.labels == LABEL_ROBOT
    if not person.any() or not robot.any():
        return False
    kernel = np.ones((2 * near_px + 1, 2 * near_px + 1), np.uint8)
    person_depth = np.where(person, frame.true_depth, 0.0).astype(np.float32)
    farthest_person_nearby = cv2.dilate(person_depth, kernel)
    return bool(np.any(robot & (frame.true_depth < farthest_person_nearby - gap)))


def test_sim_primitives_cover_the_person(sim_run):
    near = [r['coverage'] for r in sim_run if np.isfinite(r['coverage']) and r['truth'] < 0.5]
    assert len(near) >= 20
    print(f'coverage (capsules, 1 cm): min {min(near):.3f}, mean {np.mean(near):.3f} over '
          f'{len(near)} frames')
    assert min(near) >= 0.95


def test_sim_self_filter_removes_robot_keeps_person(sim_run):
    robot = sum(r['robot'] for r in sim_run)
    person = sum(r['person'] for r in sim_run)
    assert robot > 10000 and person > 100000, 'the frames must show a moving arm and the person'
    robot_fraction = sum(r['robot_removed'] for r in sim_run) / robot
    person_fraction = sum(r['person_removed'] for r in sim_run) / person
    print(f'self-filter: {robot_fraction:.4f} of robot pixels removed, {person_fraction:.4f} of '
          'person pixels')
    assert robot_fraction >= 0.99 and person_fraction <= 0.01


def clearance_errors(sim_run, occluded=False):
    """
    Return the perceived minus true clearance of the near frames, split by occlusion.

    Perceived minus true clearance of the frames under 0.5 m where the arm hides part of the
    person (occluded True, the simulator's truth: the model assumes more there, by design) or
    does not.
    """
    return np.array([r['perceived'] - r['truth'] for r in sim_run
                     if r['truth'] < 0.5 and r['occluded'] == occluded])


def test_sim_clearance_is_never_optimistic_where_the_arm_hides_the_person(sim_run):
    """
    Check that the clearance is never optimistic where the arm hides the person.

    Where the arm hides part of the person, what is behind it is filled in
    (core/perception/segmentation):
    conservative by construction, never optimistic.
    """
    errors = clearance_errors(sim_run, occluded=True)
    assert errors.size >= 20
    assert errors.max() <= 0.01


def test_sim_clearance_is_close_and_never_optimistic(sim_run):
    errors = clearance_errors(sim_run)
    assert errors.size >= 100
    within = np.mean(np.abs(errors) <= 0.03)
    print(f'clearance error (perceived - true, true < 0.5 m): mean {errors.mean():.4f}, '
          f'min {errors.min():.4f}, max {errors.max():.4f}, within 3 cm {within:.3f}')
    assert errors.max() <= 0.01, \
        'perception must not see the person more than 1 cm farther than it is'
    assert np.mean(np.abs(errors)) <= 0.02
    assert within >= 0.85
    assert np.all(np.abs(errors) <= 0.03), \
        'issue 4: within 3 cm whenever the true clearance is under 0.5 m'


def test_sim_capsules_hold_every_lifted_sphere_and_are_few(sim_run):
    counts = [c for r in sim_run for c in r['capsules']]
    print(f'capsules per obstacle: median {np.median(counts):.0f}, max {max(counts)}; worst '
          'sphere '
          f'overhang {max(r["sphere_out"] for r in sim_run):.2e} m')
    assert all(r['sphere_out'] <= 1e-9 for r in sim_run), 'every lifted sphere inside a capsule'
    assert max(counts) <= 30, 'issue "Real time": one person is a few tens of capsules at most'


@pytest.mark.parametrize('shape', [(60, 80), (480, 640)])
def test_an_obstacle_filling_the_whole_view_gives_finite_primitives_that_cover_it(shape):
    """
    A wall (or a person right in front of the lens) with no pixel beside it.

    the half-width has nothing to measure against (the distance transform returns FLT_MAX), which
    made the lift divide by zero. The capsules must stay finite and lie on the middle of what is
    seen.
    """
    height, width = shape
    intrinsics = CameraIntrinsics(fx=width * 0.82, fy=width * 0.82, cx=(width - 1) / 2,
                                  cy=(height - 1) / 2, width=width, height=height)
    depth = np.full(shape, 2.0, dtype=np.float32)
    result = PerceptionPipeline(intrinsics, IDENTITY, synthetic_params()).process(depth, 1.0)
    primitives = result.primitives
    assert len(result.obstacles) == 1 and primitives.n_capsules >= 1
    for array in (primitives.capsule_a, primitives.capsule_b, primitives.capsule_radius):
        assert np.all(np.isfinite(array))
    assert primitives.capsule_radius.max() < 100.0
    surface = back_project(depth,
                           intrinsics)[height // 4:3 * height // 4, width // 4:3 * width // 4]
    surface = surface.reshape(-1, 3)
    caps = list(zip(primitives.capsule_a, primitives.capsule_b, primitives.capsule_radius))
    # round capsules for a flat wall: within 2 cm of it, and as near as it is
    assert np.all(distance_to_capsules(surface, caps) <= 0.02)
    in_front = surface * (1.9 / 2.0)
    assert np.all(distance_to_capsules(in_front, caps) <= 0.1 + 0.02)
