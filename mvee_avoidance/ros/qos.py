"""
QoS profiles, the package's Fast DDS profile, and taking what waits in a queue.

QoS profiles by kind of data, the package's Fast DDS profile, and taking what waits in a
subscription's queue.

QoS (DESIGN.md conventions): images use the sensor-data profile (best effort, keep last 5);
commands and state are reliable with a short queue; latched data (the goal, camera info) is
TRANSIENT_LOCAL depth 1 so a late subscriber still gets the last one.

Importing this module points Fast DDS at the package's profile (config/fastdds.xml: a
shared-memory segment large enough for depth images; see the file for the measurements) unless
FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set already. Every node and
tool imports it (through nodes/run.py) before creating a participant, and processes they start
inherit the setting.
"""
from __future__ import annotations

import os

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

#: The environment variables Fast DDS reads its default XML profile from (2.x, 3.x).
DDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def package_dds_profile():
    """Path of config/fastdds.xml (source tree or colcon install), or None when not found."""
    from mvee_avoidance import package_file
    try:
        return package_file('config', 'fastdds.xml')
    except FileNotFoundError:
        return None


def use_package_dds_profile(environ=None):
    """
    Point Fast DDS at config/fastdds.xml unless the user chose a profile (or none).

    Sets both :data:`DDS_PROFILE_VARIABLES` in ``environ`` (default ``os.environ``) when
    neither is set; has to happen before the process creates its first DDS participant
    (``rclpy.init``). Returns the profile in effect (the user's, the package's, or None).
    """
    environ = os.environ if environ is None else environ
    for name in DDS_PROFILE_VARIABLES:
        if name in environ:
            return environ[name] or None
    profile = package_dds_profile()
    if profile is None:
        return None
    for name in DDS_PROFILE_VARIABLES:
        environ[name] = str(profile)
    return str(profile)


use_package_dds_profile()

SENSOR_QOS = qos_profile_sensor_data
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                         reliability=ReliabilityPolicy.RELIABLE)
#: What the simulator publishes images with: reliable, so that a reliable subscriber loses none
#: (measured here: best-effort 640x480 depth over Fast DDS on one machine lost ~30% of the frames);
#: best-effort subscribers (the sensor-data profile, as for a real camera) still match it.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2,
                       reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A state subscription that must not lose messages while its node is busy with a frame:
#: joint states at up to 1 kHz over a 100 ms frame (STATE_QOS's 10 overwrote all but the
#: newest 10, and the self-filter then lacked the joint state at the image time).
STATE_INTAKE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.RELIABLE)
#: Queue of an image subscription that takes every waiting frame and keeps the newest: deep
#: enough that frames arriving during a slow frame are counted (superseded) rather than
#: overwritten unseen in the middleware.
IMAGE_INTAKE_DEPTH = 10


def image_intake_qos(reliable: bool) -> QoSProfile:
    """Image subscription QoS: keep last :data:`IMAGE_INTAKE_DEPTH`, best effort or reliable."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_INTAKE_DEPTH,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT))


def take_waiting(subscription, limit: int = 1000) -> list:
    """
    Return the messages already waiting in ``subscription``'s queue, taken now, oldest first.

    A callback uses it to see everything that arrived while its node was busy (rclpy's
    executor hands over one message per subscription per wait): the newest frame, or every
    joint state. At most ``limit`` messages.
    """
    taken = []
    while len(taken) < limit:
        with subscription.handle:
            message_info = subscription.handle.take_message(subscription.msg_type,
                                                            subscription.raw)
        if message_info is None:
            break
        taken.append(message_info[0])
    return taken
