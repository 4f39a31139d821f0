"""How the project's own nets learn, beside the paper's Keras-like defaults in :class:`.training.TorchNet`: a mix-in
recipe (AdamW, one-cycle, PyTorch's initialisation) and the standardisation of nets whose pretrained layers scale
their input themselves."""

from __future__ import annotations

import numpy as np
import torch


class ModernRecipe:
    """The project's recipe for its own nets: AdamW with a one-cycle schedule to each parameter group's rate, and
    PyTorch's initialisation (it suits ReLU and batch-normalised nets). A net whose layers learn at different rates
    gives its parameter groups (:meth:`_param_groups`)."""

    #: AdamW's own default, for nets whose constructor does not set it.
    weight_decay = 0.01

    def _param_groups(self, params) -> list[dict]:
        return [{"params": params, "lr": self.learning_rate}]

    def _init_weights(self, net):
        pass

    def _optimizer(self, params):
        return torch.optim.AdamW(self._param_groups(params), weight_decay=self.weight_decay)

    def _scheduler(self, opt, steps):
        return torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=[g["lr"] for g in opt.param_groups], total_steps=max(steps, 1)
        )


def as_given(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean 0, scale 1) of ``X``'s rank: no standardisation, for nets whose pretrained layers scale pixels
    themselves."""
    ones = (1,) * X.ndim
    return np.zeros(ones, np.float32), np.ones(ones, np.float32)


def running_mean(mean: dict | None, state: dict, n: int) -> dict:
    """The mean of n + 1 state dicts from the mean of the first n; integer buffers (batch counts) take the last."""
    if mean is None:
        return {k: v.detach().clone() for k, v in state.items()}
    return {
        k: (m + (v.detach() - m) / (n + 1)) if m.is_floating_point() else v.detach().clone()
        for (k, m), v in zip(mean.items(), state.values())
    }
