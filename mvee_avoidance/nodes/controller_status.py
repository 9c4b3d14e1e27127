"""
What controller_node reports about its control loop, as plain data (ROS-free).

- :class:`LoopCounters`: ticks, steps, protective stops and the ticks held for each cause, and
  the key-values of the ``/diagnostics`` status built from them (seconds held = ticks x the
  control period).
- :class:`HoldLog`: each hold cause and each failed step logged once (a ProblemLog), and one
  line when the arm resumes.
- :class:`LatencyRecords`: one ``mvee/latency`` record per obstacle frame, at the first step
  computed from it: (image_stamp, obstacles_received, first_command), seconds on the node's
  clock; the end-to-end latency is first_command - image_stamp.
- :class:`RateGate`: the diagnostics topics at most once per period.
"""
from __future__ import annotations


class LoopCounters:
    """Counts what the control ticks (core.control.supervisor.Tick) did."""

    def __init__(self):
        self.ticks = 0
        self.steps = 0                  # ticks that stepped the control law
        self.protective_stops = 0       # protective stops begun (not ticks spent in one)
        self.hold_ticks = {}            # hold cause -> control ticks spent holding for it
        self._stopped = False

    def count(self, tick) -> None:
        self.ticks += 1
        if tick.hold_cause is not None:
            self.hold_ticks[tick.hold_cause] = self.hold_ticks.get(tick.hold_cause, 0) + 1
        stopped = tick.diagnostics is not None and bool(tick.diagnostics.protective_stop)
        self.protective_stops += stopped and not self._stopped
        self._stopped = stopped
        if tick.diagnostics is not None:
            self.steps += 1

    def values(self, hold_cause: str | None, period: float) -> list:
        """
        [(key, value)].

        ticks, steps, protective_stops, holding ('' while controlling), then ``held_s:<cause>``
        (seconds, 4 decimals, at the control ``period`` s) by cause.
        """
        values = [('ticks', self.ticks), ('steps', self.steps),
                  ('protective_stops', self.protective_stops), ('holding', hold_cause or '')]
        return values + [(f'held_s:{c}', round(n * period, 4))
                         for c, n in sorted(self.hold_ticks.items())]


class HoldLog:
    """
    Logs a tick's hold cause once per hold, failed steps once, and resuming.

    Parameters
    ----------
    problems : ProblemLog
        Keys ``hold:<cause>`` (warnings) and ``step`` (errors).
    logger
        Has ``info(text)``: the 'resuming' lines.

    """

    def __init__(self, problems, logger):
        self._problems = problems
        self._logger = logger
        self._reported = None          # the hold cause last reported, while it lasts

    def report(self, tick) -> None:
        if tick.error is not None:
            self._problems.report('step', f'{tick.error}; holding position')
        if tick.resumed_from is not None:
            self._logger.info(f'resuming: {tick.resumed_from} no longer holds')
            self._problems.clear(f'hold:{tick.resumed_from}')
            self._reported = None
        cause = tick.hold_cause
        if cause is not None and cause != self._reported:
            self._problems.report(f'hold:{cause}', f'holding position: {cause}', warn=True)
            if self._reported is not None:
                self._problems.clear(f'hold:{self._reported}')
            self._reported = cause


class LatencyRecords:
    """The first step from each obstacle frame gives one latency record."""

    def __init__(self):
        self._stamp = None

    def record(self, obstacle_stamp: float | None, arrival: float | None,
               now: float) -> tuple | None:
        """
        (obstacle_stamp, arrival, now), s, for a step from a new frame.

        None otherwise (no frame, or the frame of the last record).
        """
        if obstacle_stamp is None or obstacle_stamp == self._stamp:
            return None
        self._stamp = obstacle_stamp
        return (obstacle_stamp, arrival, now)


class RateGate:
    """Lets an output through at most once per period (its first call always)."""

    def __init__(self):
        self._last = -float('inf')

    def due(self, now: float, period: float) -> bool:
        """
        Return whether ``period`` s have passed at ``now`` since the last time it was.

        Whether at ``now`` (s) ``period`` s (less 1 ns of rounding) have passed since the last
        time it was; it then counts as the last time.
        """
        if now - self._last < period - 1e-9:
            return False
        self._last = now
        return True
