"""The nets over signal windows and feature vectors: the paper's DNN and slip CNN, the project's TCN, and
BorealTC's multi-channel-spectrogram CNN."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .layers import CausalBlock, Channels, Dropout, Rows, Spectrogram
from .recipes import ModernRecipe
from .registry import register
from .training import TorchNet


@register("dnn")
class DNNClassifier(TorchNet):
    """The paper's DNN: one dense layer of 100 sigmoid units, then softmax."""

    bf16_pays = False  # one matrix product: casting costs what bf16 saves (BENCHMARKS.md)

    def _network(self, input_shape):
        return nn.Sequential(
            nn.Flatten(), nn.Linear(int(np.prod(input_shape)), 100), nn.Sigmoid(), nn.Linear(100, self.n_outputs)
        )


@register("cnn1d")
class CNN1DClassifier(TorchNet):
    """The paper's slip CNN: conv 128, 64, 32 (kernel 3, ReLU, 'same') -> max-pool 2 -> dropout 0.1
    -> dense 100 ReLU -> softmax. Over time for windows, over the 4 features for vectors; the convolutions run
    as 1 x 3 ones over rows (see ``Rows``)."""

    def _norm_axes(self, ndim):
        return (0, 1) if ndim == 3 else (0,)  # windows: per channel, over samples and time

    def _network(self, input_shape):
        length, channels = (input_shape[0], 1) if len(input_shape) == 1 else input_shape
        pooled = max(length // 2, 1)
        return nn.Sequential(
            Rows(),
            nn.Conv2d(channels, 128, (1, 3), padding="same"),
            nn.ReLU(),
            nn.Conv2d(128, 64, (1, 3), padding="same"),
            nn.ReLU(),
            nn.Conv2d(64, 32, (1, 3), padding="same"),
            nn.ReLU(),
            nn.MaxPool2d((1, 2)) if length >= 2 else nn.Identity(),
            Dropout(0.1),
            nn.Flatten(),  # (C, L) order, as the 1-D net flattened
            nn.Linear(32 * pooled, 100),
            nn.ReLU(),
            nn.Linear(100, self.n_outputs),
        )

    def _weights_metadata(self):
        return {"conv": "rows"}

    def _upgrade(self, tensors, metadata):
        """Weights saved when the convolutions were 1-D: each kernel (out, in, k) becomes (out, in, 1, k)."""
        if metadata.get("conv") == "rows":
            return tensors
        return {k: v.unsqueeze(2) if v.ndim == 3 else v for k, v in tensors.items()}


class _TCN(nn.Module):
    def __init__(self, channels_in: int, width: int, levels: int, kernel: int, dropout: float, n_out: int):
        super().__init__()
        self.inp = nn.Sequential(Channels(), nn.Conv1d(channels_in, width, 1))
        self.blocks = nn.Sequential(*[CausalBlock(width, kernel, 2**i, dropout) for i in range(levels)])
        self.head = nn.Linear(2 * width, n_out)

    def forward(self, x):
        h = self.blocks(self.inp(x))
        return self.head(torch.cat([h[:, :, -1], h.mean(2)], dim=1))  # the latest step and the window's summary


@register("tcn")
class TCNClassifier(ModernRecipe, TorchNet):
    """The project's temporal convolutional net over a signal window: a 1x1 stem, ``levels`` residual blocks
    of dilated causal convolutions (dilation 1, 2, 4, …; receptive field 1 + 2 (k - 1)(2^levels - 1) samples),
    then the last step and the window mean into a linear head. AdamW with a one-cycle schedule, batch 128."""

    def __init__(
        self,
        n_classes: int = 3,
        epochs: int = 25,
        batch_size: int = 128,
        learning_rate: float = 3e-3,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
        width: int = 32,
        levels: int = 4,
        kernel: int = 3,
        dropout: float = 0.1,
        weight_decay: float = 1e-2,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, precision)
        self.width, self.levels, self.kernel, self.dropout, self.weight_decay = (
            width,
            levels,
            kernel,
            dropout,
            weight_decay,
        )

    def _norm_axes(self, ndim):
        return (0, 1) if ndim == 3 else (0,)

    def _network(self, input_shape):
        channels = 1 if len(input_shape) == 1 else input_shape[1]
        return _TCN(channels, self.width, self.levels, self.kernel, self.dropout, self.n_outputs)


@register("mcs_cnn")
class MCSCNNClassifier(ModernRecipe, TorchNet):
    """BorealTC's CNN (LaRocque et al., IROS 2024), re-implemented from its description: multi-channel
    spectrograms — short-time spectra of every channel, Hamming window (0.4 s frames, 0.2 s hop at 100 Hz) —
    then a 1x1 convolution across channels, batch norm, one 3x3 convolution (``filters``, 'same') with ReLU,
    and a linear layer over the whole time-frequency map. Their recipe trained with Adam-type steps from 0.005;
    here AdamW with a one-cycle schedule to that rate, batch 64, 30 epochs (a CPU budget, in place of their
    150 epochs of batch 10 with early stopping)."""

    def __init__(
        self,
        n_classes: int = 5,
        epochs: int = 30,
        batch_size: int = 64,
        learning_rate: float = 5e-3,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
        frame: int = 40,
        hop: int = 20,
        filters: int = 32,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, precision)
        self.frame, self.hop, self.filters = frame, hop, filters

    def _norm_axes(self, ndim):
        return (0, 1)  # per channel, over windows and time

    def _network(self, input_shape):
        width, channels = input_shape
        if width < self.frame:
            raise ValueError(f"mcs_cnn: a window of {width} samples is shorter than one {self.frame}-sample frame")
        spec = Spectrogram(self.frame, self.hop)
        with torch.no_grad():
            shape = spec(torch.zeros(1, *input_shape)).shape
        return nn.Sequential(
            spec,
            nn.Conv2d(channels, channels, 1),
            nn.BatchNorm2d(channels),
            nn.Conv2d(channels, self.filters, 3, padding="same"),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(self.filters * shape[2] * shape[3], self.n_outputs),
        )
