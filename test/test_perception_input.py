"""
PerceptionInput (nodes/perception_input.py), perception_node's input handling without ROS.

messages are plain objects read by a fake reader, the logger records; what is dropped, counted and
logged once, and what is processed.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mvee_avoidance import default_urdf_path
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.perception import PerceptionParameters
from mvee_avoidance.nodes.frame_stats import FrameStats
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.perception_input import PerceptionInput
from mvee_avoidance.testing import RecordingLogger

MODEL = ArmModel.from_urdf(default_urdf_path())
INTRINSICS = CameraIntrinsics(60.0, 60.0, 39.5, 29.5, 80, 60)


class Reader:
    """Messages are SimpleNamespaces; a field ``error`` makes the reading fail."""

    @staticmethod
    def stamp(msg):
        return msg.stamp

    @staticmethod
    def frame_id(msg):
        return msg.frame_id

    @staticmethod
    def intrinsics(msg):
        if getattr(msg, 'error', None):
            raise ValueError(msg.error)
        return msg.intrinsics

    @staticmethod
    def joint_positions(msg, names):
        assert list(names) == list(MODEL.joint_names)
        return msg.q

    @staticmethod
    def depth(msg, intrinsics, min_depth, max_depth):
        if getattr(msg, 'error', None):
            raise ValueError(msg.error)
        return msg.depth


class Camera:
    """The camera pose source: parameters, or tf (``pose`` None until set)."""

    def __init__(self, uses_tf=False):
        self.uses_tf, self.tf_pose = uses_tf, None

    def pose(self, world_frame, camera_frame, now):
        return self.tf_pose


def settings(**changes):
    values = dict(perception=PerceptionParameters.defaults().replace(background_frames=0,
                                                                     min_component_area=10),
                  extrinsics=CameraExtrinsics.identity(), camera_frame='cam',
                  world_frame='base_link',
                  self_filter=False, background_file='', startup_wait_timeout=10.0,
                  camera_rate=0.0)
    values.update(changes)
    return SimpleNamespace(**values)


def make(camera=None, **changes):
    log, stats = RecordingLogger(), FrameStats()
    infos = []
    perception = PerceptionInput(settings(**changes), MODEL, ProblemLog(log), stats, Reader,
                                 camera or Camera(), info=infos.append)
    return perception, log, stats, infos


def image(stamp, frame_id='cam', error=None):
    depth = np.full((60, 80), np.nan, dtype=np.float32)
    depth[15:45, 25:55] = 2.0
    return SimpleNamespace(stamp=stamp, frame_id=frame_id, depth=depth, error=error)


def info(error=None):
    return SimpleNamespace(intrinsics=INTRINSICS, error=error)


def joint_state(stamp, q=None):
    return SimpleNamespace(stamp=stamp, q=np.zeros(7) if q is None else q)


def feed(perception, *msgs):
    """Depth images taken together (the newest worked on)."""
    newest = perception.take(list(msgs))
    return perception.image(newest, 0.0)


def test_frames_before_the_first_camera_info_wait_the_newest_is_processed_when_it_comes():
    perception, log, stats, _ = make()
    assert feed(perception, image(1.0)) is None
    assert feed(perception, image(1.25)) is None
    assert stats.pending == 1 and stats.dropped == {'no_camera_info': 1}
    processed = perception.camera_info(info())
    assert processed is not None and processed.result.stamp == 1.25 and processed.frame_id == 'cam'
    assert stats.processed == 1 and stats.pending == 0 and log.lines == []


def test_a_bad_camera_info_is_logged_once_and_its_recovery_once():
    perception, log, _, _ = make()
    perception.camera_info(info('K is singular'))
    perception.camera_info(info('K is singular'))
    assert log.lines == [('error', 'camera_info rejected: K is singular')] \
        and perception.intrinsics is None
    perception.camera_info(info())
    assert log.lines[-1] == ('info', 'camera_info valid again (after 2 occurrences)')
    assert perception.intrinsics == INTRINSICS


def test_bad_and_out_of_order_images_are_dropped_with_their_reason():
    perception, log, stats, _ = make()
    perception.camera_info(info())
    assert feed(perception, image(1.0)) is not None
    assert feed(perception, image(0.5)) is None
    assert log.lines[-1] == ('warning',
                             'depth image dropped: stamp 0.5000 s is not after the last processed '
                             '1.0000 s')
    # in order, but bad
    assert feed(perception, image(2.0, error='no valid depth reading')) is None
    assert log.lines[-2:] == [('info', 'image_order: resolved (after 1 occurrence)'),
                              ('error', 'depth image dropped: no valid depth reading')]
    assert feed(perception, image(3.0)) is not None
    assert log.lines[-1] == ('info', 'depth images valid again (after 1 occurrence)')
    assert stats.dropped == {'image_order': 1, 'image': 1} and stats.processed == 2


def test_frames_taken_together_and_an_unexpected_frame_id():
    perception, log, stats, _ = make()
    perception.camera_info(info())
    assert feed(perception, image(1.0, 'other'), image(1.25, 'other'),
                image(1.5, 'other')).result.stamp == 1.5
    assert stats.received == 3 and stats.superseded == 2 and stats.processed == 1
    assert len(log.lines) == 1 and log.lines[0][0] == 'warning' and "'other'" in log.lines[0][1]
    feed(perception, image(2.0, 'other'))
    assert len(log.lines) == 1
    feed(perception, image(2.5, 'cam'))
    assert log.lines[-1] == ('info', "depth images in frame 'cam' again (after 2 occurrences)")


def test_the_self_filter_waits_for_the_joint_state_and_uses_the_nearest():
    perception, log, stats, _ = make(self_filter=True)
    perception.camera_info(info())
    assert feed(perception, image(1.0)) is None  # no joint state at all: a start-up race
    assert stats.dropped == {'self_filter': 1} and log.lines == []
    perception.check_startup(11.0)  # still none after startup_wait_timeout
    assert len(log.lines) == 1 and log.lines[0][0] == 'warning' \
        and 'no joint_states 11 s' in log.lines[0][1]
    perception.joint_states([joint_state(2.0)])
    # its joint state is on its way
    assert feed(perception, image(2.03125)) is None and stats.pending == 1
    perception.joint_states([joint_state(2.015625, np.full(7, 0.25)), joint_state(2.0625)])
    processed = perception.released()
    assert processed is not None and processed.result.stamp == 2.03125 and stats.pending == 0
    np.testing.assert_allclose(processed.skeleton.start, MODEL.skeleton(np.full(7, 0.25)).start)
    assert log.lines[-1] == ('info', 'joint_states received (after 1 occurrence)')


def test_joint_states_out_of_order_and_bad_ones_are_told_apart():
    perception, log, _, _ = make(self_filter=True)
    perception.joint_states([joint_state(2.0), joint_state(1.5)])
    level, text = log.lines[-1]
    assert level == 'warning' and 'out of order' in text and text.endswith('; ignored')
    perception.joint_states([joint_state(3.0, np.full(7, np.nan))])
    assert log.lines[-1] == ('error',
                             'joint_states rejected: joint state positions contain NaN or inf')
    perception.joint_states([joint_state(3.5)])
    assert log.lines[-1] == ('info', 'joint_states valid again (after 1 occurrence)')


def test_with_the_pose_from_tf_frames_wait_for_it_and_a_new_pose_is_told_once():
    camera = Camera(uses_tf=True)
    perception, log, stats, infos = make(camera)
    perception.camera_info(info())
    assert feed(perception, image(1.0)) is None
    assert stats.dropped == {'camera_pose': 1} \
        and 'no transform base_link -> cam on tf yet' in log.lines[-1][1]
    camera.tf_pose = (np.array([0.5, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    assert feed(perception, image(2.0)) is not None
    assert feed(perception, image(3.0)) is not None
    assert infos == ['camera pose from tf: cam in base_link at [0.5, 0.0, 1.0] m, quaternion '
                     '[0.0, 0.0, 0.0, 1.0]']
    np.testing.assert_allclose(perception.pipeline().extrinsics.translation, [0.5, 0.0, 1.0])
    assert log.lines[-1] == ('info', 'camera pose on tf found (after 1 occurrence)')


def test_a_fault_in_the_pipeline_drops_that_frame():
    perception, log, stats, _ = make()
    perception.camera_info(info())
    pipeline = perception.pipeline()

    def broken(*args):
        raise IndexError('index 80 is out of bounds')
    pipeline.process = broken
    assert feed(perception, image(1.0)) is None
    assert log.lines == [
        ('error', 'depth image dropped: perception failed: IndexError: index 80 is out of bounds')]
    assert stats.dropped == {'pipeline': 1}


def test_new_settings_rebuild_the_pipeline_and_forget_the_joint_states():
    perception, _, stats, _ = make(self_filter=True)
    perception.camera_info(info())
    perception.joint_states([joint_state(1.0)])
    first = perception.pipeline()
    perception.configure(settings(self_filter=True, camera_rate=30.0))
    assert perception.pipeline() is not first and not perception.sync.has_joint_state
    assert stats.period == pytest.approx(1 / 30)


def test_the_input_handling_and_its_bookkeeping_import_no_ros():
    import subprocess
    import sys
    code = ('import sys; import mvee_avoidance.nodes.perception_input, '
            'mvee_avoidance.nodes.frame_report, mvee_avoidance.core.perception.frame_sync; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in {"rclpy", "sensor_msgs", '
            '"diagnostic_msgs"}))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == '[]', out
