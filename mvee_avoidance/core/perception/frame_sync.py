"""
Which depth frame to work on, and when: the newest one, with the joint state nearest its stamp.

The depth images, their camera_info and the joint states come on separate topics at their own
rates; this decides which frame perception_node works on and when, and counts what became of
every frame. No ROS here: frames are opaque objects (the node's (message, ...) tuples), stamps
are seconds, joint positions arrays.

Frame-drop policy: perception always works on the newest frame.

- Frames taken together (the node takes every frame waiting behind the one its callback got;
  its intake queue keeps up to ``ros.qos.IMAGE_INTAKE_DEPTH``, 10) are all *received*;
  only the newest is worked on, the others are *superseded* (:meth:`FrameSync.receive`). The
  joint states waiting are taken at the same time, so that the newest frame finds its pose.
- A frame that comes before the first camera_info (an ordinary start-up race) waits for it; a
  newer frame takes its place and the older is dropped as ``no_camera_info``
  (:meth:`FrameSync.wait_for_camera_info`, :meth:`FrameSync.camera_info_arrived`).
- A frame stamped at or before the last processed one (out of order, or a replayed bag
  starting again) is stale (:meth:`FrameSync.stale`): the node drops it as ``image_order``.
- With the self-filter, a frame whose joint state has not arrived yet (the latest joint state
  is older than the frame by at most the tolerance: joint states come at the control rate,
  images at the camera rate) waits for it, as message_filters' cache would, instead of being
  self-filtered with a pose that is already old; a newer checked frame supersedes it
  (:meth:`FrameSync.offer`, :meth:`FrameSync.release`). An older latest joint state means they
  stopped: the frame goes on, and finds no joint state near its stamp.
- The self-filter uses the joint state nearest the image stamp, within the tolerance
  (:meth:`FrameSync.joint_state_at`; a stale one is refused).

Frames that never reach the node (lost by the middleware, overwritten in a full queue) are
counted as *lost* by the counter, from gaps in the stamps against the camera period
(``camera_rate``, or estimated from the stamps; ``nodes.frame_stats.FrameStats``). Every frame thus
ends up counted exactly once: processed, superseded, dropped (with its reason), lost, or still
waiting (``pending``). While the background is learned the pipeline's result says it is not
ready (``background_ready``), which the published messages carry; that is no reason to hold a
frame back.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from mvee_avoidance.core.perception.joint_history import JointHistory

__all__ = ['FrameSync']


class FrameSync:
    """
    The frame and joint-state bookkeeping between the subscriptions and the pipeline.

    Parameters
    ----------
    history : JointHistory
        The joint states received (:meth:`add_joint_state` adds to it).
    stats : FrameStats-like
        What became of every frame: ``receive(stamp)``, ``supersede(count)``, ``drop(reason)``,
        ``process()`` and an int attribute ``pending`` (``nodes.frame_stats.FrameStats``).
    self_filter : bool
        Frames need the arm's joint state at their stamp.
    tolerance : float
        Largest |joint state stamp - image stamp| accepted, seconds (``joint_state_tolerance``).

    """

    def __init__(self, history: JointHistory, stats, self_filter: bool = True,
                 tolerance: float = 0.05):
        self.stats = stats
        self.configure(history, self_filter, tolerance)
        self.last_stamp: float | None = None     # seconds, of the last processed frame
        # (frame, stamp) waiting for its joint state
        self._pending: tuple[Any, float] | None = None
        self._waiting: Any = None                # a frame that came before any camera_info

    def configure(self, history: JointHistory, self_filter: bool, tolerance: float) -> None:
        """Return new parameters (a new, empty history); frames waiting keep waiting."""
        self.history = history
        self.self_filter = bool(self_filter)
        self.tolerance = float(tolerance)

    # ------------------------------------------------------------------ frames
    def receive(self, stamps: Sequence[float]) -> None:
        """
        Frames taken from the middleware together (stamps in seconds, oldest first).

        the newest (last) is worked on, the others are superseded.
        """
        for stamp in stamps:
            self.stats.receive(stamp)
        self.stats.supersede(len(stamps) - 1)

    def wait_for_camera_info(self, frame) -> None:
        """``frame`` came before any camera_info: it waits; a frame waiting already is dropped."""
        if self._waiting is not None:
            self.stats.drop('no_camera_info')
        self._waiting = frame
        self._count_pending()

    def camera_info_arrived(self):
        """Release the frame that waited for the first camera_info (None: none did)."""
        frame, self._waiting = self._waiting, None
        self._count_pending()
        return frame

    def stale(self, stamp: float) -> bool:
        """Tell whether a frame stamped ``stamp`` (s) is not after the last processed one."""
        return self.last_stamp is not None and stamp <= self.last_stamp

    def offer(self, frame, stamp: float):
        """
        Return a checked frame stamped ``stamp`` (s).

        returned when it is to be processed now, None when it waits for its joint state
        (:meth:`release`). It supersedes a frame waiting.
        """
        if self._pending is not None:
            self._pending = None
            self.stats.supersede()
        latest = self.history.latest_stamp
        if self.self_filter and latest is not None and 0.0 < stamp - latest <= self.tolerance:
            self._pending = (frame, float(stamp))
            frame = None
        self._count_pending()
        return frame

    def release(self):
        """
        Return the frame waiting for its joint state once the history has reached its stamp.

        The frame waiting for its joint state once the history has reached its stamp, else
        None.
        """
        if self._pending is None:
            return None
        frame, stamp = self._pending
        latest = self.history.latest_stamp
        if latest is None or latest < stamp:
            return None
        self._pending = None
        self._count_pending()
        return frame

    def processed(self, stamp: float) -> None:
        """Return the frame stamped ``stamp`` (s) went through the pipeline."""
        self.last_stamp = float(stamp)
        self.stats.process()

    def _count_pending(self) -> None:
        self.stats.pending = int(self._pending is not None) + int(self._waiting is not None)

    # ------------------------------------------------------------------ joint states
    def add_joint_state(self, stamp: float, q) -> None:
        """
        Return a joint state: ``stamp`` seconds, ``q`` (n_joints,) radians.

        Raises
        ------
        JointStateOutOfOrder
            Not after the latest one held (ignored: the history keeps what it has).
        ValueError
            Wrong length, NaN or inf.

        """
        self.history.add(stamp, q)

    @property
    def has_joint_state(self) -> bool:
        """Any joint state received (since the last :meth:`configure`)."""
        return self.history.latest_stamp is not None

    def joint_state_at(self, stamp: float) -> np.ndarray:
        """
        Q (n_joints,) radians of the joint state nearest ``stamp`` (s), within the tolerance.

        Raises
        ------
        ValueError
            No joint state yet, or the nearest farther than the tolerance (stale).

        """
        return self.history.nearest(stamp, self.tolerance)[1]
