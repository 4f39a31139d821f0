"""Keras 2.x's Adadelta, the paper's optimiser, stepped so that large weights stay in cache.

The update is PyTorch's ``torch.optim.Adadelta`` (weight decay 0), operation for operation, so the numbers are
the same to the bit. PyTorch runs its nine elementwise passes over each whole weight tensor, one after the
other: for a weight larger than the cache every pass goes to memory (CNN1's dense layer holds 23 million weights;
its step took 76 ms, the DNN's 1.6 million 4.4 ms, half the DNN's training step). Here the passes run over
blocks of ``CHUNK`` values, which stay in cache from one pass to the next (59 ms and 2.5 ms; BENCHMARKS.md).
"""

from __future__ import annotations

import torch

#: Values per block: 1 MiB of float32 per tensor; the fastest of 16 K, 64 K, 256 K and whole tensors (measured).
CHUNK = 1 << 18


class Adadelta(torch.optim.Optimizer):
    def __init__(self, params, lr: float = 1.0, rho: float = 0.95, eps: float = 1e-7):
        super().__init__(params, {"lr": lr, "rho": rho, "eps": eps})

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, rho, eps = group["lr"], group["rho"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["acc_delta"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                tensors = (p, p.grad, state["square_avg"], state["acc_delta"])
                if all(t.is_contiguous() for t in tensors):
                    tensors, step = [t.view(-1) for t in tensors], CHUNK
                else:  # strided (a channels-last kernel, small): in one piece, as PyTorch does
                    step = len(p)
                for start in range(0, len(tensors[0]), step):
                    w, g, square_avg, acc_delta = (t[start:start + step] for t in tensors)
                    square_avg.mul_(rho).addcmul_(g, g, value=1 - rho)
                    std = square_avg.add(eps).sqrt_()
                    delta = acc_delta.add(eps).sqrt_().div_(std).mul_(g)
                    acc_delta.mul_(rho).addcmul_(delta, delta, value=1 - rho)
                    w.add_(delta, alpha=-lr)
        return loss
