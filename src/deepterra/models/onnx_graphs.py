"""The ONNX graphs of the classical models (see :mod:`.onnx` for the contract and the files): a scikit-learn pipeline
or tree ensemble converted, a tree model's window statistics, the reshape in front; and the names every graph
shares. A net's graph is in :mod:`.onnx_nets`; the wrappers (the contract's outputs, the calibration, the unknown
score, the backbone in front of a head, the mean of models) in :mod:`.onnx_wrappers`."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import DeepterraError
from .onnx import INPUT, ML_OPSET, OPSET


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
    by NumPy's formula; the band energies come from the real DFT as fixed matrix products. Written node by node (no
    tracing exporter: a fit saves this graph, in milliseconds)."""
    from onnx import TensorProto, helper, numpy_helper

    nodes, consts = [], []

    def const(name: str, value) -> str:
        consts.append(numpy_helper.from_array(np.asarray(value), name))
        return name

    def node(op: str, inputs: list[str], output: str, **attrs) -> str:
        nodes.append(helper.make_node(op, inputs, [output], **attrs))
        return output

    def at(tensor: str, index: int, name: str) -> str:  # (n, W, C) -> (n, C): the index-th sample
        return node("Gather", [tensor, const(f"{name}_at", np.array(index, np.int64))], name, axis=1)

    axis1 = const("axis1", np.array([1], np.int64))
    x = node("Cast", [INPUT], "x", to=TensorProto.DOUBLE)
    s = node("TopK", [x, const("width", np.array([width], np.int64))], "sorted", axis=1, largest=0, sorted=1)
    nodes[-1].output.append("sorted_index")
    mean = node("ReduceMean", [x, axis1], "mean", keepdims=0)
    centred = node("Sub", [x, node("Unsqueeze", [mean, axis1], "mean_w")], "centred")
    var = node("ReduceMean", [node("Mul", [centred, centred], "square"), axis1], "var", keepdims=0)
    feats = [mean, node("Sqrt", [var], "std"), at(s, 0, "min"), at(s, width - 1, "max")]
    pos = np.array([10, 50, 90]) / 100 * (width - 1)
    for k, p in enumerate(pos):
        lo, hi, t = int(np.floor(p)), int(np.ceil(p)), float(p - np.floor(p))
        a, b = at(s, lo, f"q{k}_lo"), at(s, hi, f"q{k}_hi")
        gap = node("Sub", [b, a], f"q{k}_gap")
        if t >= 0.5:  # NumPy's lerp works from the nearer end
            feats.append(
                node("Sub", [b, node("Mul", [gap, const(f"q{k}_1mt", np.float64(1 - t))], f"q{k}_d")], f"q{k}")
            )
        else:
            feats.append(node("Add", [a, node("Mul", [gap, const(f"q{k}_t", np.float64(t))], f"q{k}_d")], f"q{k}"))
    last, first = at(x, width - 1, "last"), at(x, 0, "first")
    feats += [last, node("Sub", [last, first], "trend")]
    if spectral_bands:
        n_bins = width // 2 + 1
        angle = 2 * np.pi * np.outer(np.arange(width), np.arange(n_bins)) / width
        taper = np.hanning(width)[:, None]
        edges = np.linspace(1, n_bins, spectral_bands + 1).astype(int)  # skip the DC bin, as window_statistics
        bands = np.zeros((n_bins, spectral_bands))
        for b, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
            bands[lo : max(hi, lo + 1), b] = 1
        over_time = node("Transpose", [centred], "centred_cw", perm=[0, 2, 1])  # (n, C, W)
        parts = []
        for name, basis in (("cos", np.cos(angle)), ("sin", np.sin(angle))):
            product = node("MatMul", [over_time, const(name, taper * basis)], f"{name}_part")
            parts.append(node("Mul", [product, product], f"{name}_power"))
        power = node("Add", parts, "power")  # (n, C, bins)
        energy = node("MatMul", [power, const("bands", bands)], "energy")  # (n, C, B)
        log = node("Log", [node("Add", [energy, const("one", np.float64(1.0))], "energy1")], "log_energy")
        per_band = node("Transpose", [log], "log_bc", perm=[0, 2, 1])  # (n, B, C): band after band, as the function
        shape = const("band_shape", np.array([0, spectral_bands * channels], np.int64))
        feats.append(node("Reshape", [per_band, shape], "bands_flat"))
    out = node("Cast", [node("Concat", feats, "features64", axis=1)], "features", to=TensorProto.FLOAT)
    n_features = (9 + spectral_bands) * channels
    graph = helper.make_graph(
        nodes,
        "window_statistics",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["n", width, channels])],
        [helper.make_tensor_value_info(out, TensorProto.FLOAT, ["n", n_features])],
        consts,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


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
