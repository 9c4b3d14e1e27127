"""
SimStepper and its schedules on a fake world and a fake wall clock.

SimStepper and its schedules (mvee_avoidance.sim.stepper, .schedule) on a fake world and a fake
wall clock: no ROS, no pybullet. Expected step counts and stream steps are closed forms.

Physics at 240 Hz; a stream of period T is due at the first step whose time reaches each
multiple of T from the start, ``max(1, ceil(k x T x 240))`` for T longer than a step.
"""
import math
from types import SimpleNamespace

import pytest

from mvee_avoidance.sim.lock_step import LockStepStepper
from mvee_avoidance.sim.schedule import (FAST_BUDGET_S, LOCK_STEP_POLL_S, MAX_LAG_S,
                                         MIN_TIMER_PERIOD_S,
                                         REAL_TIME_BUDGET_S, Periodic, RealTimePacer, timer_period)
from mvee_avoidance.sim.stepper import SimStepper

RATE = 240.0
DT = 1.0 / RATE
TICK = 2.0 ** -10       # s: a fake wall clock's step, exact in binary


def due_steps(period_steps: float, last: int) -> list:
    """Step (<= last) a stream of ``period_steps`` physics steps is published at (closed form)."""
    steps, k = [], 0
    while max(1, math.ceil(k * period_steps - 1e-6)) <= last:
        steps.append(max(1, math.ceil(k * period_steps - 1e-6)))
        k += 1
    return steps


class World:
    """dt, sim_time = start + steps / rate, step(n): what SimStepper uses of a SimWorld."""

    def __init__(self, start=0.0):
        self.dt, self.start, self.steps = DT, start, 0

    @property
    def sim_time(self):
        return self.start + self.steps / RATE

    def step(self, n):
        self.steps += n


class Clock:
    """A wall clock that moves ``tick`` seconds at every reading."""

    def __init__(self, start=50.0, tick=0.0):
        self.now, self.tick, self.readings = start, tick, 0

    def __call__(self):
        self.now += self.tick
        self.readings += 1
        return self.now


def settings(**values):
    base = dict(duration=0.0, real_time_factor=1.0, lock_step=False, lock_step_period=3 * DT,
                lock_step_timeout=1.0, publish_ground_truth=True)
    base.update(values)
    return SimpleNamespace(**base)


class Record:
    """on_step: (step, joints, frame, truth) per physics step."""

    def __init__(self, world):
        self.world, self.calls = world, []

    def __call__(self, t, joints, frame, truth):
        assert t == self.world.sim_time
        self.calls.append((self.world.steps, joints, frame, truth))

    def steps(self, column):
        return [c[0] for c in self.calls if c[column]]


def make(lock_step=False, frame_steps=8.0, joint_steps=1.0, truth_steps=8.0, start=0.0, tick=0.0):
    world, clock = World(start), Clock(tick=tick)
    stepper = SimStepper(world, frame_steps * DT, joint_steps * DT, truth_steps * DT, lock_step,
                         clock=clock)
    return world, clock, stepper, Record(world)


# ------------------------------------------------------------------------------ schedule

def test_periodic_keeps_its_own_grid_and_reached_does_not_move_it():
    frames = Periodic(1 / 70, 0.0)          # 3.43 physics steps
    out = [n for n in range(1, 200) if frames.due(n * DT)]
    assert out == due_steps(RATE / 70, 199)
    assert out[:6] == [1, 4, 7, 11, 14, 18]
    late = Periodic(10 * DT, 2.0)
    assert not late.reached(2.0 - 2e-9) and late.reached(2.0 - 0.5e-9)
    assert late.next == 2.0 and late.due(2.0) and late.next == pytest.approx(2.0 + 10 * DT)
    # a stream that fell behind (e.g. ground truth switched back on) is due at every step until it
    # caught up
    assert [late.due(2.0 + 35 * DT) for _ in range(5)] == [True, True, True, False, False]


def test_timer_period():
    lock = settings(lock_step=True)
    assert timer_period(lock, DT) == LOCK_STEP_POLL_S == 0.02
    lock.lock_step_timeout = 0.05
    assert timer_period(lock, DT) == pytest.approx(0.005)       # a tenth of the timeout
    lock.lock_step_timeout = 0.0
    assert timer_period(lock, DT) == MIN_TIMER_PERIOD_S == 0.001
    # one physics step
    assert timer_period(settings(real_time_factor=1.0), DT) == pytest.approx(DT)
    assert timer_period(settings(real_time_factor=2.0), DT) == pytest.approx(DT / 2)
    assert timer_period(settings(real_time_factor=10.0), DT) == MIN_TIMER_PERIOD_S
    assert timer_period(settings(real_time_factor=0.0), DT) == MIN_TIMER_PERIOD_S


def test_real_time_pacer_target_budget_and_fresh_start():
    clock = Clock(start=7.0)
    pacer = RealTimePacer(3.0, clock)
    pacer.begin(100.0)
    pacer.begin(200.0)                      # already running: the first start counts
    assert pacer.target(100.5, 1.0) == (3.5, REAL_TIME_BUDGET_S)
    assert pacer.target(101.0, 2.5) == (5.5, REAL_TIME_BUDGET_S)
    assert pacer.target(101.0, 0.0) == (math.inf, FAST_BUDGET_S)
    pacer.catch_up(3.5 - MAX_LAG_S + 1e-3, 3.5, 1.0)     # less than MAX_LAG_S behind: no change
    assert (pacer.sim_start, pacer.wall_start, clock.readings) == (3.0, 100.0, 0)
    pacer.catch_up(3.5, math.inf, 0.0)     # as fast as possible: never "behind"
    pacer.catch_up(4.0, 5.5, 1.0)          # 1.5 s behind: start afresh from now
    assert (pacer.sim_start, pacer.wall_start) == (4.0, 7.0)
    assert pacer.target(8.0, 1.0) == (5.0, REAL_TIME_BUDGET_S)


# ------------------------------------------------------------------------------ free-running

def test_free_running_steps_to_the_wall_clock_and_says_what_each_step_publishes():
    world, clock, stepper, record = make(joint_steps=2.0, truth_steps=24.0)
    s = settings(real_time_factor=1.0)
    stepper.advance(s, record)               # starts the wall clock: nothing to step yet
    assert world.steps == 0
    clock.now += 0.25                        # 60 steps of wall time
    stepper.advance(s, record)
    assert world.steps == 60
    assert [c[0] for c in record.calls] == list(range(1, 61))    # every step (each one's /clock)
    assert record.steps(1) == due_steps(2.0, 60)
    assert record.steps(2) == due_steps(8.0, 60) == [1, 8, 16, 24, 32, 40, 48, 56]
    assert record.steps(3) == due_steps(24.0, 60) == [1, 24, 48]
    clock.now += 0.1                         # twice as fast from now: the target is 2 x 0.35 s
    s.real_time_factor = 2.0
    stepper.advance(s, record)
    assert world.steps == 168
    s.publish_ground_truth = False
    clock.now += 0.1
    stepper.advance(s, record)
    assert world.steps == 216 and record.steps(3)[-1] == 168  # no ground truth while switched off


def test_free_running_stops_at_the_budget_and_at_the_duration():
    world, clock, stepper, record = make(tick=TICK)
    s = settings(real_time_factor=0.0)
    stepper.advance(s, record)
    # as fast as possible: steps while the wall clock is within FAST_BUDGET_S of the call's start
    assert world.steps == math.floor(FAST_BUDGET_S / TICK) == 5
    world2, clock2, stepper2, record2 = make()
    s2 = settings(real_time_factor=0.0, duration=100 * DT + 1e-9)
    stepper2.advance(s2, record2)
    assert world2.steps == 101               # the step that reaches the duration is the last
    stepper2.advance(s2, record2)
    assert world2.steps == 101


def test_free_running_far_behind_starts_afresh_instead_of_catching_up_in_a_burst():
    world, clock, stepper, record = make(tick=TICK)
    s = settings(real_time_factor=1.0)
    stepper.advance(s, record)
    clock.now += 5.0                         # paused in a debugger
    stepper.advance(s, record)
    # one budget's worth, not 5 s
    assert world.steps == math.floor(REAL_TIME_BUDGET_S / TICK) == 20
    assert stepper.pacer.sim_start == world.sim_time and stepper.pacer.wall_start == clock.now


# ------------------------------------------------------------------------------ lock-step

def test_lock_step_through_the_stepper_matches_the_lock_step_rules():
    """
    The schedule of test_lock_step's first cases, through SimStepper.

    one period per command, stopped before frame 8 until frame 1's obstacles arrive.
    """
    world, clock, stepper, record = make(lock_step=True)
    assert isinstance(stepper.lock_step, LockStepStepper) \
        and stepper.lock_step.frames is stepper.frames
    s = settings(lock_step=True, lock_step_period=3 * DT, lock_step_timeout=1.0)
    stepper.advance(s, record)
    assert world.steps == 3
    stepper.advance(s, record)
    assert world.steps == 3                  # no command
    for expected in (6, 7, 7):
        stepper.command()
        stepper.advance(s, record)
        assert world.steps == expected
    stepper.obstacles(1 * DT)
    stepper.advance(s, record)
    assert world.steps == 9 and record.steps(2) == [1, 8]
    stepper.advance(s, record)               # the command that came while blocked: one more period
    assert world.steps == 12
    clock.now += 1.5  # no command for longer than the timeout: one period anyway
    stepper.advance(s, record)
    assert world.steps == 15
    stepper.command()
    stepper.advance(s, record)
    assert world.steps == 15                 # frame 16 waits for frame 8's obstacles
    s.duration = 16 * DT - 1e-9
    stepper.obstacles(8 * DT)
    stepper.advance(s, record)
    assert world.steps == 16                 # duration ends lock-step too, within the period
    stepper.command()
    stepper.advance(s, record)
    assert world.steps == 16
    assert [c[0] for c in record.calls] == list(range(1, 17)) and record.steps(2) == [1, 8, 16]


def test_free_running_ignores_commands_and_obstacles():
    world, clock, stepper, record = make()
    assert stepper.lock_step is None
    stepper.command()
    stepper.obstacles(1.0)
    stepper.advance(settings(real_time_factor=1.0), record)
    assert world.steps == 0
