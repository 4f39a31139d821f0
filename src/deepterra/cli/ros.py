"""``deepterra ros``: the ROS 2 node (``run``) and the bag player that drives it (``play``). Everything after
``--ros-args`` goes to ROS as it is (remapping, parameters, the node's name and namespace)."""

from __future__ import annotations

from pathlib import Path

import typer

from . import app
from .studies import MIN_CONFIDENCE_HELP, UNKNOWN_ABOVE_HELP

ros_app = typer.Typer(
    help="On the robot, live: answer a model on the robot's topics (run), play a bag onto them (play). Needs the "
    "ros extra: pip install 'deepterra[ros]'.",
    no_args_is_help=True,
)
app.add_typer(ros_app, name="ros")
#: What follows --ros-args on the command line is ROS's (typer leaves it alone).
PASS_ROS_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


def _ros_args(ctx: typer.Context) -> list[str]:
    extra = list(ctx.args)
    if extra and extra[0] != "--ros-args":
        raise typer.BadParameter(f"unexpected {extra[0]!r}; ROS arguments follow --ros-args")
    return extra[1:]


@ros_app.command("run", context_settings=PASS_ROS_ARGS)
def ros_run(
    ctx: typer.Context,
    model: Path = typer.Option(
        ..., "--model", help="a model folder written by a 'fit' command (slip, proprio, terrain, motion), or its .onnx"
    ),
    config: Path | None = typer.Option(
        None,
        "--config",
        help="a mapping TOML of topics: its channels map roles to 'TOPIC:FIELD', its log names the clock topic; "
        "default: the one saved with a model trained on bags",
    ),
    smooth: str | None = typer.Option(
        None, "--smooth", help="terrain: answer the mean probabilities of the windows since at most this long ago (5s)"
    ),
    min_confidence: float | None = typer.Option(None, "--min-confidence", help=MIN_CONFIDENCE_HELP),
    unknown_above: str | None = typer.Option(None, "--unknown-above", help=f"terrain images: {UNKNOWN_ABOVE_HELP}"),
):
    """Subscribe to the model's topics (an image model: image and image/compressed; a motion model: cmd_vel,
    joint_states and imu) and publish its answers (~/label, ~/probabilities; a map model ~/labels; a motion model
    ~/end_pose and ~/slip) and /diagnostics, until SIGINT or SIGTERM. Parameters and remapping: --ros-args -p
    min_confidence:=0.6 -r __ns:=/rover -r image:=/camera/image_raw."""
    from ..ros import require_rclpy

    require_rclpy()
    from ..data.mapping import LogMapping
    from ..ros.node import build_node, spin

    mapping = LogMapping.from_toml(config) if config else None
    raise typer.Exit(spin(build_node(model, mapping, smooth, min_confidence, unknown_above, _ros_args(ctx))))


@ros_app.command("play", context_settings=PASS_ROS_ARGS)
def ros_play(
    ctx: typer.Context,
    bag: Path = typer.Argument(..., help="a rosbag2 folder, or an .mcap or .db3 file"),
    rate: float = typer.Option(1.0, "--rate", help="playback speed, 1.0 as recorded"),
    fast: bool = typer.Option(False, "--fast", help="as fast as the subscribers acknowledge, not at recorded timing"),
    loop: bool = typer.Option(False, "--loop", help="start again at the end, until SIGINT"),
    topics: str | None = typer.Option(None, "--topics", help="play only these topics (comma-separated)"),
    wait: float = typer.Option(0.0, "--wait", help="first wait up to this many seconds for subscribers on every topic"),
    subscribers: int = typer.Option(1, "--subscribers", help="with --wait: how many subscribers each topic waits for"),
):
    """Publish a bag's messages on their own topics with their recorded types and timing (raw CDR, as 'ros2 bag
    play')."""
    from ..ros import require_rclpy

    require_rclpy()
    from ..ros.play import play
    from .common import csv_list

    chosen = csv_list(topics) if topics else None
    n = play(bag, rate, fast, loop, chosen, wait, subscribers, _ros_args(ctx), log=typer.echo)
    typer.echo(f"published {n:,} messages")
