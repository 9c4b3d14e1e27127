"""
sim_node: the pybullet world (arm, people, synthetic Kinect) as a ROS 2 node.

Publishes ``/clock`` (every physics step; the other nodes run on it with use_sim_time),
``joint_states``, ``camera/depth/image_raw`` (16UC1 mm or 32FC1 m) with
``camera/depth/camera_info`` at the camera rate, and, for evaluation only, the ground truth:
``sim/ground_truth/clearance`` (PointCloud2 as mvee/segment_distances: per arm segment, the
true clearance to the nearest person) and ``sim/ground_truth/people`` (MarkerArray of the
people's true capsules). Subscribes ``joint_commands`` (Float64MultiArray of 7 positions;
wrong length or non-finite values are rejected with one log line and the last good command
is kept).

Time: ``real_time_factor`` 1 runs in real time, 2 twice as fast, 0 as fast as the machine
allows. ``lock_step`` makes the run independent of how fast the machine is: one
``lock_step_period`` per joint command, and the next depth frame only once perception has
published obstacles stamped with the last (``mvee/obstacle_primitives``, read for its stamp);
each wait gives up after ``lock_step_timeout`` wall seconds with one log line, so a missing node
slows the run down but never deadlocks it. In detail: :mod:`mvee_avoidance.sim.lock_step` (the
rules), :mod:`~mvee_avoidance.sim.schedule` (the wall timer, the free-running pace) and
:mod:`~mvee_avoidance.sim.stepper` (what each wake-up steps and publishes).
``sim/ground_truth/people`` (a MarkerArray) is built only while it has a subscriber.
"""
from __future__ import annotations

import sys
import time
from types import SimpleNamespace

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.core.geometry import ArmModel
from mvee_avoidance.nodes.interface import NodeInterface
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.run import run_node
from mvee_avoidance.nodes.sim_interface import CLOCK_QOS, TOPICS
from mvee_avoidance.nodes.sim_world import world_from_parameters
from mvee_avoidance.ros import conversions
from mvee_avoidance.ros.parameters import TypedParameters
from mvee_avoidance.ros.qos import COMMAND_QOS, IMAGE_QOS, STATE_QOS
from mvee_avoidance.sim.schedule import timer_period
from mvee_avoidance.sim.stepper import SimStepper

INTERFACE = NodeInterface(name='sim_node', summary=__doc__.strip().split('\n\n')[0], topics=TOPICS,
                          schema=(('sim_node.yaml', 'sim_node'),))


class SimNode(Node):
    """
    The simulator node (see the module docstring).

    The simulator node (see the module docstring), on ``world`` (a ready SimWorld) or one built
    from the parameters, logging problems to ``problem_logger`` (default: its own logger);
    InvalidParameters when a start-up parameter is invalid.
    """

    INTERFACE = INTERFACE

    def __init__(self, world=None, *, node_name: str = 'sim_node', problem_logger=None, **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(problem_logger or self.get_logger())
        # every value is valid on its own (config/sim_node.yaml's rules): nothing to check together
        self._params = TypedParameters(self, INTERFACE.specs(), lambda v: SimpleNamespace(**v),
                                       on_change=self._on_parameters)
        s = self._params.value
        self.world = world = world if world is not None else world_from_parameters(s)
        self.joint_names = list(world.joint_names)
        self.model = ArmModel.from_urdf(world.urdf_path)
        self._segment_links = [self.model.link_names[i] for i in self.model.segment_link_indices]
        camera = world.cameras[0]
        self._intrinsics = k = camera.intrinsics
        self.stepper = SimStepper(world, 1.0 / camera.rate_hz,
                                  max(1.0 / s.joint_state_rate, world.dt),
                                  1.0 / s.ground_truth_rate, s.lock_step, self.problems)

        self._clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', STATE_QOS)
        self._image_pub = self.create_publisher(Image, 'camera/depth/image_raw', IMAGE_QOS)
        self._info_pub = self.create_publisher(CameraInfo, 'camera/depth/camera_info', IMAGE_QOS)
        self._truth_pub = self.create_publisher(PointCloud2, 'sim/ground_truth/clearance',
                                                STATE_QOS)
        self._people_pub = self.create_publisher(MarkerArray, 'sim/ground_truth/people', STATE_QOS)
        self.create_subscription(Float64MultiArray, 'joint_commands', self._on_command,
                                 COMMAND_QOS)
        if s.lock_step:
            self.create_subscription(PointCloud2, 'mvee/obstacle_primitives', self._on_obstacles,
                                     STATE_QOS)

        self.frames_published = 0
        self._publish_step(world.sim_time, joints=True, frame=False, truth=False)
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(timer_period(s, world.dt), self._advance, clock=wall)
        self._report_timer = self.create_timer(5.0, self._report, clock=wall)
        self._report_mark = (time.monotonic(), world.sim_time)
        self.get_logger().info(
            f'sim_node: {world.rate_hz:g} Hz physics, camera {k.width}x{k.height} at '
            f'{camera.rate_hz:g} Hz, {len(world.people)} people, '
            f'real_time_factor {s.real_time_factor:g}'
            f'{", lock-step" if s.lock_step else ""}')

    @property
    def settings(self):
        return self._params.value

    def _on_parameters(self, settings):
        """Retime the timer: real_time_factor and lock_step_timeout may change at run time."""
        timer = getattr(self, '_timer', None)
        if timer is not None:
            period_ns = int(round(timer_period(settings, self.world.dt) * 1e9))
            if period_ns != timer.timer_period_ns:
                timer.timer_period_ns = period_ns

    def _on_command(self, msg: Float64MultiArray):
        try:
            q = conversions.joint_command_to_array(msg, len(self.joint_names))
        except ValueError as error:
            self.problems.report('command', f'joint_commands rejected: {error}; keeping the last '
                                            'good command')
            return
        self.problems.clear('command', 'joint_commands valid again')
        self.world.command_positions(q)
        self.stepper.command()
        if self.settings.lock_step:
            self._advance()  # at once, not at the next tick: lock-step runs as fast as its peers

    def _on_obstacles(self, msg: PointCloud2):
        self.stepper.obstacles(conversions.stamp_to_seconds(msg.header.stamp))
        self._advance()

    def _advance(self):
        self.stepper.advance(self.settings, self._publish_step)

    def _publish_step(self, t: float, joints: bool, frame: bool, truth: bool):
        """/clock at sim time t (s, the world's now), and the streams due at it."""
        self._clock_pub.publish(ClockMsg(clock=conversions.seconds_to_stamp(t)))
        if joints:
            self._joint_pub.publish(conversions.joint_state_message(
                self.joint_names, self.world.joint_positions(), self.world.joint_velocities(), t))
        if frame:
            self._publish_frame()
        if truth:
            self._publish_ground_truth()

    def _report(self):
        (w0, s0), (wall, sim) = self._report_mark, (time.monotonic(), self.world.sim_time)
        self._report_mark = (wall, sim)
        if wall > w0:
            self.get_logger().info(f'sim time {sim:.1f} s, real-time factor '
                                   f'{(sim - s0) / (wall - w0):.2f}, '
                                   f'{self.frames_published} frames')

    def _publish_frame(self):
        frame, frame_id = self.world.render(0), self.world.cameras[0].frame_id
        encoding = self.settings.depth_encoding
        pixels = frame.depth_mm if encoding == '16UC1' else frame.depth_m
        self._image_pub.publish(
            conversions.encoded_depth_image(pixels, encoding, frame.stamp, frame_id))
        self._info_pub.publish(
            conversions.camera_info_message(self._intrinsics, frame.stamp, frame_id))
        self.frames_published += 1

    def _publish_ground_truth(self):
        # imported here: pybullet prints a line when imported (not for --help or a parameter error)
        from mvee_avoidance.sim.ground_truth import (clearance_per_segment, people_primitives,
                                                     true_clearance)
        world, frame_id = self.world, self.settings.world_frame
        # (S,), (S, 3), (S, 3)
        truth = clearance_per_segment(true_clearance(world), self._segment_links)
        self._truth_pub.publish(
            conversions.segment_distances_message(*truth, world.sim_time, frame_id))
        if self._people_pub.get_subscription_count() == 0:
            return      # a MarkerArray for RViz or a recorder only: not built for nobody
        primitives = people_primitives(world)
        if primitives is not None:
            self._people_pub.publish(
                conversions.primitives_to_marker_array(primitives, world.sim_time, frame_id))

    def destroy_node(self):
        try:
            self.world.close()
        finally:
            super().destroy_node()


def create_node(**kwargs) -> SimNode:
    return SimNode(**kwargs)


def main(args=None) -> int:
    return run_node(SimNode, args)


if __name__ == '__main__':
    sys.exit(main())
