"""
mvee_process_bag's arm-pose modes and input checks (issue 11).

a fixed arm pose (``--joint-positions``) on a bag without joint states, no robot in view
(``--no-robot``), the summary's account of every frame, and bad arguments -> one line and exit code
2.

The scenes are exact ray casts of capsules (mvee_avoidance/testing/scenes.py): the arm's own
capsules at a known
pose plus a person. The distances written are checked against dense brute-force sampling from
the arm at that pose, the primitives against PerceptionPipeline run directly on the same
frames. No DDS.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sensor_msgs.msg import Image

from mvee_avoidance.testing.scenes import render_capsules
from mvee_avoidance.ros import conversions
from mvee_avoidance.bag_io import BagWriter, read_bag
from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.perception.parameters import PerceptionParameters
from mvee_avoidance.tools import process_bag as pb
from mvee_avoidance.testing import default_arm_model

IMAGE, INFO, JOINTS = 'camera/depth/image_raw', 'camera/depth/camera_info', 'joint_states'
MODEL = default_arm_model()   # built once per test session
#: The arm reaching towards the person: clearances from about 0.06 to 0.64 m, all far from the
#: zero pose's (> 0.64 m), so distances computed at any other pose do not match.
Q_FIXED = np.array([-0.8, 0.6, 0.0, 0.7, 0.3, 0.6, 0.0])
INTRINSICS = CameraIntrinsics(260.0, 260.0, 159.5, 119.5, 320, 240)
FRAME = 'camera_depth_optical_frame'
#: Two frames learn the background; no bounding boxes, so every primitive is a capsule.
PARAMS = 'background_frames: 2\nemit_bounding_boxes: false\n'
STAMPS = [1.0 + 0.1 * k for k in range(6)]


def _extrinsics():
    position, orientation = pb.simulator_camera_pose()
    return CameraExtrinsics.from_pose(np.asarray(position), np.asarray(orientation))


def _person(k):
    """Return the person (one capsule) in frame k, stepping 2 cm away from the arm per frame."""
    x = 0.56 + 0.02 * k
    return ((x, -0.6, -0.1), (x, -0.6, 1.0), 0.12)


def _arm_capsules(q):
    skeleton, fixed = MODEL.skeleton(q), MODEL.base_capsules
    return [(a, b, r) for a, b, r in zip(skeleton.start, skeleton.end, skeleton.radius)] + \
           [(a, b, r) for a, b, r in zip(fixed.start, fixed.end, fixed.radius)]


def _frames(with_arm: bool):
    """(stamp s, depth mm (H, W) uint16) of the scene: the person enters after the background."""
    extrinsics = _extrinsics()
    frames = []
    for k, stamp in enumerate(STAMPS):
        capsules = (_arm_capsules(Q_FIXED) if with_arm else []) + ([_person(k)] if k >= 2 else [])
        if not capsules:   # an empty view: a wall behind the workspace, so the frame has readings
            capsules = [((-2.5, -3.0, 0.5), (-2.5, 3.0, 0.5), 1.0)]
        depth, _ = render_capsules(INTRINSICS, extrinsics, capsules)
        mm = np.where(np.isfinite(depth), np.round(np.nan_to_num(depth) * 1000.0),
                      0).astype(np.uint16)
        frames.append((stamp, mm))
    return frames


def _image(mm, stamp, encoding='16UC1'):
    msg = Image(header=conversions.header(stamp, FRAME), height=mm.shape[0], width=mm.shape[1],
                encoding=encoding, is_bigendian=0, step=mm.shape[1] * 2)
    msg.data = mm.astype('<u2').tobytes()
    return msg


def _write_bag(path, frames, joint_states=False, extra=()):
    """Camera info and image per frame (and a joint state at the fixed pose when asked)."""
    with BagWriter(path) as writer:
        for stamp, mm in frames:
            ns = int(round(stamp * 1e9))
            if joint_states:
                writer.write(JOINTS, conversions.joint_state_message(MODEL.joint_names, Q_FIXED,
                                                                     seconds=stamp), ns)
            writer.write(INFO, conversions.camera_info_message(INTRINSICS, stamp, FRAME), ns)
            writer.write(IMAGE, _image(mm, stamp), ns + 1)
        for topic, msg, ns in extra:
            writer.write(topic, msg, ns)
    return path


def _direct(frames, q):
    """Run PerceptionPipeline directly on the frames with the arm at q: [PerceptionResult]."""
    params = PerceptionParameters.defaults().replace(background_frames=2,
                                                     emit_bounding_boxes=False)
    pipeline = PerceptionPipeline(INTRINSICS, _extrinsics(), params,
                                  arm=MODEL if q is not None else None)
    skeleton = MODEL.skeleton(q) if q is not None else None
    results = []
    for stamp, mm in frames:
        depth = mm.astype(np.float32) * np.float32(1e-3)
        depth[mm == 0] = np.nan
        depth[(depth < params.min_depth) | (depth > params.max_depth)] = np.nan
        results.append(pipeline.process(depth, stamp, skeleton))
    return results


def _brute_clearance(q, primitives, samples=4001):
    """
    Per arm segment at pose q.

    the smallest surface distance to any capsule, sampling the segment axis densely and measuring
    each sample exactly to every capsule axis (no kernel).
    """
    assert primitives.box_center.shape[0] == 0
    skeleton = MODEL.skeleton(q)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    out = np.full(len(skeleton.radius), np.inf)
    for i, (a, b, r) in enumerate(zip(skeleton.start, skeleton.end, skeleton.radius)):
        points = a + s * (b - a)
        for ca, cb, cr in zip(primitives.capsule_a, primitives.capsule_b,
                              primitives.capsule_radius):
            axis = cb - ca
            u = np.clip(((points - ca) @ axis) / max(axis @ axis, 1e-300), 0.0, 1.0)[:, None]
            out[i] = min(out[i], np.min(np.linalg.norm(points - (ca + u * axis), axis=1)) - cr - r)
    return out


def _outputs(path):
    """{topic: {log time ns: message}} of an output bag."""
    out = {}
    for m in read_bag(path):
        out.setdefault(m.topic, {})[m.timestamp_ns] = m.message
    return out


@pytest.fixture(scope='module')
def arm_frames():
    return _frames(with_arm=True)


@pytest.fixture
def params_file(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text(PARAMS)
    return path


# ----------------------------------------------------------------------------- --joint-positions

def test_a_bag_without_joint_states_with_a_fixed_pose_gives_the_distances_from_the_arm_at_it(
        arm_frames, params_file, tmp_path, capsys):
    bag = _write_bag(tmp_path / 'bag', arm_frames)
    out = tmp_path / 'out'
    assert pb.main([str(bag), str(out), '--params', str(params_file),
                    '--joint-positions', *map(str, Q_FIXED)]) == 0
    printed = capsys.readouterr().out
    assert 'arm fixed at [-0.8, 0.6, 0.0, 0.7, 0.3, 0.6, 0.0] rad (--joint-positions)' in printed
    assert '6 depth frames read, 6 processed (1 learning the background), 0 skipped' in printed
    outputs = _outputs(out)
    assert sorted(outputs) == ['/mvee/obstacles', '/mvee/segment_distances']
    distances = outputs['/mvee/segment_distances']
    assert sorted(distances) == [int(round(t * 1e9)) for t in STAMPS]
    direct = _direct(arm_frames, Q_FIXED)
    # the background is complete with the second frame; the person comes with the third. The
    # self-filter used the pose: the arm is gone, only the person is left.
    assert [r.background_ready for r in direct] == [False] + [True] * 5
    assert [len(r.obstacle_ids) for r in direct] == [0, 0, 1, 1, 1, 1]
    zero_pose_differs = 0
    for (ns, msg), result in zip(sorted(distances.items()), direct):
        clearance, robot, obstacle = conversions.segment_distances_to_arrays(msg)
        parsed = conversions.marker_array_to_primitives(outputs['/mvee/obstacles'][ns]).primitives
        np.testing.assert_allclose(parsed.capsule_a, result.primitives.capsule_a, atol=1e-9,
                                   rtol=0)
        np.testing.assert_allclose(parsed.capsule_radius, result.primitives.capsule_radius,
                                   atol=1e-9, rtol=0)
        if not len(result.primitives):
            assert np.all(np.isinf(clearance))
            continue
        brute = _brute_clearance(Q_FIXED, result.primitives)
        np.testing.assert_allclose(clearance, brute, atol=1e-3, rtol=0)
        assert clearance.min() > 0.0
        zero_pose_differs += np.max(
            np.abs(_brute_clearance(np.zeros(7), result.primitives) - clearance)) > 0.1
    assert zero_pose_differs == 4
    assert summary_min(printed) < 0.12


def test_the_camera_pose_in_either_form_places_the_obstacles_as_position_and_orientation_do(
        arm_frames, params_file, tmp_path, capsys):
    """
    Check that the camera pose in either form places the obstacles as the explicit options do.

    --camera-pose x y z qx qy qz qw and x y z roll pitch yaw (perception_node's camera_pose)
    give the obstacles --camera-position/--camera-orientation give; a camera 0.3 m aside is used
    too.
    """
    from mvee_avoidance.core.geometry.transforms import matrix_to_rpy, quaternion_to_matrix
    bag = _write_bag(tmp_path / 'bag', arm_frames)
    position, orientation = pb.simulator_camera_pose()
    rpy = matrix_to_rpy(quaternion_to_matrix(orientation)).tolist()
    shifted = [position[0] + 0.3, *position[1:]]
    ways = {'apart': ['--camera-position', *map(str, position), '--camera-orientation',
                      *map(str, orientation)],
            'seven': ['--camera-pose', *map(str, position), *map(str, orientation)],
            'six': ['--camera-pose', *map(str, position), *map(str, rpy)],
            'shifted': ['--camera-pose', *map(str, shifted), *map(str, orientation)]}
    capsules = {}
    for name, arguments in ways.items():
        out = tmp_path / name
        assert pb.main([str(bag), str(out), '--params', str(params_file), '--joint-positions',
                        *map(str, Q_FIXED), *arguments]) == 0
        obstacles = _outputs(out)['/mvee/obstacles']
        capsules[name] = [conversions.marker_array_to_primitives(obstacles[k]).primitives.capsule_a
                          for k in sorted(obstacles)]
    capsys.readouterr()
    assert sum(len(c) for c in capsules['apart']) > 0
    for name in ('seven', 'six'):
        for mine, theirs in zip(capsules[name], capsules['apart'], strict=True):
            np.testing.assert_allclose(mine, theirs, atol=1e-6, rtol=0)
    # 0.3 m aside, the self-filter's arm misses the arm in the image: the arm becomes obstacles
    assert sum(map(len, capsules['shifted'])) > sum(map(len, capsules['apart']))


def summary_min(printed):
    line = next(line for line in printed.splitlines() if 'minimum clearance' in line)
    return float(line.split('minimum clearance ')[1].split(' m')[0])


def test_without_joint_states_or_a_pose_every_frame_is_a_counted_skip_naming_the_way_out(
        arm_frames, params_file, tmp_path):
    summary = pb.process_bag(_write_bag(tmp_path / 'bag', arm_frames), tmp_path / 'out',
                             pb.load_settings(params_file))
    assert summary.frames_read == 6 and summary.frames_processed == 0
    assert summary.skipped == {'self_filter': 6}
    assert '--joint-positions gives a fixed one, --no-robot processes without' \
        in summary.problems['self_filter']
    assert any(line.startswith('  self_filter x6 (frames skipped: no joint state near the image '
                               'stamp)')
               for line in summary.lines())


def test_a_fixed_pose_is_used_instead_of_the_bags_joint_states(arm_frames, params_file, tmp_path):
    # joint states of another pose in the bag: with --joint-positions they are not read
    other = [(JOINTS, conversions.joint_state_message(MODEL.joint_names, np.zeros(7), seconds=t),
              int(round(t * 1e9)) - 1000) for t in STAMPS]
    bag = _write_bag(tmp_path / 'bag', arm_frames, extra=other)
    summary = pb.process_bag(bag, tmp_path / 'out',
                             pb.load_settings(params_file, joint_positions=Q_FIXED))
    assert summary.frames_processed == 6 and summary.joint_states_unused == 6
    assert '  6 joint states in the bag not used (the arm pose is fixed)' in summary.lines()
    expected = min(_brute_clearance(Q_FIXED, r.primitives).min()
                   for r in _direct(arm_frames, Q_FIXED)
                   if r.background_ready)
    assert summary.min_clearance == pytest.approx(expected, abs=1e-3)


# ----------------------------------------------------------------------------- --no-robot

def test_no_robot_processes_every_frame_and_reports_no_distances(params_file, tmp_path, capsys):
    frames = _frames(with_arm=False)
    bag = _write_bag(tmp_path / 'bag', frames, joint_states=True)
    out = tmp_path / 'out'
    assert pb.main([str(bag), str(out), '--params', str(params_file), '--no-robot']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert '  no robot in view: self-filter off, no distances' in lines
    assert '  6 depth frames read, 6 processed (1 learning the background), 0 skipped' in lines
    assert '    6 joint states in the bag not used (no robot in view)' in lines
    assert '  distances: none (no robot in view)' in lines
    assert '  wrote 6 /mvee/obstacles' in lines
    outputs = _outputs(out)
    assert list(outputs) == ['/mvee/obstacles']
    direct = _direct(frames, None)
    assert [len(r.obstacle_ids) for r in direct] == [0, 0, 1, 1, 1, 1]
    for (ns, msg), result in zip(sorted(outputs['/mvee/obstacles'].items()), direct):
        parsed = conversions.marker_array_to_primitives(msg).primitives
        np.testing.assert_allclose(parsed.capsule_b, result.primitives.capsule_b, atol=1e-9,
                                   rtol=0)


# ----------------------------------------------------------------------------- bad input

def test_bad_frames_are_counted_skips_by_cause_and_every_frame_is_accounted_for(arm_frames,
                                                                                params_file,
                                                                                tmp_path):
    stamp, mm = arm_frames[0]
    unset = conversions.camera_info_message(INTRINSICS, 2.4, FRAME)
    unset.k = [0.0] * 9
    bad = [(IMAGE, _image(mm, 2.0, encoding='rgb8'), 2_000_000_000),
           (IMAGE, _image(mm[:100, :100], 2.1), 2_100_000_000),
           (IMAGE, _image(np.zeros_like(mm), 2.2), 2_200_000_000),
           (IMAGE, _image(mm, 1.05), 2_300_000_000),              # older than the last processed
           (INFO, unset, 2_400_000_000)]
    bag = _write_bag(tmp_path / 'bag', arm_frames, extra=bad)
    summary = pb.process_bag(bag, tmp_path / 'out',
                             pb.load_settings(params_file, joint_positions=Q_FIXED))
    assert summary.frames_read == 10 and summary.frames_processed == 6
    assert summary.skipped == {'image': 3, 'image_order': 1, 'camera_info': 1}
    assert summary.frames_read == summary.frames_processed + summary.frames_skipped
    causes = summary.causes['image']
    assert sorted(causes.values()) == [1, 1, 1]
    assert any("unsupported depth encoding 'rgb8'" in c for c in causes)
    assert any('image is 100x100 but camera_info says 320x240' in c for c in causes)
    assert any('no valid depth reading' in c for c in causes)
    lines = summary.lines()
    assert '10 depth frames read, 6 processed (1 learning the background), 4 skipped' in lines
    assert any(line.startswith('  image x3 (frames skipped: bad image: size, encoding or no valid '
                               'reading)')
               for line in lines)
    assert any(line.startswith('  camera_info x1 (messages ignored: camera info rejected)')
               for line in lines)


BAD_ARGUMENTS = [
    (['--joint-positions', '0', '0', '0', '0', '0', '0'],
     'joint positions: 7 values needed, one per joint of mvee_arm (joint1 joint2 joint3 joint4 '
     'joint5 joint6 joint7), got 6'),
    (['--joint-positions', '0', '0', '0', 'nan', '0', '0', '0'],
     "argument --joint-positions: 'nan' is not a finite number (see --help)"),
    (['--joint-positions', '0', '0', '0', 'x', '0', '0', '0'],
     "argument --joint-positions: 'x' is not a number"),
    (['--joint-positions', '0', '0', '0', '3.0', '0', '0', '0'],
     'joint positions: joint4 = 3 rad is outside its limits [-2.094, 2.094]'),
    (['--joint-positions', *['0'] * 7, '--no-robot'],
     'argument --no-robot: not allowed with argument --joint-positions (see --help)'),
    (['--camera-position', '1', 'inf', '1'],
     "argument --camera-position: 'inf' is not a finite number"),
    (['--camera-orientation', '0', '0', '0', '0'], 'quaternion'),
    (['--camera-pose', '1', '2', '3', '0', '0'], '--camera-pose: '),
    (['--camera-pose', '1', '2', '3', '0', '0', '0', '2'], 'quaternion'),
    (['--camera-pose', *['0'] * 6, '--camera-position', '1', '1', '1'],
     'argument --camera-position: not allowed with argument --camera-pose'),
    (['--camera-pose', *['0'] * 6, '--camera-orientation', '0', '0', '0', '1'],
     '--camera-pose replaces'),
    (['--image-topic', INFO],
     f'bag topic {INFO} is sensor_msgs/msg/CameraInfo, not sensor_msgs/msg/Image'),
    (['--image-topic', 'camera/color/image_raw'],
     f"has no camera/color/image_raw topic (its sensor_msgs/msg/Image topics: ['{IMAGE}']"),
    (['--joint-topic', IMAGE],
     f'bag topic {IMAGE} is sensor_msgs/msg/Image, not sensor_msgs/msg/JointState'),
    (['--no-such-option'], 'unrecognized arguments: --no-such-option'),
]


@pytest.fixture(scope='module')
def one_frame_bag(arm_frames, tmp_path_factory):
    return _write_bag(tmp_path_factory.mktemp('one') / 'bag', arm_frames[:1])


@pytest.mark.parametrize('arguments, message', BAD_ARGUMENTS,
                         ids=[str(k) for k in range(len(BAD_ARGUMENTS))])
def test_bad_arguments_exit_2_with_one_line(arguments, message, one_frame_bag, tmp_path, capsys):
    out = tmp_path / 'out'
    try:
        code = pb.main([str(one_frame_bag), str(out), *arguments])
    except SystemExit as exited:     # argparse's own checks
        code = exited.code
    captured = capsys.readouterr()
    assert code == 2 and captured.out == ''
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith('mvee_process_bag: ') and message in lines[0], \
        lines
    assert not out.exists()


def test_a_pose_with_no_robot_in_the_params_file_and_a_missing_bag_exit_2_with_one_line(tmp_path,
                                                                                        capsys):
    params = tmp_path / 'params.yaml'
    params.write_text('perception_node:\n  ros__parameters:\n    self_filter: false\n')
    assert pb.main([str(tmp_path / 'missing'), str(tmp_path / 'out'), '--params', str(params),
                    '--joint-positions', *['0'] * 7]) == 2
    assert capsys.readouterr().err == ('mvee_process_bag: a fixed arm pose (--joint-positions) '
                                       'and no robot in '
                                       'view (--no-robot, or self_filter: false) exclude each '
                                       'other\n')
    assert pb.main([str(tmp_path / 'missing'), str(tmp_path / 'out')]) == 2
    assert capsys.readouterr().err == f'mvee_process_bag: no bag at {tmp_path / "missing"}\n'


def test_the_executable_reports_a_bad_argument_in_one_line_without_a_traceback(tmp_path):
    done = subprocess.run([str(Path(sys.executable).parent / 'mvee_process_bag'),
                           str(tmp_path / 'bag'),
                           str(tmp_path / 'out'), '--joint-positions', '0', '1'],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stdout == ''
    assert done.stderr.splitlines() == ['mvee_process_bag: joint positions: 7 values needed, one '
                                        'per joint of '
                                        'mvee_arm (joint1 joint2 joint3 joint4 joint5 joint6 '
                                        'joint7), got 2']
