"""The paper's optimiser, stepped in cache-sized blocks: the numbers of PyTorch's own Adadelta, to the bit."""

import pytest
import torch

from deepterra.models import optim


@pytest.mark.parametrize("chunk", [7, 1 << 18])
def test_blocked_adadelta_steps_exactly_as_pytorchs(chunk, monkeypatch):
    monkeypatch.setattr(optim, "CHUNK", chunk)
    torch.manual_seed(0)
    shapes = [(50, 3), (5, 4, 3, 3), (11,)]
    ours = [torch.nn.Parameter(torch.randn(s)) for s in shapes]
    ours[1] = torch.nn.Parameter(ours[1].detach().to(memory_format=torch.channels_last))  # strided: in one piece
    theirs = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    a = optim.Adadelta(ours, lr=1.0, rho=0.95, eps=1e-7)
    b = torch.optim.Adadelta(theirs, lr=1.0, rho=0.95, eps=1e-7)
    for step in range(4):
        for params, opt in ((ours, a), (theirs, b)):
            opt.zero_grad()
            loss = sum((p.sin() * (i + step + 1)).sum() for i, p in enumerate(params))
            loss.backward()
            opt.step()
    for p, q in zip(ours, theirs):
        assert torch.equal(p, q)
