"""ROS 2 bags written with rosbags' own writer (SQLite3 and MCAP storage, standard sensor_msgs/Imu,
sensor_msgs/JointState and nav_msgs/Odometry at different rates): what the bag reader's and the ROS node's tests
drive."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
RADIUS = 0.25
TOML = f"""
[log]
time = "header"
wheel_radius = {RADIUS}

[channels]
torque = "/wheel/state:effort[0]"
wheel_speed = "/wheel/state:velocity[0]"
accel_x = "/imu/data:linear_acceleration.x"
accel_z = "/imu/data:linear_acceleration.z"
gyro_y = "/imu/data:angular_velocity.y"
ground_speed = "/odom:twist.twist.linear.x"
"""
LATENCY = 0.004  # s: a message is received this long after its header stamp


def _header(t: float):
    sec = int(np.floor(t))
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))), frame_id="base_link"
    )


def _vec(x=0.0, y=0.0, z=0.0):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def drive(seconds: float = 8.0, seed: int = 0) -> dict[str, list[tuple[float, object]]]:
    """A wheel whose slip swings between low and high: the IMU at 200 Hz, the wheel's joint state at 50 Hz, odometry
    (the ground truth) at 20 Hz; torque and vibration grow with slip."""
    rng = np.random.default_rng(seed)
    slip = lambda t: np.clip(0.5 + 0.45 * np.sin(2 * np.pi * t / seconds + seed), 0, 1)  # noqa: E731
    omega = 2.0
    quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    imu, joints, odom = [], [], []
    for t in np.arange(0.0, seconds, 1 / 200) + 0.0013:
        vib = 0.2 + 2.0 * slip(t)
        imu.append(
            (
                t,
                T["sensor_msgs/msg/Imu"](
                    header=_header(t),
                    orientation=quat,
                    orientation_covariance=np.zeros(9),
                    angular_velocity=_vec(0, 0.5 * vib * rng.standard_normal(), 0),
                    angular_velocity_covariance=np.zeros(9),
                    linear_acceleration=_vec(vib * rng.standard_normal(), 0, 9.81 + vib * rng.standard_normal()),
                    linear_acceleration_covariance=np.zeros(9),
                ),
            )
        )
    for t in np.arange(0.0, seconds, 1 / 50):
        joints.append(
            (
                t,
                T["sensor_msgs/msg/JointState"](
                    header=_header(t),
                    name=["wheel"],
                    position=np.array([omega * t]),
                    velocity=np.array([omega + 0.01 * rng.standard_normal()]),
                    effort=np.array([5 + 20 * slip(t) + rng.standard_normal()]),
                ),
            )
        )
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0), orientation=quat),
        covariance=np.zeros(36),
    )
    for t in np.arange(0.0, seconds, 1 / 20) + 0.002:
        twist = T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec(omega * RADIUS * (1 - slip(t))), angular=_vec()),
            covariance=np.zeros(36),
        )
        odom.append(
            (t, T["nav_msgs/msg/Odometry"](header=_header(t), child_frame_id="base_link", pose=pose, twist=twist))
        )
    return {"/imu/data": imu, "/wheel/state": joints, "/odom": odom}


def write_bag(path: Path, topics: dict, storage=StoragePlugin.SQLITE3, raw: dict | None = None) -> Path:
    """A rosbag2 folder: each message received LATENCY after its stamp; ``raw`` topics take bytes as given."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        for topic, messages in topics.items():
            kind = messages[0][1].__msgtype__
            conn = w.add_connection(topic, kind, typestore=TS)
            for t, msg in messages:
                data = raw[topic](msg) if raw and topic in raw else TS.serialize_cdr(msg, kind)
                w.write(conn, int(round((t + LATENCY) * 1e9)), data)
    return path
