"""
Frames of a replayed bag that a live perception_node processes (benchmark).

How many frames of a replayed bag a live perception_node processes (issue "Real time on real
sensor data": mvee_replay into perception_node lost most frames).

Writes (once, cached) a 30 Hz 640x480 16UC1 bag of the paper scenario from the simulator: depth
images, camera info and joint states at 480 Hz (every physics step), 98 frames by default. Then,
for each run, starts ``perception_node`` as its own process with the README's command
(``use_sim_time:=true``, the simulator's camera pose, every other parameter at its default),
then ``mvee_replay BAG --clock --rate R`` as another process, and counts here, by stamp, the
``mvee/obstacle_primitives`` messages (published with ``mvee/obstacles`` for every processed
frame; the cheaper of the two to read) perception published for the bag's frames. Prints the
count, the player's last line and perception's statistics lines and last /diagnostics status.

Usage::

    .venv/bin/python benchmarks/bench_replay.py [--rates 1 0] [--repeat N] [--frames 98]
        [--bag DIR] [--load N] [--no-profile] [--replay-arg=--no-wait-for-output]
        [--perception-arg=-p --perception-arg=image_reliability:=reliable]

``--load N`` starts N busy-looping processes (one per core is the "loaded" case) for the runs;
``--no-profile`` runs Fast DDS with its defaults instead of config/fastdds.xml;
``--replay-arg`` / ``--perception-arg`` pass arguments on (e.g. strict pacing, above).
Sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID.

Measured here (2 cores; README "Record and replay" has the table): before the issue 11-29 of
98 at --rate 1 and 0 at --rate 0; now 98 of 98 at both, also with --load 2.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 80))


def make_bag(path: Path, frames: int = 98, start_time: float = 23.0) -> Path:
    """Write a simulated recording like ``mvee_record`` of sim_node would (see the docstring)."""
    from sensor_msgs.msg import Image
    from mvee_avoidance.ros import conversions
    from mvee_avoidance.bag_io import BagWriter
    from mvee_avoidance.core.geometry.camera import CameraIntrinsics
    from mvee_avoidance.sim.config import load_sim_config
    from mvee_avoidance.sim.world import SimWorld
    config = load_sim_config(overrides={'physics': {'rate_hz': 480.0}})
    with SimWorld(config, start_time=start_time) as world, BagWriter(path) as writer:
        world.command_positions([0.6, 0.5, 0.0, -0.9, 0.3, 0.6, 0.0])
        camera = world.cameras[0]
        k = camera.intrinsics
        intrinsics = CameraIntrinsics(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        steps = int(round(world.rate_hz / camera.rate_hz))
        names = list(world.joint_names)
        for i in range(frames * steps):
            world.step(1)
            t = world.sim_time
            ns = int(round(t * 1e9))
            writer.write('/joint_states', conversions.joint_state_message(
                names, world.joint_positions(), world.joint_velocities(), t), ns)
            if (i + 1) % steps == 0:
                frame = world.render(0)
                image = Image(header=conversions.header(frame.stamp, camera.frame_id),
                              height=k.height,
                              width=k.width, encoding='16UC1', is_bigendian=0, step=k.width * 2)
                image.data = frame.depth_mm.astype('<u2').tobytes()
                writer.write('/camera/depth/image_raw', image, ns)
                writer.write('/camera/depth/camera_info',
                             conversions.camera_info_message(intrinsics, frame.stamp,
                                                             camera.frame_id), ns)
    return path


def frame_stamps(path: Path) -> list:
    from mvee_avoidance.bag_io import read_bag
    out = []
    for m in read_bag(path, ['/camera/depth/image_raw']):
        s = m.message.header.stamp
        out.append(int(s.sec) * 1_000_000_000 + int(s.nanosec))
    return out


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a live process (0 when gone)."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run(bag: Path, rate: float, perception_args=(), replay_args=(), quiet_s: float = 3.0,
        perception_script=None) -> dict:
    """One live run: perception_node and mvee_replay as processes; outputs counted here."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2
    from mvee_avoidance.tools.process_bag import simulator_camera_pose

    stamps = frame_stamps(bag)
    position, orientation = simulator_camera_pose()
    fmt = lambda v: '[' + ', '.join(f'{x:.9g}' for x in v) + ']'  # noqa: E731
    entry = [str(perception_script)] if perception_script \
        else ['-m', 'mvee_avoidance.nodes.perception_node']
    perception_cmd = [sys.executable, *entry, '--ros-args',
                      '-p', 'use_sim_time:=true', '-p', f'camera_position:={fmt(position)}',
                      '-p', f'camera_orientation:={fmt(orientation)}', *perception_args]
    replay_cmd = [sys.executable, '-m', 'mvee_avoidance.tools.replay', str(bag), '--clock',
                  '--rate', f'{rate:g}', *replay_args]
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_replay_counter', context=context)
    got, diagnostics = {}, []
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PointCloud2, 'mvee/obstacle_primitives',
                             lambda m: got.setdefault(int(m.header.stamp.sec) * 1_000_000_000
                                                      + int(m.header.stamp.nanosec),
                                                      time.monotonic()), deep)
    node.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, deep)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    log_dir = Path(tempfile.mkdtemp(prefix='bench_replay_'))
    perception_log = open(log_dir / 'perception.log', 'w')
    perception = subprocess.Popen(perception_cmd, stdout=perception_log, stderr=subprocess.STDOUT,
                                  cwd=ROOT)
    replay = None
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline \
                and 'waiting for camera_info' not in (log_dir / 'perception.log').read_text():
            executor.spin_once(timeout_sec=0.05)
        while time.monotonic() < deadline \
                and node.count_publishers('mvee/obstacle_primitives') < 1:
            executor.spin_once(timeout_sec=0.05)
        started = time.monotonic()
        replay = subprocess.Popen(replay_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, cwd=ROOT)
        while replay.poll() is None and time.monotonic() - started < 600:
            executor.spin_once(timeout_sec=0.05)
        replay_cpu = _cpu_seconds(replay.pid)
        replay_out = replay.communicate(timeout=30)[0]
        replay_wall = time.monotonic() - started
        quiet_end = time.monotonic() + quiet_s
        while time.monotonic() < quiet_end:
            executor.spin_once(timeout_sec=0.05)
        perception_cpu = _cpu_seconds(perception.pid)
    finally:
        if replay is not None and replay.poll() is None:
            replay.kill()
        perception.send_signal(2)
        try:
            perception.wait(timeout=20)
        except subprocess.TimeoutExpired:
            perception.kill()
        perception_log.close()
        node.destroy_node()
        executor.shutdown()
        context.try_shutdown()
    wanted = set(stamps)
    processed = sorted(set(got) & wanted)
    return dict(rate=rate, frames=len(stamps), processed=len(processed), replay_wall=replay_wall,
                cpu=dict(replay=replay_cpu, perception=perception_cpu, here=time.process_time()),
                replay_out=replay_out.strip().splitlines()[-3:],
                perception_log=[line
                                for line in (log_dir / 'perception.log').read_text().splitlines()
                                if 'frames' in line or 'drop' in line or 'lost' in line][-6:],
                diagnostics=diagnostics[-1] if diagnostics else None, log_dir=str(log_dir))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[1.0, 0.0])
    parser.add_argument('--frames', type=int, default=98)
    parser.add_argument('--bag', type=Path,
                        default=Path(tempfile.gettempdir()) / 'mvee_bench_replay_bag')
    parser.add_argument('--perception-arg', action='append', default=[], dest='perception_args')
    parser.add_argument('--replay-arg', action='append', default=[], dest='replay_args')
    parser.add_argument('--load', type=int, default=0,
                        help='busy-looping processes during the runs')
    parser.add_argument('--repeat', type=int, default=1)
    parser.add_argument('--perception-script',
                        help='run this script instead of perception_node (probes)')
    parser.add_argument('--no-profile', action='store_true',
                        help='run without the Fast DDS profile')
    options = parser.parse_args(argv)
    if options.no_profile:   # set and empty: ros.qos then leaves Fast DDS at its defaults
        for key in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
            os.environ[key] = ''
    else:
        profile = ROOT / 'config' / 'fastdds.xml'
        if profile.is_file():
            os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(profile))
            os.environ.setdefault('FASTDDS_DEFAULT_PROFILES_FILE',
                                  os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'])
    print('profile:', os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') or '(none)', flush=True)
    bag = options.bag
    if not bag.exists():
        print(f'writing {bag} ...', flush=True)
        make_bag(bag, options.frames)
    load = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(options.load)]
    try:
        for _ in range(options.repeat):
            for rate in options.rates:
                result = run(bag, rate, options.perception_args, options.replay_args,
                             perception_script=options.perception_script)
                print(f"rate {rate:g}: {result['processed']} of {result['frames']} frames "
                      "processed "
                      f"(replay {result['replay_wall']:.1f} s), load {options.load}; CPU s: "
                      + ', '.join(f'{k} {v:.1f}' for k, v in result['cpu'].items()), flush=True)
                for line in result['replay_out'] + result['perception_log']:
                    print('   ', line)
                if result['diagnostics'] is not None:
                    for status in result['diagnostics'].status:
                        print('    diagnostics:', status.message,
                              {kv.key: kv.value for kv in status.values})
    finally:
        for process in load:
            process.kill()
            process.wait()


if __name__ == '__main__':
    main()
