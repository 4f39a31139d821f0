"""On the robot, live: a ROS 2 node that answers slip or terrain on the robot's own topics (``deepterra ros run``),
and a bag player that drives it from a recording (``deepterra ros play``).

Both need ROS 2's Python client library, which installs from the package registry (``pip install
'deepterra[ros]'``: ROS 2 Jazzy's rclpy with Fast DDS and the standard message packages; no ROS installation).
Nothing else in deepterra imports it. Given an exported ``.onnx`` the node runs on ONNX Runtime and imports neither
PyTorch nor scikit-learn.

- :mod:`.live`: samples on the clock topic as the bag reader makes them, one message at a time (no ROS needed);
- :mod:`.messages`: message types by name, fields by path, stamps;
- :mod:`.answering`: what every node shares (parameters, answer topics, latency, diagnostics);
- :mod:`.node`: the signal node (subscriptions, the clock, answers in bursts) and the command's entry;
- :mod:`.play`: the player (a bag's raw messages on their own topics, at their recorded timing or as fast as
  the subscribers take them).
"""

from __future__ import annotations

from ..errors import DeepterraError

INSTALL = "pip install 'deepterra[ros]'"


def require_rclpy() -> None:
    """One line naming the install where rclpy is missing."""
    try:
        import rclpy  # noqa: F401
    except ImportError:
        raise DeepterraError(
            f"the ROS 2 commands need rclpy: {INSTALL} (ROS 2 Jazzy's client library from the package registry)"
        ) from None
