"""Layers the nets share: dropout with a fast CPU mask, the reshapes between signal windows, images and
convolutions, the spectrogram, the inverted-residual encoder, the image nets' batch augmentation; and what a net
costs (its multiply-adds, its largest activation)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn


class Dropout(nn.Module):
    """Dropout whose mask, on a CPU, comes from 16 random bits per value drawn by NumPy's PCG64 (seeded from
    PyTorch's generator, so a fixed seed still gives the same run): PyTorch's ``bernoulli_`` draws one
    Mersenne-Twister number per value on one thread, a tenth of a CNN1 step (BENCHMARKS.md, "Training speed").
    A value is kept with probability 1 - p rounded to 1/65,536. Elsewhere (a GPU) and in evaluation, PyTorch's own
    dropout."""

    def __init__(self, p: float):
        super().__init__()
        self.p = float(p)

    def forward(self, x):
        if not self.training or x.device.type != "cpu" or not self.p:
            return nn.functional.dropout(x, self.p, self.training)
        seed = int(torch.randint(0, 2**62, (1,)))
        bits = np.random.default_rng(seed).bit_generator.random_raw(-(-x.numel() // 4)).view(np.int16)
        bits = torch.from_numpy(bits[: x.numel()]).as_strided(x.shape, x.stride())  # x's own memory order
        keep = bits >= round(self.p * 65536) - 32768
        return x * keep.to(x.dtype).mul_(1 / (1 - self.p))


class Channels(nn.Module):
    """(n, L, C) -> (n, C, L); a plain feature vector (n, F) is a length-F sequence of one channel."""

    def forward(self, x):
        return x.unsqueeze(1) if x.ndim == 2 else x.transpose(1, 2)


class Rows(Channels):
    """(n, L, C) windows -> (n, C, 1, L), channels-last: each window one image row, for 1 x k 2-D convolutions,
    which oneDNN runs faster than its 1-D ones (BENCHMARKS.md, "Training speed"); a plain feature vector (n, F)
    is a row of F values in one channel."""

    def forward(self, x):
        return super().forward(x).unsqueeze(2).contiguous(memory_format=torch.channels_last)


class CausalBlock(nn.Module):
    """Two dilated causal convolutions (left padding only: an output never sees a later sample), batch norm,
    ReLU, dropout, and a residual connection."""

    def __init__(self, channels: int, kernel: int, dilation: int, dropout: float):
        super().__init__()
        self.pad = (kernel - 1) * dilation
        self.conv1 = nn.Conv1d(channels, channels, kernel, dilation=dilation, bias=False)
        self.conv2 = nn.Conv1d(channels, channels, kernel, dilation=dilation, bias=False)
        self.bn1, self.bn2 = nn.BatchNorm1d(channels), nn.BatchNorm1d(channels)
        self.drop = Dropout(dropout)

    def forward(self, x):
        h = self.drop(torch.relu(self.bn1(self.conv1(nn.functional.pad(x, (self.pad, 0))))))
        h = self.bn2(self.conv2(nn.functional.pad(h, (self.pad, 0))))
        return torch.relu(x + h)


class Spectrogram(nn.Module):
    """(n, W, C) windows -> (n, C, frequencies, frames): log(1 + |STFT|) of every channel, Hamming-tapered."""

    def __init__(self, frame: int, hop: int):
        super().__init__()
        self.frame, self.hop = frame, hop
        self.register_buffer("taper", torch.hamming_window(frame, periodic=False), persistent=False)

    def forward(self, x):
        frames = x.transpose(1, 2).unfold(2, self.frame, self.hop)  # (n, C, T, frame); the DC bin keeps the level
        return torch.log1p(torch.fft.rfft(frames * self.taper, dim=-1).abs()).transpose(2, 3)


class ImageChannels(nn.Module):
    """(n, H, W) gray or (n, H, W, C) -> (n, C, H, W)."""

    def forward(self, x):
        return x.unsqueeze(1) if x.ndim == 3 else x.permute(0, 3, 1, 2)


class FlattenHWC(nn.Module):
    """(n, C, H, W) -> (n, H * W * C), channels fastest, as Keras flattens: a free view of the channels-last
    maps the convolutions leave, whose gradient arrives channels-last too (flattening channel-first copied the
    maps, and max-pool's backward, handed a channel-first gradient, ran at a third of its speed)."""

    def forward(self, x):
        return x.permute(0, 2, 3, 1).flatten(1)


class InvertedResidual(nn.Module):
    """MobileNetV2's block (Sandler et al., CVPR 2018): 1x1 expansion, 3x3 depthwise convolution (the stride),
    1x1 linear projection, batch norm after each; a residual connection where the shape allows."""

    def __init__(self, cin: int, cout: int, stride: int, expand: int):
        super().__init__()
        mid = cin * expand
        self.residual = stride == 1 and cin == cout
        self.body = nn.Sequential(
            nn.Conv2d(cin, mid, 1, bias=False),
            nn.BatchNorm2d(mid),
            nn.Hardswish(),
            nn.Conv2d(mid, mid, 3, stride, 1, groups=mid, bias=False),
            nn.BatchNorm2d(mid),
            nn.Hardswish(),
            nn.Conv2d(mid, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        )

    def forward(self, x):
        return x + self.body(x) if self.residual else self.body(x)


def mobile_encoder(
    channels: int, widths: tuple[int, ...], blocks: tuple[int, ...], expand: int
) -> tuple[nn.Sequential, list[nn.Sequential]]:
    """dtnet's (and dtseg's) encoder: a stride-2 stem to ``widths[0]`` channels, then one stage per further width
    of ``blocks`` inverted-residual blocks, the first of each halving the resolution."""
    stem = nn.Sequential(nn.Conv2d(channels, widths[0], 3, 2, 1, bias=False), nn.BatchNorm2d(widths[0]), nn.Hardswish())
    stages = [
        nn.Sequential(*[InvertedResidual(cin if i == 0 else cout, cout, 2 if i == 0 else 1, expand) for i in range(n)])
        for cin, cout, n in zip(widths[:-1], widths[1:], blocks)
    ]
    return stem, stages


def augment_images(
    xb: torch.Tensor, gen: torch.Generator, crop_scale: float, crop_size: int | None, jitter: float
) -> torch.Tensor:
    """(n, H, W[, C]) images as a net trains on them. Per image: a random crop of ``crop_scale``..1 of the area
    (aspect 3/4..4/3) resized to ``crop_size`` px (None, or larger than the input: the input's size; training on
    crops smaller than the test images costs less and, as Touvron et al. found ("FixRes", NeurIPS 2019), tests
    well at the larger size), a horizontal and a vertical flip (ground seen from any side), and brightness,
    contrast and saturation jitter of ±``jitter`` (brightness in the units the pixels arrive in).
    One affine resampling for the whole batch."""
    n = len(xb)
    x = xb.unsqueeze(1) if xb.ndim == 3 else xb.permute(0, 3, 1, 2)
    u = torch.rand(n, 6, generator=gen)
    area = crop_scale + (1 - crop_scale) * u[:, 0]
    aspect = torch.exp((u[:, 1] - 0.5) * 2 * np.log(4 / 3))
    sx, sy = (area * aspect).sqrt().clamp(max=1), (area / aspect).sqrt().clamp(max=1)
    flip_x, flip_y = torch.where(u[:, 2] < 0.5, -1.0, 1.0), torch.where(u[:, 3] < 0.5, -1.0, 1.0)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0], theta[:, 1, 1] = sx * flip_x, sy * flip_y
    theta[:, 0, 2], theta[:, 1, 2] = (1 - sx) * (2 * u[:, 4] - 1), (1 - sy) * (2 * u[:, 5] - 1)
    size = list(x.shape[:2]) + [min(crop_size or n_px, n_px) for n_px in x.shape[2:]]  # never upsampled
    grid = nn.functional.affine_grid(theta, size, align_corners=False)
    x = nn.functional.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    j = (torch.rand(n, 3, 1, 1, 1, generator=gen) * 2 - 1) * jitter
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = x + j[:, 0]  # brightness (standardised units)
    x = mean + (x - mean) * (1 + j[:, 1])  # contrast
    if x.shape[1] > 1:
        grey = x.mean(dim=1, keepdim=True)
        x = grey + (x - grey) * (1 + j[:, 2])  # saturation
    return x.squeeze(1) if xb.ndim == 3 else x.permute(0, 2, 3, 1)


def _one_sample(net: nn.Module, input_shape: tuple[int, ...], hook: Callable) -> None:
    """One zero sample through ``net`` in eval mode, ``hook(module, output)`` called on every leaf module."""
    hooks = [
        m.register_forward_hook(lambda module, inputs, out: hook(module, out))
        for m in net.modules()
        if not list(m.children())
    ]
    was_training = net.training
    try:
        net.eval()
        with torch.no_grad():
            net(torch.zeros(1, *input_shape))
    finally:
        net.train(was_training)
        for h in hooks:
            h.remove()


def multiply_adds(net: nn.Module, input_shape: tuple[int, ...]) -> int:
    """Multiply-accumulate operations of one forward pass of one sample, counted over the convolutions and
    linear layers (what dominates; normalisation, activations and pooling are left out)."""
    total = 0

    def count(module, output):
        nonlocal total
        if isinstance(module, nn.Conv2d | nn.Conv1d):
            kernel = int(np.prod(module.kernel_size))
            total += output[0].numel() * (module.in_channels // module.groups) * kernel
        elif isinstance(module, nn.Linear):
            total += module.in_features * module.out_features

    _one_sample(net, input_shape, count)
    return total


def largest_activation(net: nn.Module, input_shape: tuple[int, ...]) -> int:
    """Values in the largest output of any layer, for one sample: what sizes a forward pass's working set."""
    largest = 0

    def measure(module, output):
        nonlocal largest
        if isinstance(output, torch.Tensor):
            largest = max(largest, output[0].numel())

    _one_sample(net, input_shape, measure)
    return largest
