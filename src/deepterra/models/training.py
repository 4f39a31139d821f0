"""The trainer of every PyTorch net behind the scikit-learn contract, with the paper's Keras settings.

The paper's nets train as Keras 2.x did when the paper used it: Glorot-uniform weights and zero biases,
Adadelta with learning rate 1.0, rho 0.95, eps 1e-7, batch 100, 35 epochs, softmax cross-entropy.
The project's own nets take :class:`.recipes.ModernRecipe` instead. A regressor has one output trained on squared error.
``history_`` holds accuracy (classes) or mean absolute error (regression) per epoch, for train, and test when an
eval set is given. The nets themselves: :mod:`.signal_nets`, :mod:`.image_nets`; their layers: :mod:`.layers`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from sklearn.base import BaseEstimator, ClassifierMixin
from torch import nn

from .calibration import CalibratedProbabilities, fit_temperature
from .compute import heap_allocations, resolve_precision
from .layers import largest_activation
from .recipes import running_mean
from .splits import CALIBRATION_FRACTION, inner_split

WEIGHTS_FILE = "weights.safetensors"
#: Prediction outside training runs in chunks whose largest activation stays within this: one chunk of hundreds of
#: images asks for fresh memory a gigabyte at a time, and scores several times slower (BENCHMARKS.md, "Training
#: speed").
PREDICT_ACTIVATION_BYTES = 64 * 2**20


class TorchNet(CalibratedProbabilities, ClassifierMixin, BaseEstimator):
    """Standardise (statistics over samples, and over time/pixels for sequences and images), then a net; the
    constructor takes the settings every net has (a net with more adds its own)."""

    def __init__(
        self,
        n_classes: int = 3,
        epochs: int = 35,
        batch_size: int = 100,
        learning_rate: float = 1.0,
        random_state: int = 0,
        device: str = "cpu",
        precision: str = "fp32",
    ):
        self.n_classes, self.epochs, self.batch_size = n_classes, epochs, batch_size
        self.learning_rate, self.random_state, self.device = learning_rate, random_state, device
        self.precision = precision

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
    #: The last epochs whose weights are averaged (stochastic weight averaging along the schedule's tail, Izmailov et
    #: al., UAI 2018); 0: none. The average replaces the best epoch where the inner split's loss is no worse.
    #: Batch-norm statistics are averaged too, which is exact only where they are frozen (lite0's).
    average_epochs = 0
    #: Whether training keeps large blocks in the heap (``heap_allocations``): faster for tensors of the same sizes
    #: batch after batch; a loss whose temporaries change size every batch fragments it instead.
    keeps_heap = True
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
        with heap_allocations(self.keeps_heap):
            return self._fit(X, y, eval_set, groups)

    def _fit(self, X, y, eval_set, groups):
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
        averaged, n_averaged = None, 0
        for epoch in range(self.epochs):
            self.net_.train()
            order = torch.randperm(len(Xt), generator=gen)
            correct = total_loss = torch.zeros((), device=self.device)
            for start in range(0, len(order), self.batch_size):
                idx = order[start : start + self.batch_size]
                # index_select: row gathers faster than Xt[idx] (BENCHMARKS.md, "Training speed")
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
            if self.average_epochs and epoch >= self.epochs - self.average_epochs:
                averaged, n_averaged = running_mean(averaged, self.net_.state_dict(), n_averaged), n_averaged + 1
            if self.on_epoch:
                self.on_epoch(epoch + 1, self.epochs)
            if self.patience is not None and since_best > self.patience:
                break
        if n_averaged > 1:
            self.net_.load_state_dict(averaged)
            if len(val):
                with torch.no_grad():
                    history["averaged_val_loss"] = float(loss_fn(self._logits(Xv, warm=True), yv.to(self.device)))
            if not len(val) or history["averaged_val_loss"] <= best:
                best_state = averaged
            history["averaged"] = best_state is averaged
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
        memory and run fastest in chunks of ``predict_batch``; elsewhere each large block is a fresh mmap, so the
        chunks stay within PREDICT_ACTIVATION_BYTES."""
        self.net_.eval()
        per_sample = self.activation_size_ * (2 if bf16 else 4)  # bytes of the largest activation
        step = self.predict_batch if warm else max(1, min(self.predict_batch, PREDICT_ACTIVATION_BYTES // per_sample))
        with torch.autocast(device_type=torch.device(self.device).type, dtype=torch.bfloat16, enabled=bf16):
            return torch.cat([self.net_(Xt[i : i + step].to(self.device)) for i in range(0, len(Xt), step)])

    def _outputs(self, X) -> np.ndarray:
        return self._logits(self._prepare(X)).cpu().numpy().astype(float)

    def _proba(self, logits: np.ndarray) -> np.ndarray:
        logits = logits / self.temperature_
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def raw_proba(self, X):
        if self.task == "regress":
            raise ValueError(f"{self.registry_name}: a regressor has no class probabilities")
        return self._proba(self._outputs(X))

    has_own_features = True

    def _last_linear(self) -> nn.Linear | None:
        """The layer that maps the net's features to its answer: its last linear layer, if that gives the output."""
        last = [m for m in self.net_.modules() if isinstance(m, nn.Linear)]
        return last[-1] if last and last[-1].out_features == self.n_outputs else None

    def _outputs_and_features(self, X) -> tuple[np.ndarray, np.ndarray | None]:
        """Raw outputs and what the last linear layer read (None for a net without one), in one pass."""
        layer, seen = self._last_linear(), []
        if layer is None:
            return self._outputs(X), None
        hook = layer.register_forward_pre_hook(lambda module, args: seen.append(args[0].detach().float().cpu()))
        try:
            out = self._outputs(X)
        finally:
            hook.remove()
        return out, torch.cat(seen).reshape(len(out), -1).numpy()

    def embedding(self, X) -> np.ndarray | None:
        """The net's own features of each sample: what its last linear layer reads (after the pooling of an image
        net; dropout is off); None for a net without such a layer."""
        self.check_fitted()
        return self._outputs_and_features(X)[1]

    def proba_and_embedding(self, X):
        self.check_fitted()
        logits, features = self._outputs_and_features(X)
        return self.calibrated(self._proba(logits)), features

    def predict(self, X):
        self.check_fitted()
        if self.task == "regress":
            return self._outputs(X)[:, 0]
        return self.predict_proba(X).argmax(axis=1)

    #: Input axes beyond the batch that take any size in the exported graph (a segmentation net's frame).
    onnx_any_size: tuple[int, ...] = ()

    def _raw_graph(self, with_embedding: bool = False):
        """The graph from the model's own input to its raw answer (see :mod:`deepterra.models.onnx`)."""
        from .onnx_nets import NetAnswer, torch_graph

        regress = self.task == "regress"
        embedding = self._last_linear() if with_embedding else None
        answer = NetAnswer(self.net_, self.mean_, self.scale_, self.temperature_, regress, embedding)
        outputs = ["value"] if regress else ["probabilities", "label", *(["embedding"] if embedding else [])]
        return torch_graph(answer, self.input_shape_, outputs, self.onnx_any_size)

    # -- persistence: plain tensors, no code -------------------------------------------------
    def save_files(self, folder: Path) -> None:
        tensors = {f"net.{k}": v.detach().cpu().contiguous() for k, v in self.net_.state_dict().items()}
        tensors["mean"], tensors["scale"] = torch.from_numpy(self.mean_), torch.from_numpy(self.scale_)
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
