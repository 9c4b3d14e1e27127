"""
The perception pipeline on real sensor frames of people (test/data/real_depth, see its README).

holes, flying pixels, range limits and noise that no simulator reproduces exactly.

No background frame without the people exists, so these run without a background model:
everything valid inside the range and the workspace box is foreground. The camera frame is
the world frame here (no extrinsics are given); the workspace box keeps what lies in front of
the camera within 3.5 m and drops what is more than 0.9 m below its optical axis (the floor).
"""
import json
from pathlib import Path

import numpy as np
import pytest

from mvee_avoidance.testing.depth_images import load_depth_mm as load_real_depth
from mvee_avoidance.testing.scenes import distance_to_capsules
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics, back_project
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline

PARAMS = dict(background_frames=0, workspace_min=[-3.0, -3.0, 0.5], workspace_max=[3.0, 0.9, 3.5])


#: Real sensor frames of people kept with the tests (README and licences there).
REAL_DEPTH = Path(__file__).resolve().parent / 'data' / 'real_depth'


@pytest.fixture(scope='module')
def real_depth() -> Path:
    folder = REAL_DEPTH
    if not (folder / 'tue_people').is_dir() or not (folder / 'pcl_five_people').is_dir():
        pytest.fail(f'the real depth frames are missing: expected {folder}/tue_people and '
                    f'{folder}/pcl_five_people')
    return folder


def load_depth_mm(path) -> np.ndarray:
    depth = load_real_depth(path)          # ValueError unless a 16-bit single-channel PNG
    assert depth.shape == (480, 640), path
    return depth


def coverage(depth, mask, intrinsics, model, tolerance=0.01, with_box=False):
    """Fraction of the mask's back-projected points inside the obstacle's capsules (and box)."""
    points = back_project(depth, intrinsics)[mask]
    capsules = list(zip(model.capsule_a, model.capsule_b, model.capsule_radius))
    inside = distance_to_capsules(points, capsules) <= tolerance
    if with_box:
        box = model.box
        inside |= np.all(np.abs((points - box.center) @ box.rotation) <= box.half_extents
                         + tolerance, axis=1)
    return float(np.mean(inside))


def sphere_overhang(model):
    """
    Return how far the worst lifted skeleton sphere sticks out of the obstacle's capsules.

    How far the worst lifted skeleton sphere sticks out of the obstacle's capsules (<= 0:
    each inside one of them), brute force.
    """
    capsules = list(zip(model.capsule_a, model.capsule_b, model.capsule_radius))
    return float(
        np.max(distance_to_capsules(model.skeleton_points, capsules) + model.skeleton_radii))


def test_tue_frames_find_the_man_in_the_centre(real_depth):
    info = json.loads((real_depth / 'tue_people' / 'camera_info.json').read_text())
    intrinsics = CameraIntrinsics.from_matrix(info['K'], info['width'], info['height'])
    frames = sorted((real_depth / 'tue_people').glob('*_depth_mm.png'))
    assert len(frames) == 5
    # The poses are seconds apart: a long track gap keeps the man's track between them.
    pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(),
                                  PerceptionParameters.from_dict(dict(PARAMS, track_max_gap=60.0)))
    man_ids = []
    for path in frames:
        hours, minutes, seconds = (int(x) for x in path.name.split('_')[0].split('-')[3:6])
        depth = load_depth_mm(path)
        result = pipeline.process(depth, 3600.0 * hours + 60.0 * minutes + seconds)
        assert len(result.primitives) > 0 and np.all(np.isfinite(result.primitives.capsule_a))
        man = [i for i, c in enumerate(result.centroids) if 1.6 <= c[2] <= 2.1 and abs(c[0]) < 0.4]
        assert len(man) == 1, \
            f'{path.name}: one obstacle at the man\'s place, got {result.centroids}'
        i = man[0]
        mask = result.segmentation.mask(i)
        assert mask[200:280, 300:340].mean() > 0.5, 'the man is in the centre of the image'
        assert result.segmentation.areas[i] > 25000
        model = result.obstacles[i]
        assert 1.5 <= np.median(model.skeleton_points[:, 2]) <= 2.3
        assert coverage(depth, mask, intrinsics, model) >= 0.95
        assert sphere_overhang(model) <= 1e-9, 'every lifted skeleton sphere inside a capsule'
        assert model.capsule_a.shape[0] <= 30, 'a person is a few tens of capsules at most'
        man_ids.append(int(result.obstacle_ids[i]))
    # The sensor is static over the last four frames: the man keeps his track there.
    assert len(set(man_ids[1:])) == 1


def test_pcl_frame_gives_several_people(real_depth):
    intrinsics = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    depth = load_depth_mm(real_depth / 'pcl_five_people' / 'five_people_depth_mm.png')
    pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(),
                                  PerceptionParameters.from_dict(PARAMS))
    result = pipeline.process(depth, 0.0)
    people = [i for i, (c, area) in enumerate(zip(result.centroids, result.segmentation.areas))
              if 1.7 <= c[2] <= 2.8 and area > 15000]
    assert len(people) >= 4, 'five people side by side; the two touching at one depth may merge'
    xs = np.sort(result.centroids[people, 0])
    assert np.all(np.diff(xs) > 0.25), 'the people are side by side, not one split in two'
    covered = []
    assert all(sphere_overhang(model) <= 1e-9 for model in result.obstacles)
    for i in people:
        model = result.obstacles[i]
        # a few tens of capsules per person (one obstacle, over 0.8 m wide, is two people)
        assert model.capsule_a.shape[0] <= 30 * (1 if model.box.dimensions[1:].max() < 0.8 else 2)
        mask = result.segmentation.mask(i)
        assert coverage(depth, mask, intrinsics, model, 0.02, with_box=True) >= 0.9
        covered.append(coverage(depth, mask, intrinsics, model, 0.02))
        height = model.box.dimensions.max()
        assert 1.0 <= height <= 2.2, 'a person-sized bounding box'
    # Seen from behind, a walking person's torso and arm make one wide, flat silhouette, which
    # round capsules sized by its half-width cover only in part (see the report).
    assert np.median(covered) >= 0.9 and min(covered) >= 0.8
