"""
The rig every node test builds on.

the node under test, a peer node that feeds it and records what it publishes, one executor spinning
both, and a RecordingLogger that the node's problem log writes to (handed to the node's constructor
as ``problem_logger``).
"""
import time

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from mvee_avoidance.testing import RecordingLogger


class NodeRig:
    """
    Base of the node test rigs: a peer node, a problem log and a spinning node.

    Subclasses create their publishers and subscriptions on ``self.peer``, build the node with
    ``problem_logger=self.log`` and hand it to :meth:`attach` once it should start spinning.
    """

    def __init__(self, context, peer_name: str):
        self.log = RecordingLogger()
        self.peer = Node(peer_name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.peer)
        self.node = None

    def attach(self, node) -> None:
        """Spin ``node`` from now on (with the peer)."""
        self.node = node
        self.executor.add_node(node)

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin until ``predicate()`` holds or ``timeout`` s (steady time) pass; its last value."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not predicate():
            self.executor.spin_once(timeout_sec=0.002)
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        """Keep spinning (the node's timers and callbacks run) for a steady-clock interval."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        """Stop spinning and destroy both nodes (again: nothing)."""
        if self.executor is None:
            return
        self.executor.shutdown()
        if self.node is not None:
            self.node.destroy_node()
        self.peer.destroy_node()
        self.executor = None
