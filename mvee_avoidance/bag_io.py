"""
rosbag2 (mcap) recording and reading without a ROS install.

rosbags for the container, rclpy's own CDR serialisation for the messages, so what is written is
byte-for-byte what went over DDS and ``ros2 bag`` reads it.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def message_type_name(msg_class) -> str:
    """'sensor_msgs/msg/Image' for sensor_msgs.msg.Image."""
    module = msg_class.__module__.split('.')
    return f'{module[0]}/msg/{msg_class.__name__}'


def message_class(type_name: str):
    """Return the rclpy message class for 'pkg/msg/Type' (or 'pkg/Type')."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3:
        raise ValueError(f'not a message type name: {type_name!r}')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError) as error:
        raise ValueError(f'message type {type_name!r} is not importable: {error}') from None


class BagWriter:
    """
    Writes rclpy messages to a new rosbag2 folder (mcap storage).

    Parameters
    ----------
    path : str or Path
        The bag folder to create; it must not exist yet.

    """

    def __init__(self, path):
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f'bag {self.path} already exists; choose a new folder')
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections = {}
        self.count = 0

    def write(self, topic: str, msg, timestamp_ns: int) -> None:
        """Append one message; ``timestamp_ns`` is the receive (or header) time, nanoseconds."""
        connection = self._connections.get(topic)
        if connection is None:
            type_name = message_type_name(type(msg))
            connection = self._writer.add_connection(topic, type_name, typestore=_TYPESTORE)
            self._connections[topic] = connection
        self._writer.write(connection, int(timestamp_ns), serialize_message(msg))
        self.count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@dataclass(frozen=True)
class BagMessage:
    topic: str
    timestamp_ns: int
    message: object


def read_bag(path, topics=None) -> Iterator[BagMessage]:
    """
    Messages of a rosbag2 folder (mcap or sqlite3) in log-time order, as rclpy messages.

    Parameters
    ----------
    path : str or Path
        The rosbag2 folder.
    topics : iterable of str, optional
        Only these topics (default: all).

    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f'no bag at {path}')
    with Reader(path) as reader:
        wanted = [c for c in reader.connections if topics is None or c.topic in set(topics)]
        classes = {c.id: message_class(c.msgtype) for c in wanted}
        for connection, timestamp, raw in reader.messages(connections=wanted):
            yield BagMessage(connection.topic, int(timestamp),
                             deserialize_message(raw, classes[connection.id]))


def bag_topics(path) -> dict:
    """{topic: (type name, message count)} of a bag."""
    with Reader(Path(path)) as reader:
        return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
