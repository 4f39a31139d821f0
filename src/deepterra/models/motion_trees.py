"""deepterra's motion model (registered ``motion-gbm``): DRIVE's powertrain, then gradient-boosted trees for the
body slip of every axis and step; and the trees of the three axes as one ONNX graph, for an answer on the robot in
well under a millisecond."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .kinematics import MotionInputs
from .motion import PowertrainModel, blr_slip, fit_blr
from .onnx import PARITY
from .registry import register

TREES_FILE = "trees.skops"
#: The three axes' trees as one ONNX graph, saved beside them once it answers a probe batch as they do: the robot's
#: node starts on it without loading the trees or building the graph (the folder's hashes cover it like any file).
GRAPH_FILE = "trees.onnx"

#: A training window's terrain is hidden at this rate, so the trees learn to answer without it.
TERRAIN_DROPOUT = 0.2


def knots(steps: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The steps the trees answer of ``steps`` (every ``stride``-th and the last), and the (steps, knots) weights that
    interpolate the others."""
    at = np.unique(np.r_[np.arange(0, steps, stride), steps - 1])
    return at, np.stack([np.interp(np.arange(steps), at, np.eye(len(at))[j]) for j in range(len(at))], axis=1)


@register("motion-gbm")
class GBMMotion(PowertrainModel):
    """deepterra's motion model: the powertrain, then the slip of each axis and step it leaves by histogram gradient
    boosting over the powertrain's wheel and body speeds, the commands, the time into the window, the measured start
    state (wheel speeds, yaw rate, forward acceleration) and the terrain (one-hot; all zero where not told or never
    seen, as for a share of the training windows). One model for every terrain. The trees answer every ``row_stride``-th
    step of a window and its last, the steps between linearly interpolated (neighbouring steps say nearly the same,
    and a third of the rows is a third of an answer's time). ``corrects="drive"``: the trees
    correct DRIVE's slip regression instead (one per terrain, the pooled one where the terrain is not told); on
    DRIVE's Warthog no better (``python benchmarks/bench.py motion corrects``)."""

    def __init__(
        self,
        max_iter: int = 200,
        learning_rate: float = 0.1,
        max_leaf_nodes: int = 31,
        terrain: bool = True,
        corrects: str = "powertrain",
        row_stride: int = 3,
    ):
        if corrects not in ("drive", "powertrain"):
            raise ValueError(f"corrects {corrects!r}: expected drive or powertrain")
        self.max_iter, self.learning_rate, self.max_leaf_nodes = max_iter, learning_rate, max_leaf_nodes
        self.terrain, self.corrects, self.row_stride = terrain, corrects, row_stride

    def reads_terrain(self) -> bool:
        return self.terrain

    def _rows(self, X: MotionInputs, v: np.ndarray, wheels, terrain: np.ndarray) -> np.ndarray:
        """Per window and step the trees' features, from the powertrain's body velocity ``v`` and ``wheels``;
        ``terrain`` (n, terrains) one-hot, all zero where unknown."""
        n, steps, _ = v.shape
        left, right = wheels
        per_step = [left[:, :-1], right[:, :-1], v[..., 0], v[..., 2], X.cmd_left[:, :-1], X.cmd_right[:, :-1]]
        per_step.append(np.broadcast_to(np.arange(steps) * X.dt, (n, steps)))
        start = [X.wheel_left, X.wheel_right, X.gyro_z, X.accel_x, *terrain.T]
        cols = [a.reshape(n, steps) for a in per_step] + [np.repeat(a[:, None], steps, axis=1) for a in start]
        return np.stack(cols, axis=-1).astype(np.float32)

    def _base(self, v: np.ndarray, terrain: np.ndarray) -> np.ndarray:
        """What the trees correct: the powertrain's body velocity, less DRIVE's slip for the windows' terrain
        (one-hot rows, all zero: the pooled regression) where the model corrects DRIVE's."""
        if self.blr_ is None:
            return v
        column = (terrain @ np.arange(1, terrain.shape[1] + 1)).astype(int)  # 0 where no terrain is set
        return v - blr_slip(v, np.array(["", *self.terrains_], dtype=object)[column], self.blr_)

    def _one_hot(self, X: MotionInputs) -> np.ndarray:
        known = np.zeros((len(X), len(self.terrains_)))
        if X.terrain is not None:
            for j, t in enumerate(self.terrains_):
                known[:, j] = np.asarray(X.terrain) == t
        return known

    def _fit(self, X, y, wheels, steady):
        from sklearn.ensemble import HistGradientBoostingRegressor

        v, speeds = self._powertrain(X, wheels)
        self.terrains_ = sorted({str(t) for t in X.terrain}) if self.terrain and X.terrain is not None else []
        terrain = self._one_hot(X)
        terrain[np.random.default_rng(0).random(len(X)) < TERRAIN_DROPOUT] = 0
        self.blr_ = None
        if self.corrects == "drive":
            keys = np.asarray(X.terrain, dtype=object) if self.terrains_ else np.full(len(X), "", dtype=object)
            self.blr_ = fit_blr(v, v - y, keys, steady)
        at, _ = knots(v.shape[1], self.row_stride)
        rows = self._rows(X, v, speeds, terrain)[:, at]
        slip = (self._base(v, terrain) - y)[:, at]
        features = rows.reshape(-1, rows.shape[-1])
        self.trees_ = [
            HistGradientBoostingRegressor(
                max_iter=self.max_iter,
                learning_rate=self.learning_rate,
                max_leaf_nodes=self.max_leaf_nodes,
                random_state=0,
            ).fit(features, slip[..., axis].ravel())
            for axis in range(3)
        ]
        return self

    def predict(self, X: MotionInputs) -> np.ndarray:
        v, speeds = self._powertrain(X, None)
        at, weights = knots(v.shape[1], self.row_stride)
        terrain = self._one_hot(X)
        rows = self._rows(X, v, speeds, terrain)[:, at]
        flat = rows.reshape(-1, rows.shape[-1])
        if getattr(self, "session_", None) is not None:
            slip = self.session_.run(None, {"features": flat})[0].astype(float)
        else:
            slip = np.stack([t.predict(flat) for t in self.trees_], axis=-1)
        return self._base(v, terrain) - weights @ slip.reshape(len(v), len(at), 3)

    def onnx_velocity(self, g) -> str:
        from onnx import TensorProto

        speeds = g.powertrain(self.powertrain_)
        v = g.ideal_drive(speeds)
        base = g.op("Unsqueeze", v, g.ints(0))
        if self.blr_ is not None:
            base = g.op("Sub", base, g.slip_regression(v, self.blr_, keyed=True))
        steps = g.steps - 1
        at, weights = knots(steps, self.row_stride)
        per_step = [*(g.first(g.take(speeds, side, 2), steps, 1) for side in (0, 1)), g.take(v, 0, 2), g.take(v, 2, 2)]
        per_step += [g.first(c, steps, 1) for c in ("cmd_left", "cmd_right")]
        per_step.append(g.op("Add", g.zeros_like(per_step[0]), g.const(np.arange(steps) * g.dt)))
        knotted = g.op("Gather", g.stack(per_step), g.const(at, np.int64), axis=1)  # (K, A, 7)
        start = g.op("Add", g.zeros_like(g.first(knotted, 4, 2)), g.op("Unsqueeze", "state", g.ints(1)))
        rows = g.op("Unsqueeze", g.op("Concat", knotted, start, axis=2), g.ints(0))  # (1, K, A, 11)
        if self.terrains_:  # each slot's one-hot columns in the trees' order
            columns = g.op(
                "Gather", "terrain", g.const([g.terrains.index(t) for t in self.terrains_], np.int64), axis=1
            )
            slots = g.op("Unsqueeze", columns, g.ints(1, 2))  # (S, 1, 1, n)
            rows = g.op("Concat", g.op("Add", rows, g.zeros_like(g.first(slots, 1, 3))),
                        g.op("Add", slots, g.zeros_like(g.first(rows, 1, 3))), axis=3)  # fmt: skip
        width = self.trees_[0].n_features_in_
        features = g.op("Reshape", g.op("Cast", rows, to=TensorProto.FLOAT), g.ints(-1, width))  # as _rows casts
        slip = g.op("Cast", g.embed(trees_model(self.trees_, width), "trees", features), to=TensorProto.DOUBLE)
        shape = g.op("Concat", g.op("Shape", rows, end=3), g.ints(3), axis=0)
        slip = g.op("MatMul", g.const(weights), g.op("Reshape", slip, shape))  # (S or 1, K, T - 1, 3)
        return g.op("Sub", base, slip)

    def compile(self) -> str | None:
        """Answer on the three axes' trees as one ONNX graph (ONNX Runtime, one thread: a window's answer in tens
        of microseconds where scikit-learn takes milliseconds): the folder's saved one where it holds it, else built
        and checked against the trees on a probe batch; None, or why it answers from the trees."""
        from .onnx import runtime_session

        if getattr(self, "graph_", None) is not None:
            self.session_ = runtime_session(self.graph_, 1, Path(f"<the motion trees' saved graph, {GRAPH_FILE}>"))
            return None
        data, session, why = self._checked_graph()
        if data is not None:
            self.session_ = session
        return why

    def _checked_graph(self):
        """The trees' graph (serialised) and its session, once it answers a probe batch as they do:
        ``(bytes, session, None)``, else ``(None, None, why)``."""
        from .onnx import runtime_session

        n_features = self.trees_[0].n_features_in_
        try:
            data = trees_model(self.trees_, n_features).SerializeToString()
            session = runtime_session(data, 1, Path("<the motion trees' graph>"))
        except Exception as exc:  # an exporter's failure is a reason to answer from the trees, not to stop
            why = f"no ONNX graph ({type(exc).__name__}: {str(exc).splitlines()[0][:100] if str(exc) else ''})"
            return None, None, why
        probe = (5 * np.random.default_rng(0).standard_normal((256, n_features))).astype(np.float32)
        mine = np.stack([t.predict(probe) for t in self.trees_], axis=-1)
        gap = float(np.abs(session.run(None, {"features": probe})[0] - mine).max())
        if not gap <= PARITY:
            why = f"its ONNX graph answers a probe batch {gap:.2g} away from the trees (allowed {PARITY:g})"
            return None, None, why
        return data, session, None

    @property
    def trees_(self):
        """The three axes' trees, read from the folder when first needed (a node answering on the saved graph never
        needs them)."""
        if self._trees is None and getattr(self, "_trees_file", None) is not None:
            from .classical import load_trusted

            self._trees = load_trusted(self._trees_file)
        return self._trees

    @trees_.setter
    def trees_(self, trees) -> None:
        self._trees = trees

    _trees = None

    def _state(self) -> dict:
        return {"terrains": self.terrains_, "blr": self.blr_}

    def save_files(self, folder: Path) -> None:
        import skops.io as sio

        super().save_files(folder)
        sio.dump(self.trees_, Path(folder) / TREES_FILE)
        data, _, _ = self._checked_graph()  # none where it cannot be built: the node then answers from the trees
        if data is not None:
            (Path(folder) / GRAPH_FILE).write_bytes(data)

    def _load_state(self, doc: dict, folder: Path) -> None:
        self.terrains_ = doc["terrains"]
        self.blr_ = doc.get("blr")  # saved before the trees corrected DRIVE's slip: None
        self._trees, self._trees_file = None, folder / TREES_FILE
        graph = folder / GRAPH_FILE  # saved before the graph was: built at start
        self.graph_ = graph.read_bytes() if graph.is_file() else None


def trees_model(trees, n_features: int):
    """One ONNX graph answering the three axes' trees side by side: ``features`` (n, F) float32 in, ``slip`` (n, 3)
    out."""
    from onnx import TensorProto, helper

    from .onnx import ML_OPSET, OPSET
    from .onnx_graphs import trees_graph

    nodes, outs = [], []
    for axis, hgb in enumerate(trees):
        for node in trees_graph(hgb, n_features, classify=False).graph.node:
            if node.op_type == "Cast":  # the features in float64, once for the three
                nodes += [] if axis else [node]
                continue
            node.input[:] = [i if i == "features64" else f"{i}{axis}" for i in node.input]
            node.output[:] = [f"{o}{axis}" for o in node.output]
            nodes.append(node)
        outs.append(f"variable{axis}")
    nodes.append(helper.make_node("Concat", outs, ["slip"], axis=1))
    graph = helper.make_graph(
        nodes,
        "motion_trees",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["n", n_features])],
        [helper.make_tensor_value_info("slip", TensorProto.FLOAT, ["n", 3])],
    )
    return helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET), helper.make_opsetid("ai.onnx.ml", ML_OPSET)]
    )
