"""The nets over images: the paper's two CNNs and deepterra's own dtnet."""

from __future__ import annotations

import torch
from torch import nn

from .layers import Dropout, FlattenHWC, ImageChannels, augment_images, mobile_encoder
from .recipes import ModernRecipe
from .registry import register
from .training import TorchNet


class _ImageNet(TorchNet):
    """Shared by the image nets: the paper's settings by default, one standardisation over all pixels."""

    def _norm_axes(self, ndim):
        return (0, 1, 2)  # one statistic over all pixels (per colour channel)


class _PaperCNN(_ImageNet):
    """The paper's two image CNNs: 3 x 3 'valid' convolutions (Keras' default), ReLU, 2 x 2 max-pools, dropout,
    dense 100, softmax."""

    def _features(self, channels: int) -> list[nn.Module]:
        raise NotImplementedError

    def _network(self, input_shape):
        channels = 1 if len(input_shape) == 2 else input_shape[2]
        body = nn.Sequential(ImageChannels(), *self._features(channels), FlattenHWC())
        with torch.no_grad():
            flat = body(torch.zeros(1, *input_shape)).shape[1]
        return nn.Sequential(*body, nn.Linear(flat, 100), nn.ReLU(), nn.Linear(100, self.n_outputs))

    def _weights_metadata(self):
        return {"flatten": "hwc"}

    def _upgrade(self, tensors, metadata):
        """Weights saved before the features were flattened channels-last: the dense layer's columns reordered
        from (C, H, W) to (H, W, C), so the net answers as it did."""
        if metadata.get("flatten") == "hwc":
            return tensors
        features, first_dense = self.net_[:-4], len(self.net_) - 3  # the net: features, flatten, dense, ReLU, dense
        with torch.no_grad():
            _, c, h, w = features(torch.zeros(1, *self.input_shape_)).shape
        key = f"net.{first_dense}.weight"
        tensors[key] = tensors[key].reshape(-1, c, h, w).permute(0, 2, 3, 1).reshape(-1, c * h * w).contiguous()
        return tensors


def _conv(cin, cout):
    # ReLU out of place: in bf16, PyTorch's in-place ReLU ran at half the speed of the out-of-place one
    return [nn.Conv2d(cin, cout, 3), nn.ReLU()]


def _conv_pool(cin, cout):
    """A convolution, then max-pool before the ReLU: the same values (ReLU is monotone), on a quarter of the
    pixels."""
    return [nn.Conv2d(cin, cout, 3), nn.MaxPool2d(2), nn.ReLU()]


@register("cnn1")
class CNN1Classifier(_PaperCNN):
    """The paper's CNN1: conv 32, 32, 64, 64 -> 2 x 2 max-pool -> dropout 0.25 -> dense 100 -> softmax."""

    def _features(self, c):
        return [*_conv(c, 32), *_conv(32, 32), *_conv(32, 64), *_conv_pool(64, 64), Dropout(0.25)]


@register("cnn2")
class CNN2Classifier(_PaperCNN):
    """The paper's CNN2: conv 32, 32 -> pool -> conv 64, 64 -> pool -> dropout 0.35 -> dense 100 -> softmax."""

    def _features(self, c):
        return [*_conv(c, 32), *_conv_pool(32, 32), *_conv(32, 64), *_conv_pool(64, 64), Dropout(0.35)]


class _DTNet(nn.Module):
    def __init__(
        self,
        channels: int,
        widths: tuple[int, ...],
        blocks: tuple[int, ...],
        expand: int,
        head: int,
        dropout: float,
        n_out: int,
    ):
        super().__init__()
        stem, stages = mobile_encoder(channels, widths, blocks, expand)
        self.net = nn.Sequential(
            ImageChannels(),
            stem,
            *stages,
            nn.Conv2d(widths[-1], head, 1, bias=False),
            nn.BatchNorm2d(head),
            nn.Hardswish(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            Dropout(dropout),
            nn.Linear(head, n_out),
        )

    def forward(self, x):
        return self.net(x)


@register("dtnet")
class DTNetClassifier(ModernRecipe, _ImageNet):
    """deepterra's own terrain net: a stride-2 stem, stages of inverted-residual blocks (each stage halves the
    resolution), a 1x1 head, global average pooling and a linear layer — about 1/30 of CNN1's multiply-adds on a
    128 px image, and resolution-free (the pooling makes any input size work). Trained with a modern recipe:
    AdamW with a one-cycle schedule, label smoothing, batch augmentation (random resized crops, flips, brightness,
    contrast and saturation jitter), and an inner validation split of the training side that picks the best epoch,
    stops after ``patience`` epochs without a gain, and calibrates the probabilities (:mod:`.calibration`)."""

    bf16_pays = False  # depthwise convolutions run slower in bf16 on oneDNN (BENCHMARKS.md)

    def __init__(
        self,
        n_classes: int = 11,
        epochs: int = 40,
        batch_size: int = 64,
        learning_rate: float = 6e-3,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
        widths: tuple[int, ...] = (16, 24, 40, 80),
        blocks: tuple[int, ...] = (2, 2, 2),
        expand: int = 4,
        head: int = 256,
        dropout: float = 0.2,
        weight_decay: float = 0.05,
        label_smoothing: float = 0.1,
        validation_fraction: float = 0.15,
        patience: int | None = 12,
        crop_scale: float = 0.35,
        crop_size: int | None = 96,
        jitter: float = 0.2,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, precision)
        self.widths, self.blocks, self.expand, self.head = tuple(widths), tuple(blocks), expand, head
        self.dropout, self.weight_decay, self.label_smoothing = dropout, weight_decay, label_smoothing
        self.validation_fraction, self.patience = validation_fraction, patience
        self.crop_scale, self.crop_size, self.jitter = crop_scale, crop_size, jitter

    def _network(self, input_shape):
        channels = 1 if len(input_shape) == 2 else input_shape[2]
        return _DTNet(channels, self.widths, self.blocks, self.expand, self.head, self.dropout, self.n_outputs)

    def _augment(self, xb, yb, gen):
        return augment_images(xb, gen, self.crop_scale, self.crop_size, self.jitter), yb
