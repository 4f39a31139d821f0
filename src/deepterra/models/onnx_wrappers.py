"""The ONNX graphs that wrap a model's own (see :mod:`.onnx` for the contract): the contract's outputs after a graph
(:func:`chain`), the calibration and the unknown score inside it, the frozen backbone in front of a head, and the mean
of models side by side."""

from __future__ import annotations

import numpy as np

from .onnx import INPUT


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
        for name in ("lower", "upper", "slope", "base"):
            const(f"calibration.{name}", getattr(calibrator, name))
        const("calibration.floor", [calibrator.floor])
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

    from .onnx_nets import torch_graph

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
