"""The training loop: learning, resuming after a real kill, DDP agreement, early stopping."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from xspec.data.split import read_split
from xspec.model.io import load_model
from xspec.model.network import MultiPoint
from xspec.params import Params, TrainParams, load_params, read_yaml
from xspec.training.checkpoint import TrainState
from xspec.training.early_stopping import Monitor, should_stop
from xspec.training.loop import FitResult, Run, fit
from xspec.training.pretrain import PretrainLoss, pretrain, training_pairs
from xspec.training.sampler import EpochSampler
from xspec.training.validation import MetricFn, Validation

from .conftest import ROOT


def _params_file(small_study: dict, tmp_path: Path, **train: object) -> Path:
    raw = read_yaml(small_study["params"])
    raw["pretrain"]["train"].update(train)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def _stage_cmd(params: Path, run_dir: Path, variant: str = "multipoint_w") -> list[str]:
    split = Path(str(params.parent / "split.json"))
    return [
        sys.executable, str(ROOT / "stages/pretrain.py"), "--params", str(params),
        "--variant", variant, "--split", str(split),
        "--checkpoint", str(run_dir / "model.ckpt"), "--out", str(run_dir / "model.pt"),
        "--live", str(run_dir / "live"),
    ]  # fmt: skip


def _run_stage(params: Path, run_dir: Path, **kw) -> subprocess.CompletedProcess:
    out = subprocess.run(
        _stage_cmd(params, run_dir), cwd=run_dir, capture_output=True, text=True, check=False, **kw
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_model(path).state_dict()


@pytest.fixture
def study_copy(small_study: dict, tmp_path: Path) -> dict:
    """The small study's split manifest beside a params file we may change."""
    (tmp_path / "split.json").write_text(small_study["split"].read_text())
    return small_study


class TestEpochSampler:
    def test_ranks_partition_the_global_batches(self) -> None:
        single = list(EpochSampler(12, seed=3))
        ranks = [list(EpochSampler(12, seed=3, rank=r, world=2)) for r in range(2)]
        for step in range(3):  # global batch 4 = 2 per rank
            merged = ranks[0][2 * step : 2 * step + 2] + ranks[1][2 * step : 2 * step + 2]
            assert sorted(merged) == sorted(single[4 * step : 4 * step + 4])

    def test_epochs_differ_and_repeat(self) -> None:
        s = EpochSampler(20, seed=1)
        first = list(s)
        s.set_epoch(1)
        assert list(s) != first
        s.set_epoch(0)
        assert list(s) == first


class TestMonitor:
    def test_better_equal_worse(self) -> None:
        state, monitor = TrainState(), Monitor("val/success", "max")
        assert monitor.update(state, {"val/success": 0.2})  # the first value is the best
        assert monitor.update(state, {"val/success": 0.2})  # equal: kept, but no progress
        assert (state.best, state.bad_epochs) == (0.2, 1)
        assert not monitor.update(state, {"val/success": 0.1})
        assert (state.best, state.bad_epochs) == (0.2, 2) and should_stop(state, 2)
        assert monitor.update(state, {"val/success": 0.5})
        assert (state.best, state.bad_epochs) == (0.5, 0) and not should_stop(state, 2)

    def test_minimised_and_never_stopping(self) -> None:
        state, monitor = TrainState(), Monitor()  # val/total, minimised
        for value in (3.0, 4.0, 5.0):
            monitor.update(state, {"val/total": value})
        assert (state.best, state.bad_epochs) == (3.0, 2)
        assert not should_stop(state, 0)  # patience 0: early stopping off


def test_tiny_training_lowers_the_loss(small_study: dict, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    params = load_params(_params_file(small_study, tmp_path, epochs=5, batch_size=2, lr=2e-2))
    split = read_split(small_study["split"])
    batch = next(iter(torch.utils.data.DataLoader(
        training_pairs(split.train, params.augment, 99), batch_size=4
    )))  # fmt: skip
    loss = PretrainLoss(params, "multipoint")
    torch.manual_seed(params.pretrain.train.seed)
    untrained = MultiPoint(params.model.width, params.model.descriptor_dim)
    with torch.no_grad():
        before = loss(untrained, batch)
    model, result = pretrain(params, "multipoint", split, tmp_path / "c.ckpt", tmp_path / "live")
    model.train()
    with torch.no_grad():
        after = loss(model, batch)
    batches = len(split.train.keys) // 2
    assert result.epochs == 5 and result.steps == 5 * batches
    assert after["total"] < 0.9 * before["total"]
    assert after["detector"] < before["detector"]
    assert (tmp_path / "live/metrics.json").is_file()
    tsv = tmp_path / "live/plots/metrics/train/total.tsv"
    assert len(tsv.read_text().splitlines()) == 1 + result.steps


def test_killed_training_resumes_to_the_same_weights(study_copy: dict, tmp_path: Path) -> None:
    params = _params_file(study_copy, tmp_path, epochs=6, batch_size=2)
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    straight.mkdir(), killed.mkdir()
    _run_stage(params, straight)

    proc = subprocess.Popen(
        _stage_cmd(params, killed), cwd=killed, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    ckpt, epoch, deadline = killed / "model.ckpt", 0, time.monotonic() + 120
    while epoch < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
        if ckpt.is_file():
            epoch = torch.load(ckpt, weights_only=True)["state"]["epoch"]
    assert proc.poll() is None, "training finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and not (killed / "model.pt").exists()
    assert 2 <= epoch < 6

    resumed = _run_stage(params, killed)
    assert f"resuming {ckpt} after epoch" in resumed.stdout
    a, b = _weights(straight / "model.pt"), _weights(killed / "model.pt")
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    steps = (killed / "live/plots/metrics/train/total.tsv").read_text().splitlines()[1:]
    batches = len(read_split(killed.parent / "split.json").train.keys) // 2
    assert [int(s.split("\t")[0]) for s in steps] == list(range(6 * batches))


def _ddp_worker(rank: int, world: int, init: str, params_path: str, split_path: str, out: str):
    """One DDP process: its share of the global batch, gradients averaged by DDP (gloo)."""
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    grads = _gradients(params_path, split_path, rank, world)
    if rank == 0:
        torch.save(grads, out)
    dist.destroy_process_group()


def _gradients(params_path: str, split_path: str, rank: int = 0, world: int = 1) -> dict:
    """Gradients of the pretraining loss on global batch 0 (size 4), BatchNorm in eval mode so
    that per-process batch statistics do not enter the comparison."""
    params = load_params(params_path)
    dataset = training_pairs(read_split(split_path).train, params.augment, 0)
    indices = list(EpochSampler(len(dataset), seed=0, rank=rank, world=world))[: 4 // world]
    batch = torch.utils.data.default_collate([dataset[i] for i in indices])
    torch.manual_seed(0)
    model = MultiPoint(params.model.width, params.model.descriptor_dim).eval()
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    PretrainLoss(params, "multipoint_w")(net, batch)["total"].backward()
    return {n: p.grad.clone() for n, p in model.named_parameters()}


def test_ddp_gradients_agree_with_one_process(study_copy: dict, tmp_path: Path) -> None:
    """2 CPU processes (gloo) on the two halves of a global batch give the single-process
    gradient of the whole batch, up to the per-half normalisation of the masked means."""
    import torch.multiprocessing as mp

    args = (str(study_copy["params"]), str(study_copy["split"]))
    out = tmp_path / "ddp_grads.pt"
    init = f"file://{tmp_path / 'rendezvous'}"
    mp.spawn(_ddp_worker, args=(2, init, *args, str(out)), nprocs=2, join=True)
    ddp, single = torch.load(out), _gradients(*args)
    flat_ddp = torch.cat([g.flatten() for g in ddp.values()])
    flat_single = torch.cat([g.flatten() for g in single.values()])
    assert flat_single.norm() > 0
    assert torch.nn.functional.cosine_similarity(flat_ddp, flat_single, dim=0) > 0.99
    assert (flat_ddp - flat_single).norm() < 0.1 * flat_single.norm()


def test_ddp_stage_runs_two_processes(study_copy: dict, tmp_path: Path) -> None:
    """`processes: 2` relaunches the stage under torchrun; rank 0 writes the weights."""
    params = _params_file(study_copy, tmp_path, epochs=1, batch_size=4, processes=2)
    out = _run_stage(params, tmp_path, timeout=300)
    assert "DDP: 2 processes (gloo)" in out.stdout
    steps = (tmp_path / "live/plots/metrics/train/total.tsv").read_text().splitlines()[1:]
    n_train = len(read_split(tmp_path / "split.json").train.keys)
    assert len(steps) == n_train // 4  # global batches of 4, split 2 + 2
    assert all(torch.isfinite(w).all() for w in _weights(tmp_path / "model.pt").values())


def _fit_monitored(
    model: MultiPoint,
    params: Params,
    small_study: dict,
    tmp_path: Path,
    metric_fn: MetricFn,
    monitor: str,
) -> FitResult:
    """Pretraining's fit with an extra validation metric, maximised, best weights to best.pt."""
    split = read_split(small_study["split"])
    return fit(
        model,
        PretrainLoss(params, "multipoint"),
        training_pairs(split.train, params.augment, 0),
        training_pairs(split.val, params.augment, 1),
        params.pretrain.train,
        Run({"test": monitor}, tmp_path / "c.ckpt", tmp_path / "live", tmp_path / "best.pt"),
        Validation(metric_fn, monitor=Monitor(monitor, "max")),
    )


def test_early_stopping_after_patience(small_study: dict, tmp_path: Path, monkeypatch) -> None:
    """A monitored metric that never improves stops the run `patience` epochs after its best."""
    monkeypatch.chdir(tmp_path)
    params = load_params(_params_file(small_study, tmp_path, epochs=10, patience=2))
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    initial = {k: v.clone() for k, v in model.state_dict().items()}
    flat = lambda m, b: {"flat": 1.0}  # noqa: E731
    result = _fit_monitored(model, params, small_study, tmp_path, flat, "val/flat")
    # best at epoch 0 (the network before training), then 2 epochs without progress
    assert result.stopped_early and result.epochs == 2
    ckpt = torch.load(tmp_path / "c.ckpt", weights_only=True)
    assert ckpt["state"]["finished"] and ckpt["state"]["epoch"] == 2
    # Equal values keep the latest epoch's weights: the trained network, not the initial one.
    kept = _weights(tmp_path / "best.pt")
    assert all(torch.equal(kept[k], v) for k, v in model.state_dict().items())
    assert not all(torch.equal(kept[k], initial[k]) for k in initial)


def test_kept_weights_stay_at_a_strictly_better_epoch(
    small_study: dict, tmp_path: Path, monkeypatch
) -> None:
    """A monitored value that only gets worse keeps the epoch-0 weights."""
    monkeypatch.chdir(tmp_path)
    params = load_params(_params_file(small_study, tmp_path, epochs=2, patience=0))
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    initial = {k: v.clone() for k, v in model.state_dict().items() if v.is_floating_point()}

    def closeness(m: torch.nn.Module, batch: dict) -> dict[str, float]:
        state = m.state_dict()
        return {"closeness": -sum(float((state[k] - v).abs().sum()) for k, v in initial.items())}

    _fit_monitored(model, params, small_study, tmp_path, closeness, "val/closeness")
    kept = _weights(tmp_path / "best.pt")
    assert all(torch.equal(kept[k], v) for k, v in initial.items())


class _Interrupted(Exception):
    pass


def _interrupt_after(loss_fn, calls: int):
    """``loss_fn`` that raises after ``calls`` training calls (a kill mid-epoch, in-process)."""
    count = {"n": 0}

    def wrapped(model, batch):
        if model.training:
            count["n"] += 1
            if count["n"] > calls:
                raise _Interrupted
        return loss_fn(model, batch)

    return wrapped


def _fit_to(params: Params, small_study: dict, run_dir: Path, loss_fn=None) -> FitResult:
    split = read_split(small_study["split"])
    torch.manual_seed(0)
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    return fit(
        model,
        loss_fn or PretrainLoss(params, "multipoint"),
        training_pairs(split.train, params.augment, 0),
        training_pairs(split.val, params.augment, 1),
        params.pretrain.train,
        Run({"test": "interrupt"}, run_dir / "c.ckpt", run_dir / "live", run_dir / "best.pt"),
    )


def _tsv(run_dir: Path) -> dict[str, str]:
    return {
        str(p.relative_to(run_dir)): p.read_text()
        for p in sorted((run_dir / "live/plots").glob("**/*.tsv"))
    }


def test_interrupted_run_keeps_no_weights_then_resumes_with_whole_logs(
    small_study: dict, tmp_path: Path, monkeypatch
) -> None:
    """Kept weights are written only by a finished run; a resumed run rebuilds the logs that
    DVC deleted, equal to an uninterrupted run's; a finished checkpoint just writes outputs."""
    monkeypatch.chdir(tmp_path)
    params = load_params(_params_file(small_study, tmp_path, epochs=3, batch_size=2))
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    _fit_to(params, small_study, straight)
    batches = len(read_split(small_study["split"]).train.keys) // 2
    with pytest.raises(_Interrupted):
        loss = _interrupt_after(PretrainLoss(params, "multipoint"), batches + 1)
        _fit_to(params, small_study, killed, loss)
    assert not (killed / "best.pt").exists()  # the run did not finish
    assert torch.load(killed / "c.ckpt", weights_only=True)["state"]["epoch"] == 1
    shutil.rmtree(killed / "live")  # as DVC deletes a stage's outputs before it reruns it
    result = _fit_to(params, small_study, killed)
    assert result.epochs == 3 and result.steps == 3 * batches
    a, b = _weights(straight / "best.pt"), _weights(killed / "best.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert _tsv(killed) == _tsv(straight) and _tsv(straight)
    # Finished: no step is trained again, and the outputs come back from the checkpoint.
    (killed / "best.pt").unlink()
    shutil.rmtree(killed / "live")
    never = _interrupt_after(PretrainLoss(params, "multipoint"), 0)
    again = _fit_to(params, small_study, killed, never)
    assert (again.epochs, again.steps) == (3, 3 * batches)
    b = _weights(killed / "best.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert _tsv(killed) == _tsv(straight)


def test_training_checkpoint_is_not_taken_for_weights(small_study: dict, tmp_path, monkeypatch):
    from xspec.model.io import CheckpointError

    monkeypatch.chdir(tmp_path)
    params = load_params(_params_file(small_study, tmp_path, epochs=1, batch_size=2))
    _fit_to(params, small_study, tmp_path)
    with pytest.raises(CheckpointError, match="c.ckpt is a training checkpoint.*c.pt"):
        load_model(tmp_path / "c.ckpt")


def test_zero_epochs_stage_writes_every_output_with_the_initial_weights(
    study_copy: dict, tmp_path: Path
) -> None:
    """A variant with `train: {epochs: 0}`: the stage validates the initial network and writes
    every output it declares (checkpoint, weights, dvclive metrics), the weights being the
    initialisation's; running it again resumes the finished checkpoint and changes nothing."""
    from xspec.training.pretrain import initial_network

    raw = read_yaml(study_copy["params"])
    raw["pretrain"]["variants"]["multipoint_w"]["train"] = {"epochs": 0}
    params_path = tmp_path / "params.yaml"
    params_path.write_text(yaml.safe_dump(raw))
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    _run_stage(params_path, run_dir)
    for out in ("model.ckpt", "model.pt", "live/metrics.json"):
        assert (run_dir / out).is_file(), out
    params = load_params(params_path)
    torch.manual_seed(params.pretrain.train.seed)
    initial = initial_network(params, "multipoint_w").state_dict()
    trained = _weights(run_dir / "model.pt")
    assert trained.keys() == initial.keys()
    assert all(torch.equal(trained[k], v) for k, v in initial.items())
    state = torch.load(run_dir / "model.ckpt", weights_only=True)["state"]
    assert state["finished"] and (state["epoch"], state["step"]) == (0, 0)
    assert [r["epoch"] for r in state["history"]] == [0]

    logs = {p: (run_dir / p).read_text() for p in ("live/metrics.json", *_tsv(run_dir))}
    (run_dir / "model.pt").unlink()
    shutil.rmtree(run_dir / "live")  # as DVC deletes a stage's outputs before it reruns it
    again = _run_stage(params_path, run_dir)
    assert f"resuming {run_dir / 'model.ckpt'} finished" in again.stdout
    assert {p: (run_dir / p).read_text() for p in logs} == logs
    resumed = _weights(run_dir / "model.pt")
    assert all(torch.equal(resumed[k], v) for k, v in initial.items())
    state = torch.load(run_dir / "model.ckpt", weights_only=True)["state"]
    assert [r["epoch"] for r in state["history"]] == [0]


def _fit_model(
    params: Params, train: TrainParams, small_study: dict, run_dir: Path, loss_fn
) -> torch.nn.Module:
    split = read_split(small_study["split"])
    torch.manual_seed(0)
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    fit(
        model,
        loss_fn,
        training_pairs(split.train, params.augment, 0),
        training_pairs(split.val, params.augment, 1),
        train,
        Run({"test": "average"}, run_dir / "c.ckpt", run_dir / "live"),
    )
    return model


def test_weight_average_is_the_mean_of_the_steps_and_resumes(
    small_study: dict, tmp_path: Path, monkeypatch
) -> None:
    """With average_from 1 of 3 epochs the run ends with the mean of the weights after each
    step of epochs 2 and 3 (the same trajectory as without averaging, which the checkpoint
    keeps), and a run interrupted in epoch 3 resumes to the same average, bit for bit."""
    monkeypatch.chdir(tmp_path)
    plain = load_params(_params_file(small_study, tmp_path, epochs=3, batch_size=2))
    batches = len(read_split(small_study["split"]).train.keys) // 2
    seen: list[dict[str, torch.Tensor]] = []  # the parameters before each training step

    def recording(model, batch):
        if model.training:
            seen.append({k: v.detach().clone() for k, v in model.named_parameters()})
        return PretrainLoss(plain, "multipoint")(model, batch)

    last = _fit_model(plain, plain.pretrain.train, small_study, tmp_path / "plain", recording)
    after_step = [*seen[1:], dict(last.named_parameters())]  # the weights after steps 1..3B
    assert len(after_step) == 3 * batches
    expected = {k: torch.stack([w[k] for w in after_step[batches:]]).mean(0) for k in after_step[0]}

    # The shared section alone: the small study's one-epoch variants could not average from 1.
    train = TrainParams.model_validate({**plain.pretrain.train.model_dump(), "average_from": 1})
    loss = PretrainLoss(plain, "multipoint")
    averaged = _fit_model(plain, train, small_study, tmp_path / "avg", loss)
    got = dict(averaged.named_parameters())
    assert all(torch.allclose(got[k], expected[k], atol=1e-6) for k in expected)
    assert any(not torch.allclose(got[k], last.state_dict()[k], atol=1e-4) for k in expected)
    ckpt = torch.load(tmp_path / "avg/c.ckpt", weights_only=True)
    assert all(torch.equal(ckpt["model"][k], v) for k, v in last.state_dict().items())
    assert int(ckpt["average"]["n_averaged"]) == 2 * batches

    killed = tmp_path / "killed"
    with pytest.raises(_Interrupted):
        _fit_model(plain, train, small_study, killed, _interrupt_after(loss, 2 * batches + 1))
    partial = torch.load(killed / "c.ckpt", weights_only=True)
    assert partial["state"]["epoch"] == 2 and int(partial["average"]["n_averaged"]) == batches
    resumed = _fit_model(plain, train, small_study, killed, loss)
    assert all(torch.equal(v, got[k]) for k, v in resumed.named_parameters())


def test_average_from_must_leave_epochs_to_average() -> None:
    with pytest.raises(ValueError, match="average_from = 3 must be less than epochs = 3"):
        TrainParams(epochs=3, average_from=3)
