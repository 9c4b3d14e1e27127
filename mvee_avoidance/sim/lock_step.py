"""
Lock-step: the simulation advances only as fast as its peers answer. No ROS.

The simulation advances one ``period`` (a control period, sim seconds) only after a new joint
command arrived, and, after publishing a depth frame, it does not pass the next frame's time
until perception has published obstacles stamped with that frame (sim_node reads the stamp of
``mvee/obstacle_primitives``, the compact PointCloud2 perception publishes for every frame; the
MarkerArray ``mvee/obstacles`` carries the same stamp but takes milliseconds to deserialise,
and perception builds it only while someone subscribes). Each wait gives up after ``timeout``
wall seconds with one log line, so a missing node slows the run down but never deadlocks it.

The very first advance needs no command (it starts the run). An advance stopped short of its
period to wait for perception is finished once perception answered, without a new command:
that command was consumed, and the controller's next one comes after that period. Commands
that arrive while the simulation waits are not queued: any number of them allow one period.
Each advance runs from the current physics step to ``now + period`` and stops within half a
step of it, so it takes ``round(period / dt)`` steps: a period under half a physics step never
advances (sim_node's callers pair lock-step with a 500 Hz physics rate and the 2 ms period).
"""
from __future__ import annotations

import math

from mvee_avoidance.sim.schedule import EPS, Periodic


class _NoProblems:
    def report(self, key: str, message: str, warn: bool = False) -> None:
        pass

    def clear(self, key: str, message: str | None = None) -> None:
        pass


class LockStepStepper:
    """
    How far lock-step may advance, from the commands and obstacle stamps seen so far.

    Call :meth:`command` for every valid joint command, :meth:`obstacles` for every obstacle
    message, :meth:`frame_published` after every depth frame; ask :meth:`target` where to step
    to, and :meth:`may_step` before every physics step.

    Parameters
    ----------
    dt : float
        Physics step, sim seconds.
    frames : Periodic
        The camera's frame schedule (sim seconds), the one that decides when frames are published.
    problems : ProblemLog-like, optional
        ``report(key, message, warn=True)`` when a wait times out (keys ``'lock_step'`` for
        commands, ``'lock_step_perception'`` for obstacles), ``clear(key, message)`` when the
        peer answers again.

    Attributes
    ----------
    commands : int
        Valid joint commands seen.
    goal : float or None
        Sim time (s) the current advance runs to.
    frame_waiting : float or None
        Stamp (s) of the last frame, until its obstacles arrive (or the wait times out).
    last_obstacle_stamp : float
        Newest obstacle stamp seen (s), -inf before the first.
    last_advance_wall : float or None
        Wall time (s) of the last advance, None before the first.

    """

    def __init__(self, dt: float, frames: Periodic, problems=None):
        self.dt = float(dt)
        self.frames = frames
        self.problems = problems if problems is not None else _NoProblems()
        self.commands = 0
        self._commands_at_last_advance = 0
        self.goal: float | None = None
        self.frame_waiting: float | None = None
        self.last_obstacle_stamp = -math.inf
        self.last_advance_wall: float | None = None

    def command(self) -> None:
        """Return a valid joint command arrived."""
        self.commands += 1

    def obstacles(self, stamp: float) -> None:
        """Perception published obstacles stamped ``stamp`` (s)."""
        self.last_obstacle_stamp = max(self.last_obstacle_stamp, stamp)

    def frame_published(self, stamp: float) -> None:
        """
        Return a depth frame stamped ``stamp`` (s) went out.

        the next frame waits for its obstacles.
        """
        self.frame_waiting = stamp

    def next_step_publishes_frame(self, sim_time: float) -> bool:
        """Whether the physics step from ``sim_time`` (s) reaches the next frame's time."""
        return sim_time + self.dt + EPS >= self.frames.next

    def may_step(self, sim_time: float) -> bool:
        """
        Return whether the physics step from ``sim_time`` may be taken now.

        Whether the physics step from ``sim_time`` (s) may be taken now (False: it would
        publish a frame while perception has not answered the last one).
        """
        return self.frame_waiting is None or not self.next_step_publishes_frame(sim_time)

    def target(self, now: float, sim_time: float, period: float, timeout: float) -> float | None:
        """
        Sim time (s) lock-step may advance to, or None to wait.

        Parameters
        ----------
        now : float
            Wall time, seconds (monotonic).
        sim_time : float
            The simulation's time, seconds.
        period : float
            Sim seconds per command (``lock_step_period``).
        timeout : float
            Wall seconds after the last advance at which a wait gives up (``lock_step_timeout``).

        """
        waited = self.last_advance_wall is not None and now - self.last_advance_wall > timeout
        if self.frame_waiting is not None:
            if self.last_obstacle_stamp >= self.frame_waiting - EPS:
                self.frame_waiting = None
                self.problems.clear('lock_step_perception', 'lock-step: obstacles arriving again')
            elif self.next_step_publishes_frame(sim_time):
                if not waited:
                    return None
                self.problems.report('lock_step_perception',
                                     f'lock-step: no mvee/obstacle_primitives for the '
                                     f'frame at {self.frame_waiting:.3f} s within {timeout:g} s; '
                                     'advancing '
                                     'anyway', warn=True)
                self.frame_waiting = None
        if self.goal is not None and sim_time + 0.5 * self.dt < self.goal:
            self.last_advance_wall = now        # finish the advance that stopped for perception
            return self.goal
        fresh = self.commands > self._commands_at_last_advance
        if not (fresh or waited or self.last_advance_wall is None):
            return None
        if waited and not fresh:
            self.problems.report('lock_step', f'lock-step: no joint command for {timeout:g} s; '
                                 'advancing anyway', warn=True)
        elif fresh:
            self.problems.clear('lock_step', 'lock-step: commands arriving again')
        self._commands_at_last_advance = self.commands
        self.last_advance_wall = now
        self.goal = sim_time + period
        return self.goal
