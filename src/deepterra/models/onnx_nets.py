"""The ONNX graph of a PyTorch net, exported whole through ``torch.onnx`` (see :mod:`.onnx` for the contract)."""

from __future__ import annotations

import contextlib
import logging
import os
import warnings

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
