"""
mvee_record: record ROS 2 topics to a new rosbag2 (mcap) folder until Ctrl-C.

Usage::

    mvee_record [-o BAG] [--topics T ...] [--duration S] [--reliable-images] [--ros-args ...]

Default topics: ``camera/depth/image_raw``, ``camera/depth/camera_info``, ``joint_states``
(what ``mvee_replay`` and ``mvee_process_bag`` need). The bag is readable by ``ros2 bag`` and
by rosbags; topics are stored under their fully qualified names, as ``ros2 bag record`` does.

Each message is logged at its header stamp when it has a non-zero one (so a bag of a
simulated run is on sim time and replays with its original timing), else at its receive
time on the node clock (sim time when run with ``use_sim_time:=true``).

QoS: images best effort (the sensor-data profile, which matches every camera driver; a
best-effort subscriber can lose frames of a large image, ``--reliable-images`` subscribes
reliably instead: it loses nothing from a reliable publisher such as sim_node, but does not
match a best-effort one); camera info best effort; joint states and other topics reliable,
unless every publisher of a topic found when subscribing is best effort.
"""
from __future__ import annotations

import argparse
import sys
import time
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import CameraInfo, Image, JointState

from mvee_avoidance.bag_io import BagWriter, message_class
from mvee_avoidance.ros.qos import SENSOR_QOS
from mvee_avoidance.nodes.interface import qos_text

DEFAULT_TOPICS = ('camera/depth/image_raw', 'camera/depth/camera_info', 'joint_states')
#: Types of the default topics, so they are subscribed before any publisher exists.
KNOWN_TYPES = {'camera/depth/image_raw': Image, 'camera/depth/camera_info': CameraInfo,
               'joint_states': JointState}
#: Reliable image subscription: a deeper queue than the publishers' so a burst is not lost.
RELIABLE_IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                reliability=ReliabilityPolicy.RELIABLE)
#: State topics (joint states at up to the physics rate, 1000 Hz replayed twice as fast): reliable,
#: with room for a second of messages while the recorder is busy writing an image.
RECORD_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE)
RECORD_BEST_EFFORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                    reliability=ReliabilityPolicy.BEST_EFFORT)


def _stamp_ns(msg) -> int:
    """Return the message's header stamp in nanoseconds, 0 when it has no header."""
    header = getattr(msg, 'header', None)
    stamp = getattr(header, 'stamp', None)
    if stamp is None:
        return 0
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def default_bag_name() -> str:
    """rosbag2_YYYY_MM_DD-HH_MM_SS (local time), like ``ros2 bag record``."""
    return datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class Recorder(Node):
    """
    Subscribes topics and writes every message to a new bag; see the module docstring.

    Parameters
    ----------
    bag_path : str or Path
        The bag folder to create (must not exist).
    topics : sequence of str
        Topic names (relative names resolve in the node's namespace). The default topics are
        subscribed at once; others as soon as the graph shows their type.
    reliable_images : bool
        Subscribe images reliably instead of best effort.

    """

    def __init__(self, bag_path, topics=DEFAULT_TOPICS, reliable_images: bool = False, *,
                 node_name: str = 'mvee_record', **kwargs):
        topics = list(dict.fromkeys(topics))
        if not topics:
            raise ValueError('no topics to record')
        super().__init__(node_name, **kwargs)
        self.reliable_images = bool(reliable_images)
        self.bag_path = Path(bag_path)
        self._bag = BagWriter(self.bag_path)
        self.counts = {}                 # fully qualified topic -> messages written
        self.subscriptions_by_topic = {}
        self._waiting = {}  # fully qualified name -> name as given, type not known yet
        for topic in topics:
            name = self.resolve_topic_name(topic)
            self.counts[name] = 0
            known = KNOWN_TYPES.get(topic.lstrip('/'))
            if known is not None:
                self._subscribe(name, known)
            else:
                self._waiting[name] = topic
        if self._waiting:
            self._discover()
            self.create_timer(0.5, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def _qos(self, name: str, msg_class) -> QoSProfile:
        if msg_class is Image:
            return RELIABLE_IMAGE_QOS if self.reliable_images else SENSOR_QOS
        if msg_class is CameraInfo:
            return SENSOR_QOS
        publishers = self.get_publishers_info_by_topic(name)
        if publishers and all(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                              for p in publishers):
            return RECORD_BEST_EFFORT_QOS
        return RECORD_STATE_QOS

    def _subscribe(self, name: str, msg_class) -> None:
        self.subscriptions_by_topic[name] = self.create_subscription(
            msg_class, name, lambda msg, topic=name: self._write(topic, msg),
            self._qos(name, msg_class))

    def _discover(self) -> None:
        if not self._waiting:
            return
        types = dict(self.get_topic_names_and_types())
        for name in list(self._waiting):
            if name not in types:
                continue
            type_names = types[name]
            if len(type_names) > 1:
                self.get_logger().warning(f'{name} has several types {type_names}; recording '
                                          f'{type_names[0]}')
            try:
                msg_class = message_class(type_names[0])
            except ValueError as error:
                self.get_logger().error(f'{name} not recorded: {error}')
                del self._waiting[name]
                continue
            self._subscribe(name, msg_class)
            del self._waiting[name]
            self.get_logger().info(f'recording {name} ({type_names[0]})')

    def _write(self, topic: str, msg) -> None:
        if self._bag is None:
            return
        stamp = _stamp_ns(msg)
        if stamp <= 0:
            stamp = self.get_clock().now().nanoseconds
        self._bag.write(topic, msg, stamp)
        self.counts[topic] += 1

    def count_line(self) -> str:
        parts = ', '.join(f'{topic} {count}' for topic, count in self.counts.items())
        return f'recorded {self.total} messages: {parts}'

    def close(self) -> None:
        """Finish the bag (idempotent); nothing is written afterwards."""
        if self._bag is not None:
            self._bag.close()
            self._bag = None

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def parse_args(args=None):
    parser = argparse.ArgumentParser(
        prog='mvee_record', description=__doc__.strip().splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='topics (in): each of --topics, with its type as discovered; QoS: images\n'
               f'  {qos_text(SENSOR_QOS)} ({qos_text(RELIABLE_IMAGE_QOS)} with '
               '--reliable-images), others\n'
               f'  {qos_text(RECORD_STATE_QOS)} ({qos_text(RECORD_BEST_EFFORT_QOS)} when every '
               'publisher is best effort)')
    parser.add_argument('-o', '--output',
                        help='bag folder to create (default: rosbag2_<date-time>)')
    parser.add_argument('--topics', nargs='+', default=list(DEFAULT_TOPICS), metavar='TOPIC',
                        help='topics to record (default: %(default)s)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (wall clock); 0 = until Ctrl-C')
    parser.add_argument('--reliable-images', action='store_true',
                        help='subscribe images reliably (loses nothing from a reliable publisher '
                             'such as sim_node; does not match a best-effort camera)')
    return parser.parse_args(args)


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    options = parse_args(remove_ros_args(['mvee_record'] + argv)[1:])
    if options.duration < 0:
        print('mvee_record: --duration must be >= 0', file=sys.stderr)
        return 2
    rclpy.init(args=['mvee_record'] + argv)
    node = None
    tty = sys.stdout.isatty()
    try:
        node = Recorder(options.output or default_bag_name(), options.topics,
                        options.reliable_images)
        print(f'mvee_record: recording {", ".join(node.counts)} to {node.bag_path}; Ctrl-C stops',
              flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        start = last_line = time.monotonic()
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if options.duration and now - start >= options.duration:
                break
            if now - last_line >= (0.5 if tty else 5.0):
                last_line = now
                print(('\r' if tty else '') + node.count_line(), end='' if tty else '\n',
                      flush=True)
    except ValueError as error:
        print(f'mvee_record: {error}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            print(('\n' if tty else '')
                  + f'mvee_record: wrote {node.bag_path}: {node.count_line()}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
