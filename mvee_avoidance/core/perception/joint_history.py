"""
A short history of joint states, to self-filter an image with the arm's pose at its stamp.

The depth image and the joint states arrive on separate topics; the self-filter needs the
joint state nearest the image's stamp, not the latest one (METHOD.md section 2, step 3).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['JointHistory', 'JointStateOutOfOrder']


class JointStateOutOfOrder(ValueError):
    """A joint state stamped at or before the latest one held (repeated or out of order)."""


class JointHistory:
    """
    Ring buffer of (stamp, q) in increasing stamp order, with nearest-stamp lookup.

    Parameters
    ----------
    capacity : int
        Entries kept (>= 1); the oldest is overwritten.
    n_joints : int, optional
        Length of q; taken from the first :meth:`add` when not given.

    """

    def __init__(self, capacity: int = 200, n_joints: int | None = None):
        if int(capacity) < 1:
            raise ValueError(f'joint history capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self._n_joints = None if n_joints is None else int(n_joints)
        self._stamps = np.empty(self.capacity)
        self._positions = None if n_joints is None else np.empty((self.capacity, int(n_joints)))
        self._start = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    @property
    def latest_stamp(self):
        """Newest stamp, seconds (None when empty)."""
        if self._count == 0:
            return None
        return float(self._stamps[(self._start + self._count - 1) % self.capacity])

    def clear(self):
        """Forget every entry (e.g. after the clock jumped back)."""
        self._start = 0
        self._count = 0

    def add(self, stamp: float, q):
        """
        Append a joint state.

        Parameters
        ----------
        stamp : float
            seconds; must be later than every stamp already held.
        q : array_like, shape (n_joints,)
            Joint positions, radians.

        Raises
        ------
        JointStateOutOfOrder
            Out-of-order or repeated stamp (a ValueError).
        ValueError
            Non-finite values, wrong length.

        """
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f'joint state stamp must be finite, got {stamp}')
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if self._positions is None:
            if q.size == 0:
                raise ValueError('joint state has no positions')
            self._n_joints = q.size
            self._positions = np.empty((self.capacity, q.size))
        if q.size != self._n_joints:
            raise ValueError(f'joint state has {q.size} positions, expected {self._n_joints}')
        if not np.all(np.isfinite(q)):
            raise ValueError('joint state positions contain NaN or inf')
        latest = self.latest_stamp
        if latest is not None and stamp <= latest:
            raise JointStateOutOfOrder(f'joint state stamp {stamp:.9f} s is out of order (not '
                                       'after the '
                                       f'latest, {latest:.9f} s)')
        if self._count < self.capacity:
            index = (self._start + self._count) % self.capacity
            self._count += 1
        else:
            index = self._start
            self._start = (self._start + 1) % self.capacity
        self._stamps[index] = stamp
        self._positions[index] = q

    def nearest(self, stamp: float, tolerance: float = math.inf):
        """
        Return the joint state whose stamp is nearest ``stamp`` (the earlier one on a tie).

        Parameters
        ----------
        stamp : float
            seconds.
        tolerance : float
            Largest accepted |stamp difference|, seconds.

        Returns
        -------
        (float, numpy.ndarray)
            Its stamp and a copy of its q (n_joints,).

        Raises
        ------
        ValueError
            Empty history, or the nearest entry farther than ``tolerance`` (stale).

        """
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f'query stamp must be finite, got {stamp}')
        if self._count == 0:
            raise ValueError('joint history is empty: no joint state received yet')
        order = (self._start + np.arange(self._count)) % self.capacity
        stamps = self._stamps[order]
        right = int(np.searchsorted(stamps, stamp))
        candidates = [i for i in (right - 1, right) if 0 <= i < self._count]
        best = min(candidates, key=lambda i: (abs(stamps[i] - stamp), i))
        offset = abs(stamps[best] - stamp)
        if offset > tolerance:
            raise ValueError(f'no joint state within {tolerance:g} s of {stamp:.9f} s: the '
                             'nearest '
                             f'is {offset:.6f} s away (stale)')
        return float(stamps[best]), self._positions[order[best]].copy()
