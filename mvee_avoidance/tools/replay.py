"""
mvee_replay: publish a rosbag2's messages again, with their original stamps.

Usage::

    mvee_replay BAG [--rate R] [--topics T ...] [--clock] [--loop] [--ros-args ...]
                [--output-topic T | --no-wait-for-output] [--output-timeout S]
                [--wait-for-subscribers N] [--wait-timeout S]

Every message goes out unchanged (header stamps included) on the topic it was recorded on,
in log-time order, paced at the recorded speed times ``--rate`` (2 = twice as fast; 0 = as
fast as the subscribers take them). ``--clock`` also publishes ``/clock`` from the bag time
(each message's log time just before it, and the interpolated bag time in between), so nodes
run with ``use_sim_time:=true`` follow the bag; a ``/clock`` recorded in the bag is then left
out. ``--loop`` starts again at the end (the stamps then jump back: perception_node drops
frames older than the last it processed, as it would live).

Flow control: while a node publishes the output topic (``--output-topic``, default
``mvee/obstacle_primitives``, perception_node's), a depth image is published only once the
output for the previous image has arrived (an output message stamped at or after that image's
stamp), or after ``--output-timeout`` (default 2 s; after 3 timeouts in a row the player stops
waiting until an output comes again). At ``--rate 0`` that is the pace: every image as soon as
perception is done with the last one. At a rate > 0 the recorded pace is kept while perception
keeps up; when it does not (a slow frame, a slow machine) the bag's clock stops until it has
answered, so every frame is processed and the replay runs slower than asked, instead of
frames being lost (the final line says how long the player was held). Messages between two
images are never held. ``--no-wait-for-output`` keeps the recorded pace strictly, for measuring
how a node copes with frames at the real rate (perception_node then counts what it skipped).
At ``--rate 0`` every reliable publisher also waits for its subscribers' acknowledgements
before its unacknowledged messages would overflow its history.

Start: the player waits until every played topic has ``--wait-for-subscribers`` (default 1)
subscribers, or the image topics have and 1 s has passed, or ``--wait-timeout`` (default 30 s)
has passed (then it says which topics have none), and at least ``--delay`` seconds.

QoS: images are published reliably (IMAGE_QOS, like sim_node) so a reliable perception_node
loses no frame it can keep up with; everything else reliably too, as STATE_QOS but with a
history of 1000 (REPLAY_STATE_QOS): with STATE_QOS's 10, joint states replayed at 2x (1000 Hz)
into a reliable recorder lost ~0.5% here, samples gone from the writer before a resend.
Best-effort subscribers match both.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Image

from mvee_avoidance.bag_io import message_class, read_bag
from mvee_avoidance.ros.qos import IMAGE_QOS, STATE_QOS
from mvee_avoidance.nodes.interface import qos_text

#: STATE_QOS (reliable, volatile) with a deeper history: a reliable writer can only resend
#: what it still holds, and joint states come at up to 1000 Hz when replayed fast.
REPLAY_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
#: The output the player waits for by default: perception_node's compact obstacles (cheap to read).
DEFAULT_OUTPUT_TOPIC = 'mvee/obstacle_primitives'
#: Types of the outputs perception_node publishes, so they are subscribed before it runs.
KNOWN_OUTPUT_TYPES = {'mvee/obstacle_primitives': 'sensor_msgs/msg/PointCloud2',
                      'mvee/segment_distances': 'sensor_msgs/msg/PointCloud2',
                      'mvee/obstacles': 'visualization_msgs/msg/MarkerArray'}
#: Output subscription: best effort matches reliable and best-effort publishers alike (a lost
#: output costs one timeout, never a frame).
OUTPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
#: After this many output timeouts in a row the player stops waiting (until an output comes).
MAX_CONSECUTIVE_TIMEOUTS = 3
#: Seconds a rate-0 publisher waits for its acknowledgements before going on.
ACK_TIMEOUT = 1.0
#: Seconds the player waits, once the image topics have subscribers, for the other topics'.
SETTLE_TIME = 1.0


def _stamp_ns(msg):
    """Header stamp (ns) of a message with a header, or the newest marker's of a MarkerArray."""
    header = getattr(msg, 'header', None)
    if header is not None:
        return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    markers = getattr(msg, 'markers', None)
    if markers:
        return max(int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)
                   for m in markers)
    return None


def _name(topic: str) -> str:
    """Topic name without the leading slash, to compare relative and absolute names."""
    return topic.lstrip('/')


def bag_contents(path) -> dict:
    """
    {topic: (type name, message count)} of a bag, with clear errors.

    Raises
    ------
    ValueError
        No such folder, or it is not a rosbag2 that rosbags can open.

    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f'no bag at {path}')
    try:
        with Reader(path) as reader:
            return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
    except Exception as error:  # rosbags raises its own error types for every kind of bad folder
        raise ValueError(f'{path} is not a readable rosbag2: {error}') from None


def select_topics(contents: dict, topics=None, publish_clock: bool = False) -> dict:
    """
    Return the bag topics to play and their rclpy classes.

    Parameters
    ----------
    contents : dict
        :func:`bag_contents`.
    topics : iterable of str, optional
        Only these (relative or absolute names); default: every topic.
    publish_clock : bool
        Leave out a recorded /clock (the player publishes its own).

    Raises
    ------
    ValueError
        A requested topic is not in the bag, a type is not importable, or nothing is left.

    """
    by_name = {_name(topic): topic for topic in contents}
    if topics is None:
        chosen = list(contents)
    else:
        missing = [t for t in topics if _name(t) not in by_name]
        if missing:
            raise ValueError(f'topic(s) {missing} not in the bag; it has {sorted(contents)}')
        chosen = [by_name[_name(t)] for t in dict.fromkeys(topics)]
    if publish_clock:
        chosen = [t for t in chosen if _name(t) != 'clock']
    classes = {}
    for topic in chosen:
        type_name, _ = contents[topic]
        try:
            classes[topic] = message_class(type_name)
        except ValueError as error:
            raise ValueError(
                f'cannot replay {topic}: {error}; leave it out with --topics') from None
    if not classes or not any(contents[t][1] for t in classes):
        raise ValueError(f'nothing to replay: no messages on {sorted(classes) or "any topic"}')
    return classes


class BagPlayer(Node):
    """
    Publishes a bag's messages at the recorded pace; see the module docstring.

    Parameters
    ----------
    bag_path : str or Path
    rate : float
        Speed factor (>= 0); 0 = as fast as the subscribers take the messages.
    topics : iterable of str, optional
        Only these topics (default: all).
    publish_clock : bool
        Publish /clock from the bag time.
    loop : bool
        Play again from the start at the end.
    clock_rate : float
        Hz of the interpolated /clock between messages (with ``publish_clock``).
    wait_for_subscribers : int
        Start only when every played topic has at least this many subscribers, or the image
        topics have and :data:`SETTLE_TIME` has passed (0: at once).
    keep_log : bool
        Keep (topic, log time ns, wall seconds since the start of the pass) of every message
        published in :attr:`log` (tests, diagnostics).
    output_topic : str or None
        Flow control (module docstring): hold each image until the output for the previous one
        arrived on this topic. None or '': never wait.
    output_timeout : float
        Seconds to wait for an output before publishing the next image anyway.
    wait_timeout : float
        Seconds to wait for subscribers before starting anyway (inf: for ever).
    start_delay : float
        Seconds after creation before the first message at the earliest (discovery).

    Attributes
    ----------
    done : bool
        The whole bag was played (never with ``loop``).
    published : int
        Messages published so far (/clock not counted).
    passes : int
        Completed passes through the bag.
    images_published, outputs_received : int
        Depth images published; output messages received (flow control).
    holds, held_seconds, output_timeouts : int, float, int
        Images held for the previous image's output, for how long in all, and how many of
        those waits timed out.
    ack_timeouts : int
        Rate-0 waits for acknowledgements that timed out.

    """

    def __init__(self, bag_path, rate: float = 1.0, topics=None, publish_clock: bool = False,
                 loop: bool = False, clock_rate: float = 100.0, wait_for_subscribers: int = 0,
                 keep_log: bool = False, output_topic: str | None = DEFAULT_OUTPUT_TOPIC,
                 output_timeout: float = 2.0, wait_timeout: float = math.inf,
                 start_delay: float = 0.0, *, node_name: str = 'mvee_replay', **kwargs):
        rate = float(rate)
        if not math.isfinite(rate) or rate < 0:
            raise ValueError(f'rate must be finite and >= 0, got {rate}')
        if not math.isfinite(clock_rate) or clock_rate <= 0:
            raise ValueError(f'clock_rate must be finite and > 0, got {clock_rate}')
        if not output_timeout > 0:
            raise ValueError(f'output_timeout must be > 0, got {output_timeout}')
        self.bag_path = Path(bag_path)
        self.contents = bag_contents(self.bag_path)
        classes = select_topics(self.contents, topics, publish_clock)
        super().__init__(node_name, **kwargs)
        self.rate = rate
        self.loop = bool(loop)
        self.publish_clock = bool(publish_clock)
        self._clock_period_ns = int(1e9 / clock_rate)
        self._wait_for = int(wait_for_subscribers)
        self._wait_timeout = float(wait_timeout)
        self._start_delay = float(start_delay)
        self.topics = list(classes)
        self.total = sum(self.contents[t][1] for t in self.topics)
        self.image_topics = [t for t, cls in classes.items() if cls is Image]
        self.pubs = {topic: self.create_publisher(cls, topic,
                                                  IMAGE_QOS if cls is Image else REPLAY_STATE_QOS)
                     for topic, cls in classes.items()}
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10) if self.publish_clock \
            else None
        self.log = [] if keep_log else None
        self.done = False
        self.published = 0
        self.passes = 0
        self.ack_timeouts = 0
        self.images_published = 0
        self.outputs_received = 0
        self.holds = 0
        self.held_seconds = 0.0
        self.output_timeouts = 0
        self._messages = None
        self._pending = None          # next BagMessage to publish
        self._first_ns = None         # log time of the pass's first message
        self._pass_start = None       # steady seconds when the pass started (shifted by holds)
        self._last_clock_ns = None
        self._created = time.monotonic()
        self._images_ready_since = None
        self._started = False
        # flow control
        self.output_topic = output_topic or None
        self.output_timeout = float(output_timeout)
        self._output_sub = None
        self._output_stamp_ns = None  # newest output stamp seen
        self._awaiting = None  # (image stamp ns, steady seconds published) of the last image
        self._hold_since = None
        self._consecutive_timeouts = 0
        self._waiting_enabled = True
        self._last_lookup = -math.inf
        self._unacked = {topic: 0 for topic in self.pubs}
        self._ack_since = None
        if self.output_topic is not None and self.image_topics:
            known = KNOWN_OUTPUT_TYPES.get(self.output_topic.lstrip('/'))
            if known is not None:
                self._subscribe_output(message_class(known))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.002, self._tick, clock=self._steady)

    # ------------------------------------------------------------------ flow control
    def _subscribe_output(self, msg_class) -> None:
        self._output_sub = self.create_subscription(msg_class, self.output_topic, self._on_output,
                                                    OUTPUT_QOS)

    def _find_output_type(self, now: float) -> None:
        """Subscribe the output topic as soon as the graph shows its type (unknown topics)."""
        if (self._output_sub is not None or self.output_topic is None or not self.image_topics
                or now - self._last_lookup < 0.5):
            return
        self._last_lookup = now
        name = self.resolve_topic_name(self.output_topic)
        types = dict(self.get_topic_names_and_types()).get(name)
        if types:
            try:
                self._subscribe_output(message_class(types[0]))
            except ValueError as error:
                self.get_logger().warning(f'cannot wait for {name}: {error}')
                self.output_topic = None

    def _on_output(self, msg) -> None:
        stamp = _stamp_ns(msg)
        if stamp is None:
            return
        self.outputs_received += 1
        if self._output_stamp_ns is None or stamp > self._output_stamp_ns:
            self._output_stamp_ns = stamp
        if not self._waiting_enabled:
            self._waiting_enabled = True
            self._consecutive_timeouts = 0
            self.get_logger().info(f'{self.output_topic} answers again: waiting for it again')

    def _output_pending(self, now: float) -> bool:
        """Return True while the next image must wait for the previous image's output."""
        if self._awaiting is None:
            return False
        stamp, since = self._awaiting
        if self._output_stamp_ns is not None and self._output_stamp_ns >= stamp:
            self._awaiting = None
            self._consecutive_timeouts = 0
            return False
        if (not self._waiting_enabled or self._output_sub is None
                or self._output_sub.get_publisher_count() == 0):
            self._awaiting = None       # nobody to wait for
            return False
        if now - since >= self.output_timeout:
            self._awaiting = None
            self.output_timeouts += 1
            self._consecutive_timeouts += 1
            if self._consecutive_timeouts >= MAX_CONSECUTIVE_TIMEOUTS:
                self._waiting_enabled = False
                self.get_logger().warning(
                    f'no {self.output_topic} for the last {self._consecutive_timeouts} images '
                    f'({self.output_timeout:g} s each): publishing without waiting until it '
                    'answers again')
            return False
        return True

    def _acks_pending(self, topic: str, now: float) -> bool:
        """At rate 0: True while the publisher's unacknowledged messages would overflow history."""
        if self.rate != 0 or self._unacked[topic] < self.pubs[topic].qos_profile.depth - 1:
            return False
        if self.pubs[topic].wait_for_all_acked(Duration(seconds=0)):
            self._unacked[topic] = 0
            self._ack_since = None
            return False
        if self._ack_since is None:
            self._ack_since = now
        if now - self._ack_since < ACK_TIMEOUT:
            return True
        self.ack_timeouts += 1
        self._unacked[topic] = 0
        self._ack_since = None
        return False

    # ------------------------------------------------------------------ playback
    def _ready(self, now: float) -> bool:
        if now - self._created < self._start_delay:
            return False
        if self._wait_for <= 0:
            return True
        counts = {topic: pub.get_subscription_count() for topic, pub in self.pubs.items()}
        if all(c >= self._wait_for for c in counts.values()):
            return True
        if self.image_topics and all(counts[t] >= self._wait_for for t in self.image_topics):
            if self._images_ready_since is None:
                self._images_ready_since = now
            if now - self._images_ready_since >= SETTLE_TIME:
                return True
        if now - self._created >= self._wait_timeout:
            missing = sorted(t for t, c in counts.items() if c < self._wait_for)
            self.get_logger().warning(f'starting after {self._wait_timeout:g} s although '
                                      f'{", ".join(missing)} '
                                      f'{"has" if len(missing) == 1 else "have"} fewer than '
                                      f'{self._wait_for} subscriber(s)')
            return True
        return False

    def _next(self):
        """Return the next message of the bag, starting a new pass at the end when looping."""
        if self._messages is None:
            self._messages = read_bag(self.bag_path, self.topics)
        message = next(self._messages, None)
        if message is None:
            self._messages = None
            self.passes += 1
            if self.loop:
                self._messages = read_bag(self.bag_path, self.topics)
                message = next(self._messages, None)
                self._first_ns = None
                self._output_stamp_ns = None     # the stamps start again
                self._awaiting = None
        return message

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is None or stamp_ns == self._last_clock_ns:
            return
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._clock_pub.publish(msg)
        self._last_clock_ns = int(stamp_ns)

    def _tick(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        self._find_output_type(now)
        if not self._started:
            if not self._ready(now):
                return
            self._started = True
        budget_end = now + 0.02
        while time.monotonic() < budget_end:
            if self._pending is None:
                self._pending = self._next()
                if self._pending is None:
                    self.done = True
                    self._timer.cancel()
                    return
            message = self._pending
            now = time.monotonic()
            if self._first_ns is None:
                self._first_ns, self._pass_start = message.timestamp_ns, now
            if self.rate > 0 and (message.timestamp_ns
                                  - self._first_ns) * 1e-9 / self.rate > now - self._pass_start:
                break                  # not due yet
            is_image = message.topic in self.image_topics
            if (is_image and self._output_pending(now)) or self._acks_pending(message.topic, now):
                if self._hold_since is None:
                    self._hold_since = now
                break                  # held (flow control)
            if self._hold_since is not None:
                held = now - self._hold_since
                self._hold_since = None
                if is_image:
                    self.holds += 1
                    self.held_seconds += held
                if self.rate > 0:
                    self._pass_start += held   # the bag's clock stood still meanwhile
            self._publish_clock(message.timestamp_ns)
            self.pubs[message.topic].publish(message.message)
            self._unacked[message.topic] += 1
            if is_image:
                self.images_published += 1
                stamp = _stamp_ns(message.message)
                if self.output_topic is not None and stamp is not None:
                    self._awaiting = (stamp, time.monotonic())
            self.published += 1
            if self.log is not None:
                self.log.append((message.topic, message.timestamp_ns, now - self._pass_start))
            self._pending = None
        self._interpolated_clock()

    def _interpolated_clock(self) -> None:
        if (self._clock_pub is None or self.rate == 0 or self._first_ns is None
            or self._pending is None
                or self._hold_since is not None):
            return
        bag_now = self._first_ns + int((time.monotonic() - self._pass_start) * self.rate * 1e9)
        bag_now = min(bag_now, self._pending.timestamp_ns)
        if self._last_clock_ns is None or bag_now - self._last_clock_ns >= self._clock_period_ns:
            self._publish_clock(bag_now)

    def flow_line(self) -> str:
        """Return what flow control did: images, holds, timeouts."""
        if not self.image_topics:
            return ''
        if self.output_topic is None:
            return f'{self.images_published} images, not waiting for any output'
        return (f'{self.images_published} images, {self.outputs_received} outputs on '
                f'{self.output_topic}; '
                f'held {self.holds} images for {self.held_seconds:.1f} s in all waiting for the '
                'previous '
                f"image's output, {self.output_timeouts} timeouts")

    def wait_for_acks(self, timeout_s: float = 2.0) -> bool:
        """Wait until every reliable subscriber has acknowledged everything published."""
        ok = True
        for publisher in list(self.pubs.values()) + ([self._clock_pub] if self._clock_pub else []):
            ok = publisher.wait_for_all_acked(Duration(seconds=timeout_s)) and ok
        return ok

    def destroy_node(self):
        if self._messages is not None:
            self._messages.close()
            self._messages = None
        return super().destroy_node()


def parse_args(args=None):
    parser = argparse.ArgumentParser(
        prog='mvee_replay', description=__doc__.strip().splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='topics (out): every topic of the bag (or --topics) with its recorded type; QoS: '
               'images\n'
               f'  {qos_text(IMAGE_QOS)}, others {qos_text(REPLAY_STATE_QOS)}; /clock with '
               '--clock.\ntopics (in): --output-topic (sensor_msgs/PointCloud2, default '
               'mvee/obstacle_primitives), only its stamp')
    parser.add_argument('bag', help='rosbag2 folder (mcap or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='speed factor: 1 = as recorded, 2 = twice as fast, 0 = as fast as '
                             'possible')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='only these topics (default: all)')
    parser.add_argument('--clock', action='store_true', help='publish /clock from the bag time')
    parser.add_argument('--clock-rate', type=float, default=100.0,
                        help='Hz of /clock between messages')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--wait-for-subscribers', type=int, default=1, metavar='N',
                        help='start when every topic (or, after 1 s more, every image topic) has '
                             'at least N subscribers (default 1; 0: at once)')
    parser.add_argument('--wait-timeout', type=float, default=30.0, metavar='S',
                        help='start after S seconds even without subscribers (default 30)')
    parser.add_argument('--delay', type=float, default=0.5,
                        help='seconds to wait at least before playing, for discovery '
                             '(default 0.5)')
    parser.add_argument('--output-topic', default=DEFAULT_OUTPUT_TOPIC, metavar='TOPIC',
                        help="hold each image until the previous image's output arrived on TOPIC, "
                             "while TOPIC "
                             'has a publisher (default %(default)s)')
    parser.add_argument('--no-wait-for-output', action='store_true',
                        help='never hold images: keep the recorded pace strictly (frames a node '
                             'cannot keep up with are then skipped by it)')
    parser.add_argument('--output-timeout', type=float, default=2.0, metavar='S',
                        help='seconds to wait for an output before publishing the next image '
                             'anyway (default 2)')
    options = parser.parse_args(args)
    if options.output_timeout <= 0:
        parser.error('--output-timeout must be > 0')
    return options


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    options = parse_args(remove_ros_args(['mvee_replay'] + argv)[1:])
    rclpy.init(args=['mvee_replay'] + argv)
    node = None
    try:
        output = None if options.no_wait_for_output else options.output_topic
        node = BagPlayer(options.bag, options.rate, options.topics, options.clock, options.loop,
                         options.clock_rate, options.wait_for_subscribers, output_topic=output,
                         output_timeout=options.output_timeout, wait_timeout=options.wait_timeout,
                         start_delay=options.delay)
        print(f'mvee_replay: {node.total} messages on {", ".join(node.topics)} at rate '
              f'{options.rate:g}'
              f'{" with /clock" if options.clock else ""}{", looping" if options.loop else ""}'
              + (f', each image after the output of the previous one on {output} (while it has a '
                 'publisher)'
                 if output and node.image_topics else ''), flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        last_line = time.monotonic()
        while rclpy.ok() and not node.done:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - last_line >= 5.0:
                last_line = time.monotonic()
                print(f'mvee_replay: {node.published} messages published', flush=True)
        if node.done:
            node.wait_for_acks()
    except ValueError as error:
        print(f'mvee_replay: {error}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            state = 'done' if node.done else 'stopped'
            flow = node.flow_line()
            acks = f'; {node.ack_timeouts} acknowledgement timeouts' if node.ack_timeouts else ''
            print(f'mvee_replay: {state}, {node.published} messages published'
                  f'{f" ({node.passes} full passes)" if node.loop else ""}'
                  f'{f"; {flow}" if flow else ""}{acks}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
