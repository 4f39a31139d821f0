"""The ONNX graph of a PyTorch net, exported whole through ``torch.onnx`` (see :mod:`.onnx` for the contract), and the
module a fitted net is exported as (:class:`NetAnswer`: standardisation, the net, its answer)."""

from __future__ import annotations

import contextlib
import logging
import os
import warnings

import numpy as np
import torch
from torch import nn

from .onnx import INPUT, OPSET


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


class NetAnswer(nn.Module):
    """A fitted net as it answers: standardised input, then the class probabilities (temperature-scaled softmax)
    and the most probable class, or a regressor's value."""

    def __init__(
        self,
        net: nn.Module,
        mean: np.ndarray,
        scale: np.ndarray,
        temperature: float,
        regress: bool,
        embedding: nn.Linear | None = None,
    ):
        super().__init__()
        self.net, self.temperature, self.regress, self.embedding = net, float(temperature), regress, embedding
        self.register_buffer("mean", torch.from_numpy(np.ascontiguousarray(mean, np.float32)))
        self.register_buffer("scale", torch.from_numpy(np.ascontiguousarray(scale, np.float32)))

    def forward(self, x):
        seen, hook = [], None
        if self.embedding is not None:  # also answer what the layer reads: the unknown score's features
            hook = self.embedding.register_forward_pre_hook(lambda module, args: seen.append(args[0]))
        try:
            out = self.net((x - self.mean) / self.scale)
        finally:
            if hook is not None:
                hook.remove()
        if self.regress:
            return out[:, 0]
        proba = torch.softmax(out / self.temperature, dim=1)
        return (proba, proba.argmax(1), *[f.flatten(1) for f in seen])
