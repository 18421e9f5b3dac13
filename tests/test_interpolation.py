"""Weight-space interpolation (WiSE-FT) of a pretraining variant: xspec.training.interpolation."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest
import torch
import yaml
from torch import nn

from xspec.data.split import read_split
from xspec.model.xfeat import packaged_state_dict
from xspec.params import Params, load_params, read_yaml
from xspec.training.interpolation import initial_weights, interpolate_weights
from xspec.training.pretrain import pretrain


def _net() -> nn.Module:
    return nn.Sequential(nn.Conv2d(1, 2, 3), nn.BatchNorm2d(2))


def _perturbed(net: nn.Module) -> None:
    """Every floating-point tensor moved by +1, BatchNorm's batch count to 7."""
    with torch.no_grad():
        for v in net.state_dict().values():
            if v.is_floating_point():
                v.add_(1.0)
    net[1].num_batches_tracked.fill_(7)


@pytest.mark.parametrize("alpha", [0.0, 0.25, 1.0])
def test_interpolates_every_floating_tensor_and_keeps_integer_buffers(alpha: float) -> None:
    torch.manual_seed(0)
    net = _net()
    start = initial_weights(net)
    assert "1.running_mean" in start and "1.num_batches_tracked" not in start
    _perturbed(net)
    interpolate_weights(net, start, alpha)
    for k, v in start.items():
        torch.testing.assert_close(net.state_dict()[k], v + alpha, rtol=0, atol=1e-6)
    assert int(net[1].num_batches_tracked) == 7


def test_bad_alpha_or_initial_weights_are_errors() -> None:
    net = _net()
    start = initial_weights(net)
    with pytest.raises(ValueError, match="alpha = 1.5"):
        interpolate_weights(net, start, 1.5)
    with pytest.raises(ValueError, match="do not match"):
        interpolate_weights(net, initial_weights(nn.Conv2d(1, 2, 3)), 0.5)
    wrong = {k: torch.zeros(1) for k in start}
    with pytest.raises(ValueError, match="do not match"):
        interpolate_weights(net, wrong, 0.5)


def test_weight_interpolation_is_validated_with_its_key() -> None:
    raw = read_yaml(Path(__file__).resolve().parents[1] / "params.yaml")
    raw["pretrain"]["variants"]["xfeat_thermal"]["weight_interpolation"] = 1.2
    with pytest.raises(ValueError, match="weight_interpolation"):
        Params.model_validate(raw)


def test_pretraining_saves_the_interpolated_network_from_the_same_run(
    small_study: dict, tmp_path: Path, monkeypatch
) -> None:
    """alpha = 1 saves the trained network; alpha = 0.5 then resumes the same finished
    checkpoint (alpha is not part of the run's identity, so nothing retrains) and returns the
    midpoint of the packaged and the trained weights."""
    monkeypatch.chdir(tmp_path)
    raw = read_yaml(small_study["params"])
    variant = {
        "architecture": "xfeat", "weighted_detector": True, "detector": 1.0,
        "descriptor_loss": "dual_softmax",
        "train": {"lr": 1e-4, "freeze_batchnorm": True, "epochs": 1},
    }  # fmt: skip
    split = read_split(small_study["split"])
    models = {}
    for alpha in (1.0, 0.5):
        raw["pretrain"]["variants"]["xf"] = {**variant, "weight_interpolation": alpha}
        path = tmp_path / f"params_{alpha}.yaml"
        path.write_text(yaml.safe_dump(raw))
        models[alpha], result = pretrain(
            load_params(path), "xf", split, tmp_path / "p.ckpt", tmp_path / "live"
        )
        assert result.epochs == 1
        if alpha == 1.0:
            written = (tmp_path / "p.ckpt").stat().st_mtime_ns
    assert (tmp_path / "p.ckpt").stat().st_mtime_ns == written  # resumed, not trained again
    packaged = packaged_state_dict()
    trained, mid = models[1.0].state_dict(), models[0.5].state_dict()
    moved = [k for k in packaged if not torch.equal(trained[f"net.{k}"], packaged[k])]
    assert moved  # the run trained something
    for k in packaged:
        if packaged[k].is_floating_point():
            expected = (packaged[k] + trained[f"net.{k}"]) / 2
            torch.testing.assert_close(mid[f"net.{k}"], expected, rtol=0, atol=1e-6)


def _script(name: str) -> ModuleType:
    """The module of ``scripts/<name>.py`` (the scripts are not a package)."""
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_scripts_log_parser_counts_successes_per_flight_and_seed(tmp_path: Path) -> None:
    """scripts/weight_interpolation.py reads consensus_variants' per-pair lines (one corner
    error per seed, F for a failed estimate) into successes per flight and seed."""
    script = _script("weight_interpolation")
    log = tmp_path / "alpha.log"
    log.write_text(
        "v01_morning9_00000 paper=3.2/12.0/F\n"
        "v01_morning9_00001 paper=9.9/1.0/2.0\n"
        "v04_night21_00000 paper=F/F/F\n"
        "paper       2  1  1  mean  1.3\n"
    )
    assert script.successes(log, 10.0) == {"v01_morning9": [2, 1, 1], "v04_night21": [0, 0, 0]}
    assert script.successes(log, 2.5) == {"v01_morning9": [0, 1, 1], "v04_night21": [0, 0, 0]}


def test_the_scripts_validation_flights_fly_at_hours_no_other_flight_has() -> None:
    """scripts/weight_interpolation.py judges at other hours: none of its validation flights
    shares an hour or a name with a training or test flight of params.yaml, and the haze set
    spans the haze extremes that those flights span. Its diagnostic set has the conditions of a
    second test flight, under another name (other scenes)."""
    script = _script("weight_interpolation")
    params = load_params(Path(__file__).resolve().parents[1] / "params.yaml")
    study = [*params.synthesize.flights, *params.second_test.flights]
    judged = [*script.FLIGHTS, *script.HAZE_FLIGHTS]
    assert {f.hour for f in judged}.isdisjoint(f.hour for f in study)
    assert {f.name for f in judged}.isdisjoint(f.name for f in study)
    assert len({f.name for f in judged}) == len(judged)
    hazes = [f.haze for f in script.HAZE_FLIGHTS]
    assert min(hazes) == min(f.haze for f in study)
    assert max(hazes) == max(f.haze for f in study)
    (diagnostic,) = script.SECOND_CONDITIONS
    conditions = {(f.hour, f.haze) for f in params.second_test.flights}
    assert (diagnostic.hour, diagnostic.haze) in conditions
    assert diagnostic.name not in {f.name for f in [*study, *judged]}


def test_the_validation_summary_merges_disjoint_flights_and_refuses_overlaps(
    tmp_path: Path,
) -> None:
    """scripts/validation_summary.py adds one network's logs on disjoint flight sets, and
    refuses a flight that two of its logs hold (it would be counted twice)."""
    parse = _script("weight_interpolation").successes
    combined = _script("validation_summary").combined
    hours, haze = tmp_path / "hours.log", tmp_path / "haze.log"
    hours.write_text("v01_morning9_00000 paper=3.2/12.0/F\nv01_morning9_00001 paper=9.9/1.0/2.0\n")
    haze.write_text("v07_afternoon16_00000 paper=4.0/F/30.0\n")
    assert combined([hours, haze], 10.0, parse) == {
        "v01_morning9": [2, 1, 1],
        "v07_afternoon16": [1, 0, 0],
    }
    with pytest.raises(SystemExit, match="v01_morning9"):
        combined([hours, hours], 10.0, parse)
