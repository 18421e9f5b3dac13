"""Fine-tuning: the total loss composes as the paper's formula, gradients stay finite, and the
validation registration is scored per pair."""

from __future__ import annotations

import math

import pytest
import torch

from xspec.data.split import read_split
from xspec.model.network import MultiPoint
from xspec.params import load_params
from xspec.training.finetune import FinetuneLoss, ValidationRegistration
from xspec.training.pretrain import training_pairs


@pytest.fixture(scope="module")
def setup(small_study: dict):
    params = load_params(small_study["params"])
    split = read_split(small_study["split"])
    dataset = training_pairs(split.train, params.augment, 0)
    batch = torch.utils.data.default_collate([dataset[i] for i in range(2)])
    torch.manual_seed(0)
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    return params, batch, model


def _with_weights(params, **weights):
    variants = dict(params.finetune.variants)
    loss = variants["transfer"].loss.model_copy(update=weights)
    variants["transfer"] = variants["transfer"].model_copy(update={"loss": loss})
    finetune = params.finetune.model_copy(update={"variants": variants})
    return params.model_copy(update={"finetune": finetune})


def test_total_is_the_weighted_sum(setup) -> None:
    params, batch, model = setup
    model.eval()  # BatchNorm statistics fixed, so repeated forwards agree
    weights = dict(corner=0.3, frobenius=2.0, transfer=0.7, descriptor=1.5, detector=0.25)
    with torch.no_grad():
        out = FinetuneLoss(_with_weights(params, **weights), "transfer")(model, batch)
    expected = sum(w * out[name] for name, w in weights.items())
    assert out["total"].item() == pytest.approx(expected.item(), rel=1e-5)
    assert all(math.isfinite(float(v)) for v in out.values())


def test_base_variant_skips_the_pipeline(setup) -> None:
    params, batch, model = setup
    loss = FinetuneLoss(params, "base")
    assert not loss.needs_pipeline
    with torch.no_grad():
        out = loss(model.eval(), batch)
    assert set(out) == {"total", "detector", "descriptor"}


def test_gradients_are_finite_through_the_pipeline(setup) -> None:
    params, batch, model = setup
    model.train().zero_grad()
    out = FinetuneLoss(_with_weights(params, corner=1.0, frobenius=1.0), "transfer")(model, batch)
    out["total"].backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_validation_scores_each_pair(setup) -> None:
    params, batch, model = setup
    validation = ValidationRegistration(params)
    ace = validation(model.eval(), batch)["ace"]
    assert ace.shape == (2,) and (ace >= 0).all()
    summary = validation.summarise({"ace": torch.tensor([1.0, 20.0, float("inf"), 3.0])})
    assert summary == {"success": 0.5, "ace_median": 3.0}
