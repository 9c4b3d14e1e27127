"""
Obstacle identities and velocities across frames (for the controller's prediction).

Each obstacle is represented by its 3-D centroid. A frame's centroids are matched to the
existing tracks greedily by increasing distance to each track's predicted position
(last centroid + velocity x elapsed time), within a gate; matched obstacles keep their track's
id, the others start new tracks (new ids, never reused). Velocity is the finite difference of
successive centroids over their stamp difference, exponentially filtered:
v <- alpha (c - c_prev) / dt + (1 - alpha) v (the first difference is taken as is).

A track unseen for longer than ``max_gap`` is dropped, so an obstacle seen again after a long
gap starts afresh with zero velocity. A frame whose stamp is not after the latest one (out of
order, or repeated) leaves every track untouched: its obstacles get the ids and velocities of
the tracks they match, and id -1 with zero velocity otherwise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ['ObstacleTracker', 'TrackUpdate']


@dataclass(frozen=True)
class TrackUpdate:
    """
    Result of :meth:`ObstacleTracker.update`.

    Attributes
    ----------
    ids : numpy.ndarray, shape (K,), int64
        Track id of each obstacle (-1: unmatched obstacle in an out-of-order frame).
    velocities : numpy.ndarray, shape (K, 3)
        Filtered velocity of each obstacle, m/s (zero for a new track).
    updated : bool
        False when the frame was out of order and the tracks were left untouched.

    """

    ids: np.ndarray
    velocities: np.ndarray
    updated: bool


@dataclass
class _Track:
    stamp: float
    centroid: np.ndarray
    velocity: np.ndarray
    observations: int


class ObstacleTracker:
    """
    Nearest-centroid association and filtered finite-difference velocities.

    Parameters
    ----------
    gate : float
        Largest distance between an obstacle's centroid and a track's predicted position for
        them to match, metres (> 0).
    smoothing : float
        alpha in [0, 1]: weight of the newest finite difference (1 = raw).
    max_gap : float
        Tracks unseen for longer than this are dropped, seconds (>= 0).

    """

    def __init__(self, gate: float = 0.5, smoothing: float = 0.5, max_gap: float = 0.5):
        if not (math.isfinite(gate) and gate > 0):
            raise ValueError(f'track gate must be finite and > 0, got {gate}')
        if not 0.0 <= smoothing <= 1.0:
            raise ValueError(f'velocity smoothing must be in [0, 1], got {smoothing}')
        if not (math.isfinite(max_gap) and max_gap >= 0):
            raise ValueError(f'track max_gap must be finite and >= 0, got {max_gap}')
        self.gate = float(gate)
        self.smoothing = float(smoothing)
        self.max_gap = float(max_gap)
        self._tracks: dict[int, _Track] = {}
        self._next_id = 0
        self._stamp = None

    @property
    def stamp(self):
        """Stamp of the latest accepted frame, seconds (None before the first)."""
        return self._stamp

    @property
    def track_ids(self) -> list:
        """Ids of the live tracks."""
        return list(self._tracks)

    def reset(self):
        """Forget every track (ids keep increasing)."""
        self._tracks.clear()
        self._stamp = None

    def _associate(self, stamp, centroids, track_ids):
        """Greedy matching: obstacle index -> track id (only matches within the gate)."""
        if not track_ids or centroids.shape[0] == 0:
            return {}
        predicted = np.array([self._tracks[t].centroid
                              + self._tracks[t].velocity * max(stamp - self._tracks[t].stamp, 0.0)
                              for t in track_ids])
        distance = np.linalg.norm(centroids[:, None, :] - predicted[None, :, :], axis=2)
        order = np.argsort(distance, axis=None, kind='stable')
        used_obstacles, used_tracks, matches = set(), set(), {}
        for flat in order:
            k, j = divmod(int(flat), len(track_ids))
            if distance[k, j] > self.gate:
                break
            if k in used_obstacles or j in used_tracks:
                continue
            used_obstacles.add(k)
            used_tracks.add(j)
            matches[k] = track_ids[j]
        return matches

    def update(self, stamp: float, centroids) -> TrackUpdate:
        """
        Feed one frame's obstacle centroids.

        Parameters
        ----------
        stamp : float
            Frame time, seconds.
        centroids : array_like, shape (K, 3)
            World-frame centroids, metres.

        Returns
        -------
        TrackUpdate

        """
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise ValueError(f'stamp must be finite, got {stamp}')
        centroids = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(centroids)):
            raise ValueError('obstacle centroids contain NaN or inf')
        n = centroids.shape[0]
        ids = np.full(n, -1, dtype=np.int64)
        velocities = np.zeros((n, 3))
        if self._stamp is not None and stamp <= self._stamp:
            matches = self._associate(stamp, centroids, list(self._tracks))
            for k, track_id in matches.items():
                ids[k] = track_id
                velocities[k] = self._tracks[track_id].velocity
            return TrackUpdate(ids, velocities, False)
        self._stamp = stamp
        for track_id in [
                t for t, track in self._tracks.items() if stamp - track.stamp > self.max_gap]:
            del self._tracks[track_id]
        matches = self._associate(stamp, centroids, list(self._tracks))
        for k in range(n):
            track_id = matches.get(k)
            if track_id is None:
                track_id = self._next_id
                self._next_id += 1
                self._tracks[track_id] = _Track(stamp, centroids[k].copy(), np.zeros(3), 1)
            else:
                track = self._tracks[track_id]
                raw = (centroids[k] - track.centroid) / (stamp - track.stamp)
                alpha = 1.0 if track.observations == 1 else self.smoothing
                track.velocity = alpha * raw + (1.0 - alpha) * track.velocity
                track.centroid = centroids[k].copy()
                track.stamp = stamp
                track.observations += 1
            ids[k] = track_id
            velocities[k] = self._tracks[track_id].velocity
        return TrackUpdate(ids, velocities, True)
