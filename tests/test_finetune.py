"""Fine-tuning: the total loss composes as the paper's formula, gradients stay finite, and the
validation registration is scored per pair."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
import torch
import yaml

from xspec.data.split import read_split
from xspec.model.io import load_model, save_weights
from xspec.model.network import MultiPoint
from xspec.params import load_params, read_yaml
from xspec.training.finetune import FinetuneLoss, ValidationRegistration
from xspec.training.pretrain import training_pairs

from .conftest import ROOT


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


def test_zero_epochs_stage_writes_every_output_with_the_initial_weights(
    small_study: dict, tmp_path
) -> None:
    """A variant with `train: {epochs: 0}`: the stage writes its checkpoint, the weights it
    starts from and the metrics of that network (epoch 0); a second run resumes the finished
    checkpoint and writes the same outputs again."""
    raw = read_yaml(small_study["params"])
    raw["finetune"]["variants"]["base"]["train"] = {"epochs": 0}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    torch.manual_seed(0)
    init = MultiPoint(raw["model"]["width"], raw["model"]["descriptor_dim"])
    save_weights(tmp_path / "init.pt", init)
    cmd = [
        sys.executable, str(ROOT / "stages/finetune.py"), "--params", str(params),
        "--variant", "base", "--init", str(tmp_path / "init.pt"),
        "--split", str(small_study["split"]), "--checkpoint", str(tmp_path / "base.ckpt"),
        "--out", str(tmp_path / "base.pt"), "--live", str(tmp_path / "live"),
        "--metrics", str(tmp_path / "metrics.json"),
    ]  # fmt: skip

    def run() -> str:
        out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, check=False)
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout

    run()
    for out in ("base.ckpt", "base.pt", "metrics.json", "live/metrics.json"):
        assert (tmp_path / out).is_file(), out
    weights = load_model(tmp_path / "base.pt").state_dict()
    assert all(torch.equal(weights[k], v) for k, v in init.state_dict().items())
    metrics = (tmp_path / "metrics.json").read_text()
    assert json.loads(metrics)["best"]["epoch"] == 0
    state = torch.load(tmp_path / "base.ckpt", weights_only=True)["state"]
    assert state["finished"] and state["epoch"] == 0

    (tmp_path / "base.pt").unlink()
    assert "resuming" in run()
    weights = load_model(tmp_path / "base.pt").state_dict()
    assert all(torch.equal(weights[k], v) for k, v in init.state_dict().items())
    assert (tmp_path / "metrics.json").read_text() == metrics
