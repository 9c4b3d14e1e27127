"""
The record of one episode: what the demo appends while it runs, saved as one .npz.

An :class:`EpisodeRecord` holds three time-stamped streams, each with its own stamps because the
topics behind them arrive at different rates (all stamps in simulated seconds):

* joint stream (joint_states): ``t_joint`` (T,), ``q`` (T, 7); the tool point (T, 3) and the
  distance to the goal (T,) are computed by the record itself from ``q`` with
  :class:`mvee_avoidance.core.geometry.kinematics.ArmModel` (lazily, so appending stays cheap);
* controller stream (the controller's diagnostics), per robot segment S: perceived clearance
  (T2, S) (+inf where no obstacle is seen), control points x_i (T2, S, 3), control point
  forces F_i (T2, S, 3) N, priority weights W_i (T2, S, 3), the reaction force F_react (T2, 3) N,
  the protective stop flag (T2,) and the speed scale (T2,);
* ground-truth stream (the simulator's evaluation topics): true clearance of every arm segment
  to the nearest person (T3, S), metres (+inf with no person in range).

Events: protective stops are derived from the controller stream's flag (a stop starts at the
first flagged sample of a run and ends at the first unflagged one after it); named instants
(e.g. ``'goal_reached'`` from the controller, ``'person_closest'``) are added with
:meth:`EpisodeRecord.mark_event`.

Appending copies one row into buffers that double when full (amortised O(1), no
``np.concatenate`` per sample). Stamps within a stream must not decrease.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.validation import finite_array

#: The goal counts as reached within this distance of the tool point (METHOD.md section 7), m:
#: the controller's default goal_tolerance.
GOAL_TOLERANCE = ControllerParameters().goal_tolerance
#: Version of the .npz layout written by :meth:`EpisodeRecord.save`.
FORMAT_VERSION = 1
_INITIAL_CAPACITY = 256


def segment_labels(n_segments: int) -> list[str]:
    """Names of the robot segments' control points as in the paper's Figure 12: CP1..CPS."""
    return [f'CP{i + 1}' for i in range(n_segments)]


class _Stream:
    """
    Columns of one time-stamped stream, stored in buffers that double when full.

    Parameters
    ----------
    name : str
        Stream name used in error messages (``'joint'``, ``'control'``, ``'truth'``).
    columns : dict
        Column name -> (row shape, dtype). The stamp column ``t`` is added here.

    """

    def __init__(self, name: str, columns: dict):
        self.name = name
        self._specs = {'t': ((), np.float64), **columns}
        self._size = 0
        self._capacity = _INITIAL_CAPACITY
        self._data = {key: np.empty((self._capacity,) + shape, dtype)
                      for key, (shape, dtype) in self._specs.items()}

    def __len__(self) -> int:
        return self._size

    @property
    def last_stamp(self) -> float:
        return float(self._data['t'][self._size - 1]) if self._size else -math.inf

    def check_stamp(self, t) -> float:
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
            raise ValueError(f'{self.name} stamp must be a number (sim seconds), got {t!r}')
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f'{self.name} stamp must be finite, got {t}')
        if t < self.last_stamp:
            raise ValueError(f'{self.name} stamps must not decrease: {t} after {self.last_stamp}')
        return t

    def append(self, row: dict) -> None:
        if self._size == self._capacity:
            self._grow()
        index = self._size
        for key, value in row.items():
            self._data[key][index] = value
        self._size += 1

    def _grow(self) -> None:
        self._capacity *= 2
        for key, old in self._data.items():
            new = np.empty((self._capacity,) + old.shape[1:], old.dtype)
            new[:self._size] = old[:self._size]
            self._data[key] = new

    def column(self, key: str) -> np.ndarray:
        """Read-only view of the filled rows of one column."""
        view = self._data[key][:self._size]
        view.flags.writeable = False
        return view

    def writable(self, key: str) -> np.ndarray:
        """Writable view of the filled rows (for lazily computed columns)."""
        return self._data[key][:self._size]

    def arrays(self) -> dict:
        return {key: self._data[key][:self._size].copy() for key in self._specs}

    def fill(self, arrays: dict) -> None:
        """Replace the contents by whole columns (used by load); all columns the same length."""
        lengths = {key: len(arrays[key]) for key in self._specs}
        if len(set(lengths.values())) != 1:
            raise ValueError(f'{self.name} stream columns differ in length: {lengths}')
        size = lengths['t']
        self._capacity = max(_INITIAL_CAPACITY, size)
        self._data = {}
        for key, (shape, dtype) in self._specs.items():
            array = np.asarray(arrays[key], dtype=dtype)
            if array.shape[1:] != shape:
                raise ValueError(f'{self.name} stream column {key} must have rows of shape '
                                 f'{shape}, got {array.shape[1:]}')
            buffer = np.empty((self._capacity,) + shape, dtype)
            buffer[:size] = array
            self._data[key] = buffer
        self._size = size


def _json_number(value):
    """Return a float for JSON, None where it is not finite (JSON has no inf or NaN)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _argmin_finite(t: np.ndarray, values: np.ndarray):
    """(value, segment index, time) of the smallest finite entry of (T, S) values, or Nones."""
    if values.size == 0 or not np.isfinite(values).any():
        return None, None, None
    flat = int(np.argmin(np.where(np.isfinite(values), values, np.inf)))
    row, segment = np.unravel_index(flat, values.shape)
    return float(values[row, segment]), int(segment), float(t[row])


class EpisodeRecord:
    """
    Everything recorded during one episode (see the module docstring for the streams).

    Parameters
    ----------
    goal : array_like, shape (3,)
        The tool's goal point in the world (base) frame, metres.
    urdf_path : str or pathlib.Path, optional
        The arm's URDF (default: the package's arm), used to compute tool points.
    n_segments : int, optional
        Number S of robot segments in the controller and ground-truth streams (default: the
        arm model's skeleton segment count, 4 for the package's arm).
    goal_tolerance : float
        Goal reached within this distance, metres (default 0.01).
    protective_distance : float, optional
        The controller's protective stop distance, metres (drawn in Figure 12 (a)).
    start_time : float, optional
        Sim time the episode starts at (default: the earliest stamp recorded); time_to_goal is
        measured from it.
    model : ArmModel, optional
        An already loaded arm model (overrides urdf_path for the kinematics).
    metadata : dict, optional
        JSON-serialisable extra information saved with the record (scenario, seed, ...).

    """

    def __init__(self, goal, urdf_path=None, n_segments: int | None = None,
                 goal_tolerance: float = GOAL_TOLERANCE, protective_distance: float | None = None,
                 start_time: float | None = None, model=None, metadata: dict | None = None):
        self.goal = finite_array(goal, 'goal', (3,)).copy()
        self.goal.flags.writeable = False
        self.urdf_path = None if urdf_path is None else str(urdf_path)
        self._model = model
        if not (isinstance(goal_tolerance, (int, float)) and math.isfinite(goal_tolerance)
                and goal_tolerance > 0):
            raise ValueError('goal_tolerance must be a finite number > 0 (m), got '
                             f'{goal_tolerance!r}')
        self.goal_tolerance = float(goal_tolerance)
        if protective_distance is not None and not (isinstance(protective_distance, (int, float))
                                                    and math.isfinite(protective_distance)
                                                    and protective_distance >= 0):
            raise ValueError(f'protective_distance must be None or a finite number >= 0 (m), '
                             f'got {protective_distance!r}')
        self.protective_distance = None if protective_distance is None \
            else float(protective_distance)
        if start_time is not None \
                and not (isinstance(start_time, (int, float)) and math.isfinite(start_time)):
            raise ValueError(f'start_time must be None or a finite number (s), got {start_time!r}')
        self.start_time = None if start_time is None else float(start_time)
        if n_segments is None:
            n_segments = self.model.n_segments
        if isinstance(n_segments, bool) or not isinstance(n_segments, (int, np.integer)) \
                or n_segments < 1:
            raise ValueError(f'n_segments must be a positive integer, got {n_segments!r}')
        self.n_segments = int(n_segments)
        metadata = {} if metadata is None else dict(metadata)
        try:
            json.dumps(metadata, allow_nan=False)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f'metadata must be JSON-serialisable without NaN/inf: {error}') from None
        self.metadata = metadata
        self._events: dict[str, list[float]] = {}
        segments = self.n_segments
        self._joint = _Stream('joint', {'q': ((7,), np.float64), 'tool_point': ((3,), np.float64),
                                        'goal_distance': ((), np.float64)})
        self._kinematics_done = 0   # joint rows whose tool point / goal distance are computed
        self._control = _Stream('control', {
            'clearance': ((segments,), np.float64), 'control_points': ((segments, 3), np.float64),
            'forces': ((segments, 3), np.float64), 'weights': ((segments, 3), np.float64),
            'reaction_force': ((3,), np.float64), 'protective_stop': ((), np.bool_),
            'speed_scale': ((), np.float64)})
        self._truth = _Stream('truth', {'true_clearance': ((segments,), np.float64)})

    # ------------------------------------------------------------------ appending
    @property
    def model(self):
        """The ArmModel used for tool points (loaded from urdf_path on first use)."""
        if self._model is None:
            from mvee_avoidance import default_urdf_path
            from mvee_avoidance.core.geometry.kinematics import ArmModel
            self._model = ArmModel.from_urdf(self.urdf_path or default_urdf_path())
        return self._model

    def append_joint(self, t: float, q) -> None:
        """Append one joint state: stamp t (s) and positions q (7,) rad, URDF joint order."""
        t = self._joint.check_stamp(t)
        q = finite_array(q, 'q', (7,))
        self._joint.append({'t': t, 'q': q})

    def append_control(self, t: float, clearance, control_points, forces, weights, reaction_force,
                       protective_stop: bool, speed_scale: float) -> None:
        """
        Append one controller diagnostics sample.

        Parameters
        ----------
        t : float
            Stamp, sim seconds.
        clearance : array_like, shape (S,)
            Perceived clearance of each segment, metres; +inf where no obstacle is seen.
        control_points : array_like, shape (S, 3)
            Control points x_i on the segment axes, metres (finite).
        forces : array_like, shape (S, 3)
            Control point forces F_i, N.
        weights : array_like, shape (S, 3)
            Priority weights W_i per direction x, y, z, each in [0, 1].
        reaction_force : array_like, shape (3,)
            F_react, N.
        protective_stop : bool
            True while the arm holds in a protective stop.
        speed_scale : float
            Speed scale in [0, 1].

        """
        t = self._control.check_stamp(t)
        s = self.n_segments
        clearance = finite_array(clearance, 'clearance', (s,), allow_inf=True)
        control_points = finite_array(control_points, 'control_points', (s, 3))
        forces = finite_array(forces, 'forces', (s, 3))
        weights = finite_array(weights, 'weights', (s, 3))
        if (weights < -1e-9).any() or (weights > 1.0 + 1e-9).any():
            raise ValueError(f'weights must lie in [0, 1], got {weights}')
        reaction_force = finite_array(reaction_force, 'reaction_force', (3,))
        if not isinstance(protective_stop, (bool, np.bool_)) and protective_stop not in (0, 1):
            raise ValueError(f'protective_stop must be a bool, got {protective_stop!r}')
        if isinstance(speed_scale, bool) \
                or not isinstance(speed_scale, (int, float, np.integer, np.floating)) \
                or not 0.0 <= float(speed_scale) <= 1.0:
            raise ValueError(f'speed_scale must be a number in [0, 1], got {speed_scale!r}')
        self._control.append({'t': t, 'clearance': clearance, 'control_points': control_points,
                              'forces': forces, 'weights': weights,
                              'reaction_force': reaction_force,
                              'protective_stop': bool(protective_stop),
                              'speed_scale': float(speed_scale)})

    def append_truth(self, t: float, true_clearance) -> None:
        """Append one ground-truth sample: stamp t (s), true clearance (S,) m (+inf: none near)."""
        t = self._truth.check_stamp(t)
        true_clearance = finite_array(true_clearance, 'true_clearance', (self.n_segments,),
                                      allow_inf=True)
        self._truth.append({'t': t, 'true_clearance': true_clearance})

    def mark_event(self, name: str, t: float) -> None:
        """Record a named instant (e.g. 'goal_reached', 'person_closest') at sim time t (s)."""
        if not isinstance(name, str) or not name:
            raise ValueError(f'event name must be a non-empty string, got {name!r}')
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) \
                or not math.isfinite(t):
            raise ValueError(f'event time must be a finite number (s), got {t!r}')
        self._events.setdefault(name, []).append(float(t))

    # ------------------------------------------------------------------ the streams
    @property
    def t_joint(self) -> np.ndarray:
        """(T,) joint stream stamps, s."""
        return self._joint.column('t')

    @property
    def q(self) -> np.ndarray:
        """(T, 7) joint positions, rad."""
        return self._joint.column('q')

    def _update_kinematics(self) -> None:
        n = len(self._joint)
        if self._kinematics_done == n:
            return
        q = self._joint.writable('q')
        tool = self._joint.writable('tool_point')
        distance = self._joint.writable('goal_distance')
        model = self.model
        for row in range(self._kinematics_done, n):
            tool[row] = model.tool_point(q[row])
        rows = slice(self._kinematics_done, n)
        distance[rows] = np.linalg.norm(tool[rows] - self.goal, axis=1)
        self._kinematics_done = n

    @property
    def tool_point(self) -> np.ndarray:
        """(T, 3) tool point of every joint state, m (computed on first access)."""
        self._update_kinematics()
        return self._joint.column('tool_point')

    @property
    def goal_distance(self) -> np.ndarray:
        """(T,) distance from the tool point to the goal, m."""
        self._update_kinematics()
        return self._joint.column('goal_distance')

    @property
    def t_ctrl(self) -> np.ndarray:
        """(T2,) controller stream stamps, s."""
        return self._control.column('t')

    @property
    def clearance(self) -> np.ndarray:
        """(T2, S) perceived clearance, m (+inf: no obstacle)."""
        return self._control.column('clearance')

    @property
    def control_points(self) -> np.ndarray:
        """(T2, S, 3) control points x_i, m."""
        return self._control.column('control_points')

    @property
    def forces(self) -> np.ndarray:
        """(T2, S, 3) control point forces F_i, N."""
        return self._control.column('forces')

    @property
    def weights(self) -> np.ndarray:
        """(T2, S, 3) priority weights W_i (x, y, z)."""
        return self._control.column('weights')

    @property
    def reaction_force(self) -> np.ndarray:
        """(T2, 3) reaction force F_react, N."""
        return self._control.column('reaction_force')

    @property
    def protective_stop(self) -> np.ndarray:
        """(T2,) bool, protective stop active."""
        return self._control.column('protective_stop')

    @property
    def speed_scale(self) -> np.ndarray:
        """(T2,) speed scale in [0, 1]."""
        return self._control.column('speed_scale')

    @property
    def t_truth(self) -> np.ndarray:
        """(T3,) ground-truth stream stamps, s."""
        return self._truth.column('t')

    @property
    def true_clearance(self) -> np.ndarray:
        """(T3, S) true clearance per segment to the nearest person, m (+inf: nobody in range)."""
        return self._truth.column('true_clearance')

    @property
    def events(self) -> dict:
        """{name: [times, s]} of the named instants (a copy)."""
        return {name: list(times) for name, times in self._events.items()}

    @property
    def protective_stops(self) -> list[tuple[float, float, bool]]:
        """
        Protective stops as (start, end, open) from the controller stream's flag.

        A stop starts at the first flagged sample of a run and ends at the first unflagged
        sample after it; a stop still active at the last sample ends there with open = True.
        """
        flags = self.protective_stop
        t = self.t_ctrl
        if not len(flags):
            return []
        padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
        edges = np.diff(padded)
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)
        stops = []
        for start, end in zip(starts, ends):
            is_open = end == len(flags)
            stops.append(
                (float(t[start]), float(t[end - 1] if is_open else t[end]), bool(is_open)))
        return stops

    def min_clearance_series(self, which: str = 'true') -> tuple[np.ndarray, np.ndarray]:
        """(t (N,), min over segments (N,)) of the 'true' or 'perceived' clearance, m."""
        if which == 'true':
            t, values = self.t_truth, self.true_clearance
        elif which == 'perceived':
            t, values = self.t_ctrl, self.clearance
        else:
            raise ValueError(f"which must be 'true' or 'perceived', got {which!r}")
        return t.copy(), (values.min(axis=1) if len(values) else np.empty(0))

    def __len__(self) -> int:
        """Total number of samples in all streams."""
        return len(self._joint) + len(self._control) + len(self._truth)

    # ------------------------------------------------------------------ summary
    def _time_span(self) -> tuple[float | None, float | None]:
        firsts = [float(s.column('t')[0])
                  for s in (self._joint, self._control, self._truth) if len(s)]
        lasts = [s.last_stamp for s in (self._joint, self._control, self._truth) if len(s)]
        if not firsts:
            return self.start_time, self.start_time
        start = self.start_time if self.start_time is not None else min(firsts)
        return start, max(lasts + [start])

    def goal_reached_time(self) -> float | None:
        """First joint stamp from which the goal distance stays <= goal_tolerance, or None."""
        distance = self.goal_distance
        if not len(distance) or distance[-1] > self.goal_tolerance:
            return None
        outside = np.flatnonzero(distance > self.goal_tolerance)
        first = 0 if not len(outside) else int(outside[-1]) + 1
        return float(self.t_joint[first])

    def summary(self) -> dict:
        """
        Return the episode's results, JSON-serialisable (no inf or NaN: null instead).

        Returns
        -------
        dict
            goal, goal_tolerance; goal_reached (final distance <= tolerance); time_to_goal (s
            from start_time to the first joint stamp from which the distance stays within the
            tolerance, None if never) and goal_reached_at (that stamp); final_goal_distance (m);
            min_true_clearance (m) with its segment label (CPi) and time; the same for
            min_perceived_clearance; protective_stops {count, total_duration (s), intervals
            [[start, end], ...], open_at_end}; start_time, end_time, duration (s); samples per
            stream; events; metadata.

        """
        start, end = self._time_span()
        labels = segment_labels(self.n_segments)
        distance = self.goal_distance
        final = float(distance[-1]) if len(distance) else None
        reached_at = self.goal_reached_time()
        true_value, true_segment, true_time = _argmin_finite(self.t_truth, self.true_clearance)
        seen_value, seen_segment, seen_time = _argmin_finite(self.t_ctrl, self.clearance)
        stops = self.protective_stops
        return {
            'goal': [float(v) for v in self.goal],
            'goal_tolerance': self.goal_tolerance,
            'goal_reached': bool(final is not None and final <= self.goal_tolerance),
            'time_to_goal': None if reached_at is None else _json_number(reached_at - start),
            'goal_reached_at': _json_number(reached_at),
            'final_goal_distance': _json_number(final),
            'min_true_clearance': _json_number(true_value),
            'min_true_clearance_segment': None if true_segment is None else labels[true_segment],
            'min_true_clearance_time': _json_number(true_time),
            'min_perceived_clearance': _json_number(seen_value),
            'min_perceived_clearance_segment':
                None if seen_segment is None else labels[seen_segment],
            'min_perceived_clearance_time': _json_number(seen_time),
            'protective_stops': {
                'count': len(stops),
                'total_duration': float(sum(e - s for s, e, _ in stops)),
                'intervals': [[s, e] for s, e, _ in stops],
                'open_at_end': bool(stops and stops[-1][2]),
            },
            'start_time': _json_number(start),
            'end_time': _json_number(end),
            'duration': 0.0 if start is None else float(end - start),
            'samples': {'joint': len(self._joint), 'control': len(self._control),
                        'truth': len(self._truth)},
            'events': self.events,
            'metadata': dict(self.metadata),
        }

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """
        Write the record to one compressed .npz (the suffix is added if missing).

        returns the path.
        """
        path = Path(path)
        if path.suffix != '.npz':
            path = path.with_name(path.name + '.npz')
        self._update_kinematics()
        header = {
            'format_version': FORMAT_VERSION, 'goal': self.goal.tolist(),
            'urdf_path': self.urdf_path,
            'n_segments': self.n_segments, 'goal_tolerance': self.goal_tolerance,
            'protective_distance': self.protective_distance, 'start_time': self.start_time,
            'events': self._events, 'metadata': self.metadata,
        }
        arrays = {}
        for prefix, stream in (('joint', self._joint), ('control', self._control),
                               ('truth', self._truth)):
            for key, value in stream.arrays().items():
                arrays[f'{prefix}/{key}'] = value
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, header=np.array(json.dumps(header)), **arrays)
        return path

    @classmethod
    def load(cls, path, model=None) -> 'EpisodeRecord':
        """Read a record written by :meth:`save` (tool points from the file, no URDF needed)."""
        with np.load(Path(path), allow_pickle=False) as data:
            if 'header' not in data.files:
                raise ValueError(f'{path} is not an episode record (no header)')
            header = json.loads(str(data['header']))
            if header.get('format_version') != FORMAT_VERSION:
                raise ValueError(f'{path}: unsupported episode record version '
                                 f'{header.get("format_version")!r}')
            record = cls(header['goal'], urdf_path=header['urdf_path'],
                         n_segments=header['n_segments'], goal_tolerance=header['goal_tolerance'],
                         protective_distance=header['protective_distance'],
                         start_time=header['start_time'], model=model, metadata=header['metadata'])
            record._events = {
                name: [float(t) for t in times] for name, times in header['events'].items()}
            for prefix, stream in (('joint', record._joint), ('control', record._control),
                                   ('truth', record._truth)):
                stream.fill({key: data[f'{prefix}/{key}'] for key in stream._specs})
            record._kinematics_done = len(record._joint)
        return record
