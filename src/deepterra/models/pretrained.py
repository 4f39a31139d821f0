"""Terrain classifiers fine-tuned from an ImageNet-pretrained backbone (:mod:`deepterra.features.backbone`)."""

from __future__ import annotations

from torch import nn

from ..features.backbone import HEAD, EfficientNetLite, as_rgb_batch, backbone_spec, imagenet_state
from .layers import Dropout, augment_images
from .recipes import ModernRecipe, as_given
from .registry import register
from .training import TorchNet


class _Finetuned(nn.Module):
    """(n, H, W) grey or (n, H, W, 3) RGB in [0, 1] -> class logits: resized to ``size`` (where given and
    different), the backbone's pooled features, dropout, a linear layer. With ``freeze_bn`` the backbone's batch
    norms keep their ImageNet statistics in training too (their scale and shift still learn). With ``flip_test``
    the features outside training are the mean of the image's and its mirror image's (test-time augmentation; the
    head is linear, so the logits are their mean too, and the exported graph does the same)."""

    def __init__(
        self,
        backbone: EfficientNetLite,
        n_out: int,
        size: int | None,
        dropout: float,
        freeze_bn: bool,
        flip_test: bool = False,
    ):
        super().__init__()
        backbone._fc, backbone._dropout = nn.Identity(), nn.Identity()  # its ImageNet classifier: not needed
        self.backbone, self.size, self.freeze_bn, self.flip_test = backbone, size, freeze_bn, flip_test
        self.head = nn.Sequential(Dropout(dropout), nn.Linear(HEAD, n_out))

    def forward(self, x):
        x = as_rgb_batch(x)
        if self.size and tuple(x.shape[-2:]) != (self.size, self.size):
            x = nn.functional.interpolate(x, size=(self.size, self.size), mode="bilinear", align_corners=False)
        features = self.backbone.features(x)
        if self.flip_test and not self.training:
            features = (features + self.backbone.features(x.flip(-1))) / 2
        return self.head(features)

    def train(self, mode: bool = True):
        super().train(mode)
        if mode and self.freeze_bn:
            for m in self.backbone.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self


@register("lite0")
class Lite0Classifier(ModernRecipe, TorchNet):
    """EfficientNet-Lite0 (or, with ``backbone``, a larger Lite whose weights package is installed) with its ImageNet
    weights, fine-tuned whole: a new linear head at ``learning_rate``, the
    backbone at ``backbone_rate`` times it (the pretrained features move less than the head learns), AdamW with a
    one-cycle schedule (its warm-up lets the head settle before the backbone's steps grow), label smoothing, the
    backbone's batch norms kept at their ImageNet statistics (``freeze_bn``; batches of 32 estimate them poorly), the
    batch augmentation dtnet trains with (96 px crops, tested at the full size), and dtnet's inner validation split
    of the training side (grouped by source image where groups are given), which picks the best epoch and calibrates
    the probabilities. ``average_epochs`` averages the last epochs' weights, ``flip_test`` averages each image with
    its mirror image when answering. Grey images are repeated over the three channels the weights expect. A saved
    model holds all its weights, so it loads without the weights package; only fitting reads the package."""

    bf16_pays = False  # depthwise convolutions run slower in bf16 on oneDNN (as dtnet's)
    #: Images per pass of the per-epoch scoring inside ``fit``: at 128 px a 1,000-image pass held 6.7 GB of
    #: activations and ran far slower than its chunks
    predict_batch = 64

    def __init__(
        self,
        n_classes: int = 11,
        epochs: int = 12,
        batch_size: int = 32,
        learning_rate: float = 2e-3,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
        backbone_rate: float = 0.1,  # the recipe table on two folders (BENCHMARKS.md, issue 35)
        image_size: int | None = None,
        dropout: float = 0.2,
        weight_decay: float = 0.01,
        label_smoothing: float = 0.1,
        validation_fraction: float = 0.15,
        patience: int | None = None,
        freeze_bn: bool = True,
        crop_scale: float = 0.35,
        crop_size: int | None = 96,
        jitter: float = 0.1,
        backbone: str = "lite0",
        average_epochs: int = 0,
        flip_test: bool = False,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, precision)
        self.backbone_rate, self.image_size, self.dropout, self.weight_decay = (
            backbone_rate,
            image_size,
            dropout,
            weight_decay,
        )
        self.label_smoothing, self.validation_fraction, self.patience = label_smoothing, validation_fraction, patience
        self.freeze_bn, self.crop_scale, self.crop_size, self.jitter = freeze_bn, crop_scale, crop_size, jitter
        self.backbone, self.average_epochs, self.flip_test = backbone, average_epochs, flip_test

    def _standardisation(self, X):
        return as_given(X)  # the backbone scales pixels as it was trained

    def _network(self, input_shape):
        if len(input_shape) == 3 and input_shape[2] != 3:
            raise ValueError(f"{self.registry_name}: expected grey or RGB images, got {input_shape[2]} channels")
        return _Finetuned(
            EfficientNetLite(backbone_spec(self.backbone)),
            self.n_outputs,
            self.image_size,
            self.dropout,
            self.freeze_bn,
            self.flip_test,
        )

    def _init_weights(self, net):
        """The backbone's ImageNet weights (read from its package, hash checked); the head as PyTorch starts it."""
        net.backbone.load_state_dict(
            {k: v for k, v in imagenet_state(self.backbone).items() if not k.startswith("_fc.")}
        )

    def _param_groups(self, params):
        return [
            {"params": self.net_.backbone.parameters(), "lr": self.learning_rate * self.backbone_rate},
            {"params": self.net_.head.parameters(), "lr": self.learning_rate},
        ]

    def _augment(self, xb, yb, gen):
        return augment_images(xb, gen, self.crop_scale, self.crop_size, self.jitter), yb
