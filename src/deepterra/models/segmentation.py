"""``dtseg``: deepterra's whole-frame terrain mapper, a small segmentation net behind the same contract.

``fit(frames, masks)`` takes (n, H, W[, C]) frames and (n, H, W) class masks (255: unlabelled, ignored by the loss
and the scores); ``predict`` gives (n, H, W) label maps and ``predict_proba`` (n, K, H, W) probabilities.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..errors import DeepterraError
from ..features.backbone import BACKBONES, PIXEL_MEAN, PIXEL_STD, EfficientNetLite, as_rgb_batch, imagenet_state
from .layers import ImageChannels, mobile_encoder
from .recipes import ModernRecipe, as_given
from .registry import register
from .training import TorchNet

#: The encoders dtseg builds on: dtnet's, learned from scratch, or the ImageNet-pretrained EfficientNet-Lite0's.
ENCODERS = ("dtnet", "lite0")
#: dtseg's losses over the labelled pixels, each with the same class weights: cross-entropy; focal (Lin et al.,
#: ICCV 2017: each pixel's term scaled by (1 - p)^gamma, so the many easy pixels count less); and lovasz, the
#: cross-entropy plus Berman et al.'s Lovász-softmax (CVPR 2018), a surrogate of the mean IoU itself.
LOSSES = ("cross-entropy", "focal", "lovasz")
FOCAL_GAMMA = 2.0


def focal_loss(logits, target, weight, ignore: int, gamma: float = FOCAL_GAMMA):
    """The class-weighted focal loss over the pixels whose target is not ``ignore``, normalised as weighted
    cross-entropy is (by the labelled pixels' summed weight), so gamma = 0 gives cross-entropy."""
    keep = target != ignore
    t = torch.where(keep, target, torch.zeros_like(target))
    logp = nn.functional.log_softmax(logits, 1).gather(1, t.unsqueeze(1)).squeeze(1)
    w = weight[t] * keep
    return -(w * (1 - logp.exp()).pow(gamma) * logp).sum() / w.sum().clamp(min=1e-12)


def lovasz_softmax(logits, target, ignore: int):
    """Berman, Rannen Triki & Blaschko (CVPR 2018), eq. 9 over the batch's labelled pixels: for each class present,
    the pixels' errors |1[c] - p_c| sorted from the largest, dotted with the steps of the Jaccard loss along that
    order (the Lovász extension's gradient); the mean over the classes present."""
    k = logits.shape[1]
    keep = (target != ignore).reshape(-1)
    p = logits.softmax(1).permute(0, 2, 3, 1).reshape(-1, k)[keep]
    t = target.reshape(-1)[keep]
    terms = []
    for c in range(k):
        fg = (t == c).float()
        if not fg.any():
            continue
        errors, order = (fg - p[:, c]).abs().sort(descending=True)
        fg = fg[order]
        jaccard = 1 - (fg.sum() - fg.cumsum(0)) / (fg.sum() + (1 - fg).cumsum(0))
        terms.append(errors @ torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]]))
    return torch.stack(terms).mean() if terms else logits.sum() * 0.0


def _pointwise(cin: int, cout: int, act: bool = True) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), *([nn.Hardswish()] if act else []))


class _DTNetEncoder(nn.Module):
    """dtnet's encoder: a stride-2 stem, then inverted-residual stages at 1/4, 1/8 and 1/16 of the frame."""

    def __init__(self, channels: int, widths: tuple[int, ...], blocks: tuple[int, ...], expand: int):
        super().__init__()
        self.image = ImageChannels()
        self.stem, stages = mobile_encoder(channels, widths, blocks, expand)
        self.stages = nn.ModuleList(stages)
        self.widths = tuple(widths[1:])

    def forward(self, x):
        feats = [self.stem(self.image(x))]
        for stage in self.stages:
            feats.append(stage(feats[-1]))
        return feats[1:]


class _LiteEncoder(nn.Module):
    """EfficientNet-Lite's blocks up to 1/16 of the frame (its 1/32 blocks and head left out), tapped at 1/4, 1/8
    and 1/16; grey frames repeated over the three channels its weights expect."""

    def __init__(self, backbone: EfficientNetLite):
        super().__init__()
        self.taps = [backbone.strides[s] for s in (4, 8, 16)]
        self.stem_pad, self.stem, self.bn = backbone._stem_pad, backbone._conv_stem, backbone._bn0
        self.blocks = nn.ModuleList(backbone._blocks[: self.taps[-1] + 1])
        self.widths = tuple(self.blocks[i]._bn2.num_features for i in self.taps)

    def forward(self, x):
        x = nn.functional.relu6(self.bn(self.stem(self.stem_pad((as_rgb_batch(x) - PIXEL_MEAN) / PIXEL_STD))))
        feats = []
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i in self.taps:
                feats.append(x)
        return feats


class _DTSeg(nn.Module):
    """An encoder's features at 1/4, 1/8 and 1/16 of the frame and a light decoder in the manner of MobileNetV3's
    LR-ASPP and feature pyramids: the 1/16 features, projected, upsampled and added to projections of the 1/8 and
    1/4 features, one depthwise-separable 3x3 convolution, a 1x1 classifier, bilinear upsampling to the frame.
    Fully convolutional: any frame of at least 16 px a side."""

    def __init__(self, encoder: nn.Module, decoder: int, n_out: int):
        super().__init__()
        self.encoder = encoder
        widths = encoder.widths
        self.top = _pointwise(widths[-1], decoder)
        self.laterals = nn.ModuleList(_pointwise(w, decoder, act=False) for w in widths[:-1])
        self.fuse = nn.Sequential(
            nn.Conv2d(decoder, decoder, 3, padding=1, groups=decoder, bias=False),
            nn.BatchNorm2d(decoder),
            nn.Hardswish(),
            _pointwise(decoder, decoder),
        )
        self.classify = nn.Conv2d(decoder, n_out, 1)

    def forward(self, x):
        size = x.shape[1:3]
        feats = self.encoder(x)
        h = self.top(feats[-1])
        for lateral, f in zip(reversed(self.laterals), reversed(feats[:-1])):  # 1/8, then 1/4
            h = nn.functional.interpolate(h, size=f.shape[-2:], mode="bilinear", align_corners=False) + lateral(f)
        h = self.classify(self.fuse(h))
        return nn.functional.interpolate(h, size=size, mode="bilinear", align_corners=False)


@register("dtseg")
class DTSegModel(ModernRecipe, TorchNet):
    """Terrain maps from whole frames. Trained on random ``crop_size`` crops (frames keep their scale) with flips
    and brightness/contrast jitter; ``loss`` (one of :data:`LOSSES`) over the labelled pixels, each class weighted by
    the inverse square root of its pixel share (rare classes such as big rocks count); AdamW with a one-cycle
    schedule; the inner validation split (by group) picks the best epoch and fits the softmax temperature.

    ``encoder="dtnet"`` learns dtnet's encoder from scratch; ``"lite0"`` starts from EfficientNet-Lite0's ImageNet
    weights (read from their package when fitting; a saved model holds every weight), whose pixels are scaled as
    Lite was trained instead of standardised, and whose encoder steps at ``backbone_rate`` times the decoder's
    learning rate."""

    predict_batch = 16
    own_temperature = True
    regresses = False
    onnx_any_size = (1, 2)  # fully convolutional: frames of any size
    bf16_pays = False  # dtnet's encoder: depthwise convolutions (see DTNetClassifier)

    def __init__(
        self,
        n_classes: int = 4,
        epochs: int = 20,
        batch_size: int = 16,
        learning_rate: float = 4e-3,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
        widths: tuple[int, ...] = (16, 24, 40, 80),
        blocks: tuple[int, ...] = (2, 2, 3),
        expand: int = 4,
        decoder: int = 64,
        weight_decay: float = 0.01,
        validation_fraction: float = 0.1,
        patience: int | None = 6,
        crop_size: int = 128,
        jitter: float = 0.2,
        balance: bool = True,
        encoder: str = "dtnet",
        backbone_rate: float = 0.25,
        unlabelled: int = 255,
        loss: str = "cross-entropy",
        rare_crops: float = 0.0,
    ):
        self.n_classes, self.epochs, self.batch_size, self.learning_rate = n_classes, epochs, batch_size, learning_rate
        self.random_state, self.device, self.precision = random_state, device, precision
        self.widths, self.blocks, self.expand, self.decoder = tuple(widths), tuple(blocks), expand, decoder
        self.weight_decay, self.validation_fraction, self.patience = weight_decay, validation_fraction, patience
        self.crop_size, self.jitter, self.balance = crop_size, jitter, balance
        self.encoder, self.backbone_rate = encoder, backbone_rate
        self.unlabelled = unlabelled  # the mask value of pixels nobody labelled: no loss, no score
        self.loss, self.rare_crops = loss, rare_crops

    def fit(self, X, y, eval_set=None, groups=None):
        if self.encoder not in ENCODERS:
            raise DeepterraError(f"dtseg: encoder {self.encoder!r}; expected one of {', '.join(ENCODERS)}")
        if self.loss not in LOSSES:
            raise DeepterraError(f"dtseg: loss {self.loss!r}; expected one of {', '.join(LOSSES)}")
        y = np.asarray(y)
        counts = np.bincount(y[y != self.unlabelled].ravel(), minlength=self.n_classes)[: self.n_classes].astype(float)
        share = counts / max(counts.sum(), 1)
        weight = np.where(counts > 0, 1 / np.sqrt(np.maximum(share, 1e-6)), 0.0) if self.balance else (counts > 0) * 1.0
        self.class_weight_ = (weight / max(weight[counts > 0].mean(), 1e-12)).astype(np.float32)
        self.rare_class_ = int(np.where(counts > 0, counts, np.inf).argmin())  # the fewest labelled pixels
        return self._fit_model(X, y, eval_set=eval_set, groups=groups)  # per-pixel: its own temperature, below

    @property
    def keeps_heap(self) -> bool:
        """Not under Lovász, whose sorted per-class temporaries change size every batch and fragment the kept heap
        (memory measured in BENCHMARKS.md, "The rare class on the maps")."""
        return self.loss != "lovasz"

    def _norm_axes(self, ndim):
        return (0, 1, 2)  # one statistic over all pixels (per colour channel)

    def _standardisation(self, X):
        if self.encoder == "dtnet":
            return super()._standardisation(X)
        return as_given(X)  # the encoder scales pixels as it was trained

    def _network(self, input_shape):
        if self.encoder == "lite0":
            encoder = _LiteEncoder(EfficientNetLite(BACKBONES["lite0"]))
        else:
            encoder = _DTNetEncoder(
                1 if len(input_shape) == 2 else input_shape[2], self.widths, self.blocks, self.expand
            )
        return _DTSeg(encoder, self.decoder, self.n_classes)

    def _init_weights(self, net):
        if self.encoder == "lite0":  # the ImageNet weights of the blocks it keeps; the decoder as PyTorch starts it
            state = imagenet_state("lite0")
            renamed = {"_conv_stem.": "stem.", "_bn0.": "bn.", "_blocks.": "blocks."}
            kept = {
                next(new + k[len(old) :] for old, new in renamed.items() if k.startswith(old)): v
                for k, v in state.items()
                if k.startswith(tuple(renamed))
            }
            net.encoder.load_state_dict({k: v for k, v in kept.items() if k in net.encoder.state_dict()})

    def _param_groups(self, params):
        decoder = [p for name, p in self.net_.named_parameters() if not name.startswith("encoder.")]
        rate = self.backbone_rate if self.encoder == "lite0" else 1.0
        return [
            {"params": self.net_.encoder.parameters(), "lr": self.learning_rate * rate},
            {"params": decoder, "lr": self.learning_rate},
        ]

    def _weights_metadata(self):
        return {"layout": "encoder"}

    def _upgrade(self, tensors, metadata):
        """Weights saved before the encoder was its own module: ``net.image/stem/stages.*`` under ``net.encoder``."""
        if metadata.get("layout") == "encoder":
            return tensors
        moved = ("net.stem.", "net.stages.")
        return {("net.encoder." + k[4:] if k.startswith(moved) else k): v for k, v in tensors.items()}

    def _loss(self):
        weight = torch.from_numpy(self.class_weight_).to(self.device)
        cross_entropy = nn.CrossEntropyLoss(weight=weight, ignore_index=self.unlabelled)
        if self.loss == "focal":
            return lambda out, y: focal_loss(out, y, weight, self.unlabelled)
        if self.loss == "lovasz":
            return lambda out, y: cross_entropy(out, y) + lovasz_softmax(out, y, self.unlabelled)
        return cross_entropy

    def _score(self, out, y):
        """Sum over the batch of each frame's pixel accuracy (labelled pixels only; a frame with none counts 0)."""
        labelled = y != self.unlabelled
        correct = ((out.argmax(1) == y) & labelled).flatten(1).sum(1)
        return (correct / labelled.flatten(1).sum(1).clamp(min=1)).sum()

    def _augment(self, xb, yb, gen):
        """The same random crop and flips for frame and mask; brightness and contrast jitter of the frame. A share
        ``rare_crops`` of the crops, among frames that hold the rarest class, is placed over one of its pixels."""
        n, h, w = yb.shape
        size = min(self.crop_size, h, w)
        tops = torch.randint(0, h - size + 1, (n,), generator=gen)
        lefts = torch.randint(0, w - size + 1, (n,), generator=gen)
        if self.rare_crops:
            rare = (yb == self.rare_class_).flatten(1).float()
            pick = (torch.rand(n, generator=gen) < self.rare_crops) & (rare.sum(1) > 0)
            if pick.any():
                at = torch.multinomial(rare[pick], 1, generator=gen).squeeze(1)
                offset = torch.randint(0, size, (2, int(pick.sum())), generator=gen)
                tops[pick] = (at // w - offset[0]).clamp(0, h - size)
                lefts[pick] = (at % w - offset[1]).clamp(0, w - size)
        tops, lefts = tops.tolist(), lefts.tolist()
        xb = torch.stack([x[t : t + size, s : s + size] for x, t, s in zip(xb, tops, lefts)])
        yb = torch.stack([y[t : t + size, s : s + size] for y, t, s in zip(yb, tops, lefts)])
        u = torch.rand(n, 2, generator=gen)
        for dim, flip in ((2, u[:, 0] < 0.5), (1, u[:, 1] < 0.5)):  # width, height
            xb, yb = xb.clone(), yb.clone()
            xb[flip], yb[flip] = xb[flip].flip(dim), yb[flip].flip(dim)
        j = (torch.rand(n, 2, generator=gen) * 2 - 1) * self.jitter
        shape = (n,) + (1,) * (xb.ndim - 1)
        mean = xb.flatten(1).mean(1).view(shape)
        xb = mean + (xb - mean) * (1 + j[:, 1].view(shape)) + j[:, 0].view(shape)
        return xb, yb.contiguous()

    def predict(self, X):
        return self.predict_proba(X).argmax(axis=1).astype(np.uint8)
