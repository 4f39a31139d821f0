"""The node of a motion model (slip ahead): each command on ``cmd_vel`` (``geometry_msgs/Twist``), held for the
model's horizon from the robot's state (the wheel speeds of ``joint_states``, the yaw rate and forward acceleration
of ``imu``), answered with where it takes the robot:

- ``~/end_pose`` (``geometry_msgs/PoseWithCovarianceStamped``, in ``frame_id``, the robot's frame when the command
  came): the predicted pose at the horizon's end; its covariance the 90 % interval's, as a Gaussian's (each
  half-width / 1.645: x, y rotated from the end pose's forward and lateral axes, yaw);
- ``~/slip`` (``geometry_msgs/Vector3Stamped``): the mean body slip over the horizon, the ideal drive of the command
  minus the predicted velocity (x, y [m/s], z: yaw rate [rad/s]).

``terrain`` (a parameter, set while running) tells the model the ground; empty: not told. The wheel speeds are the
mean velocity of the joints whose names hold ``left_joint`` and ``right_joint``. A command before any wheel speed
is skipped and counted; remap the topics to the robot's as any ROS node's (``-r cmd_vel:=/warthog/cmd_vel``)."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, Vector3Stamped
from sensor_msgs.msg import Imu, JointState

from .answering import AnsweringNode

CMD, WHEELS, IMU = "cmd_vel", "joint_states", "imu"
#: A 90 % two-sided interval's half-width in standard deviations of a Gaussian.
Z90 = 1.645


class MotionNode(AnsweringNode):
    """Answers each command as it comes (see the module's text)."""

    LIVE = {**AnsweringNode.LIVE, "terrain": ("", None, "")}

    def __init__(self, model: Path, answerer, study: str, sha: str, defaults: dict):
        self.answerer, self.skips = answerer, Counter()
        self.wheels, self.gyro_z, self.accel_x = None, 0.0, 0.0
        super().__init__(model, study, sha, [CMD, WHEELS, IMU], defaults)
        self.frame_id = self.declare_parameter("frame_id", "base_link").value
        self.left = self.declare_parameter("left_joint", "left").value
        self.right = self.declare_parameter("right_joint", "right").value
        answerer.answer(0.0, 0.0, 0.0, 0.0)  # the first answer's start-up, paid now
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, "~/end_pose", self.answer_qos)
        self.pub_slip = self.create_publisher(Vector3Stamped, "~/slip", self.answer_qos)
        self.create_subscription(Twist, CMD, self._on_command, self.qos)
        self.create_subscription(JointState, WHEELS, self._on_wheels, self.qos)
        self.create_subscription(Imu, IMU, self._on_imu, self.qos)
        self.get_logger().info(
            f"{study} model {self.model.name} ({sha[:12]}): commands on {self.resolve_topic_name(CMD)}, held "
            f"{answerer.steps * answerer.dt:g} s from the state on {self.resolve_topic_name(WHEELS)} and "
            f"{self.resolve_topic_name(IMU)}; end poses on ~/end_pose, slip on ~/slip; terrain "
            f"{self.terrain or 'not told'} (of {', '.join(answerer.terrains)}); answering on {answerer.runtime}"
            + (f" ({answerer.compile_note})" if answerer.compile_note else "")
        )

    def answers_classes(self) -> bool:
        return False

    def skipped(self) -> dict[str, int]:
        return dict(self.skips)

    def _on_wheels(self, msg) -> None:
        self.received(WHEELS)
        sides = []
        for key in (self.left, self.right):
            v = [vel for name, vel in zip(msg.name, msg.velocity) if key in name and math.isfinite(vel)]
            sides.append(float(np.mean(v)) if v else None)
        if None not in sides:
            self.wheels = tuple(sides)

    def _on_imu(self, msg) -> None:
        self.received(IMU)
        self.gyro_z, self.accel_x = float(msg.angular_velocity.z), float(msg.linear_acceleration.x)

    def _on_command(self, msg) -> None:
        self.received(CMD)
        arrived_ns = time.time_ns()
        if self.wheels is None:
            self.skips["no_wheel_state"] += 1
            self.period_skipped += 1
            return
        est = self.answerer
        left, right = est.twist_to_wheels(float(msg.linear.x), float(msg.angular.z))
        a = est.answer(left, right, *self.wheels, self.gyro_z, self.accel_x, terrain=self.terrain or None)
        stamp = self.get_clock().now().to_msg()
        pose = PoseWithCovarianceStamped()
        pose.header.stamp, pose.header.frame_id = stamp, self.frame_id
        x, y, yaw = (float(v) for v in a.end)
        pose.pose.pose.position.x, pose.pose.pose.position.y = x, y
        pose.pose.pose.orientation.z, pose.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        sd = a.half_widths / Z90
        if np.isfinite(sd).all():
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s], [s, c]])
            xy = rot @ np.diag(sd[:2] ** 2) @ rot.T
            cov = np.zeros((6, 6))
            cov[:2, :2], cov[5, 5] = xy, sd[2] ** 2
            pose.pose.covariance = [float(v) for v in cov.ravel()]
        self.pub_pose.publish(pose)
        slip = Vector3Stamped()
        slip.header.stamp, slip.header.frame_id = stamp, self.frame_id
        slip.vector.x, slip.vector.y, slip.vector.z = (float(v) for v in a.slip)
        self.pub_slip.publish(slip)
        self.count_answer("", arrived_ns)
