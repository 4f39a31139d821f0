"""The node of an image model: camera frames on ``image`` (``sensor_msgs/Image``) and ``image/compressed``
(``sensor_msgs/CompressedImage``), remapped to the robot's camera as any ROS node's (``-r image:=/camera/image_raw``).

- a terrain classifier publishes ``~/probabilities`` and ``~/label`` as the signal node does (``unknown`` where the
  unknown score is above ``unknown_above``), and ``~/unknown_score`` (``std_msgs/Float32``: the distance to the nearest
  training images in the model's feature space where it keeps them, else 1 − top probability);
- a ``dtseg`` map model publishes ``~/labels`` (``sensor_msgs/Image``, mono8, each pixel's class id, with the
  frame's header) and, with ``-p overlay:=true``, ``~/overlay`` (rgb8, the frame tinted by class).

Frames of any size are taken; encodings are converted (mono8/16, rgb8, bgr8, rgba8, bgra8, and whatever Pillow
decodes of a compressed frame); a frame that cannot be is skipped and counted, never fatal."""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path

import numpy as np
from PIL import Image as PILImage
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float32

from ..data.images import MIN_SIDE, to_float
from .answering import AnsweringNode

RAW, COMPRESSED = "image", "image/compressed"
#: encoding -> (channels, dtype, Pillow mode, channel order to RGB(A))
ENCODINGS = {
    "mono8": (1, np.uint8, "L", None),
    "8UC1": (1, np.uint8, "L", None),
    "mono16": (1, np.uint16, "I;16", None),
    "16UC1": (1, np.uint16, "I;16", None),
    "rgb8": (3, np.uint8, "RGB", None),
    "bgr8": (3, np.uint8, "RGB", [2, 1, 0]),
    "8UC3": (3, np.uint8, "RGB", [2, 1, 0]),  # OpenCV's order
    "rgba8": (4, np.uint8, "RGBA", None),
    "bgra8": (4, np.uint8, "RGBA", [2, 1, 0, 3]),
}


class Skip(Exception):
    """A frame that cannot be answered; its text is the reason counted."""


def decode(msg) -> PILImage.Image:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` as a Pillow image, or Skip naming why not."""
    if isinstance(msg, CompressedImage):
        try:
            im = PILImage.open(io.BytesIO(bytes(msg.data)))
            im.load()
        except Exception:  # Pillow's errors of a broken or foreign stream are of many types
            raise Skip("undecodable") from None
        return im
    if msg.encoding not in ENCODINGS:
        raise Skip("encoding")
    channels, dtype, mode, order = ENCODINGS[msg.encoding]
    width = msg.width * channels * np.dtype(dtype).itemsize
    if msg.height == 0 or msg.step < width or len(msg.data) < msg.step * msg.height:
        raise Skip("malformed")
    rows = np.frombuffer(bytes(msg.data), np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    pixels = rows[:, :width].copy().view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    pixels = pixels.astype(dtype).reshape(msg.height, msg.width, channels)
    if order is not None:
        pixels = pixels[..., order]
    return PILImage.fromarray(pixels[..., 0] if channels == 1 else pixels, mode)


class ImageNode(AnsweringNode):
    """Answers each frame as it comes (see the module's text)."""

    LIVE = {**AnsweringNode.LIVE, "unknown_above": (0.0, lambda v: v >= 0, "expected a number >= 0; 0: off")}

    def __init__(self, model: Path, answerer, study: str, sha: str, defaults: dict):
        self.answerer, self.skips = answerer, Counter()
        super().__init__(model, study, sha, [RAW, COMPRESSED], defaults)
        self.apply({})
        blank = np.zeros((64, 64, 3) if answerer.color == "rgb" else (64, 64), np.float32)
        if answerer.is_map:  # the first frame's start-up (ONNX Runtime's first run, imports), paid now
            answerer.label_map(blank)
        else:
            answerer.update(blank)
        if answerer.is_map:
            self.overlay = self.declare_parameter("overlay", False).value
            self.pub_map = self.create_publisher(Image, "~/labels", 10)
            self.pub_overlay = self.create_publisher(Image, "~/overlay", 10) if self.overlay else None
        else:
            self.pub_unknown = self.create_publisher(Float32, "~/unknown_score", self.answer_qos)
        for cls, topic in ((Image, RAW), (CompressedImage, COMPRESSED)):
            self.create_subscription(
                cls, topic, lambda msg, info, topic=topic: self._on_frame(topic, msg, info), self.qos
            )
        what = "label maps on ~/labels" if answerer.is_map else "answers on ~/label and ~/probabilities"
        self.get_logger().info(
            f"ready: {study} model {self.model.name} ({sha[:12]}): frames on {self.resolve_topic_name(RAW)} and "
            f"{self.resolve_topic_name(COMPRESSED)}, {what}; answering on {answerer.runtime}"
        )

    def answers_classes(self) -> bool:
        return not self.answerer.is_map

    def apply(self, values: dict) -> None:
        super().apply(values)
        self.answerer.min_confidence = self.min_confidence or None
        self.answerer.unknown_above = self.unknown_above or None

    def skipped(self) -> dict[str, int]:
        return dict(self.skips)

    def _on_frame(self, topic: str, msg, info) -> None:
        self.received(topic)
        try:
            im = decode(msg)
            if min(im.size) < MIN_SIDE:
                raise Skip("too_small")
            frame = to_float(im, self.answerer.color)
        except Skip as why:
            self.skips[str(why)] += 1
            self.period_skipped += 1
            return
        if self.answerer.is_map:
            self._publish_map(msg.header, frame, info["received_timestamp"])
            return
        label, proba, unknown = self.answerer.update(frame)
        self.publish_answer(msg.header.stamp, self.answerer.classes, proba, label, info["received_timestamp"])
        self.pub_unknown.publish(Float32(data=unknown))

    def _publish_map(self, header, frame: np.ndarray, arrived_ns: int) -> None:
        from ..studies.terrain_map import colour_overlay

        labels = self.answerer.label_map(frame)
        self.pub_map.publish(_image(header, labels, "mono8"))
        if self.pub_overlay is not None:
            self.pub_overlay.publish(_image(header, colour_overlay(frame, labels), "rgb8"))
        self.count_answer("map", arrived_ns)


def _image(header, pixels: np.ndarray, encoding: str) -> Image:
    height, width = pixels.shape[:2]
    return Image(
        header=header,
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=pixels.strides[0],
        data=np.ascontiguousarray(pixels).tobytes(),
    )
