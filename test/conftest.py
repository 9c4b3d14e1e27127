"""
Test-session isolation: loopback-only DDS and a private ROS domain, set before rclpy loads.

pytest imports this file before any test module, so no test can import rclpy first.
"""
import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# A domain per test session (pid-derived, 1..100) so parallel sessions on one machine never
# cross-talk; an explicit MVEE_TEST_DOMAIN_ID wins for reproducing a run.
os.environ['ROS_DOMAIN_ID'] = os.environ.get('MVEE_TEST_DOMAIN_ID', str(1 + os.getpid() % 100))
os.environ.setdefault('MPLBACKEND', 'Agg')

import time  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture
def ros_context():
    """Return a private rclpy context for one test (init and shutdown around it)."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


def spin_until(executor, predicate, timeout_s: float, step_s: float = 0.005) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout_s`` (steady clock) passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step_s)
    return bool(predicate())


@pytest.fixture(scope='session')
def arm_model():
    """Return the package's default ArmModel, parsed once per test session."""
    from mvee_avoidance.testing import default_arm_model
    return default_arm_model()


@pytest.fixture
def spin():
    return spin_until
