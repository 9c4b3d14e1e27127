"""
One wake-up of the simulator: step the world as far as allowed, say what each step publishes.

No ROS.

Free-running, the target is the wall clock's (:class:`~mvee_avoidance.sim.schedule.RealTimePacer`)
and one call steps for at most a few milliseconds of wall time, so commands are read in
between; in lock-step it is :class:`~mvee_avoidance.sim.lock_step.LockStepStepper`'s, with no
wall-time limit. Either way the run stops at ``duration`` (sim seconds; 0 = never), and every
physics step is handed to ``on_step`` with the streams due at its time (/clock goes out at
every step: it has no schedule).
"""
from __future__ import annotations

import math
import time
from typing import Callable

from mvee_avoidance.sim.lock_step import LockStepStepper
from mvee_avoidance.sim.schedule import Periodic, RealTimePacer


class SimStepper:
    """
    Physics steps per wake-up and the streams each one publishes.

    Parameters
    ----------
    world : SimWorld-like
        ``dt`` (s), ``sim_time`` (s) and ``step(n)``.
    frame_period, joint_period, truth_period : float
        Sim seconds between camera frames, joint states and ground-truth messages; each stream
        is due first at the world's current time.
    lock_step : bool
        Lock-step (see :mod:`mvee_avoidance.sim.lock_step`) instead of free-running.
    problems : ProblemLog-like, optional
        Where lock-step's time-outs are reported.
    clock : callable
        Wall clock, seconds (default ``time.monotonic``).

    Attributes
    ----------
    frames, joints, truth : Periodic
    pacer : RealTimePacer
    lock_step : LockStepStepper or None
        None when free-running.

    """

    def __init__(self, world, frame_period: float, joint_period: float, truth_period: float,
                 lock_step: bool, problems=None, clock: Callable[[], float] = time.monotonic):
        self.world = world
        self.frames = Periodic(frame_period, world.sim_time)
        self.joints = Periodic(joint_period, world.sim_time)
        self.truth = Periodic(truth_period, world.sim_time)
        self.pacer = RealTimePacer(world.sim_time, clock)
        self.lock_step = LockStepStepper(world.dt, self.frames, problems) if lock_step else None
        self._clock = clock

    def command(self) -> None:
        """Return a valid joint command arrived (counted in lock-step)."""
        if self.lock_step is not None:
            self.lock_step.command()

    def obstacles(self, stamp: float) -> None:
        """Perception published obstacles stamped ``stamp`` (s) (read in lock-step)."""
        if self.lock_step is not None:
            self.lock_step.obstacles(stamp)

    def advance(self, settings, on_step: Callable[[float, bool, bool, bool], None]) -> None:
        """
        Step as far as allowed now.

        Parameters
        ----------
        settings : object
            Read now: ``duration`` (s), ``real_time_factor``, ``lock_step_period`` (s),
            ``lock_step_timeout`` (wall s), ``publish_ground_truth`` (bool).
        on_step : callable
            ``on_step(t, joints, frame, truth)`` after each physics step, ``t`` its sim time (s),
            the flags whether the joint state, a camera frame, the ground truth are due at it.

        """
        s, world = settings, self.world
        now = self._clock()
        self.pacer.begin(now)
        if s.duration > 0 and world.sim_time >= s.duration:
            return
        if self.lock_step is not None:
            target = self.lock_step.target(now, world.sim_time, s.lock_step_period,
                                           s.lock_step_timeout)
            if target is None:
                return
            budget = math.inf
        else:
            target, budget = self.pacer.target(now, s.real_time_factor)
        deadline = now + budget
        while world.sim_time + 0.5 * world.dt < target and self._clock() < deadline:
            if s.duration > 0 and world.sim_time >= s.duration:
                break
            if self.lock_step is not None and not self.lock_step.may_step(world.sim_time):
                break   # the next frame waits until perception has answered the last one
            world.step(1)
            t = world.sim_time
            joints = self.joints.due(t)
            frame = self.frames.due(t)
            if frame and self.lock_step is not None:
                self.lock_step.frame_published(t)
            on_step(t, joints, frame, bool(s.publish_ground_truth) and self.truth.due(t))
        if self.lock_step is None:
            self.pacer.catch_up(world.sim_time, target, s.real_time_factor)
