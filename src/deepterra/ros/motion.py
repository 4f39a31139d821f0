"""The node of a motion model (slip ahead): each command on ``cmd_vel`` (``geometry_msgs/Twist``), held for the
model's horizon from the robot's state (the wheel speeds of ``joint_states``, the yaw rate and forward acceleration
of ``imu``), answered with where it takes the robot:

- ``~/end_pose`` (``geometry_msgs/PoseWithCovarianceStamped``, in ``frame_id``, the robot's frame when the command
  came): the predicted pose at the horizon's end; its covariance the 90 % interval's, as a Gaussian's (each
  half-width / 1.645: x, y rotated from the end pose's forward and lateral axes, yaw);
- ``~/slip`` (``geometry_msgs/Vector3Stamped``): the mean body slip over the horizon, the ideal drive of the command
  minus the predicted velocity (x, y [m/s], z: yaw rate [rad/s]).

``terrain`` (a parameter, set while running) tells the model the ground; empty: not told. ``terrain_topic`` (at
start) takes it from a topic instead — deepterra's own terrain nodes (camera, proprioception): their ``~/label``
(``std_msgs/String``: the terrain, or not told where the model does not know it, ``abstain``, ``unknown``) or their
``~/probabilities`` (``sensor_msgs/JointState``: the answers on each terrain the motion model knows, mixed by the
probabilities); the type is read off the ROS graph, and the terrain told and its age are in ``/diagnostics``.
The wheel speeds are the mean velocity of the joints whose names hold ``left_joint`` and ``right_joint``. A command
before any wheel speed is skipped and counted; remap the topics to the robot's as any ROS node's
(``-r cmd_vel:=/warthog/cmd_vel``)."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, Vector3Stamped
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from .answering import AnsweringNode

CMD, WHEELS, IMU = "cmd_vel", "joint_states", "imu"
#: A 90 % two-sided interval's half-width in standard deviations of a Gaussian.
Z90 = 1.645


class MotionNode(AnsweringNode):
    """Answers each command as it comes (see the module's text)."""

    LIVE = {**AnsweringNode.LIVE, "terrain": ("", None, "")}

    #: The message types a terrain topic may carry: a terrain node's label, or its probabilities.
    TERRAIN_TYPES = {"std_msgs/msg/String": String, "sensor_msgs/msg/JointState": JointState}

    def __init__(self, model: Path, answerer, study: str, sha: str, defaults: dict):
        self.answerer, self.skips = answerer, Counter()
        self.wheels, self.gyro_z, self.accel_x = None, 0.0, 0.0
        self.told = None  # the terrain the terrain topic tells: a name, or probabilities
        super().__init__(model, study, sha, [CMD, WHEELS, IMU], defaults)
        self.terrain_topic = terrain_topic = self.declare_parameter("terrain_topic", "").value
        if terrain_topic:
            self.inputs.append(terrain_topic)  # its age in the diagnostics as every input's
        self.frame_id = self.declare_parameter("frame_id", "base_link").value
        self.left = self.declare_parameter("left_joint", "left").value
        self.right = self.declare_parameter("right_joint", "right").value
        answerer.answer(0.0, 0.0, 0.0, 0.0)  # the first answer's start-up, paid now
        self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, "~/end_pose", self.answer_qos)
        self.pub_slip = self.create_publisher(Vector3Stamped, "~/slip", self.answer_qos)
        self.create_subscription(Twist, CMD, self._on_command, self.qos)
        self.create_subscription(JointState, WHEELS, self._on_wheels, self.qos)
        self.create_subscription(Imu, IMU, self._on_imu, self.qos)
        if terrain_topic:
            self.terrain_sub = None
            self.terrain_timer = self.create_timer(0.1, self._discover_terrain)
        self.get_logger().info(
            f"ready: {study} model {self.model.name} ({sha[:12]}): commands on {self.resolve_topic_name(CMD)}, held "
            f"{answerer.steps * answerer.dt:g} s from the state on {self.resolve_topic_name(WHEELS)} and "
            f"{self.resolve_topic_name(IMU)}; end poses on ~/end_pose, slip on ~/slip; terrain "
            + (f"from {self.resolve_topic_name(terrain_topic)}" if terrain_topic else f"{self.terrain or 'not told'}")
            + f" (of {', '.join(answerer.terrains)}); answering on {answerer.runtime}"
            + (f" ({answerer.compile_note})" if answerer.compile_note else "")
        )

    def answers_classes(self) -> bool:
        return False

    def skipped(self) -> dict[str, int]:
        return dict(self.skips)

    def _discover_terrain(self) -> None:
        """Subscribe to the terrain topic once the ROS graph shows its type (a label or probabilities)."""
        name = self.resolve_topic_name(self.terrain_topic)
        types = dict(self.get_topic_names_and_types()).get(name, [])
        found = [t for t in types if t in self.TERRAIN_TYPES]
        if not found:
            return
        self.terrain_timer.cancel()
        cls = self.TERRAIN_TYPES[found[0]]
        callback = self._on_terrain_label if cls is String else self._on_terrain_probabilities
        self.terrain_sub = self.create_subscription(cls, self.terrain_topic, callback, self.qos)
        self.get_logger().info(f"terrain from {name} ({found[0]})")

    def _on_terrain_label(self, msg) -> None:
        self.received(self.terrain_topic)
        self.told = msg.data if msg.data in self.answerer.terrains else None  # abstain, unknown, another's: not told

    def _on_terrain_probabilities(self, msg) -> None:
        self.received(self.terrain_topic)
        known = {n: float(p) for n, p in zip(msg.name, msg.position) if n in self.answerer.terrains and p > 0}
        self.told = known or None

    def describe_input(self, topic: str) -> dict[str, str]:
        if topic != self.terrain_topic:
            return {}
        told = self.told
        if isinstance(told, dict):
            total = sum(told.values())
            told = ", ".join(f"{n} {p / total:.2f}" for n, p in sorted(told.items(), key=lambda kv: -kv[1]))
        return {"terrain": told or "not told"}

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
        terrain = self.told if self.terrain_topic else self.terrain or None  # a name, probabilities, or not told
        a = est.answer(left, right, *self.wheels, self.gyro_z, self.accel_x, terrain=terrain)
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
