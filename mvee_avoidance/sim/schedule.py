"""
When the simulator steps and what each physics step publishes, against the wall clock. No ROS.

- :class:`Periodic`: the sim times a stream (joint states, camera frames, ground truth) is
  published at.
- :class:`RealTimePacer`: free-running, how far the simulation should be at a wall time.
- :func:`timer_period`: how often the node's wall timer wakes up.

The node ticks its timer once per physics step of wall time (``1 / (physics rate x
real_time_factor)``, at least :data:`MIN_TIMER_PERIOD_S`; every :data:`MIN_TIMER_PERIOD_S`
with ``real_time_factor`` 0) and steps as many physics steps as the wall clock asks for, so
/clock and joint_states still go out at every physics step. In lock-step the run is driven by
the callbacks (a command, perception's answer; see :mod:`mvee_avoidance.sim.lock_step`): the
timer only starts it and notices ``lock_step_timeout``, every ``min(LOCK_STEP_POLL_S,
lock_step_timeout / 10)``, at least :data:`MIN_TIMER_PERIOD_S`. (A 1 ms timer whatever the mode
woke the process ~126,000 times for 17,000 commands in a lock-step demo, at ~0.3 ms of rclpy
executor overhead each.)
"""
from __future__ import annotations

import math
import time
from typing import Callable

#: Longest period of the lock-step wall timer (s): how late the start and a lock_step_timeout may
#: be seen.
LOCK_STEP_POLL_S = 0.02
#: Shortest period of the stepping timer (s).
MIN_TIMER_PERIOD_S = 0.001
#: Free-running at a real-time factor: wall seconds of stepping per callback, so commands are read
#: in between.
REAL_TIME_BUDGET_S = 0.02
#: Free-running as fast as possible (real_time_factor 0): wall seconds of stepping per callback.
FAST_BUDGET_S = 0.005
#: Free-running: simulated seconds behind the wall clock beyond which the pacer starts afresh.
MAX_LAG_S = 1.0
#: Slack (s) when comparing sim times that are sums of float periods.
EPS = 1e-9


def timer_period(settings, dt: float) -> float:
    """
    Wall seconds between the stepping timer's ticks (see the module docstring).

    ``settings``: sim_node's ``lock_step`` (bool), ``lock_step_timeout`` (wall s) and
    ``real_time_factor``; ``dt``: the physics step (sim s).
    """
    if settings.lock_step:
        return max(MIN_TIMER_PERIOD_S, min(LOCK_STEP_POLL_S, settings.lock_step_timeout / 10.0))
    if settings.real_time_factor > 0:
        return max(MIN_TIMER_PERIOD_S, dt / settings.real_time_factor)
    return MIN_TIMER_PERIOD_S


class Periodic:
    """
    The sim times ``start, start + period, start + 2 period ...`` (s) a stream is due at.

    A physics step ending at sim time ``t`` publishes when ``t`` has reached the next due time
    (within :data:`EPS`); the due time then moves on by one period from where it was, not from
    ``t``, so a period that is not a multiple of the physics step keeps its rate on average
    (30 Hz frames on 240 Hz physics: steps 1, 8, 16, 24, ... from start 0).
    """

    def __init__(self, period: float, start: float):
        self.period = float(period)
        self.next = float(start)

    def reached(self, t: float) -> bool:
        """Whether sim time ``t`` (s) has reached the next due time; does not move it."""
        return t + EPS >= self.next

    def due(self, t: float) -> bool:
        """
        Whether the step ending at ``t`` (s) publishes.

        if so, the next due time moves one period on.
        """
        if not self.reached(t):
            return False
        self.next += self.period
        return True


class RealTimePacer:
    """
    Free-running pace: sim time ``sim_start + real_time_factor x (wall - wall_start)``.

    The wall clock starts at the first :meth:`begin`. ``real_time_factor`` is read at every
    call (it may change at run time); 0 runs as fast as possible.

    Parameters
    ----------
    sim_start : float
        Sim time (s) at the start.
    clock : callable
        Wall clock, seconds (default: ``time.monotonic``), read when the pacer starts afresh.

    """

    def __init__(self, sim_start: float, clock: Callable[[], float] = time.monotonic):
        self.sim_start = float(sim_start)
        self.wall_start: float | None = None
        self._clock = clock

    def begin(self, now: float) -> None:
        """Start the wall clock at ``now`` (s) unless it runs already."""
        if self.wall_start is None:
            self.wall_start = now

    def target(self, now: float, real_time_factor: float) -> tuple[float, float]:
        """
        Return the sim time to step to and the wall seconds the stepping may take.

        (sim time to step to, wall seconds the stepping may take) at wall time ``now`` (s),
        after :meth:`begin`.
        """
        if real_time_factor > 0:
            return self.sim_start + real_time_factor * (now - self.wall_start), REAL_TIME_BUDGET_S
        return math.inf, FAST_BUDGET_S

    def catch_up(self, sim_time: float, target: float, real_time_factor: float) -> None:
        """
        After stepping.

        far behind the target (e.g. paused in a debugger), start afresh instead of in a burst.
        """
        if real_time_factor > 0 and target - sim_time > MAX_LAG_S:
            self.sim_start = sim_time
            self.wall_start = self._clock()
