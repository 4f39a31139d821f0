"""Neural networks (PyTorch) behind the scikit-learn contract, with the paper's Keras settings.

The paper's nets train as Keras 2.x did when the paper used it: Glorot-uniform weights and zero biases,
Adadelta with learning rate 1.0, rho 0.95, eps 1e-7, batch 100, 35 epochs, softmax cross-entropy.
The project's own nets (``tcn``) override the optimiser and schedule. With ``task="regress"`` a net has
one output trained on squared error. ``history_`` holds accuracy (classes) or mean absolute error
(regression) per epoch, for train, and test when an eval set is given.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from sklearn.base import BaseEstimator, ClassifierMixin
from torch import nn

from .calibration import CALIBRATION_FRACTION, CalibratedProbabilities, fit_temperature, inner_split
from .classical import check_task
from .compute import heap_allocations, resolve_precision
from .registry import register

WEIGHTS_FILE = "weights.safetensors"
#: Prediction outside training runs in chunks whose largest activation stays within this: CNN1 scored 600 images
#: in one chunk (1.1 GB a feature map, fresh memory) at 70 img/s, 25-50 a chunk at 400 (bf16, two cores; BENCHMARKS.md).
PREDICT_ACTIVATION_BYTES = 64 * 2**20


class TorchClassifier(CalibratedProbabilities, ClassifierMixin, BaseEstimator):
    """Standardise (statistics over samples, and over time/pixels for sequences and images), then a net."""

    #: Called after each epoch with (epoch, n_epochs); set by whoever shows progress.
    on_epoch: Callable[[int, int], None] | None = None
    #: Whether bf16 autocast trains this net faster where the CPU has it (``precision="auto"`` asks).
    bf16_pays = True

    def _network(self, input_shape: tuple[int, ...]) -> nn.Module:
        raise NotImplementedError

    # -- preprocessing -----------------------------------------------------------------------
    def _norm_axes(self, ndim: int) -> tuple[int, ...]:
        """Axes the standardisation statistics pool over: per input position by default."""
        return (0,)

    def _standardisation(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mean, scale) the inputs are standardised with, from the training side, pooled over :meth:`_norm_axes`."""
        axes = self._norm_axes(X.ndim)
        mean = X.mean(axis=axes, keepdims=True)[0:1].astype(np.float32)
        return mean, (X.std(axis=axes, keepdims=True)[0:1] + 1e-8).astype(np.float32)

    def _prepare(self, X) -> torch.Tensor:
        X = (np.asarray(X, dtype=np.float32) - self.mean_) / self.scale_
        return torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32))

    @property
    def n_outputs(self) -> int:
        return 1 if self.task == "regress" else self.n_classes

    def _optimizer(self, params):
        """Keras 2.x's Adadelta, as the paper trained."""
        return torch.optim.Adadelta(params, lr=self.learning_rate, rho=0.95, eps=1e-7)

    def _scheduler(self, opt, steps: int):
        """A learning-rate schedule stepped once per batch; none for the paper's nets."""
        return None

    def _score(self, out: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Sum of per-sample accuracy (classes) or absolute error (regression) over a batch, left on the device
        (read once per epoch: no host synchronisation per batch)."""
        if self.task == "regress":
            return (out.squeeze(1) - y).abs().sum()
        return (out.argmax(1) == y).sum()

    # -- contract ----------------------------------------------------------------------------
    #: Share of the training side held out as an inner validation split (0: none, as the paper trained, unless the
    #: net calibrates: then :data:`.calibration.CALIBRATION_FRACTION`). With one, the weights of the epoch with the
    #: lowest validation loss are kept, training stops after ``patience`` epochs without a gain, and the net's
    #: calibration (:mod:`.calibration`) is fitted on it.
    validation_fraction = 0.0
    holds_out_validation = True
    #: Whether the net fits a softmax temperature of its own on that split (a segmentation net's, per pixel) instead.
    own_temperature = False
    patience: int | None = None
    label_smoothing = 0.0

    #: Samples per forward pass when predicting, at most (a segmentation net's whole frames need fewer); fewer
    #: where the largest activation would pass PREDICT_ACTIVATION_BYTES.
    predict_batch = 1000

    def _augment(self, xb: torch.Tensor, yb: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """A training batch as the net sees it; unchanged but for nets that augment."""
        return xb, yb

    def _loss(self):
        """Squared error (regression) or cross-entropy, label-smoothed as the net asks."""
        if self.task == "regress":
            return lambda out, target: nn.functional.mse_loss(out.squeeze(1), target)
        return nn.CrossEntropyLoss(label_smoothing=self.label_smoothing)

    def _validation_split(self, y: np.ndarray, groups) -> tuple[np.ndarray, np.ndarray]:
        """(train, validation) indices of the training side; groups (e.g. source images) stay on one side."""
        share = self.validation_fraction or (CALIBRATION_FRACTION if self.calibrates else 0.0)
        if not share:
            idx = np.arange(len(y))
            return idx, idx[:0]
        return inner_split(y, groups, share, self.random_state, stratify=self.task != "regress")

    def _fit_model(self, X, y, eval_set=None, groups=None):
        """Train on (X, y); ``eval_set`` is scored each epoch for the history only; ``groups`` keep the inner
        validation split (nets that have one) leak-free."""
        with heap_allocations():
            return self._fit(X, y, eval_set, groups)

    def _fit(self, X, y, eval_set, groups):
        check_task(self.task)
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y)
        torch.manual_seed(self.random_state)
        gen = torch.Generator().manual_seed(self.random_state)
        train, val = self._validation_split(y, None if groups is None else np.asarray(groups))
        self.validation_ = val
        self.mean_, self.scale_ = self._standardisation(X[train])
        self.input_shape_ = tuple(X.shape[1:])
        self.classes_ = np.arange(self.n_classes)
        self.temperature_ = 1.0
        self._build_net(init=True)
        self.precision_ = resolve_precision(self.precision, self.device, self.bf16_pays)
        bf16 = self.precision_ == "bf16"
        opt = self._optimizer(self.net_.parameters())
        regress = self.task == "regress"
        loss_fn = self._loss()
        Xt = self._prepare(X)
        yt = torch.from_numpy(y.astype(np.float32 if regress else np.int64))
        Xv, yv = Xt[val], yt[val]
        Xt, yt = Xt[train], yt[train]
        sched = self._scheduler(opt, self.epochs * -(-len(Xt) // self.batch_size))
        metric = "mae" if regress else "accuracy"
        history = {"epoch": [], f"train_{metric}": [], "loss": []}
        if len(val):
            history[f"val_{metric}"], history["val_loss"] = [], []
        if eval_set is not None:
            history[f"test_{metric}"] = []
            Xe, ye = self._prepare(eval_set[0]), np.asarray(eval_set[1])
        best, best_state, since_best = np.inf, None, 0
        for epoch in range(self.epochs):
            self.net_.train()
            order = torch.randperm(len(Xt), generator=gen)
            correct = total_loss = torch.zeros((), device=self.device)
            for start in range(0, len(order), self.batch_size):
                idx = order[start : start + self.batch_size]
                # index_select: row gathers at 3.6x the speed of Xt[idx] (1.2 ms of the DNN's 10 ms step)
                xb, yb = self._augment(Xt.index_select(0, idx), yt.index_select(0, idx), gen)
                xb, yb = xb.to(self.device), yb.to(self.device)
                opt.zero_grad(set_to_none=True)
                with torch.autocast(device_type=torch.device(self.device).type, dtype=torch.bfloat16, enabled=bf16):
                    logits = self.net_(xb)
                loss = loss_fn(logits.float(), yb)
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                total_loss = total_loss + loss.detach() * len(idx)
                correct = correct + self._score(logits.detach(), yb)
            history["epoch"].append(epoch + 1)
            history[f"train_{metric}"].append(float(correct) / len(Xt))
            history["loss"].append(float(total_loss) / len(Xt))
            if len(val):  # the best epoch by validation loss: smoother than accuracy on a few hundred samples
                out, target = self._logits(Xv, warm=True), yv.to(self.device)
                history[f"val_{metric}"].append(float(self._score(out, target)) / len(val))
                with torch.no_grad():
                    history["val_loss"].append(float(loss_fn(out, target)))
                if history["val_loss"][-1] < best:
                    best, since_best = history["val_loss"][-1], 0
                    best_state = {k: v.detach().clone() for k, v in self.net_.state_dict().items()}
                else:
                    since_best += 1
            if eval_set is not None:  # in the training precision: a curve, not the final score (always fp32)
                out = self._logits(Xe, bf16, warm=True).float().cpu().numpy()
                history[f"test_{metric}"].append(
                    float(np.abs(out[:, 0] - ye).mean() if regress else (out.argmax(1) == ye).mean())
                )
            if self.on_epoch:
                self.on_epoch(epoch + 1, self.epochs)
            if self.patience is not None and since_best > self.patience:
                break
        if best_state is not None:
            self.net_.load_state_dict(best_state)
            if self.own_temperature:
                self.temperature_ = fit_temperature(self._logits(Xv, warm=True).cpu(), yv)
        self.history_ = history
        return self

    @torch.no_grad()
    def _logits(self, Xt: torch.Tensor, bf16: bool = False, warm: bool = False) -> torch.Tensor:
        """Raw outputs of prepared inputs, in chunks (no temperature); under bf16 autocast if asked. ``warm``:
        inside ``fit``, whose heap keeps large blocks (``heap_allocations``), so the per-epoch passes reuse their
        memory and run fastest in chunks of ``predict_batch`` (CNN1: 373-472 img/s, against 303-340 in chunks of
        35); elsewhere each large block is a fresh mmap, so the chunks stay within PREDICT_ACTIVATION_BYTES."""
        self.net_.eval()
        per_sample = self.activation_size_ * (2 if bf16 else 4)  # bytes of the largest activation
        step = self.predict_batch if warm else max(1, min(self.predict_batch, PREDICT_ACTIVATION_BYTES // per_sample))
        with torch.autocast(device_type=torch.device(self.device).type, dtype=torch.bfloat16, enabled=bf16):
            return torch.cat([self.net_(Xt[i : i + step].to(self.device)) for i in range(0, len(Xt), step)])

    def _outputs(self, X) -> np.ndarray:
        return self._logits(self._prepare(X)).cpu().numpy().astype(float)

    def raw_proba(self, X):
        if self.task == "regress":
            raise ValueError(f"{self.registry_name}: a regressor has no class probabilities")
        logits = self._outputs(X) / self.temperature_
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def predict(self, X):
        if self.task == "regress":
            return self._outputs(X)[:, 0]
        return self.predict_proba(X).argmax(axis=1)

    #: Input axes beyond the batch that take any size in the exported graph (a segmentation net's frame).
    onnx_any_size: tuple[int, ...] = ()

    def _raw_graph(self):
        """The graph from the model's own input to its raw answer (see :mod:`deepterra.models.onnx`)."""
        from .onnx import torch_graph

        regress = self.task == "regress"
        answer = _Answer(self.net_, self.mean_, self.scale_, self.temperature_, regress)
        return torch_graph(
            answer, self.input_shape_, ["value"] if regress else ["probabilities", "label"], self.onnx_any_size
        )

    # -- persistence: plain tensors, no code -------------------------------------------------
    def save_files(self, folder: Path) -> None:
        tensors = {f"net.{k}": v.detach().cpu().contiguous() for k, v in self.net_.state_dict().items()}
        tensors["mean"] = torch.from_numpy(self.mean_)
        tensors["scale"] = torch.from_numpy(self.scale_)
        tensors["temperature"] = torch.tensor([self.temperature_], dtype=torch.float64)
        metadata = {"input_shape": ",".join(map(str, self.input_shape_)), **self._weights_metadata()}
        save_file(tensors, str(Path(folder) / WEIGHTS_FILE), metadata=metadata)

    def load_files(self, folder: Path) -> None:
        from safetensors import safe_open

        path = str(Path(folder) / WEIGHTS_FILE)
        with safe_open(path, framework="pt") as fh:
            metadata = fh.metadata()
        tensors = load_file(path)
        self.input_shape_ = tuple(int(s) for s in metadata["input_shape"].split(",") if s)
        self.mean_, self.scale_ = tensors.pop("mean").numpy(), tensors.pop("scale").numpy()
        self.temperature_ = float(tensors.pop("temperature", torch.ones(1))[0])
        self.classes_ = np.arange(self.n_classes)
        self._build_net(init=False)
        self.net_.load_state_dict({k[4:]: v for k, v in self._upgrade(tensors, metadata).items()})

    def _build_net(self, init: bool) -> None:
        """``net_`` for ``input_shape_``, initialised or not, channels-last (oneDNN's convolutions are fastest in
        NHWC), and the size of its largest activation, which sizes prediction's chunks."""
        net = self._network(self.input_shape_).to(self.device)
        if init:
            self._init_weights(net)  # before channels-last: the initialisers fill a tensor in memory order
        self.net_ = net.to(memory_format=torch.channels_last)
        self.activation_size_ = largest_activation(self.net_, self.input_shape_)

    def _weights_metadata(self) -> dict[str, str]:
        """What the weights file records beside the input shape: how to read the weights (see ``_upgrade``)."""
        return {}

    def _upgrade(self, tensors: dict, metadata: dict) -> dict:
        """Weights saved by an earlier layout of this net, brought to the current one (``net_``, built for the
        current layout, is there to look at); unchanged by default."""
        return tensors

    def _init_weights(self, net: nn.Module) -> None:
        """Keras defaults: Glorot-uniform kernels, zero biases."""
        for m in net.modules():
            if isinstance(m, (nn.Linear, nn.Conv1d, nn.Conv2d)):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)


def as_given(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean 0, scale 1) of ``X``'s rank: no standardisation, for nets whose pretrained layers scale pixels
    themselves."""
    ones = (1,) * X.ndim
    return np.zeros(ones, np.float32), np.ones(ones, np.float32)


class _Answer(nn.Module):
    """A fitted net as it answers: standardised input, then the class probabilities (temperature-scaled softmax)
    and the most probable class, or a regressor's value."""

    def __init__(self, net: nn.Module, mean: np.ndarray, scale: np.ndarray, temperature: float, regress: bool):
        super().__init__()
        self.net, self.temperature, self.regress = net, float(temperature), regress
        self.register_buffer("mean", torch.from_numpy(np.ascontiguousarray(mean, np.float32)))
        self.register_buffer("scale", torch.from_numpy(np.ascontiguousarray(scale, np.float32)))

    def forward(self, x):
        out = self.net((x - self.mean) / self.scale)
        if self.regress:
            return out[:, 0]
        proba = torch.softmax(out / self.temperature, dim=1)
        return proba, proba.argmax(1)


class _NetParams(TorchClassifier):
    def __init__(
        self,
        n_classes: int = 3,
        epochs: int = 35,
        batch_size: int = 100,
        learning_rate: float = 1.0,
        random_state: int = 0,
        device: str = "cpu",
        task: str = "classify",
        precision: str = "fp32",
    ):
        self.n_classes, self.epochs, self.batch_size = n_classes, epochs, batch_size
        self.learning_rate, self.random_state, self.device, self.task = learning_rate, random_state, device, task
        self.precision = precision


@register("dnn")
class DNNClassifier(_NetParams):
    """The paper's DNN: one dense layer of 100 sigmoid units, then softmax."""

    bf16_pays = False  # one matrix product: casting costs what bf16 saves (measured 0.5x on 4 features)

    def _network(self, input_shape):
        return nn.Sequential(
            nn.Flatten(), nn.Linear(int(np.prod(input_shape)), 100), nn.Sigmoid(), nn.Linear(100, self.n_outputs)
        )


class Dropout(nn.Module):
    """Dropout whose mask, on a CPU, comes from 16 random bits per value drawn by NumPy's PCG64 (seeded from
    PyTorch's generator, so a fixed seed still gives the same run): PyTorch's ``bernoulli_`` draws one
    Mersenne-Twister number per value on one thread, 200-260 ms for a CNN1 batch's 23 million values (of a 1.4 s
    step in bf16); the bits take 12 ms. A value is kept with probability 1 - p rounded to 1/65,536. Elsewhere (a GPU) and
    in evaluation, PyTorch's own dropout."""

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


class _Channels(nn.Module):
    """(n, L, C) -> (n, C, L); a plain feature vector (n, F) is a length-F sequence of one channel."""

    def forward(self, x):
        return x.unsqueeze(1) if x.ndim == 2 else x.transpose(1, 2)


class _Rows(_Channels):
    """(n, L, C) windows -> (n, C, 1, L), channels-last: each window one image row, for 1 x k 2-D convolutions,
    which oneDNN ran at 1.3-1.6x the speed of its 1-D ones on the slip CNN (fp32 and bf16; BENCHMARKS.md); a
    plain feature vector (n, F) is a row of F values in one channel."""

    def forward(self, x):
        return super().forward(x).unsqueeze(2).contiguous(memory_format=torch.channels_last)


@register("cnn1d")
class CNN1DClassifier(_NetParams):
    """The paper's slip CNN: conv 128, 64, 32 (kernel 3, ReLU, 'same') -> max-pool 2 -> dropout 0.1
    -> dense 100 ReLU -> softmax. Over time for windows, over the 4 features for vectors; the convolutions run
    as 1 x 3 ones over rows (see ``_Rows``)."""

    def _norm_axes(self, ndim):
        return (0, 1) if ndim == 3 else (0,)  # windows: per channel, over samples and time

    def _network(self, input_shape):
        length, channels = (input_shape[0], 1) if len(input_shape) == 1 else input_shape
        pooled = max(length // 2, 1)
        return nn.Sequential(
            _Rows(),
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


class _CausalBlock(nn.Module):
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


class _TCN(nn.Module):
    def __init__(self, channels_in: int, width: int, levels: int, kernel: int, dropout: float, n_out: int):
        super().__init__()
        self.inp = nn.Sequential(_Channels(), nn.Conv1d(channels_in, width, 1))
        self.blocks = nn.Sequential(*[_CausalBlock(width, kernel, 2**i, dropout) for i in range(levels)])
        self.head = nn.Linear(2 * width, n_out)

    def forward(self, x):
        h = self.blocks(self.inp(x))
        return self.head(torch.cat([h[:, :, -1], h.mean(2)], dim=1))  # the latest step and the window's summary


@register("tcn")
class TCNClassifier(_NetParams):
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
        task: str = "classify",
        precision: str = "fp32",
        width: int = 32,
        levels: int = 4,
        kernel: int = 3,
        dropout: float = 0.1,
        weight_decay: float = 1e-2,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, task, precision)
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

    def _init_weights(self, net):
        pass  # PyTorch's defaults (Kaiming-uniform) suit ReLU nets with batch norm

    def _optimizer(self, params):
        return torch.optim.AdamW(params, lr=self.learning_rate, weight_decay=self.weight_decay)

    def _scheduler(self, opt, steps):
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=self.learning_rate, total_steps=max(steps, 1))


class _Spectrogram(nn.Module):
    """(n, W, C) windows -> (n, C, frequencies, frames): log(1 + |STFT|) of every channel, Hamming-tapered."""

    def __init__(self, frame: int, hop: int):
        super().__init__()
        self.frame, self.hop = frame, hop
        self.register_buffer("taper", torch.hamming_window(frame, periodic=False), persistent=False)

    def forward(self, x):
        frames = x.transpose(1, 2).unfold(2, self.frame, self.hop)  # (n, C, T, frame); the DC bin keeps the level
        return torch.log1p(torch.fft.rfft(frames * self.taper, dim=-1).abs()).transpose(2, 3)


@register("mcs_cnn")
class MCSCNNClassifier(_NetParams):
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
        task: str = "classify",
        precision: str = "fp32",
        frame: int = 40,
        hop: int = 20,
        filters: int = 32,
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, task, precision)
        self.frame, self.hop, self.filters = frame, hop, filters

    def _norm_axes(self, ndim):
        return (0, 1)  # per channel, over windows and time

    def _network(self, input_shape):
        width, channels = input_shape
        if width < self.frame:
            raise ValueError(f"mcs_cnn: a window of {width} samples is shorter than one {self.frame}-sample frame")
        spec = _Spectrogram(self.frame, self.hop)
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

    def _init_weights(self, net):
        pass

    def _optimizer(self, params):
        return torch.optim.AdamW(params, lr=self.learning_rate)

    def _scheduler(self, opt, steps):
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=self.learning_rate, total_steps=max(steps, 1))


class _Image(nn.Module):
    """(n, H, W) gray or (n, H, W, C) -> (n, C, H, W)."""

    def forward(self, x):
        return x.unsqueeze(1) if x.ndim == 3 else x.permute(0, 3, 1, 2)


class _ImageNet(_NetParams):
    """Shared by the image nets: the paper's settings by default, one standardisation over all pixels."""

    def __init__(
        self,
        n_classes: int = 11,
        epochs: int = 35,
        batch_size: int = 100,
        learning_rate: float = 1.0,
        random_state: int = 0,
        device: str = "cpu",
        task: str = "classify",
        precision: str = "fp32",
    ):
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, task, precision)

    def _norm_axes(self, ndim):
        return (0, 1, 2)  # one statistic over all pixels (per colour channel)


class _FlattenHWC(nn.Module):
    """(n, C, H, W) -> (n, H * W * C), channels fastest, as Keras flattens: a free view of the channels-last
    maps the convolutions leave, whose gradient arrives channels-last too (flattening channel-first copied the
    maps, and max-pool's backward, handed a channel-first gradient, ran at a third of its speed)."""

    def forward(self, x):
        return x.permute(0, 2, 3, 1).flatten(1)


class _PaperCNN(_ImageNet):
    """The paper's two image CNNs: 3 x 3 'valid' convolutions (Keras' default), ReLU, 2 x 2 max-pools, dropout,
    dense 100, softmax."""

    def _features(self, channels: int) -> list[nn.Module]:
        raise NotImplementedError

    def _network(self, input_shape):
        channels = 1 if len(input_shape) == 2 else input_shape[2]
        body = nn.Sequential(_Image(), *self._features(channels), _FlattenHWC())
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


class _InvertedResidual(nn.Module):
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
        nn.Sequential(*[_InvertedResidual(cin if i == 0 else cout, cout, 2 if i == 0 else 1, expand) for i in range(n)])
        for cin, cout, n in zip(widths[:-1], widths[1:], blocks)
    ]
    return stem, stages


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
            _Image(),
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
class DTNetClassifier(_ImageNet):
    """deepterra's own terrain net: a stride-2 stem, stages of inverted-residual blocks (each stage halves the
    resolution), a 1x1 head, global average pooling and a linear layer — about 1/30 of CNN1's multiply-adds on a
    128 px image, and resolution-free (the pooling makes any input size work). Trained with a modern recipe:
    AdamW with a one-cycle schedule, label smoothing, batch augmentation (random resized crops, flips, brightness,
    contrast and saturation jitter), and an inner validation split of the training side that picks the best epoch,
    stops after ``patience`` epochs without a gain, and calibrates the probabilities (:mod:`.calibration`)."""

    bf16_pays = False  # depthwise convolutions run slower in bf16 on oneDNN (measured 0.76x at 128 px)

    def __init__(
        self,
        n_classes: int = 11,
        epochs: int = 40,
        batch_size: int = 64,
        learning_rate: float = 6e-3,
        random_state: int = 0,
        device: str = "cpu",
        task: str = "classify",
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
        super().__init__(n_classes, epochs, batch_size, learning_rate, random_state, device, task, precision)
        self.widths, self.blocks, self.expand, self.head = tuple(widths), tuple(blocks), expand, head
        self.dropout, self.weight_decay, self.label_smoothing = dropout, weight_decay, label_smoothing
        self.validation_fraction, self.patience = validation_fraction, patience
        self.crop_scale, self.crop_size, self.jitter = crop_scale, crop_size, jitter

    def _network(self, input_shape):
        channels = 1 if len(input_shape) == 2 else input_shape[2]
        return _DTNet(channels, self.widths, self.blocks, self.expand, self.head, self.dropout, self.n_outputs)

    def _init_weights(self, net):
        pass  # PyTorch's defaults suit batch-normalised nets

    def _optimizer(self, params):
        return torch.optim.AdamW(params, lr=self.learning_rate, weight_decay=self.weight_decay)

    def _scheduler(self, opt, steps):
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=self.learning_rate, total_steps=max(steps, 1))

    def _augment(self, xb, yb, gen):
        return augment_images(xb, gen, self.crop_scale, self.crop_size, self.jitter), yb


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
