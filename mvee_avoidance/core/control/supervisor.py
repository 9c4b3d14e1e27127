"""
The controller's command supervisor: each control tick, hold the arm or step the control law.

What controller_node decides between its inputs and the control law, without ROS, so that the
node, the in-process campaign (mvee_avoidance.campaign) and the tests run the same logic:

- **Hold** (command the joint positions measured when the hold began) while the joint state or
  the obstacle stream is older than ``input_timeout`` (by arrival time), before the first of
  each, while there is no valid goal, and while perception says it cannot vouch for free space
  (``ready`` False: learning its background, blinded). Holding is the only safe answer to not
  knowing where the obstacles are; an empty obstacle list is a claim that there are none.
- **Step** otherwise: the law integrates on its previous command (so the motion is not slowed by
  the servo's tracking lag), re-synchronised to the measured joints after a hold, at the first
  step, and whenever the two differ by more than ``resync_tolerance``. The obstacles are
  predicted to the tick by their age (now - image stamp).
- A step that fails or gives a non-finite command holds instead.
- **Approach speeds** (**choice**): at every new obstacle frame the clearance of each robot
  segment, for the arm where it is now, is measured against the last ``approach_frames``
  frames' primitives; minus the least-squares slope of those clearances over their image
  stamps is how fast the obstacles' own motion closes on that segment, handed to the control
  law. A reaching hand moves at up to 2 m/s while the person's centroid, which the tracker's
  velocity follows, hardly moves; the clearance's own rate sees the hand, whatever capsules
  perception cut it into, and the fit over several frames keeps the frame-to-frame noise of
  the perceived clearance (1-3 cm) from reading as a metre per second.

Times are seconds on one clock (the node's: sim time with use_sim_time). Inputs are trusted to
be of the right shapes (the node converts and checks messages first).
"""
from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from mvee_avoidance.core.geometry.distance import PrimitiveSet, segments_vs_primitives
from mvee_avoidance.core.control.safety import RUNNING

__all__ = ['APPROACH_LIMIT', 'Accepted', 'CommandSupervisor', 'Tick']

#: Measured approach speeds are clipped to this (m/s); an obstacle appearing next to a segment
#: counts as approaching at it.
APPROACH_LIMIT = 3.0
#: Clearances above this (m) count as this in the approach estimate (nothing seen = far away).
APPEAR_DISTANCE = 1.5


class Accepted(enum.Enum):
    """What became of an input handed to the supervisor."""

    TAKEN = 'taken'
    OUT_OF_ORDER = 'out of order'       # stamp older than the last one taken: ignored


@dataclass(frozen=True)
class Tick:
    """
    The outcome of one control tick.

    Attributes
    ----------
    command : numpy.ndarray (7,) or None
        Joint positions to command, rad; None when nothing can be commanded (no joint state yet).
    diagnostics : StepDiagnostics or None
        The control law's step (None while holding).
    hold_cause : str or None
        Why the arm holds (None while it is controlled).
    resumed_from : str or None
        The hold cause that ended at this tick (for a log line), else None.
    error : str or None
        A control step that failed this tick (the arm holds), else None.
    obstacle_stamp : float or None
        Image stamp of the obstacle frame the step used (None while holding, or without one).

    """

    command: np.ndarray | None
    diagnostics: object | None
    hold_cause: str | None
    resumed_from: str | None = None
    error: str | None = None
    obstacle_stamp: float | None = None


class CommandSupervisor:
    """
    Hold-or-step logic around a controller (MveeController, ApfController).

    Parameters
    ----------
    controller : MveeController or ApfController
    input_timeout : float
        Inputs older than this (s, by arrival) make the arm hold.
    resync_tolerance : float
        The command restarts from the measured joints when they differ by more (rad).
    needs_obstacles : bool
        False for a controller without avoidance (``attraction_only``): it runs without an
        obstacle stream.
    obstacle_topic : str
        Name used in the hold causes.

    """

    def __init__(self, controller, input_timeout: float, resync_tolerance: float,
                 needs_obstacles: bool = True, obstacle_topic: str = 'obstacles'):
        if not (math.isfinite(input_timeout) and input_timeout > 0):
            raise ValueError(f'input_timeout must be > 0 s, got {input_timeout}')
        if not (math.isfinite(resync_tolerance) and resync_tolerance >= 0):
            raise ValueError(f'resync_tolerance must be >= 0 rad, got {resync_tolerance}')
        self.controller = controller
        self.input_timeout = float(input_timeout)
        self.resync_tolerance = float(resync_tolerance)
        self.needs_obstacles = bool(needs_obstacles)
        self.obstacle_topic = obstacle_topic
        self.state = RUNNING
        self._q = self._qdot = None
        self._joint_stamp = self._joint_arrival = None
        self._obstacles = PrimitiveSet.empty()
        self._velocity = None
        self._obstacle_stamp = self._obstacle_arrival = None
        self._not_ready = None
        self._goal = None
        self._q_command = None
        self._hold_q = None
        self._hold_cause = None
        n_segments = getattr(getattr(controller, 'model', None), 'n_segments', 0)
        self._approach = np.zeros(n_segments)
        self._history = deque()

    # ------------------------------------------------------------------ inputs
    def set_controller(self, controller, input_timeout: float | None = None,
                       resync_tolerance: float | None = None, needs_obstacles: bool | None = None):
        """Swap the control law (new parameters); the protective-stop state carries over."""
        self.controller = controller
        if input_timeout is not None:
            self.input_timeout = float(input_timeout)
        if resync_tolerance is not None:
            self.resync_tolerance = float(resync_tolerance)
        if needs_obstacles is not None:
            self.needs_obstacles = bool(needs_obstacles)

    def take_joint_state(self, stamp: float, q, qdot, now: float) -> Accepted:
        """Take a measured joint state (q, qdot (7,) rad, rad/s; qdot None: from the last one)."""
        if self._joint_stamp is not None and stamp < self._joint_stamp:
            return Accepted.OUT_OF_ORDER
        q = np.array(q, dtype=np.float64)
        if qdot is None:
            if self._q is not None and stamp > self._joint_stamp:
                qdot = (q - self._q) / (stamp - self._joint_stamp)
            else:
                qdot = np.zeros_like(q)
        self._q = q
        self._qdot = np.array(qdot, dtype=np.float64)
        self._joint_stamp = float(stamp)
        self._joint_arrival = float(now)
        return Accepted.TAKEN

    def take_obstacles(self, stamp: float, primitives: PrimitiveSet, velocity, now: float,
                       not_ready: str | None = None) -> Accepted:
        """
        Perception's latest output: primitives with (P, 3) velocities at the image ``stamp``.

        ``not_ready``: perception's reason for not vouching for free space (the primitives are
        then ignored and the arm holds), None when the output is a full world model.
        """
        if self._obstacle_stamp is not None and stamp < self._obstacle_stamp:
            return Accepted.OUT_OF_ORDER
        self._update_approach(primitives, stamp, not_ready is None)
        self._obstacles = primitives
        self._velocity = (np.array(velocity, dtype=np.float64, order='C') if len(primitives)
                          else None)
        self._obstacle_stamp = float(stamp)
        self._obstacle_arrival = float(now)
        self._not_ready = not_ready
        return Accepted.TAKEN

    def _update_approach(self, primitives, stamp: float, usable: bool):
        model = getattr(self.controller, 'model', None)
        if model is None or self._q is None or not usable or not self.needs_obstacles:
            self._approach[:] = 0.0
            self._history.clear()
            return
        if self._history and not stamp > self._history[-1][0]:
            return
        self._history.append((float(stamp), primitives))
        frames = self.controller.params.approach_frames
        while len(self._history) > frames:
            self._history.popleft()
        if len(self._history) < 2:
            self._approach[:] = 0.0
            return
        # Every kept frame against the arm as it is now, so that only the obstacles' motion counts.
        skeleton = model.skeleton(self._q)
        times = np.array([t for t, _ in self._history])
        clearance = np.array([segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                                     p).minimum()[0] if len(p)
                              else np.full(model.n_segments, np.inf) for _, p in self._history])
        # capped so that an obstacle appearing out of nothing reads as a fast approach, not inf
        clearance = np.minimum(clearance, APPEAR_DISTANCE)
        centred = times - times.mean()
        slope = centred @ (clearance - clearance.mean(axis=0)) / float(centred @ centred)
        self._approach = np.clip(-slope, -APPROACH_LIMIT, APPROACH_LIMIT)

    @property
    def segment_approach(self) -> np.ndarray:
        """(S,) filtered speed at which obstacles close on each segment, m/s (> 0 approaching)."""
        return self._approach.copy()

    def set_goal(self, goal):
        """Return the tool goal (3,) m, or None (no valid goal: hold)."""
        self._goal = None if goal is None else np.array(goal, dtype=np.float64)

    @property
    def goal(self):
        return None if self._goal is None else self._goal.copy()

    @property
    def obstacle_arrival(self) -> float | None:
        """When the obstacle frame in use arrived (the caller's clock), or None."""
        return self._obstacle_arrival

    @property
    def obstacles(self) -> PrimitiveSet:
        """The primitives last taken."""
        return self._obstacles

    @property
    def measured(self):
        """(q, qdot) of the latest joint state, or (None, None)."""
        return self._q, self._qdot

    @property
    def hold_cause(self) -> str | None:
        return self._hold_cause

    # ------------------------------------------------------------------ the tick
    def hold_cause_at(self, now: float) -> str | None:
        """Why the arm must hold at time ``now`` (None: it may be controlled)."""
        timeout = self.input_timeout
        if self._q is None:
            return 'no joint_states yet'
        if now - self._joint_arrival > timeout:
            return f'joint_states older than {timeout:g} s'
        if self._goal is None:
            return 'no valid goal'
        if self.needs_obstacles:
            if self._obstacle_arrival is None:
                return f'no {self.obstacle_topic} yet'
            if now - self._obstacle_arrival > timeout:
                return f'{self.obstacle_topic} older than {timeout:g} s'
            if self._not_ready is not None:
                return f'perception not ready: {self._not_ready}'
        return None

    def tick(self, now: float) -> Tick:
        """Decide and compute this tick's command (see the module docstring)."""
        cause = self.hold_cause_at(now)
        if cause is not None:
            return self._hold(cause)
        resumed = self._hold_cause
        if resumed is not None:
            self._hold_cause = None
            self._hold_q = None
            self._q_command = None
        q_k = self._q_command
        if q_k is None or np.max(np.abs(q_k - self._q)) > self.resync_tolerance:
            q_k = self._q
        age = max(0.0, now - self._obstacle_stamp) if self._obstacle_stamp is not None else 0.0
        velocity = self._velocity if len(self._obstacles) and self.needs_obstacles else None
        obstacles = self._obstacles if self.needs_obstacles else PrimitiveSet.empty()
        try:
            q_next, diagnostics, state = self.controller.step_unchecked(
                np.array(q_k), np.array(self._qdot), np.array(self._goal), obstacles,
                velocity, float(age), self.state, np.maximum(self._approach, 0.0))
        except ValueError as error:
            tick = self._hold('control step failed')
            return Tick(tick.command, None, tick.hold_cause, resumed,
                        f'control step failed: {error}')
        if not np.all(np.isfinite(q_next)):
            tick = self._hold('non-finite command')
            return Tick(tick.command, None, tick.hold_cause, resumed,
                        'control step produced a non-finite command')
        self.state = state
        self._q_command = q_next
        return Tick(q_next, diagnostics, None, resumed, obstacle_stamp=self._obstacle_stamp)

    def hold(self, cause: str) -> Tick:
        """Hold this tick for a reason of the caller's (the command is the held position)."""
        return self._hold(cause)

    def _hold(self, cause: str) -> Tick:
        if self._hold_cause is None:
            self._hold_q = None if self._q is None else self._q.copy()
        self._hold_cause = cause
        if self._hold_q is None and self._q is not None:
            self._hold_q = self._q.copy()
        return Tick(None if self._hold_q is None else self._hold_q.copy(), None, cause)
