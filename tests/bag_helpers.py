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


#: A skid-steer's four wheels in one JointState, by joint name; the mapping names them per side.
JOINTS = ["front_left_wheel", "front_right_wheel", "rear_left_wheel", "rear_right_wheel"]
WHEELS_TOML = f"""
[log]
time = "header"
clock = "/imu/data"
wheel_radius = {RADIUS}

[channels]
current_left = ["/joint_states:effort[front_left_wheel]", "/joint_states:effort[rear_left_wheel]"]
current_right = ["/joint_states:effort[front_right_wheel]", "/joint_states:effort[rear_right_wheel]"]
wheel_speed = "/joint_states:velocity[front_left_wheel]"
accel_x = "/imu/data:linear_acceleration.x"
accel_z = "/imu/data:linear_acceleration.z"
gyro_y = "/imu/data:angular_velocity.y"
ground_speed = "/odom:twist.twist.linear.x"
"""


def skid_steer(seconds: float = 6.0, seed: int = 0) -> dict[str, list[tuple[float, object]]]:
    """:func:`drive`'s IMU and odometry with a skid-steer's four wheels on ``/joint_states`` (50 Hz), each its own
    effort, in an order that changes from message to message (read by joint name): the rear wheels dig in as the
    slip grows, the front ones less."""
    topics = drive(seconds, seed)
    rng = np.random.default_rng(seed + 100)
    slip = lambda t: np.clip(0.5 + 0.45 * np.sin(2 * np.pi * t / seconds + seed), 0, 1)  # noqa: E731
    joints = []
    for k, t in enumerate(np.arange(0.0, seconds, 1 / 50)):
        s = slip(t)
        effort = {"front_left_wheel": 4 + 6 * s, "front_right_wheel": 4 + 5 * s}
        effort |= {"rear_left_wheel": 5 + 25 * s, "rear_right_wheel": 5 + 22 * s}
        order = JOINTS[k % 4 :] + JOINTS[: k % 4]
        joints.append(
            (
                t,
                T["sensor_msgs/msg/JointState"](
                    header=_header(t),
                    name=order,
                    position=np.zeros(4),
                    velocity=np.array([2.0 + 0.01 * rng.standard_normal() for _ in order]),
                    effort=np.array([effort[j] + 0.5 * rng.standard_normal() for j in order]),
                ),
            )
        )
    return {"/imu/data": topics["/imu/data"], "/joint_states": joints, "/odom": topics["/odom"]}
