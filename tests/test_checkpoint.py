"""The resumable checkpoint is taken up only for the same run: the same params, the same data
bytes and the same initial weights; it holds no code; a full disk leaves no partial file."""

from __future__ import annotations

import copy
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from torch import nn

from xspec.atomic import WriteError
from xspec.data.hdf5 import PairWriter
from xspec.data.split import Split, build_split, read_split, write_split
from xspec.model.io import load_model, save_weights
from xspec.model.network import MultiPoint
from xspec.params import load_params, read_yaml, validate_params
from xspec.training.checkpoint import TrainState, fingerprint, save_checkpoint, try_resume
from xspec.training.finetune import finetune_run_config
from xspec.training.pretrain import pretrain_run_config

from .conftest import ROOT, fill_disk


def _render(images: Path, labels: Path, flight: str, split: str, n: int, seed: int) -> None:
    from xspec.data.synthetic import FlightConditions, iter_flight

    conditions = FlightConditions(flight, 11.0 if split == "train" else 21.0, split, n)
    with PairWriter(images, labels) as w:
        for key, pair in iter_flight(seed, conditions, 96, 128):
            w.write(key, pair.optical, pair.thermal, pair.keypoints, {"flight": flight})


@pytest.fixture
def study(small_study: dict, tmp_path: Path) -> dict[str, Path]:
    """The small study's data copied into ``tmp_path`` (so a test may re-render it), with its
    own params (one epoch) and split manifest."""
    root = Path(small_study["root"])
    for name in ("train", "train_labels", "test", "test_labels"):
        shutil.copyfile(root / f"{name}.hdf5", tmp_path / f"{name}.hdf5")
    raw = read_yaml(small_study["params"])
    raw["data"] = {
        "source": "multipoint",
        **{k: str(tmp_path / Path(v).name) for k, v in raw["data"].items() if k != "source"},
    }
    for section in ("pretrain", "finetune"):
        raw[section]["train"].update(epochs=1, batch_size=2)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    loaded = load_params(params)
    write_split(build_split(loaded.data, loaded.split), tmp_path / "split.json")
    return {"root": tmp_path, "params": params, "split": tmp_path / "split.json"}


def _stage(study: dict, stage: str, variant: str, init: Path | None = None) -> str:
    run = study["root"] / stage
    cmd = [
        sys.executable, str(ROOT / f"stages/{stage}.py"), "--params", str(study["params"]),
        "--variant", variant, "--split", str(study["split"]),
        "--checkpoint", str(run / "model.ckpt"), "--out", str(run / "model.pt"),
        "--live", str(run / "live"),
    ]  # fmt: skip
    if init is not None:
        cmd += ["--init", str(init), "--metrics", str(run / "metrics.json")]
    out = subprocess.run(cmd, cwd=study["root"], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_model(path).state_dict()


def _equal(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def test_changed_data_retrains(study: dict) -> None:
    """The training file re-rendered with another seed (same keys, same size): the finished
    checkpoint is not resumed and the network changes; unchanged, it is resumed."""
    _stage(study, "pretrain", "multipoint_w")
    first = _weights(study["root"] / "pretrain/model.pt")
    assert "resuming" in _stage(study, "pretrain", "multipoint_w")
    assert _equal(first, _weights(study["root"] / "pretrain/model.pt"))

    root = study["root"]
    before = (root / "train.hdf5").stat().st_size
    _render(root / "train.hdf5", root / "train_labels.hdf5", "trainflight", "train", 6, seed=8)
    assert read_split(study["split"]).train.keys  # the same keys: only the content changed
    out = _stage(study, "pretrain", "multipoint_w")
    assert "starting afresh" in out and "changed: data" in out, out
    assert "resuming" not in out
    assert not _equal(first, _weights(root / "pretrain/model.pt"))
    assert (root / "train.hdf5").stat().st_size == before  # path and size alone would not tell


def test_changed_init_retrains(study: dict) -> None:
    """Another initial network of the same architecture and size at the same path: the
    finished fine-tuning checkpoint is not resumed and the fine-tuned network changes."""
    raw = read_yaml(study["params"])
    init = study["root"] / "init.pt"
    torch.manual_seed(0)
    save_weights(init, MultiPoint(raw["model"]["width"], raw["model"]["descriptor_dim"]))
    _stage(study, "finetune", "transfer", init)
    first = _weights(study["root"] / "finetune/model.pt")
    size = init.stat().st_size
    torch.manual_seed(5)
    save_weights(init, MultiPoint(raw["model"]["width"], raw["model"]["descriptor_dim"]))
    assert init.stat().st_size == size
    out = _stage(study, "finetune", "transfer", init)
    assert "starting afresh" in out and "changed: init" in out, out
    assert not _equal(first, _weights(study["root"] / "finetune/model.pt"))


def test_changed_param_retrains(study: dict) -> None:
    _stage(study, "pretrain", "multipoint_w")
    first = _weights(study["root"] / "pretrain/model.pt")
    raw = read_yaml(study["params"])
    raw["pretrain"]["train"]["lr"] = raw["pretrain"]["train"]["lr"] * 2
    study["params"].write_text(yaml.safe_dump(raw))
    out = _stage(study, "pretrain", "multipoint_w")
    assert "starting afresh" in out and "changed: train" in out, out
    assert not _equal(first, _weights(study["root"] / "pretrain/model.pt"))


# -- every params key a training stage reads is part of its run's fingerprint ---------------

# The params sections each training stage lists in dvc.yaml (its `params:`), for one variant.
STAGE_SECTIONS = {
    "pretrain": ["model", "augment", "pretrain.train", "pretrain.detector_prior", "loss",
                 "pretrain.variants.multipoint_w"],
    "finetune": ["augment", "loss", "finetune.train", "finetune.pipeline",
                 "finetune.validation", "finetune.variants.transfer"],
}  # fmt: skip
# Read by the stage, but after training: the saved network, not the run (resumed correctly).
AFTER_TRAINING = {"pretrain.variants.multipoint_w.weight_interpolation"}
STRINGS = ["multipoint", "xfeat", "hinge", "dual_softmax", "cpu", "cuda", "auto", "none",
           "bf16", "fp16"]  # fmt: skip


def test_stage_sections_are_dvc_yaml_s() -> None:
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for stage, sections in STAGE_SECTIONS.items():
        listed = [s.replace("${key}", sections[-1].rsplit(".", 1)[1]) for s in
                  stages[stage]["do"]["params"]]  # fmt: skip
        assert listed == sections


def _leaves(tree: Any, prefix: str) -> list[str]:
    if isinstance(tree, dict):
        return [leaf for k, v in tree.items() for leaf in _leaves(v, f"{prefix}.{k}")]
    return [prefix]


def _get(raw: dict, key: str) -> Any:
    for part in key.split("."):
        raw = raw[part]
    return raw


def _set(raw: dict, key: str, value: Any) -> dict:
    raw = copy.deepcopy(raw)
    *parents, last = key.split(".")
    node = raw
    for part in parents:
        node = node[part]
    node[last] = value
    return raw


def _candidates(value: Any) -> list[Any]:
    """Other values to try for a params leaf (the first valid one is used)."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value * 2, value - 1]
    if isinstance(value, float):
        return [value * 0.5, value * 0.9, value + 0.01, 0.5, 0.01]
    if isinstance(value, str):
        return [s for s in STRINGS if s != value]
    if isinstance(value, list) and value and isinstance(value[0], (int, float)):
        return [[v * 2 for v in value], [v + 8 for v in value]]
    if value is None:
        return [1, 0.5, 1.0, True, {"keypoint": 0.5, "dustbin": 0.5}]
    return []


def _run_config(stage: str, raw: dict, split: Split) -> dict:
    params = validate_params(raw)
    model = nn.Linear(2, 2)  # the init's content has its own test; here: params only
    if stage == "pretrain":
        return pretrain_run_config(params, "multipoint_w", split, model)
    return finetune_run_config(params, "transfer", Path("init.pt"), split, model)


@pytest.mark.parametrize("stage", sorted(STAGE_SECTIONS))
def test_every_params_key_of_a_training_stage_is_in_its_fingerprint(stage, study) -> None:
    """Each leaf key under the stage's dvc.yaml params, changed to another valid value,
    changes the run's fingerprint (so the stage retrains, never resumes the old run)."""
    raw = read_yaml(study["params"])
    raw["pretrain"]["train"]["processes"] = 1
    split = read_split(study["split"])
    base = fingerprint(_run_config(stage, raw, split))
    tested, untestable = [], []
    for section in STAGE_SECTIONS[stage]:
        for key in _leaves(_get(raw, section), section):
            if key in AFTER_TRAINING:
                continue
            for value in _candidates(_get(raw, key)):
                try:
                    changed = _run_config(stage, _set(raw, key, value), split)
                except Exception:  # not a valid value of this key: try the next
                    continue
                assert fingerprint(changed) != base, f"{key}: {value!r} keeps the fingerprint"
                tested.append(key)
                break
            else:
                untestable.append(key)
    assert len(tested) >= 20, (tested, untestable)
    assert not untestable, untestable


# -- no code from a file; a full disk leaves nothing partial ---------------------------------


class _Payload:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_planted_pickle_runs_no_code(tmp_path: Path, capsys) -> None:
    marker = tmp_path / "ran"
    ckpt = tmp_path / "model.ckpt"
    torch.save({"run": "r", "state": _Payload(marker)}, ckpt)
    model = MultiPoint(0.25, 16)
    optimizer = torch.optim.Adam(model.parameters())
    assert try_resume(ckpt, model, optimizer, "r") is None
    assert not marker.exists()
    out = capsys.readouterr().out
    assert f"not resuming {ckpt}" in out and "weights_only" in out, out


def test_planted_pickle_is_not_loaded_as_weights(tmp_path: Path) -> None:
    from xspec.model.io import CheckpointError

    marker = tmp_path / "ran"
    weights = tmp_path / "model.pt"
    torch.save({"config": {}, "state_dict": _Payload(marker)}, weights)
    with pytest.raises(CheckpointError, match=f"{weights} is not a readable torch checkpoint"):
        load_model(weights)
    assert not marker.exists()


def test_checkpoint_round_trips_with_weights_only(tmp_path: Path) -> None:
    model = MultiPoint(0.25, 16)
    optimizer = torch.optim.Adam(model.parameters())
    state = TrainState(epoch=2, step=7, history=[{"epoch": 1.0}])
    save_checkpoint(tmp_path / "c.ckpt", model, optimizer, state, "r", config={"a": 1})
    torch.load(tmp_path / "c.ckpt", weights_only=True)  # tensors and plain containers only
    other = MultiPoint(0.25, 16)
    resumed = try_resume(tmp_path / "c.ckpt", other, torch.optim.Adam(other.parameters()), "r")
    assert resumed is not None and resumed.state.step == 7
    assert _equal(model.state_dict(), other.state_dict())


def test_full_disk_keeps_the_previous_checkpoint(full_disk: Path) -> None:
    model = MultiPoint(0.25, 16)
    optimizer = torch.optim.Adam(model.parameters())
    ckpt = full_disk / "model.ckpt"
    ckpt.write_bytes(b"earlier")
    fill_disk(full_disk)
    with pytest.raises(WriteError) as err:
        save_checkpoint(ckpt, model, optimizer, TrainState(), "r")
    assert str(err.value) == f"cannot write {ckpt}: No space left on device"
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler", "model.ckpt"]
    assert ckpt.read_bytes() == b"earlier"


def test_full_disk_weights_one_error(full_disk: Path) -> None:
    fill_disk(full_disk)
    with pytest.raises(WriteError, match="cannot write .*model.pt: No space left on device"):
        save_weights(full_disk / "model.pt", MultiPoint(0.25, 16))
    assert sorted(p.name for p in full_disk.iterdir()) == ["filler"]
