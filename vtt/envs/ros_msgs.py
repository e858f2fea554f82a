"""CDR encoding and decoding of the ROS 2 messages the real-robot env speaks.

The robot side is ROS 2; its messages reach us as the same CDR bytes that travel on DDS
(zenoh-bridge-ros2dds and rmw_zenoh forward them untouched). The `rosbags` package does the
CDR (de)serialisation from its built-in ROS 2 Humble type store, so no ROS install is needed.
This module only converts between those messages and plain numpy values:

    sensor_msgs/msg/Image            <-> Image(rgb HxWx3 uint8, stamp, frame_id)
    geometry_msgs/msg/WrenchStamped  <-> Wrench(values (6,) float64 [fx fy fz tx ty tz], ...)
    geometry_msgs/msg/PoseStamped    <-> Pose(position (3,), orientation (4,) xyzw, ...)

Stamps are float seconds here (ROS: int32 sec + uint32 nanosec). No zenoh in this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

IMAGE = "sensor_msgs/msg/Image"
WRENCH = "geometry_msgs/msg/WrenchStamped"
POSE = "geometry_msgs/msg/PoseStamped"

# Colour encodings we accept from a camera, with (channels, channel order to get RGB).
IMAGE_ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)),
                   "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0))}


class RosMessageError(ValueError):
    """A payload that is not the expected ROS 2 message, or one we cannot use."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@dataclass
class Image:
    rgb: np.ndarray  # (H, W, 3) uint8, RGB order
    stamp: float  # seconds
    frame_id: str = ""


@dataclass
class Wrench:
    values: np.ndarray  # (6,) float64: force x,y,z (N), torque x,y,z (Nm)
    stamp: float
    frame_id: str = ""


@dataclass
class Pose:
    position: np.ndarray  # (3,) float64, metres
    orientation: np.ndarray  # (4,) float64 quaternion x, y, z, w
    stamp: float
    frame_id: str = ""


def _header(stamp: float, frame_id: str):
    if not math.isfinite(stamp) or stamp < 0:
        raise ValueError(f"stamp must be a finite non-negative time in seconds, got {stamp!r}")
    ts = typestore()
    sec = int(stamp)
    nanosec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
    time = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
    return ts.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _deserialize(payload: bytes | memoryview, typename: str):
    try:
        return typestore().deserialize_cdr(payload, typename)
    except Exception as exc:  # rosbags raises several kinds; one clear error for callers
        raise RosMessageError(f"payload of {len(payload)} bytes is not a CDR {typename}: {exc}") from exc


def encode_image(rgb: np.ndarray, stamp: float, frame_id: str = "", encoding: str = "rgb8") -> bytes:
    """An (H, W, 3) uint8 RGB array as a CDR sensor_msgs/msg/Image in `encoding` (rgb8/bgr8)."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"encoding must be 'rgb8' or 'bgr8', got {encoding!r}")
    pixels = rgb if encoding == "rgb8" else rgb[:, :, ::-1]
    h, w, _ = pixels.shape
    ts = typestore()
    msg = ts.types[IMAGE](header=_header(stamp, frame_id), height=h, width=w, encoding=encoding,
                          is_bigendian=0, step=w * 3,
                          data=np.ascontiguousarray(pixels).reshape(-1))
    return bytes(ts.serialize_cdr(msg, IMAGE))


def decode_image(payload: bytes | memoryview) -> Image:
    """A CDR sensor_msgs/msg/Image (rgb8, bgr8, rgba8, bgra8; rows may be padded) as RGB."""
    msg = _deserialize(payload, IMAGE)
    if msg.encoding not in IMAGE_ENCODINGS:
        raise RosMessageError(
            f"image encoding {msg.encoding!r} is not supported; use one of {sorted(IMAGE_ENCODINGS)}")
    channels, order = IMAGE_ENCODINGS[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h == 0 or w == 0 or step < w * channels or len(msg.data) < h * step:
        raise RosMessageError(
            f"image {w}x{h} {msg.encoding} with step {step} does not fit its {len(msg.data)} bytes")
    rows = np.asarray(msg.data, dtype=np.uint8)[: h * step].reshape(h, step)
    pixels = rows[:, : w * channels].reshape(h, w, channels)
    rgb = np.ascontiguousarray(pixels[:, :, list(order)])
    return Image(rgb=rgb, stamp=_stamp(msg.header), frame_id=msg.header.frame_id)


def encode_wrench(values, stamp: float, frame_id: str = "") -> bytes:
    """Six numbers [fx fy fz tx ty tz] as a CDR geometry_msgs/msg/WrenchStamped."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"wrench must have 6 values (force xyz, torque xyz), got {v.shape}")
    ts = typestore()
    vec = ts.types["geometry_msgs/msg/Vector3"]
    wrench = ts.types["geometry_msgs/msg/Wrench"](force=vec(x=v[0], y=v[1], z=v[2]),
                                                   torque=vec(x=v[3], y=v[4], z=v[5]))
    msg = ts.types[WRENCH](header=_header(stamp, frame_id), wrench=wrench)
    return bytes(ts.serialize_cdr(msg, WRENCH))


def decode_wrench(payload: bytes | memoryview) -> Wrench:
    msg = _deserialize(payload, WRENCH)
    f, t = msg.wrench.force, msg.wrench.torque
    values = np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=np.float64)
    return Wrench(values=values, stamp=_stamp(msg.header), frame_id=msg.header.frame_id)


def encode_pose(position, orientation, stamp: float, frame_id: str = "") -> bytes:
    """Position (3,) metres and quaternion (4,) x,y,z,w as a CDR geometry_msgs/msg/PoseStamped."""
    p = np.asarray(position, dtype=np.float64).reshape(-1)
    q = np.asarray(orientation, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or q.shape != (4,):
        raise ValueError(f"pose needs position (3,) and quaternion (4,), got {p.shape}, {q.shape}")
    ts = typestore()
    pose = ts.types["geometry_msgs/msg/Pose"](
        position=ts.types["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=ts.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    msg = ts.types[POSE](header=_header(stamp, frame_id), pose=pose)
    return bytes(ts.serialize_cdr(msg, POSE))


def decode_pose(payload: bytes | memoryview) -> Pose:
    msg = _deserialize(payload, POSE)
    p, q = msg.pose.position, msg.pose.orientation
    return Pose(position=np.array([p.x, p.y, p.z], dtype=np.float64),
                orientation=np.array([q.x, q.y, q.z, q.w], dtype=np.float64),
                stamp=_stamp(msg.header), frame_id=msg.header.frame_id)


DECODERS = {IMAGE: decode_image, WRENCH: decode_wrench, POSE: decode_pose}
