"""CDR round trips of the robot's ROS 2 messages against rosbags, and the DDS byte layout."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from vtt.envs import ros_msgs

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _header(sec, nanosec, frame):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                    frame_id=frame)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_image_encode_then_rosbags_deserialize(encoding):
    rgb = np.random.default_rng(0).integers(0, 256, (6, 10, 3), dtype=np.uint8)
    payload = ros_msgs.encode_image(rgb, 12.25, "cam", encoding)
    msg = TS.deserialize_cdr(payload, "sensor_msgs/msg/Image")
    assert (msg.height, msg.width, msg.encoding, msg.step) == (6, 10, encoding, 30)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (12, 250_000_000, "cam")
    pixels = np.asarray(msg.data).reshape(6, 10, 3)
    np.testing.assert_array_equal(pixels if encoding == "rgb8" else pixels[:, :, ::-1], rgb)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_rosbags_image_with_row_padding_decodes(encoding):
    rng = np.random.default_rng(1)
    h, w, c = 5, 7, 4 if encoding.endswith("a8") else 3
    step = w * c + 3  # padded rows, as some drivers send
    rows = rng.integers(0, 256, (h, step), dtype=np.uint8)
    msg = T["sensor_msgs/msg/Image"](header=_header(3, 5, "cam"), height=h, width=w,
                                     encoding=encoding, is_bigendian=0, step=step,
                                     data=rows.reshape(-1))
    img = ros_msgs.decode_image(TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    pixels = rows[:, : w * c].reshape(h, w, c)[:, :, :3]
    expected = pixels if encoding.startswith("rgb") else pixels[:, :, ::-1]
    np.testing.assert_array_equal(img.rgb, expected)
    assert img.stamp == pytest.approx(3 + 5e-9) and img.frame_id == "cam"


def test_image_rejects_unsupported_encoding_and_garbage():
    msg = T["sensor_msgs/msg/Image"](header=_header(0, 0, ""), height=2, width=2, encoding="mono8",
                                     is_bigendian=0, step=2, data=np.zeros(4, np.uint8))
    with pytest.raises(ros_msgs.RosMessageError, match="mono8"):
        ros_msgs.decode_image(TS.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    with pytest.raises(ros_msgs.RosMessageError):
        ros_msgs.decode_image(b"\x00\x01\x00\x00\x01")
    with pytest.raises(ValueError, match="uint8"):
        ros_msgs.encode_image(np.zeros((4, 4, 3), np.float32), 0.0)


def test_wrench_round_trips_both_ways():
    values = np.array([1.5, -2.0, 9.81, 0.1, -0.2, 0.3])
    msg = TS.deserialize_cdr(ros_msgs.encode_wrench(values, 7.5, "ft"),
                             "geometry_msgs/msg/WrenchStamped")
    f, t = msg.wrench.force, msg.wrench.torque
    assert [f.x, f.y, f.z, t.x, t.y, t.z] == values.tolist()
    assert msg.header.frame_id == "ft" and msg.header.stamp.sec == 7
    vec = T["geometry_msgs/msg/Vector3"]
    theirs = T["geometry_msgs/msg/WrenchStamped"](
        header=_header(4, 1, "x"),
        wrench=T["geometry_msgs/msg/Wrench"](force=vec(x=1.0, y=2.0, z=3.0),
                                             torque=vec(x=4.0, y=5.0, z=6.0)))
    mine = ros_msgs.decode_wrench(TS.serialize_cdr(theirs, "geometry_msgs/msg/WrenchStamped"))
    np.testing.assert_array_equal(mine.values, [1, 2, 3, 4, 5, 6])
    assert mine.frame_id == "x"


def test_pose_round_trips_both_ways():
    payload = ros_msgs.encode_pose([0.5, -0.1, 0.2], [1.0, 0.0, 0.0, 0.0], 100.000001, "panda_link0")
    msg = TS.deserialize_cdr(payload, "geometry_msgs/msg/PoseStamped")
    p, q = msg.pose.position, msg.pose.orientation
    assert [p.x, p.y, p.z, q.x, q.y, q.z, q.w] == [0.5, -0.1, 0.2, 1.0, 0.0, 0.0, 0.0]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (100, 1000)
    theirs = T["geometry_msgs/msg/PoseStamped"](
        header=_header(9, 0, "w"),
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](
                                             x=0.0, y=0.0, z=0.6, w=0.8)))
    mine = ros_msgs.decode_pose(TS.serialize_cdr(theirs, "geometry_msgs/msg/PoseStamped"))
    np.testing.assert_array_equal(mine.position, [1, 2, 3])
    np.testing.assert_array_equal(mine.orientation, [0, 0, 0.6, 0.8])
    assert mine.stamp == 9.0


def test_pose_bytes_are_the_dds_wire_layout():
    """CDR little-endian: encapsulation 00 01 00 00, header, string with NUL, 8-aligned doubles."""
    payload = ros_msgs.encode_pose([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], 5.5, "base")
    assert payload[:4] == b"\x00\x01\x00\x00"
    body = payload[4:]
    sec, nanosec, strlen = struct.unpack_from("<iII", body, 0)
    assert (sec, nanosec, strlen) == (5, 500_000_000, 5)
    assert body[12:17] == b"base\x00"
    assert struct.unpack_from("<7d", body, 24) == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)
    assert len(payload) == 4 + 24 + 56


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="6 values"):
        ros_msgs.encode_wrench([1, 2, 3], 0.0)
    with pytest.raises(ValueError, match="quaternion"):
        ros_msgs.encode_pose([0, 0, 0], [0, 0, 1], 0.0)
    with pytest.raises(ValueError, match="stamp"):
        ros_msgs.encode_pose([0, 0, 0], [0, 0, 0, 1], float("nan"))
    with pytest.raises(ros_msgs.RosMessageError, match="PoseStamped"):
        ros_msgs.decode_pose(ros_msgs.encode_wrench(np.zeros(6), 0.0)[:20])
