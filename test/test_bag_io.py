"""bag_io: rclpy messages round-trip through an mcap rosbag2, and rosbags' own writer is read."""
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, JointState

from mvee_avoidance.ros import conversions
from mvee_avoidance.bag_io import BagWriter, bag_topics, message_class, read_bag


def test_round_trip_preserves_messages(tmp_path):
    depth = np.random.default_rng(0).uniform(0.5, 4.0, size=(12, 16))
    image = conversions.array_to_depth_image(depth, '16UC1', 1.25, 'camera')
    joints = conversions.joint_state_message([f'joint{i}' for i in range(1, 8)],
                                             np.arange(7) * 0.1, seconds=1.5)
    with BagWriter(tmp_path / 'bag') as writer:
        writer.write('camera/depth/image_raw', image, 1_250_000_000)
        writer.write('joint_states', joints, 1_500_000_000)
    assert bag_topics(tmp_path / 'bag') == {'camera/depth/image_raw': ('sensor_msgs/msg/Image', 1),
                                            'joint_states': ('sensor_msgs/msg/JointState', 1)}
    messages = list(read_bag(tmp_path / 'bag'))
    assert [m.topic for m in messages] == ['camera/depth/image_raw', 'joint_states']
    assert isinstance(messages[0].message, Image) and isinstance(messages[1].message, JointState)
    back = conversions.depth_image_to_array(messages[0].message)
    np.testing.assert_allclose(back, depth, atol=0.5e-3 + 1e-6)
    assert list(messages[1].message.position) == pytest.approx(list(np.arange(7) * 0.1))
    assert messages[1].timestamp_ns == 1_500_000_000
    with pytest.raises(ValueError, match='already exists'):
        BagWriter(tmp_path / 'bag')


def test_reads_a_bag_written_by_rosbags_itself(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    Img = store.types['sensor_msgs/msg/Image']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    data = np.arange(6, dtype='<u2') + 1000
    msg = Img(header=Header(stamp=Time(sec=3, nanosec=5), frame_id='cam'), height=2, width=3,
              encoding='16UC1', is_bigendian=0, step=6, data=data.view(np.uint8))
    with Writer(tmp_path / 'other', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('camera/depth/image_raw', Img.__msgtype__,
                                           typestore=store)
        writer.write(connection, 3_000_000_005, store.serialize_cdr(msg, Img.__msgtype__))
    (message,) = list(read_bag(tmp_path / 'other'))
    depth = conversions.depth_image_to_array(message.message)
    np.testing.assert_allclose(depth.ravel(), (np.arange(6) + 1000) / 1000.0, rtol=1e-6)
    assert message.message.header.frame_id == 'cam' and message.message.header.stamp.nanosec == 5


def test_unknown_types_and_missing_bags_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match='not importable'):
        message_class('no_such_pkg/msg/Thing')
    with pytest.raises(ValueError, match='no bag'):
        list(read_bag(tmp_path / 'missing'))
