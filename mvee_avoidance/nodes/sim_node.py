"""sim_node: the pybullet world (arm, people, synthetic Kinect) as a ROS 2 node.

Publishes ``/clock`` (every physics step; the other nodes run on it with use_sim_time),
``joint_states``, ``camera/depth/image_raw`` (16UC1 mm or 32FC1 m) with
``camera/depth/camera_info`` at the camera rate, and, for evaluation only, the ground truth:
``sim/ground_truth/clearance`` (PointCloud2 as mvee/segment_distances: per arm segment, the
true clearance to the nearest person) and ``sim/ground_truth/people`` (MarkerArray of the
people's true capsules). Subscribes ``joint_commands`` (Float64MultiArray of 7 positions;
wrong length or non-finite values are rejected with one log line and the last good command
is kept).

Time: ``real_time_factor`` 1 runs in real time, 2 twice as fast, 0 as fast as the machine
allows. ``lock_step`` makes the run independent of how fast the machine is: the simulation
advances one ``lock_step_period`` (a control period) only after a new joint command arrived,
and, after publishing a depth frame, it does not pass the next frame's time until perception
has published obstacles stamped with that frame (``mvee/obstacle_primitives``, the compact
PointCloud2 perception publishes for every frame, read for its stamp only; the MarkerArray
``mvee/obstacles`` carries the same stamp but takes milliseconds to deserialise, and perception
builds it only while someone subscribes). Each wait gives up after ``lock_step_timeout`` wall
seconds with one log line, so a missing node slows the run down but never deadlocks it.

Scheduling: in lock-step the run is driven by the callbacks (a command, perception's answer);
the wall timer only starts it and notices ``lock_step_timeout`` (every
``min(LOCK_STEP_POLL_S, lock_step_timeout / 10)``, at least 1 ms). Free-running it ticks once
per physics step of wall time (``1 / (physics rate x real_time_factor)``, at least 1 ms; every
1 ms with ``real_time_factor`` 0) and steps as many physics steps as the wall clock asks for, so
/clock and joint_states still go out at every physics step. (A 1 ms timer whatever the mode
woke the process ~126,000 times for 17,000 commands in a lock-step demo, at ~0.3 ms of rclpy
executor overhead each.)

``sim/ground_truth/people`` (a MarkerArray) is built only while it has a subscriber.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import MarkerArray

from mvee_avoidance.ros import conversions
from mvee_avoidance.core.geometry.camera import CameraIntrinsics
from mvee_avoidance.core.geometry import PrimitiveSet
from mvee_avoidance.core.geometry.kinematics import ArmModel
from mvee_avoidance.nodes.problems import ProblemLog
from mvee_avoidance.nodes.run import run_node
from mvee_avoidance.ros.qos import COMMAND_QOS, IMAGE_QOS, STATE_QOS
from mvee_avoidance.nodes.interface import NodeInterface, Topic
from mvee_avoidance.ros.parameters import TypedParameters, parameter_guard
from mvee_avoidance.sim.config import load_sim_config

if TYPE_CHECKING:      # imported where the world is built (pybullet: not for --help)
    from mvee_avoidance.sim.world import SimWorld

# pybullet (imported by sim.world and sim.ground_truth) prints a line when imported: those are
# imported once the parameters are valid, so --help and a parameter error print only their own text.


#: Longest period of the lock-step wall timer (s): how late the start and a lock_step_timeout may be seen.
LOCK_STEP_POLL_S = 0.02
#: Shortest period of the stepping timer (s).
MIN_TIMER_PERIOD_S = 0.001

#: /clock: reliable, keep last 10 (what rclpy's time source subscribes with).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)

INTERFACE = NodeInterface(
    name='sim_node',
    summary=__doc__.split('\n\n')[0],
    topics=(
        Topic('in', 'joint_commands', 'std_msgs/Float64MultiArray', COMMAND_QOS, '7 positions, URDF joint order'),
        Topic('in', 'mvee/obstacle_primitives', 'sensor_msgs/PointCloud2', STATE_QOS, 'lock_step only: its stamp'),
        Topic('out', '/clock', 'rosgraph_msgs/Clock', CLOCK_QOS, 'every physics step'),
        Topic('out', 'joint_states', 'sensor_msgs/JointState', STATE_QOS, 'at joint_state_rate'),
        Topic('out', 'camera/depth/image_raw', 'sensor_msgs/Image', IMAGE_QOS, 'depth_encoding, camera rate'),
        Topic('out', 'camera/depth/camera_info', 'sensor_msgs/CameraInfo', IMAGE_QOS, 'with every image'),
        Topic('out', 'sim/ground_truth/clearance', 'sensor_msgs/PointCloud2', STATE_QOS,
              'true clearance per arm segment (evaluation only)'),
        Topic('out', 'sim/ground_truth/people', 'visualization_msgs/MarkerArray', STATE_QOS,
              "the people's true capsules (evaluation only; only while subscribed)"),
    ),
    schema=(('sim_node.yaml', 'sim_node'),),
)


def _build(values: dict) -> SimpleNamespace:
    """Every value is valid on its own (config/sim_node.yaml's rules)."""
    return SimpleNamespace(**values)


class SimNode(Node):
    """The simulator node; see the module docstring.

    Raises :class:`~mvee_avoidance.ros.parameters.InvalidParameters` when a start-up
    parameter is invalid.

    Parameters
    ----------
    world : SimWorld, optional
        A ready world (tests); default: built from the parameters.
    """

    INTERFACE = INTERFACE

    def __init__(self, world: SimWorld | None = None, *, node_name: str = 'sim_node', **kwargs):
        # every name given at start-up declared, so that TypedParameters sees misspelled ones
        kwargs.setdefault('automatically_declare_parameters_from_overrides', True)
        super().__init__(node_name, **kwargs)
        self.problems = ProblemLog(self.get_logger())
        self._params = TypedParameters(self, INTERFACE.specs(), _build, on_change=self._on_parameters)
        s = self._params.value
        if world is None:
            overrides = {}
            if s.scenario:
                overrides.setdefault('scenario', {})['name'] = [n.strip() for n in s.scenario.split(',')]
            if s.seed >= 0:
                overrides.setdefault('scenario', {})['seed'] = int(s.seed)
            if s.urdf_path:
                overrides.setdefault('world', {})['urdf'] = s.urdf_path
            if s.physics_rate > 0:
                overrides.setdefault('physics', {})['rate_hz'] = float(s.physics_rate)
            with parameter_guard('a valid simulation YAML (config/sim.yaml keys)', config_file=s.config_file):
                config = load_sim_config(s.config_file or None, overrides)
            if s.urdf_path:
                with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=s.urdf_path):
                    if not Path(s.urdf_path).is_file():     # before pybullet prints its banner
                        raise ValueError(f'URDF not found: {s.urdf_path}')
            from mvee_avoidance.sim.world import SimWorld
            if s.urdf_path:
                with parameter_guard('a readable URDF of a 7-joint serial arm', urdf_path=s.urdf_path):
                    world = SimWorld(config)
            else:
                world = SimWorld(config)
        self.world = world
        self.joint_names = list(world.joint_names)
        self.model = ArmModel.from_urdf(world.urdf_path)
        camera = world.cameras[0]
        k = camera.intrinsics
        self._intrinsics = CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        self._camera_period = 1.0 / camera.rate_hz
        self._next_frame = world.sim_time
        self._joint_period = max(1.0 / s.joint_state_rate, world.dt)
        self._next_joint = world.sim_time
        self._truth_period = 1.0 / s.ground_truth_rate
        self._next_truth = world.sim_time
        self._segment_of_link = self._map_links_to_segments()

        self._clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self._joint_pub = self.create_publisher(JointState, 'joint_states', STATE_QOS)
        self._image_pub = self.create_publisher(Image, "camera/depth/image_raw", IMAGE_QOS)
        self._info_pub = self.create_publisher(CameraInfo, 'camera/depth/camera_info', IMAGE_QOS)
        self._truth_pub = self.create_publisher(PointCloud2, 'sim/ground_truth/clearance', STATE_QOS)
        self._people_pub = self.create_publisher(MarkerArray, 'sim/ground_truth/people', STATE_QOS)
        self.create_subscription(Float64MultiArray, 'joint_commands', self._on_command, COMMAND_QOS)
        self._last_obstacle_stamp = -math.inf
        self._frame_waiting = None      # stamp of the last frame, until its obstacles arrive
        self._lock_step_goal = None     # sim time the current lock-step advance runs to
        if s.lock_step:
            self.create_subscription(PointCloud2, 'mvee/obstacle_primitives', self._on_obstacles, STATE_QOS)

        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._wall_start = None
        self._sim_start = world.sim_time
        self._commands = 0
        self._commands_at_last_advance = 0
        self._last_advance_wall = None
        self.frames_published = 0
        self._publish_clock()
        self._publish_joint_state()
        self._timer = self.create_timer(self.timer_period(), self._advance, clock=self._wall)
        self._report_timer = self.create_timer(5.0, self._report, clock=self._wall)
        self._report_mark = (time.monotonic(), world.sim_time)
        self.get_logger().info(
            f'sim_node: {world.rate_hz:g} Hz physics, camera {k.width}x{k.height} at {camera.rate_hz:g} Hz, '
            f'{len(world.people)} people, real_time_factor {s.real_time_factor:g}'
            f'{", lock-step" if s.lock_step else ""}')

    @property
    def settings(self):
        return self._params.value

    def timer_period(self, settings=None) -> float:
        """Wall seconds between the stepping timer's ticks (see the module docstring)."""
        s = settings or self.settings
        if s.lock_step:
            return max(MIN_TIMER_PERIOD_S, min(LOCK_STEP_POLL_S, s.lock_step_timeout / 10.0))
        if s.real_time_factor > 0:
            return max(MIN_TIMER_PERIOD_S, self.world.dt / s.real_time_factor)
        return MIN_TIMER_PERIOD_S

    def _on_parameters(self, settings):
        """real_time_factor and lock_step_timeout may change at run time: so does the timer's period."""
        timer = getattr(self, '_timer', None)
        if timer is not None:
            period_ns = int(round(self.timer_period(settings) * 1e9))
            if period_ns != timer.timer_period_ns:
                timer.timer_period_ns = period_ns

    def _map_links_to_segments(self) -> dict:
        """pybullet link index -> skeleton segment index, by link name."""
        names = {}
        for segment, index in enumerate(self.model.segment_link_indices):
            names[self.model.link_names[index]] = segment
        import pybullet as p
        mapping = {}
        for link in self.world.collision_links:
            name = p.getJointInfo(self.world.arm, link, physicsClientId=self.world.client)[12].decode()
            if name in names:
                mapping[link] = names[name]
        return mapping

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: Float64MultiArray):
        try:
            q = conversions.joint_command_to_array(msg, len(self.joint_names))
        except ValueError as error:
            self.problems.report('command', f'joint_commands rejected: {error}; keeping the last good command')
            return
        self.problems.clear('command', 'joint_commands valid again')
        self.world.command_positions(q)
        self._commands += 1
        if self.settings.lock_step:
            self._advance()   # at once, not at the next timer tick: lock-step runs as fast as its peers

    def _on_obstacles(self, msg: PointCloud2):
        self._last_obstacle_stamp = max(self._last_obstacle_stamp, conversions.stamp_to_seconds(msg.header.stamp))
        self._advance()

    # ------------------------------------------------------------------ stepping
    def _lock_step_target(self, now: float) -> float | None:
        """How far lock-step may advance now (sim time), or None to wait."""
        s = self.settings
        world = self.world
        waited = self._last_advance_wall is not None and now - self._last_advance_wall > s.lock_step_timeout
        if self._frame_waiting is not None:
            if self._last_obstacle_stamp >= self._frame_waiting - 1e-9:
                self._frame_waiting = None
                self.problems.clear('lock_step_perception', 'lock-step: obstacles arriving again')
            elif self._next_step_publishes_frame():
                if not waited:
                    return None
                self.problems.report('lock_step_perception', f'lock-step: no mvee/obstacle_primitives for the frame at '
                                     f'{self._frame_waiting:.3f} s within {s.lock_step_timeout:g} s; advancing '
                                     'anyway', warn=True)
                self._frame_waiting = None
        if self._lock_step_goal is not None and world.sim_time + 0.5 * world.dt < self._lock_step_goal:
            # the last advance stopped short of its period to wait for perception: finish it
            # (its command was consumed; the controller's next one comes after that period)
            self._last_advance_wall = now
            return self._lock_step_goal
        fresh = self._commands > self._commands_at_last_advance
        if not (fresh or waited or self._last_advance_wall is None):
            return None
        if waited and not fresh:
            self.problems.report('lock_step', f'lock-step: no joint command for {s.lock_step_timeout:g} s; '
                                 'advancing anyway', warn=True)
        elif fresh:
            self.problems.clear('lock_step', 'lock-step: commands arriving again')
        self._commands_at_last_advance = self._commands
        self._last_advance_wall = now
        self._lock_step_goal = world.sim_time + s.lock_step_period
        return self._lock_step_goal

    def _next_step_publishes_frame(self) -> bool:
        """Whether the next physics step reaches the next camera frame's time."""
        return self.world.sim_time + self.world.dt + 1e-9 >= self._next_frame

    def _advance(self):
        s = self.settings
        world = self.world
        now = time.monotonic()
        if self._wall_start is None:
            self._wall_start = now
        if s.duration > 0 and world.sim_time >= s.duration:
            return
        if s.lock_step:
            target = self._lock_step_target(now)
            if target is None:
                return
            budget = math.inf
        elif s.real_time_factor > 0:
            target = self._sim_start + s.real_time_factor * (now - self._wall_start)
            budget = 0.02   # wall seconds per callback, so commands are read in between
        else:
            target = math.inf
            budget = 0.005
        deadline = now + budget
        while world.sim_time + 0.5 * world.dt < target and time.monotonic() < deadline:
            if s.duration > 0 and world.sim_time >= s.duration:
                break
            if s.lock_step and self._frame_waiting is not None and self._next_step_publishes_frame():
                break   # the next frame waits until perception has answered the last one
            world.step(1)
            self._publish_clock()
            t = world.sim_time
            if t + 1e-9 >= self._next_joint:
                self._publish_joint_state()
                self._next_joint += self._joint_period
            if t + 1e-9 >= self._next_frame:
                self._publish_frame()
                self._next_frame += self._camera_period
                if s.lock_step:
                    self._frame_waiting = t
            if s.publish_ground_truth and t + 1e-9 >= self._next_truth:
                self._publish_ground_truth()
                self._next_truth += self._truth_period
        if s.real_time_factor > 0 and not s.lock_step and target - world.sim_time > 1.0:
            # far behind (e.g. paused in a debugger): do not try to catch up in a burst
            self._sim_start = world.sim_time
            self._wall_start = time.monotonic()

    def _report(self):
        wall, sim = time.monotonic(), self.world.sim_time
        w0, s0 = self._report_mark
        self._report_mark = (wall, sim)
        if wall > w0:
            self.get_logger().info(f'sim time {sim:.1f} s, real-time factor {(sim - s0) / (wall - w0):.2f}, '
                                   f'{self.frames_published} frames')

    # ------------------------------------------------------------------ publishing
    def _publish_clock(self):
        msg = ClockMsg()
        msg.clock = conversions.seconds_to_stamp(self.world.sim_time)
        self._clock_pub.publish(msg)

    def _publish_joint_state(self):
        world = self.world
        self._joint_pub.publish(conversions.joint_state_message(
            self.joint_names, world.joint_positions(), world.joint_velocities(), world.sim_time))

    def _publish_frame(self):
        frame = self.world.render(0)
        camera = self.world.cameras[0]
        depth = frame.depth_m
        encoding = self.settings.depth_encoding
        image = Image()
        image.header = conversions.header(frame.stamp, camera.frame_id)
        image.height, image.width = int(depth.shape[0]), int(depth.shape[1])
        image.encoding = encoding
        image.is_bigendian = 0
        if encoding == '16UC1':
            image.step = image.width * 2
            image.data = frame.depth_mm.astype('<u2').tobytes()
        else:
            image.step = image.width * 4
            image.data = depth.astype('<f4').tobytes()
        self._image_pub.publish(image)
        self._info_pub.publish(conversions.camera_info_message(self._intrinsics, frame.stamp, camera.frame_id))
        self.frames_published += 1

    def _publish_ground_truth(self):
        world = self.world
        frame = self.settings.world_frame
        from mvee_avoidance.sim.ground_truth import true_clearance
        truth = true_clearance(world)
        n = len(self.model.segment_radii)
        clearance = np.full(n, np.inf)
        robot = np.zeros((n, 3))
        person = np.zeros((n, 3))
        for row, link in enumerate(truth.link_indices):
            segment = self._segment_of_link.get(link)
            if segment is None or truth.distance.shape[1] == 0:
                continue
            column = int(np.argmin(truth.distance[row]))
            if truth.distance[row, column] < clearance[segment]:
                clearance[segment] = truth.distance[row, column]
                robot[segment] = truth.arm_points[row, column]
                person[segment] = truth.person_points[row, column]
        self._truth_pub.publish(conversions.segment_distances_message(clearance, robot, person, world.sim_time, frame))
        if self._people_pub.get_subscription_count() == 0:
            return      # a MarkerArray for RViz or a recorder only: not built for nobody
        capsules = [person.capsules_at(world.sim_time) for person in world.people]
        if capsules:
            primitives = PrimitiveSet(
                capsule_a=np.vstack([c.a for c in capsules]), capsule_b=np.vstack([c.b for c in capsules]),
                capsule_radius=np.concatenate([c.radius for c in capsules]),
                obstacle_id=np.concatenate([np.full(len(c.radius), k) for k, c in enumerate(capsules)]))
            self._people_pub.publish(conversions.primitives_to_marker_array(primitives, world.sim_time, frame))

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
