"""mvee_replay: publish a rosbag2's messages again, with their original stamps.

Usage::

    mvee_replay BAG [--rate R] [--topics T ...] [--clock] [--loop] [--ros-args ...]

Every message goes out unchanged (header stamps included) on the topic it was recorded on,
in log-time order, paced at the recorded speed times ``--rate`` (2 = twice as fast; 0 = as
fast as the reliable subscribers acknowledge). ``--clock`` also publishes ``/clock`` from the
bag time (each message's log time just before it, and the interpolated bag time in between),
so nodes run with ``use_sim_time:=true`` follow the bag; a ``/clock`` recorded in the bag is
then left out. ``--loop`` starts again at the end (the stamps then jump back: perception_node
drops frames older than the last it processed, as it would live).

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
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.utilities import remove_ros_args
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Image

from mvee_avoidance.bag_io import message_class, read_bag
from mvee_avoidance.nodes.common import IMAGE_QOS, STATE_QOS

#: STATE_QOS (reliable, volatile) with a deeper history: a reliable writer can only resend
#: what it still holds, and joint states come at up to 1000 Hz when replayed fast.
REPLAY_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=STATE_QOS.reliability,
                              durability=STATE_QOS.durability)


def _name(topic: str) -> str:
    """Topic name without the leading slash, to compare relative and absolute names."""
    return topic.lstrip('/')


def bag_contents(path) -> dict:
    """{topic: (type name, message count)} of a bag, with clear errors.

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
    """The bag topics to play and their rclpy classes.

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
            raise ValueError(f'cannot replay {topic}: {error}; leave it out with --topics') from None
    if not classes or not any(contents[t][1] for t in classes):
        raise ValueError(f'nothing to replay: no messages on {sorted(classes) or "any topic"}')
    return classes


class BagPlayer(Node):
    """Publishes a bag's messages at the recorded pace; see the module docstring.

    Parameters
    ----------
    bag_path : str or Path
    rate : float
        Speed factor (>= 0); 0 = as fast as possible.
    topics : iterable of str, optional
        Only these topics (default: all).
    publish_clock : bool
        Publish /clock from the bag time.
    loop : bool
        Play again from the start at the end.
    clock_rate : float
        Hz of the interpolated /clock between messages (with ``publish_clock``).
    wait_for_subscribers : int
        Start only when every played topic has at least this many subscribers (0: at once).
    keep_log : bool
        Keep (topic, log time ns, wall seconds since the start of the pass) of every message
        published in :attr:`log` (tests, diagnostics).

    Attributes
    ----------
    done : bool
        The whole bag was played (never with ``loop``).
    published : int
        Messages published so far (/clock not counted).
    passes : int
        Completed passes through the bag.
    """

    def __init__(self, bag_path, rate: float = 1.0, topics=None, publish_clock: bool = False,
                 loop: bool = False, clock_rate: float = 100.0, wait_for_subscribers: int = 0,
                 keep_log: bool = False, *, node_name: str = 'mvee_replay', **kwargs):
        rate = float(rate)
        if not math.isfinite(rate) or rate < 0:
            raise ValueError(f'rate must be finite and >= 0, got {rate}')
        if not math.isfinite(clock_rate) or clock_rate <= 0:
            raise ValueError(f'clock_rate must be finite and > 0, got {clock_rate}')
        self.bag_path = Path(bag_path)
        self.contents = bag_contents(self.bag_path)
        classes = select_topics(self.contents, topics, publish_clock)
        super().__init__(node_name, **kwargs)
        self.rate = rate
        self.loop = bool(loop)
        self.publish_clock = bool(publish_clock)
        self._clock_period_ns = int(1e9 / clock_rate)
        self._wait_for = int(wait_for_subscribers)
        self.topics = list(classes)
        self.total = sum(self.contents[t][1] for t in self.topics)
        self.pubs = {topic: self.create_publisher(cls, topic, IMAGE_QOS if cls is Image else REPLAY_STATE_QOS)
                     for topic, cls in classes.items()}
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10) if self.publish_clock else None
        self.log = [] if keep_log else None
        self.done = False
        self.published = 0
        self.passes = 0
        self.ack_timeouts = 0
        self._messages = None
        self._pending = None          # next BagMessage to publish
        self._first_ns = None         # log time of the pass's first message
        self._pass_start = None       # steady seconds when the pass started
        self._last_clock_ns = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(0.002, self._tick, clock=self._steady)

    # ------------------------------------------------------------------ playback
    def _ready(self) -> bool:
        return all(pub.get_subscription_count() >= self._wait_for for pub in self.pubs.values())

    def _next(self):
        """The next message of the bag, starting a new pass at the end when looping."""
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
        return message

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self._clock_pub.publish(msg)
        self._last_clock_ns = int(stamp_ns)

    def _tick(self) -> None:
        if self.done:
            return
        if self._pending is None and self._first_ns is None and not self._ready():
            return
        now = time.monotonic()
        budget_end = now + 0.02
        while time.monotonic() < budget_end:
            if self._pending is None:
                self._pending = self._next()
                if self._pending is None:
                    self.done = True
                    self._timer.cancel()
                    return
            message = self._pending
            if self._first_ns is None:
                self._first_ns, self._pass_start = message.timestamp_ns, time.monotonic()
            elapsed = time.monotonic() - self._pass_start
            if self.rate > 0 and (message.timestamp_ns - self._first_ns) * 1e-9 / self.rate > elapsed:
                break                  # not due yet
            self._publish_clock(message.timestamp_ns)
            publisher = self.pubs[message.topic]
            publisher.publish(message.message)
            if self.rate == 0 and not publisher.wait_for_all_acked(Duration(seconds=1.0)):
                self.ack_timeouts += 1
            self.published += 1
            if self.log is not None:
                self.log.append((message.topic, message.timestamp_ns, elapsed))
            self._pending = None
        self._interpolated_clock()

    def _interpolated_clock(self) -> None:
        if self._clock_pub is None or self.rate == 0 or self._first_ns is None or self._pending is None:
            return
        bag_now = self._first_ns + int((time.monotonic() - self._pass_start) * self.rate * 1e9)
        bag_now = min(bag_now, self._pending.timestamp_ns)
        if self._last_clock_ns is None or bag_now - self._last_clock_ns >= self._clock_period_ns:
            self._publish_clock(bag_now)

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
    parser = argparse.ArgumentParser(prog='mvee_replay', description=__doc__.splitlines()[0])
    parser.add_argument('bag', help='rosbag2 folder (mcap or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='speed factor: 1 = as recorded, 2 = twice as fast, 0 = as fast as possible')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics (default: all)')
    parser.add_argument('--clock', action='store_true', help='publish /clock from the bag time')
    parser.add_argument('--clock-rate', type=float, default=100.0, help='Hz of /clock between messages')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='start when every topic has at least N subscribers (default 0: at once)')
    parser.add_argument('--delay', type=float, default=0.5,
                        help='seconds to wait before playing, for discovery (default 0.5)')
    return parser.parse_args(args)


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    options = parse_args(remove_ros_args(['mvee_replay'] + argv)[1:])
    rclpy.init(args=['mvee_replay'] + argv)
    node = None
    try:
        node = BagPlayer(options.bag, options.rate, options.topics, options.clock, options.loop,
                         options.clock_rate, options.wait_for_subscribers)
        print(f'mvee_replay: {node.total} messages on {", ".join(node.topics)} at rate {options.rate:g}'
              f'{" with /clock" if options.clock else ""}{", looping" if options.loop else ""}', flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        start = time.monotonic()
        while rclpy.ok() and time.monotonic() - start < options.delay:
            time.sleep(0.02)   # discovery: publishers and subscribers find each other first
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
            print(f'mvee_replay: {state}, {node.published} messages published'
                  f'{f" ({node.passes} full passes)" if node.loop else ""}', flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
