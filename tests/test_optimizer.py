"""The optimiser: the keypoint head at its own learning rate."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from xspec.model.network import MultiPoint
from xspec.model.xfeat import XFeatBackbone
from xspec.training.optimizer import adam


@pytest.mark.parametrize("make", [lambda: MultiPoint(width=0.25), XFeatBackbone])
def test_keypoint_head_gets_its_own_group(make) -> None:
    model = make()
    head = {id(p) for p in model.keypoint_head.parameters()}
    plain = adam(model, 3e-4)
    assert len(plain.param_groups) == 1 and plain.param_groups[0]["lr"] == 3e-4
    rest, kp = adam(model, 3e-4, 10.0).param_groups
    assert {id(p) for p in kp["params"]} == head and kp["lr"] == pytest.approx(3e-3)
    assert rest["lr"] == 3e-4 and not head & {id(p) for p in rest["params"]}
    every = [id(p) for p in model.parameters()]
    assert sorted(every) == sorted(id(p) for g in (rest, kp) for p in g["params"])


def test_first_step_moves_the_keypoint_head_by_its_rate() -> None:
    """Adam's first step moves each weight by about its group's lr (the biases before a
    BatchNorm get gradients near Adam's epsilon, so only the convolutions' weights are read)."""
    torch.manual_seed(0)
    model = MultiPoint(width=0.25)
    before = {k: v.detach().clone() for k, v in model.named_parameters()}
    optimizer = adam(model, 1e-3, 10.0)
    out = model(torch.rand(2, 1, 32, 32))
    (out["logits"].square().mean() + out["descriptors"][:, 0].mean()).backward()
    optimizer.step()
    moved = {
        k: (v.detach() - before[k]).abs().max().item()
        for k, v in model.named_parameters()
        if v.dim() == 4
    }
    head = [v for k, v in moved.items() if k.startswith("detector.")]
    rest = [v for k, v in moved.items() if not k.startswith("detector.")]
    assert len(head) >= 2 and all(v == pytest.approx(1e-2, rel=1e-2) for v in head), moved
    assert len(rest) > 3 and all(v == pytest.approx(1e-3, rel=1e-2) for v in rest), moved


def test_a_model_without_a_keypoint_head_is_refused() -> None:
    with pytest.raises(ValueError, match="train.keypoint_lr_factor = 10.0: Sequential has no"):
        adam(nn.Sequential(nn.Linear(2, 2)), 1e-3, 10.0)
    assert len(adam(nn.Sequential(nn.Linear(2, 2)), 1e-3).param_groups) == 1
