"""ROS 2 messages by name: the class of a type such as ``sensor_msgs/msg/Imu``, a mapped field's number out of a
message (the bag reader's ``TOPIC:FIELD`` paths), a header's stamp in seconds and back."""

from __future__ import annotations

import importlib
import operator
from collections.abc import Callable

from ..data.bags import FieldSpec, joint_index
from ..errors import DeepterraError


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Name`` (or ``pkg/Name``), or one line naming the package to install."""
    parts = type_name.split("/")
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[1] != "msg"):
        raise DeepterraError(f"message type {type_name!r}: expected PACKAGE/msg/NAME such as sensor_msgs/msg/Imu")
    package, name = parts[0], parts[-1]
    try:
        cls = getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise DeepterraError(
            f"message type {type_name}: not installed; pip install ros-jazzy-{package.replace('_', '-')}"
        ) from None
    return cls


def type_name(cls) -> str:
    """``sensor_msgs/msg/Imu`` of a message class (the name the ROS graph and bags use)."""
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


def field_getter(spec: FieldSpec) -> Callable[[object], float]:
    """The number a mapped field holds in a message; NaN where an index is past the end or a joint is not in the
    message's name list (counted as not finite)."""
    steps = [(operator.attrgetter(name), index) for name, index in spec.steps]

    def get(msg) -> float:
        obj = msg
        for attr, index in steps:
            parent, obj = obj, attr(obj)
            if isinstance(index, str):
                index = joint_index(parent, index)
                if index is None:
                    return float("nan")
            if index is not None:
                if len(obj) <= index:
                    return float("nan")
                obj = obj[index]
        return float(obj)

    return get


def field_problem(spec: FieldSpec, cls) -> str | None:
    """Why the field path cannot be read from messages of ``cls`` (None: it can): what a mismatched type shows."""
    obj = cls()
    for name, index in spec.steps:
        if name not in obj.get_fields_and_field_types():
            return f"{type_name(type(obj))} has no field {name!r}"
        obj = getattr(obj, name)
        if index is not None:
            if not hasattr(obj, "__len__") or isinstance(obj, str):
                return f"field {name!r} is not an array (for [{index}])"
            return None  # an array's elements are numbers in the standard messages; checked per message
    if not isinstance(obj, (int, float)) or isinstance(obj, bool):
        return f"field {spec.text.partition(':')[2]!r} is a {type(obj).__name__}, expected a number"
    return None


def stamp_seconds(stamp) -> float:
    """A ``builtin_interfaces/Time`` as seconds (as the bag reader computes it)."""
    return stamp.sec + stamp.nanosec * 1e-9


def has_header(cls) -> bool:
    return "header" in cls.get_fields_and_field_types()
