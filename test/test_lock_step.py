"""
LockStepStepper (mvee_avoidance.sim.lock_step) on its own: no ROS, no pybullet, no wall clock.

A fake world at 240 Hz counts physics steps; ``Rig.wake`` is one wake-up of the simulator as
LockStepStepper's contract says (ask ``target``, then step while below it and ``may_step``
allows, calling ``frame_published`` after every frame), with the wall time set by the test.
Every expected schedule is written in closed form, in physics steps: camera frame k (from 0)
is due at the first step whose time reaches k frame periods, ``max(1, ceil(k x RATE / frame
rate))``; a lock-step period of P steps (P not a half-integer) advances ``round(P)`` steps.
"""
import math

import pytest

from mvee_avoidance.sim.lock_step import LockStepStepper
from mvee_avoidance.sim.schedule import Periodic

RATE = 240.0            # physics, Hz
DT = 1.0 / RATE


def frame_steps(frame_rate: float, count: int) -> list:
    """Return the steps of the first ``count`` camera frames (closed form, see the module doc)."""
    return [max(1, math.ceil(k * RATE / frame_rate - 1e-6)) for k in range(count)]


class Problems:
    """ProblemLog's interface (report / clear), recording every call."""

    def __init__(self):
        self.reports, self.clears = [], []

    def report(self, key, message, warn=False):
        self.reports.append((key, message, warn))

    def clear(self, key, message=None):
        self.clears.append((key, message))


class Rig:
    """A LockStepStepper on a fake world; times in physics steps, wall time set by hand (s)."""

    def __init__(self, period_steps=3.0, frame_rate=30.0, timeout=1.0, start=0.0):
        self.start, self.step = start, 0
        self.frames = Periodic(1.0 / frame_rate, self.t)
        self.problems = Problems()
        self.lock = LockStepStepper(DT, self.frames, self.problems)
        self.period, self.timeout = period_steps * DT, timeout
        self.wall = 100.0
        self.published = []             # steps at which frames went out

    @property
    def t(self) -> float:
        return self.start + self.step / RATE

    def wake(self, after: float = 0.0):
        """One wake-up ``after`` wall seconds after the last; the target (s) or None."""
        self.wall += after
        target = self.lock.target(self.wall, self.t, self.period, self.timeout)
        if target is not None:
            while self.t + 0.5 * DT < target and self.lock.may_step(self.t):
                self.step += 1
                if self.frames.due(self.t):
                    self.published.append(self.step)
                    self.lock.frame_published(self.t)
        return target

    def command(self, after: float = 0.0):
        self.lock.command()
        return self.wake(after)

    def answer(self, after: float = 0.0):
        """Perception's obstacles for the last frame published, then the wake-up they cause."""
        self.lock.obstacles(self.start + self.published[-1] / RATE)
        return self.wake(after)


def test_the_first_wake_up_advances_one_period_without_a_command_then_waits_for_one():
    rig = Rig(period_steps=3)
    assert rig.lock.may_step(rig.t) and rig.lock.goal is None
    assert rig.wake() == pytest.approx(3 * DT)
    assert rig.step == 3 and rig.published == [1]
    for _ in range(5):                  # no command, well within the timeout: nothing moves
        assert rig.wake(after=0.1) is None
    assert rig.step == 3 and rig.problems.reports == []


@pytest.mark.parametrize('period_steps', [1, 3, 5, 8, 13])
def test_one_period_per_command_while_perception_answers_every_frame(period_steps):
    rig = Rig(period_steps=period_steps)
    rig.wake()
    for n in range(1, 40):
        rig.command()
        while rig.lock.frame_waiting is not None:
            rig.answer()
        assert rig.step == (n + 1) * period_steps
    assert rig.published == [s for s in frame_steps(30.0, 200) if s <= rig.step]
    assert rig.problems.reports == []


@pytest.mark.parametrize('period_steps', [1, 3, 5, 7, 10])
def test_without_perception_the_run_stops_one_step_before_the_second_frame(period_steps):
    rig = Rig(period_steps=period_steps)
    second = frame_steps(30.0, 2)[1]            # 8
    rig.wake()
    for n in range(1, 10):
        rig.command(after=0.01)
        assert rig.step == min((n + 1) * period_steps, second - 1)
    assert rig.published == [1] and rig.problems.reports == []
    assert not rig.lock.may_step(rig.t)


def test_perception_releases_a_stopped_period_and_waiting_commands_allow_one_period():
    rig = Rig(period_steps=3)
    rig.wake()
    rig.command()
    rig.command()
    assert rig.step == 7  # stopped short of the goal 9: frame 8 waits for frame 1
    for _ in range(3):  # commands while blocked: not queued, and nothing moves
        assert rig.command() is None
    assert rig.step == 7
    # obstacles for frame 1: the stopped period finishes (to 9, publishing frame 8) without a
    # command
    assert rig.answer() == pytest.approx(9 * DT)
    assert rig.step == 9 and rig.published == [1, 8]
    assert [c for c in rig.problems.clears if c[0] == 'lock_step_perception'] == [
        ('lock_step_perception', 'lock-step: obstacles arriving again')]
    # the commands that arrived while blocked allow one more period, at the next wake-up, not three
    assert rig.wake() == pytest.approx(12 * DT) and rig.step == 12
    assert rig.wake() is None and rig.step == 12


@pytest.mark.parametrize('frame_rate', [70.0, 25.0, 30.0, 120.0, 13.0])
def test_frame_periods_that_are_no_multiple_of_the_physics_step(frame_rate):
    """
    Frames stay on their own grid (next due = last due + period, not last step + period).

    120 Hz is two steps, so frame 1 follows frame 0 (due at the start, out at step 1) at step 2.
    """
    rig = Rig(period_steps=2, frame_rate=frame_rate)
    rig.wake()
    while rig.step < 400:
        rig.command()
        while rig.lock.frame_waiting is not None:
            rig.answer()
    expected = [s for s in frame_steps(frame_rate, 1000) if s <= rig.step]
    assert rig.published == expected and rig.step == 400
    # perception silent: one step before the second frame, whatever the rates
    silent = Rig(period_steps=2, frame_rate=frame_rate)
    for _ in range(300):
        silent.command(after=0.001)
    second = frame_steps(frame_rate, 2)[1]
    assert silent.published == [1] and silent.step == second - 1


def test_obstacle_stamps_older_than_the_waiting_frame_do_not_release_it():
    rig = Rig(period_steps=3)
    rig.wake()
    rig.command()
    rig.command()
    assert rig.step == 7 and rig.lock.frame_waiting == pytest.approx(1 * DT)
    rig.lock.obstacles(0.0)                     # an older frame's obstacles (or a bag's)
    assert rig.wake() is None and rig.step == 7
    rig.lock.obstacles(1 * DT - 2e-9)           # still older than the 1e-9 s slack
    assert rig.wake() is None and rig.step == 7
    rig.lock.obstacles(1 * DT - 0.5e-9)         # the frame's stamp, rounded through a message
    assert rig.wake() is not None and rig.step == 9
    # a newer stamp releases too (perception skipped a frame), and stamps never go back
    rig.command()
    rig.command()
    assert rig.step == 15 and rig.published == [1, 8]
    rig.lock.obstacles(100.0)
    rig.lock.obstacles(0.0)
    assert rig.lock.last_obstacle_stamp == 100.0
    assert rig.command() is not None and rig.step == 18 and rig.published == [1, 8, 16]
    # 100 s answers the frame at step 16
    assert rig.wake() is None and rig.lock.frame_waiting is None


def test_each_wait_gives_up_after_the_timeout_with_a_report_and_clears_when_the_peer_is_back():
    rig = Rig(period_steps=3, timeout=1.0)
    rig.wake()
    rig.command()
    rig.command()
    assert rig.step == 7
    assert rig.wake(after=0.99) is None         # not yet: 0.99 s since the last advance
    # perception silent for over the timeout: one report, the stopped period finishes
    assert rig.wake(after=0.02) == pytest.approx(9 * DT)
    assert rig.step == 9 and rig.published == [1, 8]
    assert rig.problems.reports == [('lock_step_perception',
                                     'lock-step: no mvee/obstacle_primitives for the frame '
                                     'at 0.004 s within 1 s; advancing anyway', True)]
    # no command for over the timeout either: one period anyway (frame 8 waits, step 16 is not
    # reached)
    assert rig.wake(after=0.5) is None
    assert rig.wake(after=0.51) == pytest.approx(12 * DT) and rig.step == 12
    assert rig.problems.reports[-1] == ('lock_step', 'lock-step: no joint command for 1 s; '
                                                     'advancing anyway', True)
    # a command clears the command problem; obstacles for frame 8 clear the perception problem
    rig.command()
    assert rig.step == 15
    assert rig.problems.clears[-1] == ('lock_step', 'lock-step: commands arriving again')
    rig.answer()
    assert rig.problems.clears[-1] == ('lock_step_perception',
                                       'lock-step: obstacles arriving again')
    assert len(rig.problems.reports) == 2


def test_a_timeout_of_zero_gives_up_at_every_wake_up_once_wall_time_passed():
    """No command and no obstacles ever; each wake-up (1 us apart) gives up the wait it meets."""
    rig = Rig(period_steps=3, timeout=0.0)
    rig.wake()
    assert rig.wake(after=0.0) is None          # the same instant: no time has passed
    steps = [rig.step]
    for _ in range(6):
        rig.wake(after=1e-6)
        steps.append(rig.step)
    # 3; no command: a period (6); another, stopped before frame 8 (7); perception given up, that
    # period finished (9); no command: 12; 15 (frame 16 would wait for frame 8); both given up: 18
    assert steps == [3, 6, 7, 9, 12, 15, 18]
    assert rig.published == [1, 8, 16]
    kinds = [key for key, _, _ in rig.problems.reports]
    assert kinds == ['lock_step', 'lock_step', 'lock_step_perception', 'lock_step', 'lock_step',
                     'lock_step_perception', 'lock_step']


@pytest.mark.parametrize('period_steps, steps_per_command',
                         [(1.0, 1), (2.4, 2), (2.6, 3), (7.7, 8), (0.4, 0)])
def test_a_period_that_is_no_multiple_of_the_physics_step_rounds_to_whole_steps(period_steps,
                                                                                steps_per_command):
    """
    Check that a period that is no multiple of the physics step rounds to whole steps.

    Each advance runs from the current step to ``now + period`` and stops within half a step
    of it, so it takes round(P) steps; a period under half a step never advances (as today: the
    nodes' callers pair lock-step with a physics step no longer than the period).
    """
    rig = Rig(period_steps=period_steps, frame_rate=1.0)     # frames out of the way: steps 1, 240
    rig.wake()
    for n in range(1, 20):
        rig.command()
        assert rig.step == (n + 1) * steps_per_command


def test_a_world_that_starts_later_and_a_period_changed_at_run_time():
    rig = Rig(period_steps=3, start=12.5)
    assert rig.wake() == pytest.approx(12.5 + 3 * DT)
    assert rig.step == 3 and rig.published == [1]           # the first frame at the first step
    rig.lock.obstacles(rig.t)
    rig.period = 5 * DT  # lock_step_period set at run time: the next advance
    rig.command()
    assert rig.step == 8 and rig.published == [1, 8]
    rig.period = 2 * DT
    for expected in (10, 12, 14, 15):           # 15: frame 16 waits for frame 8's obstacles
        rig.command()
        assert rig.step == expected
    rig.answer()
    assert rig.step == 16 and rig.published == [1, 8, 16]


def test_may_step_and_next_step_publishes_frame():
    frames = Periodic(8 * DT, 0.0)
    lock = LockStepStepper(DT, frames)              # no problem log: reports go nowhere
    assert lock.next_step_publishes_frame(0.0)      # the first frame is due at the first step
    # the first advance: no command
    assert lock.target(0.0, 0.0, 3 * DT, 1.0) == pytest.approx(3 * DT)
    assert frames.due(1 * DT) and frames.next == pytest.approx(8 * DT)
    assert not lock.next_step_publishes_frame(6 * DT) and lock.next_step_publishes_frame(7 * DT)
    assert lock.may_step(7 * DT)                    # nothing is waiting for perception
    lock.frame_published(1 * DT)
    assert lock.may_step(6 * DT) and not lock.may_step(7 * DT)
    # waiting for perception, not yet timed out
    assert lock.target(0.5, 7 * DT, 3 * DT, 1.0) is None
    assert lock.target(5.0, 7 * DT, 3 * DT, 6.0) is None
    assert lock.target(5.0, 7 * DT, 3 * DT, 2.0) == pytest.approx(10 * DT)   # 5 s > 2 s: gives up
    assert lock.frame_waiting is None and lock.goal == pytest.approx(10 * DT)
