"""A motion model as one ONNX graph (``deepterra export``), for a robot whose planner is not Python: K candidate
command windows in, their paths, 90 % half-widths and slip out, on a terrain or a mixture of terrains, as the
model folder's :meth:`~deepterra.models.motion.MotionModel.answer` gives them (checked when written).

The graph's contract (float64 throughout, so that the powertrain's speeds the trees read are the folder's to the
bit; ``T`` the horizon's steps, ``n`` the model's terrains in the metadata's ``terrains`` order):

- ``cmd_left``, ``cmd_right`` (K, T): the commanded wheel speeds [rad/s] of each step;
- ``state`` (K, 4): the measured left and right wheel speeds [rad/s], yaw rate [rad/s] and forward acceleration
  [m/s²] at the window's start;
- ``start`` (K, 3): the start pose (x, y [m], yaw [rad]);
- ``terrain`` (S, n): the S terrains to answer on, one-hot rows (a row of zeros: a terrain not known or not told);
- ``weights`` (K, S): each candidate's share of each of them (normalised by the row's sum): ``[[1]]`` broadcast for
  one terrain, a terrain node's probabilities for a mixture;
- out ``velocity`` (K, T - 1, 3) the body velocity (vx, vy, yaw rate), ``path`` (K, T, 3), ``half_widths`` (K, 3)
  about the end pose (forward, lateral [m], yaw [rad]; NaN for a model without an interval) and ``slip`` (K, 3),
  the mean of the ideal drive's velocity less the predicted one.

Written node by node, as :mod:`.onnx_graphs` writes the window statistics: the powertrain's recurrence unrolled
over the horizon, the trees as :func:`.motion_trees.trees_model` builds them, the path by cumulative sums.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DeepterraError
from .kinematics import MotionInputs

INPUTS = ("cmd_left", "cmd_right", "state", "start", "terrain", "weights")
OUTPUTS = ("velocity", "path", "half_widths", "slip")


class MotionGraph:
    """The graph of one motion model being written: its constants and nodes, the inputs as float64 tensors, and the
    pieces every motion model shares (the powertrain, the ideal drive, a table per terrain)."""

    def __init__(self, steps: int, dt: float, radius: float, track: float, terrains: list[str]):
        self.steps, self.dt, self.radius, self.track, self.terrains = steps, dt, radius, track, list(terrains)
        self.nodes, self.consts, self._count = [], [], 0
        self.cmd = self.stack(["cmd_left", "cmd_right"])  # (K, T, 2)

    # -- writing -------------------------------------------------------------------------------------------------

    def const(self, value, dtype=np.float64) -> str:
        from onnx import numpy_helper

        self._count += 1
        name = f"c{self._count}"
        self.consts.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def ints(self, *values: int) -> str:
        return self.const(list(values), np.int64)

    def op(self, op_type: str, *inputs: str, **attrs) -> str:
        """A node of one output, its name."""
        from onnx import helper

        self._count += 1
        name = f"{op_type.lower()}{self._count}"
        self.nodes.append(helper.make_node(op_type, list(inputs), [name], **attrs))
        return name

    def take(self, tensor: str, index: int, axis: int) -> str:
        """``tensor`` at ``index`` of ``axis``, that axis dropped."""
        return self.op("Gather", tensor, self.const(index, np.int64), axis=axis)

    def first(self, tensor: str, count: int, axis: int) -> str:
        """The first ``count`` entries of ``axis``."""
        return self.op("Slice", tensor, self.ints(0), self.ints(count), self.ints(axis))

    def stack(self, tensors: list[str], axis: int = -1) -> str:
        return self.op("Concat", *(self.op("Unsqueeze", t, self.ints(axis)) for t in tensors), axis=axis)

    def zeros_like(self, tensor: str) -> str:
        return self.op("Sub", tensor, tensor)

    def embed(self, model, name: str, feed: str) -> str:
        """Another graph of one input and one output (``model``, its names prefixed ``name/``) fed ``feed``: its
        output."""
        from onnx import helper
        from onnx.compose import add_prefix

        model = add_prefix(model, f"{name}/")
        self.nodes.append(helper.make_node("Identity", [feed], [model.graph.input[0].name]))
        self.nodes.extend(model.graph.node)
        self.consts.extend(model.graph.initializer)
        return model.graph.output[0].name

    # -- what every motion model shares ----------------------------------------------------------------------------

    def powertrain(self, pt) -> str:
        """The powertrain's wheel speeds (K, T, 2) from the measured ones at the start, as
        :meth:`.kinematics.Powertrain.wheels` runs them: each step moves toward the command by the side's gain once
        its delay has passed, clipped to the speeds seen."""
        low, high = self.const(pt.low), self.const(pt.high)
        gains = [1 - np.exp(-self.dt / tau) for tau in pt.tau]
        w = self.op("Min", self.op("Max", self.first("state", 2, 1), low), high)
        speeds = []
        for t in range(self.steps):
            gain = [g if t >= d else 0.0 for g, d in zip(gains, pt.delay)]
            if any(gain):
                step = self.op("Mul", self.op("Sub", self.take(self.cmd, t, 1), w), self.const(gain))
                w = self.op("Min", self.op("Max", self.op("Add", w, step), low), high)
            speeds.append(w)
        return self.stack(speeds, axis=1)

    def ideal_drive(self, speeds: str) -> str:
        """The ideal differential drive (K, T - 1, 3) of wheel speeds (K, T, 2), as :func:`.kinematics.idd`."""
        left, right = (self.first(self.take(speeds, side, 2), self.steps - 1, 1) for side in (0, 1))
        radius = self.const(self.radius)
        vx = self.op("Div", self.op("Mul", radius, self.op("Add", left, right)), self.const(2.0))
        w = self.op("Div", self.op("Mul", radius, self.op("Sub", right, left)), self.const(self.track))
        return self.stack([vx, self.zeros_like(vx), w])

    def per_terrain(self, table: dict, pooled) -> str:
        """Per terrain slot (S, *shape; 1 where every slot's is the same): the one-hot row's terrain's entry of
        ``table``, the ``pooled`` one for a terrain the table lacks and for a row of zeros (one not told)."""
        pooled = np.asarray(pooled, float)
        table = {t: table[t] for t in self.terrains if t in table}
        if not table:
            return self.const(pooled[None])
        rows = np.stack([np.asarray(table.get(t, pooled), float).ravel() for t in self.terrains])
        told = self.op("ReduceSum", "terrain", self.ints(1), keepdims=1)  # (S, 1): 1 one-hot, 0 not told
        untold = self.op("Mul", self.op("Sub", self.const(1.0), told), self.const(pooled.ravel()))
        flat = self.op("Add", self.op("MatMul", "terrain", self.const(rows)), untold)
        return self.op("Reshape", flat, self.ints(-1, *pooled.shape))

    def slip_regression(self, v: str, weights: dict, keyed: bool) -> str:
        """DRIVE's slip (S, K, T - 1, 3) of body velocities ``v`` (K, T - 1, 3) by :func:`.motion.blr_slip`'s weights:
        each slot's terrain's (``keyed``), else the pooled."""
        from .motion import BLR_FEATURES

        vx, w = self.take(v, 0, 2), self.take(v, 2, 2)
        named = {"vx": vx, "vx_w": self.op("Mul", vx, w), "w": w}
        order = list(named)
        features = self.stack(list(named.values()))

        def matrix(axes) -> np.ndarray:  # the weights per axis as the (feature, axis) matrix of the features above
            m = np.zeros((len(order), 3))
            for axis, names in BLR_FEATURES.items():
                for name, weight in zip(names, axes[axis]):
                    m[order.index(name), axis] = weight
            return m

        table = {t: matrix(w) for t, w in weights.items() if keyed and t}
        per_slot = self.op("Unsqueeze", self.per_terrain(table, matrix(weights[""])), self.ints(1))  # (S, 1, 3, 3)
        return self.op("MatMul", self.op("Unsqueeze", features, self.ints(0)), per_slot)


def motion_graph(model, meta: dict):
    """``model`` (a fitted motion model) as the graph of this module's contract, its shape from ``meta`` (the
    horizon, step, wheel radius and track, the terrains)."""
    from onnx import TensorProto, helper

    from .onnx import ML_OPSET, OPSET

    steps, terrains = int(meta["horizon"]), list(meta["terrains"])
    g = MotionGraph(steps, float(meta["dt"]), float(meta["wheel_radius"]), float(meta["track"]), terrains)
    slots = model.onnx_velocity(g)  # (S or 1, K, T - 1, 3)
    weights = g.op("Div", "weights", g.op("ReduceSum", "weights", g.ints(1), keepdims=1))
    share = g.op("Unsqueeze", g.op("Transpose", weights, perm=[1, 0]), g.ints(2))  # (S, K, 1)
    velocity = g.op("ReduceSum", g.op("Mul", g.op("Unsqueeze", share, g.ints(3)), slots), g.ints(0), keepdims=0)
    path = _integrate(g, velocity)
    if model.intervals:
        half = g.op("ReduceSum", g.op("Mul", share, _half_widths(g, model, slots)), g.ints(0), keepdims=0)
    else:
        half = g.op("Add", g.zeros_like("start"), g.const(np.nan))
    naive = g.ideal_drive(g.cmd)
    slip = g.op("ReduceMean", g.op("Sub", naive, velocity), g.ints(1), keepdims=0)
    for name, tensor in zip(OUTPUTS, (velocity, path, half, slip)):
        g.nodes.append(helper.make_node("Identity", [tensor], [name]))
    double = TensorProto.DOUBLE
    shapes = {
        "cmd_left": ["K", steps], "cmd_right": ["K", steps], "state": ["K", 4], "start": ["K", 3],
        "terrain": ["S", len(terrains)], "weights": ["K", "S"],
        "velocity": ["K", steps - 1, 3], "path": ["K", steps, 3], "half_widths": ["K", 3], "slip": ["K", 3],
    }  # fmt: skip
    graph = helper.make_graph(
        g.nodes,
        "motion",
        [helper.make_tensor_value_info(n, double, shapes[n]) for n in INPUTS],
        [helper.make_tensor_value_info(n, double, shapes[n]) for n in OUTPUTS],
        g.consts,
    )
    opsets = [helper.make_opsetid("", OPSET), helper.make_opsetid("ai.onnx.ml", ML_OPSET)]
    return helper.make_model(graph, opset_imports=opsets)


def _integrate(g: MotionGraph, velocity: str) -> str:
    """The path (K, T, 3) of body velocities (K, T - 1, 3) from ``start``, as :func:`.kinematics.integrate` sums it
    step by step: the start, then each step's displacement in the heading before it."""
    dt = g.const(g.dt)
    x0, y0, yaw0 = (g.op("Unsqueeze", g.take("start", a, 1), g.ints(1)) for a in range(3))
    vx, vy, w = (g.take(velocity, a, 2) for a in range(3))
    yaw = g.op("CumSum", g.op("Concat", yaw0, g.op("Mul", dt, w), axis=1), g.const(1, np.int64))
    before = g.first(yaw, g.steps - 1, 1)
    c, s = g.op("Cos", before), g.op("Sin", before)
    dx = g.op("Mul", dt, g.op("Sub", g.op("Mul", c, vx), g.op("Mul", s, vy)))
    dy = g.op("Mul", dt, g.op("Add", g.op("Mul", s, vx), g.op("Mul", c, vy)))
    x = g.op("CumSum", g.op("Concat", x0, dx, axis=1), g.const(1, np.int64))
    y = g.op("CumSum", g.op("Concat", y0, dy, axis=1), g.const(1, np.int64))
    return g.stack([x, y, yaw])


def _half_widths(g: MotionGraph, model, slots: str) -> str:
    """Per slot (S, K, 3) the 90 % box's half-widths about each slot's own path, as
    :meth:`.motion.MotionModel.end_interval` sizes them: the spread of the travel and turn, times the slot's
    terrain's factor, the yaw's at most pi."""
    dt = g.const(g.dt)
    vx, vy, w = (g.take(slots, a, 3) for a in range(3))
    speed = g.op("Sqrt", g.op("Add", g.op("Mul", vx, vx), g.op("Mul", vy, vy)))
    travel = g.op("Mul", dt, g.op("ReduceSum", speed, g.ints(2), keepdims=0))
    turn = g.op("Mul", dt, g.op("ReduceSum", g.op("Abs", w), g.ints(2), keepdims=0))
    features = g.stack([g.op("Add", g.zeros_like(travel), g.const(1.0)), travel, turn])  # (S', K, 3)
    from .motion import SPREAD_FLOOR

    spread = g.op("Max", g.op("MatMul", features, g.const(model.interval_spread_)), g.const(SPREAD_FLOOR))
    q = g.op("Unsqueeze", g.per_terrain(model.interval_q_terrain_, [model.interval_q_]), g.ints(2))  # (S, 1, 1)
    return g.op("Min", g.op("Mul", q, spread), g.const([np.inf, np.inf, np.pi]))


class MotionGraphModel:
    """An exported motion model run by ONNX Runtime, answering as the folder does (:meth:`answer`)."""

    threads_set = True
    task = "motion"

    def __init__(self, data: bytes, doc: dict, threads: int | None, path: Path):
        from .onnx import runtime_session

        self.path, self.doc, self.meta = Path(path), doc, doc["meta"]
        self.registry_name, self.intervals = doc["model"], bool(doc["intervals"])
        self.dead_steps = int(doc.get("dead_steps", 0))
        self.terrains = list(self.meta["terrains"])
        self.session = runtime_session(data, threads, self.path)

    def answer(self, X: MotionInputs, mix: dict, start=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(velocity, paths, half-widths) of ``X``'s windows on the terrains of ``mix`` as the folder's
        :meth:`~deepterra.models.motion.MotionModel.answer`: a terrain this model does not know (or None) answers
        as one not told."""
        n = len(X)
        slots, shares = [], []
        for name, share in mix.items():
            row = np.array([float(name == t) for t in self.terrains])
            slots.append(row)
            shares.append(np.broadcast_to(np.asarray(share, float), (n,)))
        feed = {
            "cmd_left": X.cmd_left,
            "cmd_right": X.cmd_right,
            "state": np.stack([X.wheel_left, X.wheel_right, X.gyro_z, X.accel_x], axis=1),
            "start": np.zeros((n, 3)) if start is None else np.broadcast_to(np.asarray(start, float), (n, 3)),
            "terrain": np.stack(slots).reshape(len(slots), len(self.terrains)),
            "weights": np.stack(shares, axis=1),
        }
        steps = int(self.meta["horizon"])
        if X.cmd_left.shape[1:] != (steps,) or X.cmd_right.shape[1:] != (steps,):
            raise DeepterraError(f"{self.path}: commands of {X.cmd_left.shape[1:]} steps; the model answers {steps}")
        feed = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in feed.items()}
        velocity, paths, half = self.session.run(["velocity", "path", "half_widths"], feed)
        return velocity, paths, half


def checked_motion_graph(model, meta: dict, probe: int = 64):
    """:func:`motion_graph` of ``model``, once it answers a probe batch as the folder does on every terrain, on one
    not told and on a mixture (largest difference of a path, half-width or velocity at most ``PARITY``); else
    refused in one line."""
    from .onnx import PARITY

    graph = motion_graph(model, meta)
    doc = {"model": model.registry_name, "intervals": model.intervals, "meta": meta}
    exported = MotionGraphModel(graph.SerializeToString(), doc, 1, Path("<the motion model's graph>"))
    rng = np.random.default_rng(0)
    steps, terrains = int(meta["horizon"]), list(meta["terrains"])
    X = MotionInputs(
        cmd_left=rng.uniform(-10, 10, (probe, steps)),
        cmd_right=rng.uniform(-10, 10, (probe, steps)),
        wheel_left=rng.uniform(-10, 10, probe),
        wheel_right=rng.uniform(-10, 10, probe),
        gyro_z=rng.normal(0, 0.5, probe),
        accel_x=rng.normal(0, 1, probe),
        terrain=None,
        dt=float(meta["dt"]),
        wheel_radius=float(meta["wheel_radius"]),
        track=float(meta["track"]),
    )
    start = rng.normal(0, 1, (probe, 3))
    mixes = [{t: 1.0} for t in terrains] + [{None: 1.0}] + ([{terrains[0]: 0.3, terrains[-1]: 0.7}] if terrains else [])
    for mix in mixes:
        for mine, theirs in zip(model.answer(X, mix, start), exported.answer(X, mix, start)):
            gap = float(np.nanmax(np.abs(mine - theirs))) if np.isfinite(mine).any() else 0.0
            if not gap <= PARITY or not np.array_equal(np.isnan(mine), np.isnan(theirs)):
                raise DeepterraError(
                    f"its ONNX graph answers a probe batch {gap:.2g} away from the folder on terrain {mix} "
                    f"(allowed {PARITY:g}); it answers from its folder"
                )
    return graph
