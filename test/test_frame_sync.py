"""
FrameSync (core/perception/frame_sync.py) driven directly with plain numbers.

which frame is worked on and when, and how every frame is counted. No ROS: frames are strings, the
counter a recorder, stamps binary fractions so that every comparison is exact.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from mvee_avoidance.core.perception import FrameSync, JointHistory, JointStateOutOfOrder


class Counts:
    """What FrameSync tells its FrameStats, recorded."""

    def __init__(self):
        self.stamps, self.superseded, self.processed = [], 0, 0
        self.dropped, self.pending = Counter(), 0

    def receive(self, stamp):
        self.stamps.append(stamp)

    def supersede(self, count=1):
        self.superseded += count

    def process(self):
        self.processed += 1

    def drop(self, reason):
        self.dropped[reason] += 1


def make(self_filter=True, tolerance=0.5):
    counts = Counts()
    return FrameSync(JointHistory(8, 2), counts, self_filter, tolerance), counts


def q(value):
    return np.array([value, -value])


def test_frames_taken_together_are_all_received_and_all_but_the_newest_superseded():
    sync, counts = make()
    sync.receive([1.0, 1.25, 1.5])
    assert counts.stamps == [1.0, 1.25, 1.5] and counts.superseded == 2
    sync.receive([2.0])
    assert counts.stamps[-1] == 2.0 and counts.superseded == 2


def test_a_frame_before_the_first_camera_info_waits_and_a_newer_one_replaces_it():
    sync, counts = make()
    sync.wait_for_camera_info('a')
    assert counts.pending == 1 and counts.dropped == {}
    sync.wait_for_camera_info('b')
    assert counts.pending == 1 and counts.dropped == {'no_camera_info': 1}
    assert sync.camera_info_arrived() == 'b' and counts.pending == 0
    assert sync.camera_info_arrived() is None and counts.pending == 0


def test_a_frame_not_after_the_last_processed_one_is_stale():
    sync, counts = make()
    assert not sync.stale(0.0)
    sync.processed(5.0)
    assert sync.last_stamp == 5.0 and counts.processed == 1
    assert sync.stale(5.0) and sync.stale(4.5) and not sync.stale(5.25)


def test_without_the_self_filter_or_without_any_joint_state_a_frame_goes_on_at_once():
    sync, counts = make(self_filter=False)
    sync.add_joint_state(10.0, q(1.0))
    assert sync.offer('a', 10.25) == 'a' and counts.pending == 0
    sync, counts = make()
    assert not sync.has_joint_state
    # the node drops it: no joint state
    assert sync.offer('a', 10.25) == 'a' and counts.pending == 0


def test_a_frame_waits_for_its_joint_state_and_uses_the_one_nearest_its_stamp():
    sync, counts = make(tolerance=0.5)
    sync.add_joint_state(10.0, q(1.0))
    assert sync.offer('a', 10.25) is None and counts.pending == 1    # 0 < 0.25 <= 0.5: on its way
    assert sync.release() is None                                    # latest 10.0 < 10.25
    sync.add_joint_state(10.125, q(2.0))
    assert sync.release() is None and counts.pending == 1            # latest 10.125 < 10.25
    sync.add_joint_state(10.5, q(3.0))
    assert sync.release() == 'a' and counts.pending == 0
    assert sync.release() is None
    # 10.125 is 0.125 s from the stamp, 10.5 is 0.25 s: the nearer one, not the latest
    np.testing.assert_array_equal(sync.joint_state_at(10.25), q(2.0))


def test_the_tolerance_bounds_the_wait_and_the_joint_state_used():
    sync, counts = make(tolerance=0.5)
    sync.add_joint_state(10.0, q(1.0))
    # 10.0 - 10.0 = 0: its state is there
    assert sync.offer('at the latest', 10.0) == 'at the latest'
    assert sync.offer('at the tolerance', 10.5) is None              # 0.5 <= 0.5: waits
    sync.add_joint_state(10.5, q(2.0))
    assert sync.release() == 'at the tolerance'
    # 11.25 - 10.5 = 0.75 > 0.5: the joint states stopped; the frame goes on and finds none near it
    assert sync.offer('too late', 11.25) == 'too late'
    with pytest.raises(ValueError, match='stale'):
        sync.joint_state_at(11.25)
    np.testing.assert_array_equal(sync.joint_state_at(10.75), q(2.0))   # 0.25 from 10.5


def test_a_newer_checked_frame_supersedes_the_one_waiting_for_its_joint_state():
    sync, counts = make(tolerance=0.5)
    sync.add_joint_state(10.0, q(1.0))
    assert sync.offer('a', 10.25) is None
    assert sync.offer('b', 10.375) is None
    assert counts.superseded == 1 and counts.pending == 1
    assert sync.offer('c', 12.0) == 'c'                              # far past the latest: at once
    assert counts.superseded == 2 and counts.pending == 0
    sync.add_joint_state(10.5, q(2.0))
    assert sync.release() is None                                    # 'b' is gone


def test_pending_counts_the_frame_waiting_for_camera_info_and_the_one_awaiting_its_joint_state():
    sync, counts = make(tolerance=0.5)
    sync.add_joint_state(10.0, q(1.0))
    sync.offer('a', 10.25)
    sync.wait_for_camera_info('b')
    assert counts.pending == 2
    assert sync.camera_info_arrived() == 'b' and counts.pending == 1


def test_joint_states_out_of_order_are_refused_with_their_own_exception():
    sync, _ = make()
    sync.add_joint_state(10.0, q(1.0))
    for stamp in (10.0, 9.5):           # repeated, older
        with pytest.raises(JointStateOutOfOrder):
            sync.add_joint_state(stamp, q(2.0))
    assert issubclass(JointStateOutOfOrder, ValueError)
    with pytest.raises(ValueError) as raised:
        sync.add_joint_state(10.5, np.array([np.nan, 0.0]))
    assert not isinstance(raised.value, JointStateOutOfOrder)
    assert sync.history.latest_stamp == 10.0 and len(sync.history) == 1


def test_configure_starts_a_new_history_and_keeps_the_frames_waiting():
    sync, counts = make(tolerance=0.5)
    sync.add_joint_state(10.0, q(1.0))
    sync.offer('a', 10.25)
    sync.configure(JointHistory(4, 2), self_filter=False, tolerance=0.25)
    assert not sync.has_joint_state and sync.tolerance == 0.25 and counts.pending == 1
    assert sync.offer('b', 10.375) == 'b' and counts.superseded == 1 and counts.pending == 0
