"""What every node shares: QoS profiles by kind of data, and logging a problem once.

QoS (DESIGN.md conventions): images use the sensor-data profile (best effort, keep last 5);
commands and state are reliable with a short queue; latched data (the goal, camera info) is
TRANSIENT_LOCAL depth 1 so a late subscriber still gets the last one.
"""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

SENSOR_QOS = qos_profile_sensor_data
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                         reliability=ReliabilityPolicy.RELIABLE)
#: What the simulator publishes images with: reliable, so that a reliable subscriber loses none
#: (measured here: best-effort 640x480 depth over Fast DDS on one machine lost ~30% of the frames);
#: best-effort subscribers (the sensor-data profile, as for a real camera) still match it.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ProblemLog:
    """Logs each kind of problem once while it lasts, and once more when it clears.

    A node calls ``report(key, message)`` on every bad input; only the first report of a key is
    logged (as an error, with how to fix it in the message), later ones are counted. ``clear``
    logs that the problem is gone (with the count) so the log tells the whole story in two lines.
    """

    def __init__(self, logger):
        self._logger = logger
        self._active: dict[str, int] = {}
        self.total = 0

    def report(self, key: str, message: str, warn: bool = False) -> None:
        self.total += 1
        if key in self._active:
            self._active[key] += 1
            return
        self._active[key] = 1
        (self._logger.warning if warn else self._logger.error)(message)

    def clear(self, key: str, message: str | None = None) -> None:
        count = self._active.pop(key, 0)
        if count:
            text = message or f'{key}: resolved'
            self._logger.info(f'{text} (after {count} occurrence{"s" if count != 1 else ""})')

    def active(self, key: str) -> bool:
        return key in self._active

    def count(self, key: str) -> int:
        return self._active.get(key, 0)


def run_node(node_class, args=None) -> None:
    """A node's ``main``: init, build ``node_class()``, spin until Ctrl-C or shutdown, clean up."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
