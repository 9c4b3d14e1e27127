"""core/control/supervisor: hold or step, perception's "not ready", measured approach speeds."""
import numpy as np
import pytest

from mvee_avoidance.core.control.parameters import ControllerParameters
from mvee_avoidance.core.geometry import PrimitiveSet, segments_vs_primitives
from mvee_avoidance.core.control import controller_for
from mvee_avoidance.core.control.supervisor import Accepted, CommandSupervisor
from mvee_avoidance.testing import default_arm_model

GOAL = np.array([0.0, -0.65, 0.45])
Q0 = np.array([0.2, 0.4, 0.0, 0.8, 0.0, 0.3, 0.0])


@pytest.fixture(scope='module')
def model():
    return default_arm_model()


def supervisor(model, **params):
    p = ControllerParameters(**params)
    return CommandSupervisor(controller_for(model, p), p.input_timeout, 0.05)


def far_obstacle():
    return PrimitiveSet(capsule_a=[[3.0, 3.0, 0.5]], capsule_b=[[3.0, 3.0, 1.0]],
                        capsule_radius=[0.1])


def test_holds_until_every_input_is_there_and_says_why(model):
    sup = supervisor(model)
    sup.set_goal(GOAL)
    assert sup.tick(0.0).hold_cause == 'no joint_states yet' and sup.tick(0.0).command is None
    sup.take_joint_state(0.0, Q0, np.zeros(7), 0.0)
    tick = sup.tick(0.001)
    assert tick.hold_cause == 'no obstacles yet'
    np.testing.assert_array_equal(tick.command, Q0)                   # holds where it stands
    sup.take_obstacles(0.0, PrimitiveSet.empty(), np.zeros((0, 3)), 0.002,
                       not_ready='learning the background')
    assert sup.tick(0.003).hold_cause == 'perception not ready: learning the background'
    sup.take_obstacles(0.01, far_obstacle(), np.zeros((1, 3)), 0.011)
    tick = sup.tick(0.012)
    assert tick.hold_cause is None and tick.resumed_from.startswith('perception not ready')
    assert tick.diagnostics is not None and np.any(tick.command != Q0)
    assert sup.tick(0.2).hold_cause == 'joint_states older than 0.1 s'


def test_out_of_order_inputs_are_refused_by_kind_not_by_message_wording(model):
    sup = supervisor(model)
    assert sup.take_joint_state(1.0, Q0, None, 1.0) is Accepted.TAKEN
    assert sup.take_joint_state(0.5, Q0, None, 1.0) is Accepted.OUT_OF_ORDER
    assert sup.take_obstacles(1.0, far_obstacle(), np.zeros((1, 3)), 1.0) is Accepted.TAKEN
    assert sup.take_obstacles(0.9, far_obstacle(), np.zeros((1, 3)), 1.0) is Accepted.OUT_OF_ORDER


def test_integrates_on_its_own_command_and_resynchronises_after_a_gap(model):
    sup = supervisor(model)
    sup.set_goal(GOAL)
    sup.take_joint_state(0.0, Q0, np.zeros(7), 0.0)
    sup.take_obstacles(0.0, far_obstacle(), np.zeros((1, 3)), 0.0)
    first = sup.tick(0.0).command
    second = sup.tick(0.002).command                   # the servo has not moved: still q0 measured
    step = model.joint_limits.velocity * 0.002
    assert np.all(np.abs(second - first) <= step + 1e-12) and np.any(second != first)
    far = Q0 + 0.2
    sup.take_joint_state(0.004, far, np.zeros(7), 0.004)       # 0.2 rad away: beyond 0.05 rad
    third = sup.tick(0.004).command
    assert np.all(np.abs(third - far) <= step + 1e-12)


def test_the_approach_of_a_hand_is_measured_from_the_clearance(model):
    """
    Check that a hand's approach is measured from the clearance, not perceived velocity.

    A hand coming at 2 m/s towards the forearm while perception reports no velocity at all
    (the person's centroid does not move): the supervisor's least-squares rate of the
    clearance gives the control law the 2 m/s, and nothing for the segments it does not near.
    """
    sup = supervisor(model)
    sup.set_goal(GOAL)
    sup.take_joint_state(0.0, Q0, np.zeros(7), 0.0)
    skeleton = model.skeleton(Q0)
    middle = 0.5 * (skeleton.start[2] + skeleton.end[2])
    away = np.cross(skeleton.end[2] - skeleton.start[2], [0.0, 0.0, 1.0])
    away /= np.linalg.norm(away)
    rng = np.random.default_rng(0)
    for k in range(6):
        t = k / 30.0
        hand = middle + away * (0.6 - 2.0 * t) + rng.normal(scale=0.002, size=3)
        sup.take_obstacles(t,
                           PrimitiveSet(capsule_a=[hand], capsule_b=[hand], capsule_radius=[0.04]),
                           np.zeros((1, 3)), t)
    approach = sup.segment_approach
    # reference: the same clearances by the validated query, slope by numpy's polyfit
    times = np.arange(2, 6) / 30.0
    rng = np.random.default_rng(0)
    hands = [middle + away * (0.6 - 2.0 * k / 30.0) + rng.normal(scale=0.002, size=3)
             for k in range(6)][2:]
    clearance = [segments_vs_primitives(skeleton.start, skeleton.end, skeleton.radius,
                                        PrimitiveSet(capsule_a=[h], capsule_b=[h],
                                                     capsule_radius=[0.04]))
                 .minimum()[0] for h in hands]
    expected = -np.polyfit(times, np.array(clearance), 1)[0]
    np.testing.assert_allclose(approach, expected, atol=1e-9)
    assert approach[2] == pytest.approx(2.0, abs=0.1)
    sup.take_obstacles(0.3, PrimitiveSet.empty(), np.zeros((0, 3)), 0.3,
                       not_ready='learning the background')
    assert np.all(sup.segment_approach == 0.0)  # a frame without a world model forgets it
