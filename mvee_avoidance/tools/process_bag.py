"""
mvee_process_bag: re-process a recorded bag offline, without DDS, as perception_node would.

Usage::

    mvee_process_bag BAG OUT [--camera-pose X Y Z QX QY QZ QW | --camera-pose X Y Z R P Y |
                              --camera-position X Y Z] [--camera-orientation X Y Z W]
                     [--params perception.yaml] [--urdf URDF] [--sim-config SIM]
                     [--joint-positions Q1 ... Q7 | --no-robot]
                     [--image-topic T] [--info-topic T] [--joint-topic T]

Reads the depth images, camera info and joint states of BAG in log-time order and feeds them
to the core :class:`~mvee_avoidance.core.perception.PerceptionPipeline` the way perception_node
does: the same checks (no camera info yet, size, encoding, out-of-order stamps), the same
self-filter (the joint state nearest the image stamp among those logged before the image,
:class:`~mvee_avoidance.core.perception.joint_history.JointHistory`, within
``joint_state_tolerance``) and
the same output (:func:`mvee_avoidance.ros.perception_output.frame_messages`). OUT is a new bag
with ``/mvee/obstacles`` (MarkerArray) and ``/mvee/segment_distances`` (PointCloud2) per
processed frame, logged at the image time; a summary says how many frames were read, processed
and skipped, and why.

The arm's pose, three ways: from the bag's joint states (default); fixed, ``--joint-positions``
(rad, URDF chain order: the self-filter and the distances use that pose, the bag needs no joint
states); or no robot in view, ``--no-robot`` (perception_node's ``self_filter:=false``: no
self-filter, no distances, every frame with a camera info is processed).

Settings: config/perception.yaml, overridden by ``--params`` (a file like it, plain
``name: value`` pairs, or a ROS 2 parameter file; in the latter the ``perception_node``
section is used, its camera pose, urdf_path, world_frame and self_filter included), overridden
by the options. The default camera pose is the simulator's default camera, derived from
config/sim.yaml exactly as mvee_bringup derives it for perception_node.

Bad arguments (missing or unreadable bag, a topic of the wrong type, wrong number of values,
non-finite values, a pose outside the joint limits) end the tool with one line and exit code 2;
a bad frame is a counted skip.
"""
from __future__ import annotations

import argparse
import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from mvee_avoidance import default_urdf_path
from mvee_avoidance.ros import conversions
from mvee_avoidance.bag_io import BagWriter, read_bag
from mvee_avoidance.core.geometry.camera import CameraExtrinsics
from mvee_avoidance.core.perception.joint_history import JointHistory, JointStateOutOfOrder
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.core.perception import PerceptionPipeline
from mvee_avoidance.core.perception.parameters import PerceptionParameters, parameter_schema
from mvee_avoidance.core.perception.segmentation import BackgroundModel
from mvee_avoidance.core.geometry.transforms import pose_from_values
from mvee_avoidance.ros.perception_output import depth_from_image, frame_messages
from mvee_avoidance.tools.replay import bag_contents

IMAGE_TOPIC = 'camera/depth/image_raw'
INFO_TOPIC = 'camera/depth/camera_info'
JOINT_TOPIC = 'joint_states'
OBSTACLES_TOPIC = '/mvee/obstacles'
DISTANCES_TOPIC = '/mvee/segment_distances'
#: perception_node parameters that matter offline (the others, e.g. QoS, are ignored).
NODE_KEYS = ('camera_pose', 'camera_position', 'camera_orientation', 'camera_frame', 'urdf_path',
             'world_frame', 'self_filter', 'background_file')
IGNORED_KEYS = ('use_sim_time', 'image_reliability', 'publish_debug_image')
#: The message type each input topic must have.
TOPIC_TYPES = {'image': 'sensor_msgs/msg/Image', 'info': 'sensor_msgs/msg/CameraInfo',
               'joints': 'sensor_msgs/msg/JointState'}


@dataclass
class OfflineSettings:
    """
    Everything the offline pipeline needs; see :func:`load_settings`.

    ``self_filter`` False means no robot in view (no self-filter, no distances);
    ``joint_positions`` (shape (7,), rad, URDF chain order), when given, is the arm's fixed
    pose for the self-filter and the distances instead of the bag's joint states.
    """

    perception: PerceptionParameters
    extrinsics: CameraExtrinsics
    camera_position: tuple
    camera_orientation: tuple
    model: ArmModel
    self_filter: bool = True
    world_frame: str = 'base_link'
    background: BackgroundModel | None = None
    joint_positions: np.ndarray | None = None

    def arm_text(self, joint_topic: str = JOINT_TOPIC) -> str:
        """Where the arm's pose comes from, in words (the summary's first line)."""
        if not self.self_filter:
            return 'no robot in view: self-filter off, no distances'
        if self.joint_positions is not None:
            return (f'arm fixed at {np.round(self.joint_positions, 4).tolist()} rad '
                    '(--joint-positions): self-filter and distances at that pose')
        return (f'arm pose from {joint_topic} (the state nearest each image stamp, within '
                f'{self.perception.joint_state_tolerance:g} s)')


def check_joint_positions(model: ArmModel, values) -> np.ndarray:
    """
    Return a fixed arm pose checked against the arm: (n,) float64 rad, URDF chain order.

    Raises
    ------
    ValueError
        Not one value per joint, a non-finite value, or a value outside its joint's limits.

    """
    names = list(model.joint_names)
    q = np.asarray(values, dtype=np.float64).reshape(-1)
    if q.size != len(names):
        raise ValueError(f'joint positions: {len(names)} values needed, one per joint of '
                         f'{model.name} ({" ".join(names)}), got {q.size}')
    if not np.isfinite(q).all():
        raise ValueError(f'joint positions must be finite, got {q.tolist()}')
    lower, upper = model.joint_limits.lower, model.joint_limits.upper
    outside = [k for k in range(q.size) if not lower[k] <= q[k] <= upper[k]]
    if outside:
        k = outside[0]
        raise ValueError(f'joint positions: {names[k]} = {q[k]:g} rad is outside its limits '
                         f'[{lower[k]:g}, {upper[k]:g}]')
    return q


def simulator_camera_pose(sim_config_path=None) -> tuple[list, list]:
    """(position [x, y, z] m, quaternion [x, y, z, w]) that mvee_bringup gives perception_node."""
    from mvee_avoidance.bringup import system_parameters
    perception = next(n for n in system_parameters(sim_config_path) if n.name == 'perception_node')
    return list(perception.parameters['camera_position']), list(
        perception.parameters['camera_orientation'])


def _read_params_file(path) -> tuple[PerceptionParameters, dict]:
    """(perception parameters, perception_node-level values) from a YAML file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f'parameter file {path} not found')
    document = yaml.safe_load(path.read_text()) or {}
    if not isinstance(document, dict):
        raise ValueError(f'{path}: expected a mapping')
    known = {spec.name for spec in parameter_schema()} | set(NODE_KEYS) | set(IGNORED_KEYS)
    values = None
    if isinstance(document.get('perception_node'), dict):  # a ROS 2 file, perhaps of several nodes
        values = document['perception_node'].get('ros__parameters') or {}
    elif len(document) == 1 and isinstance(next(iter(document.values())), dict) \
            and 'ros__parameters' in next(iter(document.values())):
        values = next(iter(document.values()))['ros__parameters'] or {}
    elif set(document) <= known:                                 # plain name: value pairs
        values = document
    # a schema like config/perception.yaml (from_yaml names what is wrong otherwise)
    if values is None:
        return PerceptionParameters.from_yaml(path), {}
    if not isinstance(values, dict):
        raise ValueError(f'{path}: expected name: value pairs')
    node = {k: values[k] for k in NODE_KEYS if k in values}
    rest = {k: v for k, v in values.items() if k not in NODE_KEYS and k not in IGNORED_KEYS}
    try:
        return PerceptionParameters.from_dict(rest), node
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from None


def load_settings(params_path=None, camera_position=None, camera_orientation=None, urdf_path=None,
                  self_filter=None, sim_config_path=None, joint_positions=None) -> OfflineSettings:
    """
    Offline settings: perception.yaml < ``params_path`` < the explicit arguments.

    Parameters
    ----------
    params_path : path, optional
        See the module docstring.
    camera_position : (3,) metres, optional
        Camera position in the world.
    camera_orientation : (4,) quaternion (x, y, z, w), optional
        Default: the simulator's default camera (config/sim.yaml, or ``sim_config_path``).
    urdf_path : path, optional
        The arm for the self-filter (default: the package arm).
    self_filter : bool, optional
        False: no robot in view (no self-filter, no distances). Default: the params file's
        ``self_filter``, else True (perception_node's default).
    joint_positions : (7,) rad, optional
        A fixed arm pose (URDF chain order) used instead of joint states; needs the self-filter.
    sim_config_path : path, optional
        The simulator config the default camera comes from.

    Raises
    ------
    ValueError
        Missing files, unknown or invalid parameters, a bad camera or arm pose, a fixed arm
        pose with no robot in view.

    """
    perception, node = (PerceptionParameters.defaults(), {}) if params_path is None \
        else _read_params_file(params_path)
    default_position, default_orientation = simulator_camera_pose(sim_config_path)
    if node.get('camera_pose'):  # perception_node's camera_pose replaces position and orientation
        pose_position, pose_orientation = pose_from_values(node['camera_pose'])
        node['camera_position'] = pose_position.tolist()
        node['camera_orientation'] = pose_orientation.tolist()
    position = camera_position if camera_position is not None \
        else node.get('camera_position', default_position)
    orientation = camera_orientation if camera_orientation is not None \
        else node.get('camera_orientation', default_orientation)
    position = np.asarray(position, dtype=np.float64)
    orientation = np.asarray(orientation, dtype=np.float64)
    if position.shape != (3,) or orientation.shape != (4,):
        raise ValueError(f'camera position needs 3 values and orientation 4 (x y z w), got '
                         f'{position.size} and {orientation.size}')
    if not (np.isfinite(position).all() and np.isfinite(orientation).all()):
        raise ValueError(f'camera pose must be finite, got position {position.tolist()} and '
                         'orientation '
                         f'{orientation.tolist()}')
    extrinsics = CameraExtrinsics.from_pose(position, orientation)
    urdf = urdf_path or node.get('urdf_path') or default_urdf_path()
    if not Path(urdf).is_file():
        raise ValueError(f'URDF not found: {urdf}')
    background = None
    if node.get('background_file'):
        try:
            background = BackgroundModel.load(node['background_file'])
        except (OSError, ValueError) as error:
            raise ValueError(
                f"background_file {node['background_file']!r} not usable: {error}") from None
    model = ArmModel.from_urdf(urdf)
    robot = bool(node.get('self_filter', True) if self_filter is None else self_filter)
    if joint_positions is not None:
        if not robot:
            raise ValueError('a fixed arm pose (--joint-positions) and no robot in view '
                             '(--no-robot, or self_filter: false) exclude each other')
        joint_positions = check_joint_positions(model, joint_positions)
    return OfflineSettings(
        perception=perception, extrinsics=extrinsics, camera_position=tuple(position.tolist()),
        camera_orientation=tuple(orientation.tolist()), model=model, self_filter=robot,
        world_frame=str(node.get('world_frame', 'base_link')), background=background,
        joint_positions=joint_positions)


class OfflinePerception:
    """
    perception_node's input handling without ROS: feed it the bag's messages in log order.

    ``skipped`` counts the dropped inputs by the same problem keys the node logs
    (``no_camera_info``, ``image_order``, ``image``, ``self_filter``, ``pipeline``,
    ``camera_info``, ``joint_states``, ``joint_order``); ``problems`` keeps the first message
    of each, ``causes`` counts the distinct causes of a bad image (size, encoding, no reading).
    With ``settings.joint_positions`` the arm is at that pose in every frame and joint states
    are not read.
    """

    def __init__(self, settings: OfflineSettings):
        self.settings = settings
        self.joint_names = list(settings.model.joint_names)
        self.history = JointHistory(settings.perception.joint_history_size, len(self.joint_names))
        self.fixed_skeleton = (settings.model.skeleton(settings.joint_positions)
                               if settings.joint_positions is not None
                               and settings.self_filter else None)
        self.intrinsics = None
        self.pipeline = None
        self.last_stamp = None
        self.frames_received = 0
        self.frames_processed = 0
        self.skipped = Counter()
        self.problems = {}
        self.causes = {}

    def _problem(self, key: str, message: str, cause: str | None = None) -> None:
        self.skipped[key] += 1
        self.problems.setdefault(key, message)
        if cause is not None:
            self.causes.setdefault(key, Counter())[cause] += 1

    def camera_info(self, msg) -> None:
        try:
            intrinsics = conversions.camera_info_to_intrinsics(msg)
        except ValueError as error:
            self._problem('camera_info', f'camera_info rejected: {error}')
            return
        if intrinsics != self.intrinsics:
            self.intrinsics = intrinsics
            self.pipeline = None

    def joint_state(self, msg) -> None:
        try:
            q, _ = conversions.joint_state_to_arrays(msg, self.joint_names)
            self.history.add(conversions.stamp_to_seconds(msg.header.stamp), q)
        except JointStateOutOfOrder as error:
            self._problem('joint_order', f'joint_states: {error}')
        except ValueError as error:
            self._problem('joint_states', f'joint_states: {error}')

    def image(self, msg):
        """Process one depth image; (PerceptionResult, FrameMessages), or None when dropped."""
        self.frames_received += 1
        if self.intrinsics is None:
            self._problem('no_camera_info', 'depth image dropped: no camera_info before it')
            return None
        stamp = conversions.stamp_to_seconds(msg.header.stamp)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            self._problem('image_order',
                          f'depth image dropped: stamp {stamp:.4f} s is not after the last '
                          f'processed {self.last_stamp:.4f} s')
            return None
        s = self.settings
        try:
            depth = depth_from_image(msg, self.intrinsics, s.perception.min_depth,
                                     s.perception.max_depth)
        except ValueError as error:
            self._problem('image', f'depth image dropped: {error}', cause=str(error))
            return None
        skeleton = self.fixed_skeleton
        if s.self_filter and skeleton is None:
            try:
                _, q = self.history.nearest(stamp, s.perception.joint_state_tolerance)
            except ValueError as error:
                self._problem('self_filter',
                              f'depth image dropped: no joint state for the self-filter near '
                              f'its stamp ({error})')
                return None
            skeleton = s.model.skeleton(q)
        if self.pipeline is None:
            self.pipeline = PerceptionPipeline(self.intrinsics, s.extrinsics, s.perception,
                                               s.background,
                                               arm=s.model if s.self_filter else None)
        try:
            result = self.pipeline.process(depth, stamp, skeleton)
        except ValueError as error:
            self._problem('pipeline', f'depth image dropped: perception failed: {error}')
            return None
        self.last_stamp = stamp
        self.frames_processed += 1
        return result, frame_messages(result, skeleton, s.world_frame)


@dataclass
class ProcessSummary:
    """
    What :func:`process_bag` did.

    Attributes
    ----------
    arm : str
        Where the arm's pose came from (:meth:`OfflineSettings.arm_text`).
    robot : bool
        False: no robot in view (no self-filter, no distances).
    frames_read, frames_processed : int
        Depth images in the bag and those that went through the pipeline; every other frame
        read is counted once in ``skipped`` under one of ``FRAME_REASONS``.
    frames_learning : int
        Processed frames spent learning the background (no obstacles then).
    skipped : dict
        Problem key -> count (see :class:`OfflinePerception`); the keys of ``FRAME_REASONS``
        count frames, the others rejected camera infos or joint states.
    problems : dict
        Problem key -> its first message.
    causes : dict
        Problem key -> {cause: count}, for keys with several kinds of cause (a bad image).
    joint_states_unused : int
        Joint states in the bag not read (a fixed pose, or no robot in view).
    stamps : list of float
        Image stamp of every processed frame, seconds.
    obstacles_per_frame, primitives_per_frame : list of int
        Per processed frame after the background was learned.
    min_clearance : float
        Smallest segment clearance over all frames, metres (inf: none measured).
    min_clearance_stamp : float or None
        Its image stamp, seconds.
    min_clearance_segment : int or None
    written : dict
        Output topic -> messages written.

    """

    arm: str = ''
    robot: bool = True
    frames_read: int = 0
    frames_processed: int = 0
    frames_learning: int = 0
    skipped: dict = field(default_factory=dict)
    problems: dict = field(default_factory=dict)
    causes: dict = field(default_factory=dict)
    joint_states_unused: int = 0
    stamps: list = field(default_factory=list)
    obstacles_per_frame: list = field(default_factory=list)
    primitives_per_frame: list = field(default_factory=list)
    min_clearance: float = math.inf
    min_clearance_stamp: float | None = None
    min_clearance_segment: int | None = None
    written: dict = field(default_factory=dict)

    @property
    def frames_skipped(self) -> int:
        return sum(v for k, v in self.skipped.items() if k in FRAME_REASONS)

    def lines(self) -> list[str]:
        """Return the summary as printed."""
        out = [self.arm] if self.arm else []
        out.append(f'{self.frames_read} depth frames read, {self.frames_processed} processed '
                   f'({self.frames_learning} learning the background), {self.frames_skipped} '
                   'skipped')
        for reasons, kind in ((FRAME_REASONS, 'frames skipped'),
                              (INPUT_REASONS, 'messages ignored')):
            for key in (k for k in reasons if k in self.skipped):
                out.append(f'  {key} x{self.skipped[key]} ({kind}: {reasons[key]}): '
                           f'{self.problems[key]}')
                causes = self.causes.get(key, {})
                if len(causes) > 1:
                    out += [f'    {count} x {cause}'
                            for cause, count in sorted(causes.items(), key=lambda c: -c[1])]
        if self.joint_states_unused:
            why = 'no robot in view' if not self.robot else 'the arm pose is fixed'
            out.append(f'  {self.joint_states_unused} joint states in the bag not used ({why})')
        if self.obstacles_per_frame:
            obstacles = np.asarray(self.obstacles_per_frame)
            primitives = np.asarray(self.primitives_per_frame)
            out.append(f'obstacles per frame: min {obstacles.min()}, median '
                       f'{np.median(obstacles):g}, '
                       f'max {obstacles.max()} ({int(np.count_nonzero(obstacles))} of '
                       f'{obstacles.size} frames '
                       f'after the background with obstacles); primitives per frame: median '
                       f'{np.median(primitives):g}, max {primitives.max()}')
        if not self.robot:
            out.append('distances: none (no robot in view)')
        elif math.isfinite(self.min_clearance):
            out.append(f'minimum clearance {self.min_clearance:.3f} m (segment '
                       f'{self.min_clearance_segment} at t = {self.min_clearance_stamp:.3f} s)')
        else:
            out.append('minimum clearance: none measured (no obstacle seen)')
        out.append('wrote '
                   + ', '.join(f'{count} {topic}' for topic, count in self.written.items()))
        return out


#: Why a depth frame was not processed: problem key -> reason (one count per frame).
FRAME_REASONS = {
    'no_camera_info': 'no camera info yet',
    'image': 'bad image: size, encoding or no valid reading',
    'image_order': 'stamp not after the last processed frame',
    'self_filter': 'no joint state near the image stamp',
    'pipeline': 'perception failed',
}
#: Other inputs that were rejected: problem key -> reason.
INPUT_REASONS = {
    'camera_info': 'camera info rejected',
    'joint_states': 'joint state rejected',
    'joint_order': 'joint state out of order',
}


def _find(contents: dict, topic: str):
    """Return the bag's name of ``topic`` (relative or absolute), or None."""
    for name in contents:
        if name.lstrip('/') == topic.lstrip('/'):
            return name
    return None


def _input_topics(bag, contents: dict, topics: dict) -> dict:
    """
    {'image' | 'info' | 'joints': the bag's topic name or None}, each type checked.

    Raises
    ------
    ValueError
        No image topic, or a topic of another type than ``TOPIC_TYPES`` says.

    """
    names = {}
    for kind, topic in topics.items():
        names[kind] = _find(contents, topic)
        expected = TOPIC_TYPES[kind]
        of_type = sorted(t for t, (type_name, _) in contents.items() if type_name == expected)
        option = {'image': '--image-topic', 'info': '--info-topic',
                  'joints': '--joint-topic'}[kind]
        if names[kind] is None and kind == 'image':
            raise ValueError(f'bag {bag} has no {topic} topic (its {expected} topics: '
                             f'{of_type or "none"}; {option} names another)')
        if names[kind] is not None and contents[names[kind]][0] != expected:
            raise ValueError(f'bag topic {names[kind]} is {contents[names[kind]][0]}, not '
                             f'{expected} '
                             f'(its {expected} topics: {of_type or "none"}; {option} names '
                             'another)')
    return names


def process_bag(bag, out, settings: OfflineSettings | None = None, image_topic: str = IMAGE_TOPIC,
                info_topic: str = INFO_TOPIC, joint_topic: str = JOINT_TOPIC) -> ProcessSummary:
    """
    Re-process ``bag`` offline and write the obstacles and distances to the new bag ``out``.

    Parameters
    ----------
    bag, out : path
        The rosbag2 folder to read and the new one to write.
    settings : OfflineSettings, optional
        Default: :func:`load_settings` ().
    image_topic, info_topic, joint_topic : str
        The input topics in the bag (relative or absolute names).

    Raises
    ------
    ValueError
        No bag, no depth image topic in it, an input topic of the wrong type, ``out`` exists,
        the bag cannot be read to its end.

    """
    settings = settings if settings is not None else load_settings()
    contents = bag_contents(bag)
    names = _input_topics(bag, contents,
                          {'image': image_topic, 'info': info_topic, 'joints': joint_topic})
    if Path(out).exists():
        raise ValueError(f'output bag {out} already exists; choose a new folder')
    offline = OfflinePerception(settings)
    summary = ProcessSummary(arm=settings.arm_text(names['joints'] or joint_topic),
                             robot=settings.self_filter)
    if names['info'] is None:
        offline.problems['no_camera_info'] = (f'the bag has no {info_topic}: no frame can be '
                                              'processed')
    pose_from_bag = settings.self_filter and settings.joint_positions is None
    if names['joints'] is not None and not pose_from_bag:
        summary.joint_states_unused = contents[names['joints']][1]
        names['joints'] = None
    elif names['joints'] is None and pose_from_bag:
        offline.problems['self_filter'] = (f'the bag has no {joint_topic}: the self-filter needs '
                                           'the arm pose '
                                           '(--joint-positions gives a fixed one, --no-robot '
                                           'processes without)')
    written = Counter()
    read = 0
    with BagWriter(out) as writer:
        messages = read_bag(bag, [n for n in names.values() if n is not None])
        while True:
            try:
                message = next(messages)
            except StopIteration:
                break
            except Exception as error:   # rosbags and the deserialiser raise their own kinds
                raise ValueError(f'bag {bag}: reading failed after {read} messages '
                                 f'({type(error).__name__}: '
                                 f'{error}); {out} holds what was processed before') from None
            read += 1
            if message.topic == names['info']:
                offline.camera_info(message.message)
            elif message.topic == names['joints']:
                offline.joint_state(message.message)
            else:
                summary.frames_read += 1
                processed = offline.image(message.message)
                if processed is None:
                    continue
                result, frame = processed
                stamp_ns = int(round(result.stamp * 1e9))
                writer.write(OBSTACLES_TOPIC, frame.obstacles, stamp_ns)
                written[OBSTACLES_TOPIC] += 1
                if frame.distances is not None:
                    writer.write(DISTANCES_TOPIC, frame.distances, stamp_ns)
                    written[DISTANCES_TOPIC] += 1
                _account(summary, result, frame)
    summary.frames_processed = offline.frames_processed
    summary.skipped = dict(offline.skipped)
    summary.problems = dict(offline.problems)
    summary.causes = {k: dict(v) for k, v in offline.causes.items()}
    for key in list(summary.problems):
        summary.skipped.setdefault(key, 0)
    summary.written = {OBSTACLES_TOPIC: written[OBSTACLES_TOPIC]}
    if settings.self_filter:
        summary.written[DISTANCES_TOPIC] = written[DISTANCES_TOPIC]
    return summary


def _account(summary: ProcessSummary, result, messages) -> None:
    summary.stamps.append(float(result.stamp))
    if not result.background_ready:
        summary.frames_learning += 1
        return
    summary.obstacles_per_frame.append(int(len(result.obstacle_ids)))
    summary.primitives_per_frame.append(int(len(result.primitives)))
    if messages.clearance is not None and messages.clearance.size:
        segment = int(np.argmin(messages.clearance))
        if messages.clearance[segment] < summary.min_clearance:
            summary.min_clearance = float(messages.clearance[segment])
            summary.min_clearance_stamp = float(result.stamp)
            summary.min_clearance_segment = segment


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (and exit code 2, as argparse's)."""

    def error(self, message):
        self.exit(2, f'{self.prog}: {message} (see --help)\n')


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not a finite number')
    return value


def parse_args(args=None):
    parser = _Parser(
        prog='mvee_process_bag', description=__doc__.strip().splitlines()[0],
        epilog='reads (bag): --image-topic (sensor_msgs/Image), --info-topic '
               '(sensor_msgs/CameraInfo), '
               '--joint-topic (sensor_msgs/JointState, not read with --joint-positions or '
               '--no-robot); '
               f'writes (new bag): {OBSTACLES_TOPIC} (visualization_msgs/MarkerArray), '
               f'{DISTANCES_TOPIC} '
               '(sensor_msgs/PointCloud2, not with --no-robot). No DDS. The summary counts the '
               'frames read, '
               'processed (and learning the background) and skipped, with the reason of each '
               'skip. Exit code 0 when processed, 2 on bad arguments or an unreadable bag. The '
               'perception parameters, their defaults, units and ranges: perception_node --help.')
    parser.add_argument('bag',
                        help='input rosbag2 folder (depth images, camera info, joint states)')
    parser.add_argument('out', help='output bag folder to create')
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument('--camera-pose', nargs='+', type=_finite, metavar='V',
                        help='camera optical frame pose in the world, as perception_node\'s '
                             'camera_pose: '
                             'x y z qx qy qz qw (static_transform_publisher order) or x y z roll '
                             'pitch yaw (m, rad; mvee_camera_pose prints it for a camera looking '
                             'at a point)')
    camera.add_argument('--camera-position', nargs=3, type=_finite, metavar=('X', 'Y', 'Z'),
                        help='camera optical frame position in the world, m (default: the '
                             'simulator camera)')
    parser.add_argument('--camera-orientation', nargs=4, type=_finite,
                        metavar=('X', 'Y', 'Z', 'W'),
                        help='camera optical frame orientation quaternion (default: the simulator '
                             'camera)')
    parser.add_argument('--params',
                        help='perception parameters YAML (default: config/perception.yaml)')
    parser.add_argument('--urdf', help='arm URDF for the self-filter and the distances (default: '
                                       'the package arm)')
    arm = parser.add_mutually_exclusive_group()
    arm.add_argument('--joint-positions', nargs='+', type=_finite, metavar='Q',
                     help='a fixed arm pose, one value per joint in URDF chain order (arm_info '
                          'prints it), rad: the self-filter and the distances use it, the bag '
                          'needs no joint states')
    arm.add_argument('--no-robot', action='store_true',
                     help='no robot in view: self-filter off, no distances, joint states not read')
    arm.add_argument('--no-self-filter', action='store_true', help='the same as --no-robot')
    parser.add_argument('--sim-config', help='simulation YAML whose camera gives the default pose')
    parser.add_argument('--image-topic', default=IMAGE_TOPIC,
                        help='depth images in the bag (default %(default)s)')
    parser.add_argument('--info-topic', default=INFO_TOPIC,
                        help='camera info in the bag (default %(default)s)')
    parser.add_argument('--joint-topic', default=JOINT_TOPIC,
                        help='joint states in the bag (default %(default)s)')
    return parser.parse_args(args)


def main(args=None) -> int:
    options = parse_args(args)
    no_robot = options.no_robot or options.no_self_filter
    if options.camera_pose is not None:
        if options.camera_orientation is not None:
            print('mvee_process_bag: --camera-pose replaces --camera-position and '
                  '--camera-orientation; '
                  'give one or the other', file=sys.stderr)
            return 2
        try:
            position, orientation = pose_from_values(options.camera_pose)
        except ValueError as error:
            print(f'mvee_process_bag: --camera-pose: {error}', file=sys.stderr)
            return 2
        options.camera_position = position.tolist()
        options.camera_orientation = orientation.tolist()
    try:
        settings = load_settings(options.params, options.camera_position,
                                 options.camera_orientation,
                                 options.urdf, False if no_robot else None, options.sim_config,
                                 options.joint_positions)
        summary = process_bag(options.bag, options.out, settings, options.image_topic,
                              options.info_topic, options.joint_topic)
    except (ValueError, OSError) as error:
        print(f'mvee_process_bag: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'mvee_process_bag: interrupted; {options.out} holds what was processed before',
              file=sys.stderr)
        return 130
    print(f'mvee_process_bag: {options.bag} -> {options.out}')
    for line in summary.lines():
        print('  ' + line)
    return 0


if __name__ == '__main__':
    sys.exit(main())
