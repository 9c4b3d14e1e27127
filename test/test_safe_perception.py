"""
The perception mechanisms of "safe in scenes it was never tuned on", each against its failure.

Every test builds an exact scene with the analytic capsule renderer
(mvee_avoidance/testing/scenes.py),
reproduces what the package did before (the old parameters, or the mechanism switched off) and
checks the new behaviour against an independent reference: brute-force distances to the true
capsules, or the scene's geometry in closed form.
"""
import cv2
import numpy as np
import pytest

from mvee_avoidance.testing.scenes import distance_to_capsules, render_capsules
from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry import (PrimitiveSet, segment_box, segment_capsule,
                                          segments_vs_primitives)
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.perception.occlusion import (robot_occlusion_depth, robot_samples,
                                                      shadow_capsules)
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.core.perception.segmentation import (PIXEL_OBSTACLE, PIXEL_ROBOT, KeepOutZone,
                                                         ObstacleSegmenter, classify_pixels)
from mvee_avoidance.core.geometry.transforms import look_at_rotation

KINECT = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
EYE = np.array([2.2, 1.0, 1.2])
CAMERA = CameraExtrinsics(look_at_rotation(EYE, [0.0, 0.0, 0.5]), EYE)
WALL = 4.0                                       # the scenery: a wall 4 m away


def params(**changes):
    base = dict(background_frames=0, min_component_area=30, workspace_min=[-3.0, -3.0, -0.7],
                workspace_max=[3.0, 3.0, 2.5])
    base.update(changes)
    return PerceptionParameters.from_dict(base)


def test_a_hand_next_to_a_link_keeps_its_pixels():
    """
    The old 5 cm 3-D margin stripped the pixels of a hand 3 cm beside a link.

    the new 1.5 cm margin plus the depth test along the ray keeps every hand pixel outside 1.5 cm
    of the link, and still removes the arm's own noisy surface (1 cm of depth noise).
    """
    link = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.9), 0.06)
    view = (EYE - np.array([0.0, 0.0, 0.6])) / np.linalg.norm(EYE - [0.0, 0.0, 0.6])
    beside = np.cross(view, [0.0, 0.0, 1.0])
    beside /= np.linalg.norm(beside)
    hand_center = np.array([0.0, 0.0, 0.6]) + beside * (0.06 + 0.03 + 0.04)  # 3 cm gap, sideways
    hand = (tuple(hand_center), tuple(hand_center), 0.04)
    depth, hit = render_capsules(KINECT, CAMERA, [link, hand], background=WALL)
    rng = np.random.default_rng(1)
    noisy = np.where(hit == 0, depth + rng.normal(scale=0.01, size=depth.shape),
                     depth).astype(np.float32)
    robot = (np.array([link[0]]), np.array([link[1]]), np.array([link[2]]))
    args = (KINECT, CAMERA, 0.5, 4.5, [-3, -3, -1], [3, 3, 3.0])
    old = classify_pixels(noisy, *args, None, 0.05, robot, 0.05)[0]
    new = classify_pixels(noisy, *args, None, 0.05, robot, 0.015, 0.0, 0.03)[0]
    hand_px = hit == 1
    gap = distance_to_capsules(back_project_pixels(noisy, hand_px), [link])     # brute force
    assert np.mean(old[hand_px] == PIXEL_ROBOT) > 0.1                           # what main did
    assert np.all((old[hand_px] == PIXEL_ROBOT) == (gap <= 0.05))
    kept = new[hand_px] == PIXEL_OBSTACLE
    assert np.all(kept[gap > 0.015 + 1e-6]) and kept.mean() > 0.9
    assert np.mean(new[hit == 0] == PIXEL_ROBOT) > 0.995


def back_project_pixels(depth, mask):
    from mvee_avoidance.core.geometry.camera import back_project
    return back_project(depth, KINECT, CAMERA)[mask]


def test_the_background_learned_with_the_arm_masked_sees_what_is_behind_its_start_pose():
    """
    Learned from raw frames, the arm's start-up silhouette became background for good.

    an object that appears later just behind where the arm stood went unseen. Masked and filled in
    from its surroundings, it is seen.
    """
    arm_start = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.9), 0.07)]
    arm_moved = [((0.0, 0.0, 0.0), (0.0, -0.5, 0.6), 0.07)]
    behind = EYE + (np.array([0.0, 0.0, 0.5]) - EYE) * 1.22   # 0.35 m past where the arm stood
    thing = [(tuple(behind), tuple(behind), 0.06)]
    start_depth, _ = render_capsules(KINECT, CAMERA, arm_start, background=WALL)
    later, hit = render_capsules(KINECT, CAMERA, arm_moved + thing, background=WALL)
    segments = [np.array([c[i] for c in arm_start]) for i in range(3)]
    moved = [np.array([c[i] for c in arm_moved]) for i in range(3)]

    def seen(masked):
        segmenter = ObstacleSegmenter(KINECT, CAMERA, params(background_frames=3))
        for _ in range(3):
            segmenter.segment(start_depth, segments if masked else None)
        result = segmenter.segment(later, moved)
        return np.count_nonzero((result.labels > 0) & (hit == 1)), np.count_nonzero(hit == 1)

    unmasked, total = seen(masked=False)
    masked, _ = seen(masked=True)
    assert unmasked == 0 and total > 200                         # the blind spot, reproduced
    assert masked > 0.9 * total


def test_a_person_present_while_the_background_is_learned_stays_an_obstacle():
    """
    A person standing still in the arm's reach during learning would be background for good.

    inside the keep-out zone nothing is background, a note says why, and the same person outside
    the zone is background as before.
    """
    person_near = [((0.6, 0.2, 0.1), (0.6, 0.2, 0.9), 0.15)]
    person_far = [((-1.8, -1.6, 0.1), (-1.8, -1.6, 0.9), 0.15)]
    zone = KeepOutZone((0.0, 0.0, 0.1), 1.3, 0.03)
    for person, inside in ((person_near, True), (person_far, False)):
        depth, hit = render_capsules(KINECT, CAMERA, person, background=WALL)
        if not (hit == 0).any():
            pytest.fail('the person must be in view')
        segmenter = ObstacleSegmenter(KINECT, CAMERA, params(background_frames=3), keep_out=zone)
        for _ in range(3):
            result = segmenter.segment(depth)
        expected_in_zone = zone.contains(back_project_pixels(depth, hit == 0)).mean() > 0.5
        assert expected_in_zone == inside
        found = np.count_nonzero((result.labels > 0) & (hit == 0))
        if inside:
            assert found > 0.6 * np.count_nonzero(hit == 0)
            assert any("within the arm's reach" in note for note in segmenter.notes)
        else:
            assert found == 0 and not any("reach" in note for note in segmenter.notes)


def test_keep_out_intervals_are_the_zone_along_each_ray():
    zone = KeepOutZone((0.1, -0.2, 0.3), 0.9, 0.05)
    lo, hi = zone.depth_intervals(KINECT, CAMERA)
    rng = np.random.default_rng(2)
    for _ in range(300):
        u, v, d = rng.integers(0, 640), rng.integers(0, 480), rng.uniform(0.3, 5.0)
        ray = np.array([(u - KINECT.cx) / KINECT.fx, (v - KINECT.cy) / KINECT.fy, 1.0])
        point = CAMERA.rotation @ (ray * d) + CAMERA.translation
        assert zone.contains(point[None])[0] == (lo[v, u] <= d <= hi[v, u]) or \
            min(abs(d - lo[v, u]), abs(d - hi[v, u])) < 1e-5


def test_what_the_arm_hides_of_a_forearm_is_filled_in():
    """
    The arm in front of a forearm cuts it in the image.

    the obstacle continues behind the arm (mask grown into the robot pixels) and its capsules
    with their shadows cover the hidden part: the hidden part is put at the nearest depth its
    reach allows (here just behind the arm's back), the true forearm lies behind that, inside
    its shadow.
    """
    forearm = ((0.3, 0.9, 0.5), (0.3, 0.05, 0.5), 0.045)      # ends just behind the arm
    arm = ((0.9, 0.35, 0.0), (0.9, 0.35, 1.0), 0.06)          # nearer to the camera, across it
    depth, hit = render_capsules(KINECT, CAMERA, [forearm, arm], background=WALL)
    arm_segments = (np.array([arm[0]]), np.array([arm[1]]), np.array([arm[2]]))
    hidden = np.array([0.3, 0.05, 0.5]) + np.outer(np.linspace(0, 1, 30), [0.0, 0.25, 0.0])
    hidden_visible = True
    for point in hidden:  # the forearm's end is behind the arm
        local = CAMERA.to_camera(point)
        u = int(round(KINECT.fx * local[0] / local[2] + KINECT.cx))
        v = int(round(KINECT.fy * local[1] / local[2] + KINECT.cy))
        hidden_visible &= hit[v, u] == 0
    assert not hidden_visible, 'the scene must hide part of the forearm behind the arm'
    results = {}
    for fill in (0.0, 0.45):
        pipeline = PerceptionPipeline(KINECT, CAMERA, params(occlusion_fill=fill,
                                                             emit_bounding_boxes=False))
        results[fill] = pipeline.process(depth, 0.0, arm_segments)
    behind = hidden[distance_to_capsules(hidden, [arm]) > 0.0]

    def uncovered(result):
        p = result.primitives
        caps = list(zip(p.capsule_a, p.capsule_b, p.capsule_radius))
        return distance_to_capsules(behind, caps).max()
    assert results[0.45].hidden_pixels > 0 and results[0.0].hidden_pixels == 0
    assert uncovered(results[0.45]) <= 0.02 < uncovered(results[0.0])


def test_what_another_person_hides_of_a_forearm_is_filled_in():
    """
    Check that a hand hidden behind another person is filled in, with the option.

    A forearm reaching behind a person who stands between it and the camera, 1 m behind
    them (beyond their own occlusion shadow): only the arm counted as an occluder, so the
    hidden part of the forearm was left out and a link next to its hidden hand was perceived
    17 cm clear for a true 6 mm (campaign seed 160, a hand behind another person). With
    ``occlusion_fill_obstacles`` another obstacle nearer than the forearm beside it hides it as
    the arm does: the hidden part is filled in up to ``occlusion_fill`` from what is seen, and
    the link's perceived clearance is not larger than the true one (brute force); the nearer
    person's own model is unchanged. The arm stands out of view 3 m away (without one the
    pipeline fills nothing): at the default ``occlusion_fill_range`` nothing is filled, what
    the torso hides cannot come near it; the fill is judged with a range that reaches it.
    """
    center = np.array([0.0, 0.0, 0.6])
    view = (EYE - center) / np.linalg.norm(EYE - center)
    beside = np.cross(view, [0.0, 0.0, 1.0])
    beside /= np.linalg.norm(beside)
    torso = ((0.0, 0.0, 0.2), (0.0, 0.0, 1.0), 0.16)
    behind = center - 1.0 * view
    forearm = (tuple(behind + 0.5 * beside), tuple(behind + 0.1 * beside), 0.045)
    up = np.array([0.0, 0.0, 0.15])
    link = (behind - 0.05 * view - up, behind - 0.05 * view + up, 0.06)
    depth, hit = render_capsules(KINECT, CAMERA, [torso, forearm], background=10.0)
    hand = CAMERA.to_camera(np.asarray(forearm[1]))
    u = int(round(KINECT.fx * hand[0] / hand[2] + KINECT.cx))
    v = int(round(KINECT.fy * hand[1] / hand[2] + KINECT.cy))
    assert hit[v, u] == 0 and (hit == 1).any(), 'the torso must hide the hand, not the forearm'
    true = distance_to_capsules(np.linspace(link[0], link[1], 301), [forearm]).min() - link[2]
    far_arm = (np.array([[-3.0, -3.0, 0.0]]), np.array([[-3.0, -3.0, 0.3]]), np.array([0.06]))
    settings = params(occlusion_fill=0.45, emit_bounding_boxes=False,
                      occlusion_fill_obstacles=True)
    assert PerceptionPipeline(KINECT, CAMERA, settings).process(depth, 0.0,
                                                                far_arm).hidden_pixels == 0
    perceived, torso_capsules = {}, {}
    for behind_obstacles in (False, True):
        settings = params(occlusion_fill=0.45, emit_bounding_boxes=False,
                          occlusion_fill_obstacles=behind_obstacles, occlusion_fill_range=5.0)
        pipeline = PerceptionPipeline(KINECT, CAMERA, settings)
        result = pipeline.process(depth, 0.0, far_arm)
        found = segments_vs_primitives(np.array([link[0]]), np.array([link[1]]), [link[2]],
                                       result.primitives)
        perceived[behind_obstacles] = float(found.clearance.min())
        own = result.capsules
        nearest = np.argmin(np.linalg.norm(own.capsule_a - center, axis=1))
        torso = own.obstacle_id == own.obstacle_id[nearest]
        torso_capsules[behind_obstacles] = np.sort(own.capsule_radius[torso])
    assert perceived[False] > true + 0.1        # the hidden hand left out: optimistic
    assert perceived[True] <= true + 0.02
    np.testing.assert_allclose(torso_capsules[True], torso_capsules[False])


def test_a_forearm_beside_the_arm_is_not_swallowed_by_what_the_arm_may_hide():
    """
    A forearm seen beside and behind a link, its end touching the link's silhouette in the image.

    what the arm may hide of it (occlusion fill) used to be thinned with what is seen, so the
    forearm's capsule ran across the link's silhouette at the depth behind it, took the link's
    width for its own and swallowed the link (perceived clearance -0.1 m for a true +5 cm, normals
    pointing anywhere). Seen and hidden parts are modelled apart: the seen capsules give the true
    clearance and direction, the hidden ones (marked assumed) still stand behind the link.
    """
    center = np.array([0.0, 0.0, 0.6])
    link = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.9), 0.06)
    view = (EYE - center) / np.linalg.norm(EYE - center)          # from the link to the camera
    beside = np.cross(view, [0.0, 0.0, 1.0])
    beside /= np.linalg.norm(beside)
    end = center - 0.12 * view + 0.10 * beside                   # 12 cm behind, 10 cm aside
    forearm = (tuple(end), tuple(end + 0.3 * beside), 0.045)
    depth, hit = render_capsules(KINECT, CAMERA, [link, forearm], background=WALL)
    local = CAMERA.to_camera(end - 0.045 * beside)                # the forearm's end in the image
    u = int(round(KINECT.fx * local[0] / local[2] + KINECT.cx))
    v = int(round(KINECT.fy * local[1] / local[2] + KINECT.cy))
    assert (hit[v, u - 3:u + 4] == 0).any(), 'the forearm must touch the link in the image'
    axis = np.linspace(link[0], link[1], 2001)
    true = distance_to_capsules(axis, [forearm]).min() - link[2]   # brute force, +5 cm
    pipeline = PerceptionPipeline(KINECT, CAMERA, params(occlusion_fill=0.15, occlusion_depth=0.0,
                                                         emit_bounding_boxes=False))
    result = pipeline.process(depth, 0.0,
                              (np.array([link[0]]), np.array([link[1]]), np.array([link[2]])))
    primitives = result.primitives
    assumed = primitives.capsule_assumed
    assumed = np.zeros(primitives.n_capsules, bool) if assumed is None else assumed
    seen = PrimitiveSet(capsule_a=primitives.capsule_a[~assumed],
                        capsule_b=primitives.capsule_b[~assumed],
                        capsule_radius=primitives.capsule_radius[~assumed])
    found = segments_vs_primitives(np.array([link[0]]), np.array([link[1]]), [link[2]], seen)
    clearance, index = found.minimum()
    inflation = pipeline.params.radius_inflation
    assert true - inflation - 0.02 <= clearance[0] <= true + 0.02
    true_normal = -beside * 0.10 + view * 0.12  # from the forearm's end to the link
    true_normal /= np.linalg.norm(true_normal)
    assert found.normal[0, index[0]] @ true_normal > 0.9
    assert result.hidden_pixels > 0 and assumed.any()
    hidden_ends = np.concatenate([primitives.capsule_a[assumed], primitives.capsule_b[assumed]])
    # behind the link
    assert np.all(np.linalg.norm(hidden_ends - EYE, axis=1) > np.linalg.norm(center - EYE))


def test_what_is_left_of_a_forearm_next_to_the_arm_is_kept_however_small():
    """
    Check that a small forearm stub touching the arm's silhouette is kept and modelled.

    A forearm stub behind a link, touching the link's silhouette in the image, the rest of
    the person out of view: fewer visible pixels than the area filter's A_min. Speckle is
    dropped, but what touches the arm's silhouette is what the self-filter or the arm cut from
    a hand or forearm (campaign seed 97: 177 pixels of a forearm 0.2 m from the arm dropped,
    and the arm moved towards it). It is kept and modelled: its seen capsule gives the true
    clearance (brute force). The same stub 20 cm aside, alone in the image, is dropped.
    """
    center = np.array([0.0, 0.0, 0.6])
    link = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.9), 0.06)
    view = (EYE - center) / np.linalg.norm(EYE - center)
    beside = np.cross(view, [0.0, 0.0, 1.0])
    beside /= np.linalg.norm(beside)
    robot = (np.array([link[0]]), np.array([link[1]]), np.array([link[2]]))
    found = {}
    for gap in (0.06, 0.20):
        end = center - 0.10 * view + gap * beside                # behind the link and aside
        stub = (tuple(end), tuple(end + 0.04 * beside), 0.03)
        depth, hit = render_capsules(KINECT, CAMERA, [link, stub], background=WALL)
        near_link = cv2.dilate((hit == 0).astype(np.uint8), np.ones((15, 15), np.uint8)) > 0
        pipeline = PerceptionPipeline(KINECT, CAMERA, params(
            min_component_area=400, occlusion_depth=0.0, emit_bounding_boxes=False,
            workspace_min=[-0.6, -0.6, -0.7], workspace_max=[0.6, 0.6, 2.5]))  # the wall outside
        assert 100 < np.count_nonzero(hit == 1) < pipeline.params.min_component_area
        result = pipeline.process(depth, 0.0, robot)
        seen = ~result.primitives.capsule_assumed
        primitives = PrimitiveSet(capsule_a=result.primitives.capsule_a[seen],
                                  capsule_b=result.primitives.capsule_b[seen],
                                  capsule_radius=result.primitives.capsule_radius[seen])
        true = distance_to_capsules(np.linspace(link[0], link[1], 2001), [stub]).min() - link[2]
        perceived = segments_vs_primitives(*robot, primitives).minimum()[0][0] if len(primitives) \
            else np.inf
        found[gap] = (bool(near_link[hit == 1].any()), true, perceived)
    touching, true, perceived = found[0.06]
    assert touching \
        and true - pipeline.params.radius_inflation - 0.02 <= perceived <= true + 0.02, found
    touching, _, perceived = found[0.20]
    assert not touching and perceived == np.inf, found


def test_shadow_rungs_cover_the_space_behind_a_capsule():
    rng = np.random.default_rng(3)
    a, b, r = np.array([1.0, 0.0, 0.4]), np.array([1.0, 0.0, 0.8]), 0.15
    sa, sb, sr, _ = shadow_capsules(a[None], b[None], [r], EYE, 0.5)
    union = [(a, b, r)] + list(zip(sa, sb, sr))
    for _ in range(400):
        # a point behind the capsule: on a line of sight through it, 0-0.5 m past its surface
        target = a + rng.uniform(0, 1) * (b - a) + rng.normal(scale=0.05, size=3)
        direction = (target - EYE) / np.linalg.norm(target - EYE)
        depths = np.linspace(0, 6, 6001)
        inside = distance_to_capsules(EYE + depths[:, None] * direction, [(a, b, r)]) <= 0
        if not inside.any():
            continue
        exit_depth = depths[np.flatnonzero(inside)[-1]]
        point = EYE + (exit_depth + rng.uniform(0.0, 0.45)) * direction
        assert distance_to_capsules(point, union)[0] <= 1e-9


def test_a_capsule_hiding_the_arm_casts_a_shadow_past_it():
    a, b, r = np.array([1.4, 0.7, 0.4]), np.array([1.4, 0.7, 0.9]), 0.16
    sight = np.array([1.4, 0.7, 0.65]) - EYE
    hidden_arm_point = EYE + 2.4 * sight / np.linalg.norm(sight)     # 1.6 m behind the capsule
    visible_arm_point = np.array([0.0, -0.8, 0.3])
    points, radii = np.array([hidden_arm_point, visible_arm_point]), np.array([0.05, 0.05])
    depth = robot_occlusion_depth(a[None], b[None], [r], EYE, points, radii)[0]
    sa, sb, sr, _ = shadow_capsules(a[None], b[None], [r], EYE, depth)
    union = [(a, b, r)] + list(zip(sa, sb, sr))
    assert distance_to_capsules(hidden_arm_point, union)[0] < -0.05      # inside the shadow
    assert distance_to_capsules(visible_arm_point, union)[0] > 0.3
    samples, sample_radius = robot_samples(np.zeros((1, 3)), np.array([[0.0, 0.0, 0.3]]), [0.05])
    assert samples.shape == (11, 3) and np.all(sample_radius == 0.05)


def test_a_capped_box_counts_no_nearer_than_its_capsules_minus_the_margin():
    rng = np.random.default_rng(5)
    for _ in range(50):
        center = rng.uniform(-0.3, 0.3, 3)
        primitives = PrimitiveSet(capsule_a=[center + [0, 0, -0.3]],
                                  capsule_b=[center + [0, 0, 0.3]],
                                  capsule_radius=[0.05], box_center=[center],
                                  box_rotation=[np.eye(3)],
                                  box_half_extents=[[0.4, 0.4, 0.5]], obstacle_id=[7, 7],
                                  box_margin=[0.03])
        p = rng.uniform(-0.8, 0.8, 3)
        q = p + rng.normal(scale=0.3, size=3)
        found = segments_vs_primitives(p[None], q[None], [0.04], primitives)
        capsule = segment_capsule(p, q, center + [0, 0, -0.3], center + [0, 0, 0.3],
                                  0.05)[0] - 0.04
        box = segment_box(p, q, center, np.eye(3), [0.4, 0.4, 0.5])[0] - 0.04
        assert found.clearance[0, 0] == pytest.approx(capsule, abs=1e-9)
        assert found.clearance[0, 1] == pytest.approx(max(box, capsule - 0.03), abs=1e-9)
        if box < capsule - 0.03:                     # the bound applies: the capsule's direction
            np.testing.assert_allclose(found.normal[0, 1], found.normal[0, 0], atol=1e-12)


def test_the_arm_model_gives_the_keep_out_zone_its_reach():
    model = ArmModel.from_urdf(default_urdf_path())
    zone = KeepOutZone.around_arm(model, 0.5, 0.03)
    center, reach = model.reach_sphere()
    rng = np.random.default_rng(6)
    tools = np.array([model.tool_point(model.random_configuration(rng)) for _ in range(300)])
    assert np.all(np.linalg.norm(tools - center, axis=1) <= reach + 1e-9)
    assert zone.radius == pytest.approx(reach + np.max(model.segment_radii) + 0.5)
