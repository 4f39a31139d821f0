"""The ONNX graphs of every kind of model (see :mod:`.onnx` for the contract and the files): a PyTorch net exported
whole, a scikit-learn pipeline or tree ensemble converted, a tree model's window statistics, and the pieces that
join them — the reshape in front, the zero column of a class the training side lacked, the calibration."""

from __future__ import annotations

import contextlib
import logging
import os
import warnings

import numpy as np

from ..errors import DeepterraError

OPSET = 18  # the default domain; ai.onnx.ml 3 for the tree and SVM operators
ML_OPSET = 3
INPUT = "input"


@contextlib.contextmanager
def _quiet_exporter():
    """torch.onnx's exporter logs each stage and warns about torchvision, which deepterra does not use."""
    names = ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")
    levels = [logging.getLogger(n).level for n in names]
    for n in names:
        logging.getLogger(n).setLevel(logging.ERROR)
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.export's own deprecations
            yield
    finally:
        for n, level in zip(names, levels):
            logging.getLogger(n).setLevel(level)


def torch_graph(module, input_shape: tuple[int, ...], outputs: list[str], dynamic: tuple[int, ...] = ()):
    """A PyTorch module exported (torch.export, opset :data:`OPSET`), its batch axis and the ``dynamic`` input axes
    of any size."""
    import torch
    from torch.export import Dim

    module.eval()
    example = torch.zeros(2, *input_shape)
    axes = {0: Dim("n")} | {axis: Dim(f"d{axis}", min=16) for axis in dynamic}
    with _quiet_exporter(), torch.no_grad():
        program = torch.onnx.export(
            module,
            (example,),
            dynamo=True,
            input_names=[INPUT],
            output_names=outputs,
            opset_version=OPSET,
            dynamic_shapes=(axes,),
            verbose=False,
            optimize=True,
        )
    return program.model_proto


def reshape_graph(input_shape: tuple[int, ...]):
    """``input`` (n, *shape) -> ``features`` (n, prod(shape)): what a classical learner sees."""
    from onnx import TensorProto, helper, numpy_helper

    shape = numpy_helper.from_array(np.array([-1, int(np.prod(input_shape))], np.int64), "flat_shape")
    graph = helper.make_graph(
        [helper.make_node("Reshape", [INPUT, "flat_shape"], ["features"])],
        "flatten",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["n", *input_shape])],
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["n", int(np.prod(input_shape))])],
        [shape],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


def window_statistics_graph(width: int, channels: int, spectral_bands: int):
    """``input`` (n, W, C) -> ``features``: :func:`deepterra.models.classical.window_statistics` as a graph, in
    float64 as that function computes, rounded to float32 at the end. Percentiles interpolate between sorted samples
    by NumPy's formula; the band energies come from the real DFT as fixed matrix products."""
    import torch
    from torch import nn

    class WindowStatistics(nn.Module):
        def __init__(self):
            super().__init__()
            pos = np.array([10, 50, 90]) / 100 * (width - 1)
            self.lo, self.hi = np.floor(pos).astype(int).tolist(), np.ceil(pos).astype(int).tolist()
            self.upper = (pos - np.floor(pos) >= 0.5).tolist()  # NumPy's lerp works from the nearer end
            # float64 tensors, not Python floats: the exporter would write those as float32 constants
            self.register_buffer("frac", torch.from_numpy(pos - np.floor(pos)))
            n_bins = width // 2 + 1
            angle = 2 * np.pi * np.outer(np.arange(width), np.arange(n_bins)) / width
            taper = np.hanning(width)[:, None]
            self.register_buffer("cos", torch.from_numpy(taper * np.cos(angle)))
            self.register_buffer("sin", torch.from_numpy(taper * np.sin(angle)))
            edges = np.linspace(1, n_bins, spectral_bands + 1).astype(int)  # skip the DC bin, as window_statistics
            bands = np.zeros((n_bins, spectral_bands))
            for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
                bands[lo : max(hi, lo + 1), b] = 1
            self.register_buffer("bands", torch.from_numpy(bands))

        def forward(self, x):
            x = x.double()
            s = torch.sort(x, dim=1).values
            mean = x.mean(1)
            q = []
            for k, (lo, hi, upper) in enumerate(zip(self.lo, self.hi, self.upper)):
                a, b, t = s[:, lo], s[:, hi], self.frac[k]
                q.append(b - (b - a) * (1 - t) if upper else a + (b - a) * t)
            feats = [mean, x.std(1, correction=0), s[:, 0], s[:, -1], *q, x[:, -1], x[:, -1] - x[:, 0]]
            if spectral_bands:
                centred = (x - mean[:, None]).transpose(1, 2)  # (n, C, W)
                power = (centred @ self.cos) ** 2 + (centred @ self.sin) ** 2  # (n, C, bins)
                feats += list(torch.log1p(power @ self.bands).unbind(2))  # (n, C) per band
            return torch.cat(feats, dim=1).float()

    return torch_graph(WindowStatistics(), (width, channels), ["features"])


def sklearn_graph(pipeline, n_features: int, classify: bool, softmax_of_scores: bool = False):
    """A fitted scikit-learn pipeline (skl2onnx) from ``features``; answers ``probabilities`` or ``variable``.
    ``softmax_of_scores``: a classifier without probabilities (an SVM's one-vs-rest decision values), whose answer
    is their softmax, as :class:`deepterra.models.classical.SVMClassifier` gives."""
    from onnx import helper
    from skl2onnx import to_onnx
    from skl2onnx.common.data_types import FloatTensorType

    options = {id(pipeline.steps[-1][1]): {"zipmap": False}} if classify else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # skl2onnx reads the SVM's deprecated probA_ / probB_
        model = to_onnx(
            pipeline,
            initial_types=[("features", FloatTensorType([None, n_features]))],
            target_opset={"": OPSET, "ai.onnx.ml": ML_OPSET},
            options=options,
        )
    if softmax_of_scores:
        g = model.graph
        for node in g.node:
            node.output[:] = ["scores" if o == "probabilities" else o for o in node.output]
        binary = len(pipeline.classes_) == 2  # skl2onnx gives (d, -d) where scikit-learn's one value d favours class 1
        g.node.extend(
            [
                helper.make_node("Neg" if binary else "Identity", ["scores"], ["ovr"]),
                helper.make_node("Softmax", ["ovr"], ["probabilities"], axis=1),
            ]
        )
    return model


def trees_graph(hgb, n_features: int, classify: bool):
    """scikit-learn's histogram gradient boosting as an ONNX tree ensemble from ``features``, compared in float64
    with the model's float64 thresholds (as scikit-learn compares), so every sample takes the branch it takes there.
    Answers ``probabilities`` (softmax, or the logistic for two classes) or ``variable``."""
    from onnx import TensorProto, helper, numpy_helper

    a = {k: [] for k in ("treeids", "nodeids", "featureids", "modes", "values", "true", "false", "missing")}
    t = {k: [] for k in ("treeids", "nodeids", "ids", "weights")}
    per_iteration = hgb.n_trees_per_iteration_
    for i, iteration in enumerate(hgb._predictors):
        for k, predictor in enumerate(iteration):
            tree, nodes = i * per_iteration + k, predictor.nodes
            if nodes["is_categorical"].any():
                raise DeepterraError("gbm: categorical splits cannot be exported; the project's models use none")
            leaf = nodes["is_leaf"].astype(bool)
            a["treeids"] += [tree] * len(nodes)
            a["nodeids"] += list(range(len(nodes)))
            a["modes"] += np.where(leaf, "LEAF", "BRANCH_LEQ").tolist()
            for key, field in (
                ("featureids", "feature_idx"),
                ("values", "num_threshold"),
                ("true", "left"),
                ("false", "right"),
                ("missing", "missing_go_to_left"),
            ):
                a[key] += np.where(leaf, 0, nodes[field]).tolist()  # a leaf's split fields are unused: 0
            leaves = np.flatnonzero(leaf)
            t["treeids"] += [tree] * len(leaves)
            t["nodeids"] += leaves.tolist()
            t["ids"] += [k] * len(leaves)
            t["weights"] += nodes["value"][leaves].tolist()
    base = np.asarray(hgb._baseline_prediction, np.float64).ravel()
    trees = helper.make_node(
        "TreeEnsembleRegressor",
        ["features64"],
        ["raw"],
        domain="ai.onnx.ml",
        n_targets=per_iteration,
        aggregate_function="SUM",
        post_transform="NONE",
        base_values_as_tensor=numpy_helper.from_array(base),
        nodes_treeids=a["treeids"],
        nodes_nodeids=a["nodeids"],
        nodes_featureids=a["featureids"],
        nodes_modes=a["modes"],
        nodes_values_as_tensor=numpy_helper.from_array(np.array(a["values"], np.float64)),
        nodes_truenodeids=a["true"],
        nodes_falsenodeids=a["false"],
        nodes_missing_value_tracks_true=a["missing"],
        target_treeids=t["treeids"],
        target_nodeids=t["nodeids"],
        target_ids=t["ids"],
        target_weights_as_tensor=numpy_helper.from_array(np.array(t["weights"], np.float64)),
    )
    nodes = [helper.make_node("Cast", ["features"], ["features64"], to=TensorProto.DOUBLE), trees]
    if not classify:
        out, width = "variable", 1
        nodes.append(helper.make_node("Identity", ["raw"], [out]))
    elif per_iteration == 1:  # two classes: the logistic of one score
        out, width = "probabilities", 2
        nodes += [
            helper.make_node("Sigmoid", ["raw"], ["p1"]),
            helper.make_node("Sub", ["one", "p1"], ["p0"]),
            helper.make_node("Concat", ["p0", "p1"], [out], axis=1),
        ]
    else:
        out, width = "probabilities", per_iteration
        nodes.append(helper.make_node("Softmax", ["raw"], [out], axis=1))
    graph = helper.make_graph(
        nodes,
        "trees",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["n", n_features])],
        [helper.make_tensor_value_info(out, TensorProto.FLOAT, ["n", width])],
        [numpy_helper.from_array(np.ones((1, 1), np.float32), "one")],
    )
    return helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET), helper.make_opsetid("ai.onnx.ml", ML_OPSET)]
    )


def chain(front, body, seen: np.ndarray | None, n_classes: int):
    """``front`` (``input`` -> ``features``) then ``body`` (``features`` -> ``probabilities`` or ``variable``), then
    the contract's outputs: probabilities over all ``n_classes`` (a column of zeros for a class the training side
    lacked; ``seen`` the classes it had) and the label, or the value as a vector."""
    from onnx import TensorProto, helper, numpy_helper

    model = _merged(front, body, "features", "body.")
    g = model.graph
    answer = "body." + ("variable" if seen is None else "probabilities")
    del g.output[:]
    if seen is None:
        shape = numpy_helper.from_array(np.array([-1], np.int64), "value_shape")
        g.initializer.append(shape)
        g.node.append(helper.make_node("Reshape", [answer, "value_shape"], ["value"]))
        g.output.append(helper.make_tensor_value_info("value", TensorProto.FLOAT, ["n"]))
        return model
    onehot = np.zeros((len(seen), n_classes), np.float32)
    onehot[np.arange(len(seen)), seen] = 1
    g.initializer.append(numpy_helper.from_array(onehot, "seen_classes"))
    g.node.extend(
        [
            helper.make_node("MatMul", [answer, "seen_classes"], ["probabilities"]),
            helper.make_node("ArgMax", ["probabilities"], ["label"], axis=1, keepdims=0),
        ]
    )
    g.output.extend(
        [
            helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["n", n_classes]),
            helper.make_tensor_value_info("label", TensorProto.INT64, ["n"]),
        ]
    )
    return model


def calibrated_graph(model, calibrator):
    """``model``'s graph with its ``probabilities`` mapped through ``calibrator`` (:mod:`.calibration`) inside it, in
    float32, and ``label`` the most probable calibrated class."""
    from onnx import helper, numpy_helper

    g = model.graph
    raw = "uncalibrated_probabilities"
    for node in g.node:
        node.input[:] = [raw if n == "probabilities" else n for n in node.input]
        node.output[:] = [raw if n == "probabilities" else n for n in node.output]
    answer = [node for node in g.node if "label" in node.output]
    for node in answer:  # the label is taken again from the calibrated probabilities
        g.node.remove(node)
    const = lambda name, a: g.initializer.append(numpy_helper.from_array(np.asarray(a, np.float32), name))  # noqa: E731
    if calibrator.method == "temperature":
        const("calibration.temperature", [calibrator.temperature])
        nodes = [
            helper.make_node("Log", [raw], ["calibration.log"]),
            helper.make_node("Div", ["calibration.log", "calibration.temperature"], ["calibration.z"]),
            helper.make_node("Softmax", ["calibration.z"], ["probabilities"], axis=1),
        ]
    else:
        from .calibration import ISOTONIC_FLOOR

        for name in ("lower", "upper", "slope", "base"):
            const(f"calibration.{name}", getattr(calibrator, name))
        const("calibration.floor", [ISOTONIC_FLOOR])
        g.initializer.append(numpy_helper.from_array(np.array([2], np.int64), "calibration.axis2"))
        g.initializer.append(numpy_helper.from_array(np.array([1], np.int64), "calibration.axis1"))
        nodes = [
            helper.make_node("Unsqueeze", [raw, "calibration.axis2"], ["calibration.p3"]),
            helper.make_node("Max", ["calibration.p3", "calibration.lower"], ["calibration.above"]),
            helper.make_node("Min", ["calibration.above", "calibration.upper"], ["calibration.clipped"]),
            helper.make_node("Sub", ["calibration.clipped", "calibration.lower"], ["calibration.run"]),
            helper.make_node("Mul", ["calibration.run", "calibration.slope"], ["calibration.rise"]),
            helper.make_node("ReduceSum", ["calibration.rise", "calibration.axis2"], ["calibration.sum"], keepdims=0),
            helper.make_node("Add", ["calibration.sum", "calibration.base"], ["calibration.mapped"]),
            helper.make_node("Mul", [raw, "calibration.floor"], ["calibration.kept"]),
            helper.make_node("Add", ["calibration.mapped", "calibration.kept"], ["calibration.q"]),
            helper.make_node("ReduceSum", ["calibration.q", "calibration.axis1"], ["calibration.total"], keepdims=1),
            helper.make_node("Div", ["calibration.q", "calibration.total"], ["probabilities"]),
        ]
    g.node.extend([*nodes, helper.make_node("ArgMax", ["probabilities"], ["label"], axis=1, keepdims=0)])
    return model


def novelty_graph(model, features: str, novelty):
    """``model``'s graph with the output ``unknown_score``: :class:`deepterra.models.novelty.NeighbourDistance` of
    the tensor ``features`` (the input itself, or a net's ``embedding`` output, which then leaves the outputs), in
    float32 as the model computes it."""
    from onnx import TensorProto, helper, numpy_helper

    g = model.graph
    train = np.ascontiguousarray(novelty.train_.T, np.float32)  # (features, stored)
    k = min(novelty.k, train.shape[1])
    for name, value in (
        ("novelty.train", train),
        ("novelty.axis1", np.array([1], np.int64)),
        ("novelty.k", np.array([k], np.int64)),
        ("novelty.kth", np.array(k - 1, np.int64)),
        ("novelty.tiny", np.array([1e-12], np.float32)),
        ("novelty.one", np.array([1.0], np.float32)),
    ):
        g.initializer.append(numpy_helper.from_array(value, name))
    g.node.extend(
        [
            helper.make_node("Flatten", [features], ["novelty.flat"], axis=1),
            helper.make_node("ReduceL2", ["novelty.flat", "novelty.axis1"], ["novelty.norm"], keepdims=1),
            helper.make_node("Max", ["novelty.norm", "novelty.tiny"], ["novelty.safe_norm"]),
            helper.make_node("Div", ["novelty.flat", "novelty.safe_norm"], ["novelty.unit"]),
            helper.make_node("MatMul", ["novelty.unit", "novelty.train"], ["novelty.similarity"]),
            helper.make_node("TopK", ["novelty.similarity", "novelty.k"], ["novelty.top", "novelty.top_index"], axis=1),
            helper.make_node("Gather", ["novelty.top", "novelty.kth"], ["novelty.kth_similarity"], axis=1),
            helper.make_node("Sub", ["novelty.one", "novelty.kth_similarity"], ["unknown_score"]),
        ]
    )
    kept = [o for o in g.output if o.name != "embedding"]
    del g.output[:]
    g.output.extend([*kept, helper.make_tensor_value_info("unknown_score", TensorProto.FLOAT, ["n"])])
    return model


def _rename(model, old: str, new: str) -> None:
    """Every use of the value ``old`` in ``model``'s graph (nodes, inputs, outputs) renamed ``new``."""
    g = model.graph
    for node in g.node:
        node.input[:] = [new if n == old else n for n in node.input]
        node.output[:] = [new if n == old else n for n in node.output]
    for value in (*g.input, *g.output):
        if value.name == old:
            value.name = new


def _union_opsets(models) -> list:
    from onnx import helper

    versions = {}
    for m in models:
        for op in m.opset_import:
            versions[op.domain] = max(versions.get(op.domain, 0), op.version)
    return [helper.make_opsetid(d, v) for d, v in versions.items()]


def _merged(front, body, body_input: str, prefix: str):
    """``front``'s output ``features`` into ``body``'s input ``body_input``, the body's names prefixed ``prefix``;
    both brought to one IR version and one set of opsets first, as merging asks."""
    from onnx import compose

    ir = max(front.ir_version, body.ir_version)
    opsets = _union_opsets([front, body])
    for m in (front, body):
        m.ir_version = ir
        del m.opset_import[:]
        m.opset_import.extend(opsets)
    return compose.merge_models(front, body, io_map=[("features", body_input)], prefix2=prefix)


def embedding_front(input_shape: tuple[int, ...], head):
    """The frozen ImageNet backbone's ``embed`` features of the images (:func:`deepterra.features.backbone.
    embed_features`) in front of ``head``, a model whose input is those features; the graph answers what ``head``
    answers, from the images."""
    import torch

    from ..features.backbone import EMBED, as_rgb_batch, pretrained

    class Embedding(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = pretrained(EMBED["backbone"])

        def forward(self, x):
            x = as_rgb_batch(x)
            if tuple(x.shape[-2:]) != (EMBED["size"], EMBED["size"]):
                x = torch.nn.functional.interpolate(
                    x, size=(EMBED["size"],) * 2, mode="bilinear", align_corners=False, antialias=True
                )
            return self.net.features(x)

    model = _merged(torch_graph(Embedding(), input_shape, ["features"]), head, INPUT, "head.")
    for name in [o.name for o in model.graph.output]:
        _rename(model, name, name.removeprefix("head."))
    return model


def mean_graph(models, n_classes: int):
    """Models with the same ``input`` side by side: ``probabilities`` their mean, ``label`` its most probable class;
    the first model's ``unknown_score`` where it has one."""
    from onnx import TensorProto, compose, helper

    if len(models) == 1:
        return models[0]
    parts = []
    for i, m in enumerate(models):
        m = compose.add_prefix(m, f"m{i}.")
        _rename(m, f"m{i}.{INPUT}", INPUT)
        parts.append(m)
    first = parts[0].graph
    nodes = [n for p in parts for n in p.graph.node]
    nodes += [
        helper.make_node("Mean", [f"m{i}.probabilities" for i in range(len(parts))], ["probabilities"]),
        helper.make_node("ArgMax", ["probabilities"], ["label"], axis=1, keepdims=0),
    ]
    outputs = [
        helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["n", n_classes]),
        helper.make_tensor_value_info("label", TensorProto.INT64, ["n"]),
    ]
    if any(o.name == "m0.unknown_score" for o in first.output):
        nodes.append(helper.make_node("Identity", ["m0.unknown_score"], ["unknown_score"]))
        outputs.append(helper.make_tensor_value_info("unknown_score", TensorProto.FLOAT, ["n"]))
    graph = helper.make_graph(
        nodes,
        "mean",
        [first.input[0]],
        outputs,
        [t for p in parts for t in p.graph.initializer],
        value_info=[v for p in parts for v in p.graph.value_info],
    )
    model = helper.make_model(graph, opset_imports=_union_opsets(parts))
    model.ir_version = max(p.ir_version for p in parts)
    model.functions.extend([f for p in parts for f in p.functions])
    return model
