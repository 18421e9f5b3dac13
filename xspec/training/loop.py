"""One training loop for pretraining and fine-tuning.

Adam; a checkpoint (model, optimiser, epoch, RNG states, early-stopping state) written atomically
after every epoch; an interrupted run resumes from it and ends with the same weights as an
uninterrupted one on CPU, because every random draw is a function of (seed, epoch, index): the
data order by :class:`EpochSampler`, the pairs by the dataset's ``set_epoch``. dvclive logs the
losses per step and the validation metrics per epoch. With ``WORLD_SIZE > 1`` (torchrun) the model
is wrapped in DistributedDataParallel and each process takes its share of every global batch.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import random
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm

from xspec.model.io import save_weights
from xspec.params import TrainParams

Batch = dict[str, Tensor]
LossFn = Callable[[nn.Module, Batch], dict[str, Tensor]]
MetricFn = Callable[[nn.Module, Batch], dict[str, "float | Tensor"]]
SummaryFn = Callable[[dict[str, Tensor]], dict[str, float]]


def resolve_device(name: str) -> torch.device:
    """``auto``: CUDA when present, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("train.device = 'cuda' but torch sees no CUDA device")
    return torch.device(name)


def autocast(device: torch.device, amp: str) -> contextlib.AbstractContextManager:
    """Mixed precision: ``bf16`` (CPU with AMX, or CUDA), ``fp16`` (CUDA only), ``none``."""
    if amp == "none":
        return contextlib.nullcontext()
    if amp == "fp16" and device.type != "cuda":
        raise RuntimeError("train.amp = 'fp16' needs CUDA; use 'bf16' on CPU")
    dtype = torch.bfloat16 if amp == "bf16" else torch.float16
    return torch.autocast(device.type, dtype=dtype)


@dataclass(frozen=True)
class Distributed:
    """This process's place in a torchrun job (rank 0 of 1 without one)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def relaunch_with_torchrun(processes: int, script: str, argv: list[str]) -> bool:
    """Run ``script argv`` under torchrun with ``processes`` workers, unless this process is
    already one of them or one process is asked for. True if the job ran (this process should
    then exit)."""
    if processes <= 1 or "WORLD_SIZE" in os.environ:
        return False
    from torch.distributed.run import main as torchrun

    torchrun(["--standalone", f"--nproc-per-node={processes}", script, *argv])
    return True


def init_distributed(device: torch.device) -> Distributed:
    """Join the torchrun process group if ``WORLD_SIZE > 1``: gloo on CPU, nccl on CUDA."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Distributed()
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size())


class EpochSampler(Sampler[int]):
    """The data order of one epoch: a permutation seeded by (seed, epoch), split over ranks.

    Rank r takes every world-th index starting at r, so for a per-rank batch of B/world the
    union of the ranks' batches at step k is the single-process batch k of size B.
    """

    def __init__(self, n: int, seed: int, rank: int = 0, world: int = 1) -> None:
        self.n, self.seed, self.rank, self.world = n, seed, rank, world
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _order(self) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        usable = self.n - self.n % self.world
        return perm[self.rank : usable : self.world]

    def __iter__(self) -> Iterator[int]:
        return iter(self._order())

    def __len__(self) -> int:
        return self.n // self.world


@dataclass
class TrainState:
    """What a resumed run needs besides model and optimiser."""

    epoch: int = 0  # epochs completed
    step: int = 0  # optimiser steps completed
    best: float | None = None
    bad_epochs: int = 0
    finished: bool = False
    history: list[dict[str, float]] = field(default_factory=list)


def fingerprint(config: Mapping[str, Any]) -> str:
    """A hash of what defines a run; a checkpoint from another run is not resumed."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def _rng_states() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - libraries may draw from it
        "python": random.getstate(),
    }


def _set_rng_states(states: Mapping[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])  # noqa: NPY002
    random.setstate(states["python"])


def save_checkpoint(
    path: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    state: TrainState,
    run: str,
    model_config: Mapping[str, Any],
) -> None:
    """Write the resumable checkpoint atomically (temp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {
            "config": dict(model_config),
            "model": _unwrap(model).state_dict(),
            "optimizer": optimizer.state_dict(),
            "state": state.__dict__,
            "rng": _rng_states(),
            "run": run,
        },
        tmp,
    )
    os.replace(tmp, path)


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _try_resume(
    path: Path, model: nn.Module, optimizer: torch.optim.Optimizer, run: str
) -> TrainState | None:
    """Load an unfinished checkpoint of the same run; anything else starts afresh."""
    if not path.is_file():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a torn or foreign file: say so, start afresh
        print(f"ignoring unreadable checkpoint {path}: {err}")
        return None
    state = TrainState(**ckpt["state"])
    if ckpt.get("run") != run or state.finished:
        return None
    _unwrap(model).load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    _set_rng_states(ckpt["rng"])
    return state


def _truncate_live_logs(live_dir: Path, step: int) -> None:
    """Drop dvclive rows logged after the checkpoint, so a resumed run does not repeat steps."""
    for tsv in (live_dir / "plots").glob("**/*.tsv"):
        lines = tsv.read_text().splitlines()
        kept = [lines[0]] + [ln for ln in lines[1:] if int(ln.split("\t")[0]) < step]
        tsv.write_text("\n".join(kept) + "\n")


def _to(batch: Batch, device: torch.device) -> Batch:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@dataclass(frozen=True)
class FitResult:
    epochs: int
    steps: int
    history: list[dict[str, float]]
    stopped_early: bool


def fit(
    model: nn.Module,
    loss_fn: LossFn,
    train_set: Dataset,
    val_set: Dataset,
    cfg: TrainParams,
    checkpoint: Path,
    live_dir: Path,
    run_config: Mapping[str, Any],
    model_config: Mapping[str, Any],
    metric_fn: MetricFn | None = None,
    monitor: tuple[str, str] = ("val/total", "min"),
    summarise: SummaryFn | None = None,
    best: Path | None = None,
) -> FitResult:
    """Train ``model`` with Adam on ``loss_fn`` (which returns a dict with ``"total"``).

    Args:
        train_set, val_set: datasets of dict items with a ``set_epoch(epoch)`` method.
        cfg: the loop's params (epochs, batch, lr, seed, device, amp, workers, patience).
        checkpoint: the resumable checkpoint (a DVC ``persist: true`` out).
        live_dir: dvclive folder.
        run_config: everything that defines this run; a checkpoint of another run is ignored.
        metric_fn: extra validation metrics per batch (averaged over the validation set).
        monitor: (metric name, "min" | "max") for early stopping (``cfg.patience`` > 0) and
            for the best weights.
        summarise: reduces the per-pair validation metrics (see :func:`evaluate`).
        best: where to write the weights of the best epoch by ``monitor`` (None: not kept).
    Returns:
        What was trained; the model holds the final weights (also in the checkpoint).
    """
    from dvclive import Live

    device = resolve_device(cfg.device)
    ddp = init_distributed(device)
    if device.type == "cuda" and ddp.world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    torch.manual_seed(cfg.seed)
    model.to(device)
    if cfg.channels_last:
        model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    run = fingerprint(run_config)
    state = _try_resume(checkpoint, model, optimizer, run) or TrainState()
    if state.epoch and ddp.main:
        print(f"resuming {checkpoint} after epoch {state.epoch} (step {state.step})")
    train_model = model
    if ddp.world > 1:
        if device.type == "cuda":  # SyncBatchNorm exists on CUDA only
            train_model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        train_model = nn.parallel.DistributedDataParallel(
            train_model, device_ids=[device.index] if device.type == "cuda" else None
        )
        if ddp.main:
            print(f"DDP: {ddp.world} processes ({dist.get_backend()})")

    sampler = EpochSampler(len(train_set), cfg.seed, ddp.rank, ddp.world)
    per_rank = max(1, min(cfg.batch_size, len(train_set)) // ddp.world)
    loader = DataLoader(
        train_set,
        batch_size=per_rank,
        sampler=sampler,
        num_workers=cfg.workers,
        pin_memory=device.type == "cuda",
        # A last partial batch would be a different global batch on each world size, and a
        # batch of one pair gives BatchNorm almost no statistics.
        drop_last=len(sampler) >= per_rank,
    )
    val_loader = DataLoader(val_set, batch_size=per_rank, shuffle=False, num_workers=cfg.workers)
    scaler = torch.amp.GradScaler("cuda", enabled=cfg.amp == "fp16")

    live = None
    if ddp.main:
        resume = state.epoch > 0
        if resume:
            _truncate_live_logs(live_dir, state.step)
        live = Live(str(live_dir), resume=resume, save_dvc_exp=False, dvcyaml=None)
        live.step = state.step
        if not resume:
            live.log_params({k: v for k, v in cfg.model_dump().items()})

    if state.epoch == 0 and state.step == 0:
        # The untrained network's validation numbers: the reference every epoch is judged by.
        record = {
            "epoch": 0,
            **evaluate(model, loss_fn, val_loader, val_set, device, cfg, metric_fn, summarise),
        }
        state.history.append(record)
        _log_epoch(live, record, step=0)
        _track_best(state, record, monitor, best if ddp.main else None, model)

    stopped = False
    while state.epoch < cfg.epochs and not stopped:
        epoch = state.epoch
        sampler.set_epoch(epoch)
        train_set.set_epoch(epoch)
        train_model.train()
        bar = tqdm(
            loader, desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="batch", disable=not ddp.main
        )
        for batch in bar:
            batch = _to(batch, device)
            with autocast(device, cfg.amp):
                losses = loss_fn(train_model, batch)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(losses["total"]).backward()
            scaler.step(optimizer)
            scaler.update()
            state.step += 1
            if live is not None:
                for name, value in losses.items():
                    live.log_metric(f"train/{name}", float(value.detach()))
                live.next_step()
                bar.set_postfix(loss=f"{float(losses['total'].detach()):.4f}")
        val = evaluate(model, loss_fn, val_loader, val_set, device, cfg, metric_fn, summarise)
        if ddp.world > 1:
            dist.barrier()
        state.epoch += 1
        record = {"epoch": state.epoch, **val}
        state.history.append(record)
        _track_best(state, record, monitor, best if ddp.main else None, model)
        stopped = cfg.patience > 0 and state.bad_epochs >= cfg.patience
        state.finished = state.epoch >= cfg.epochs or stopped
        _log_epoch(live, record, step=state.step - 1)
        if live is not None:
            live.step = state.step
            save_checkpoint(checkpoint, model, optimizer, state, run, model_config)
        if stopped and ddp.main:
            print(f"early stop: {monitor[0]} did not improve for {cfg.patience} epochs")
    if live is not None:
        live.end()
    if ddp.world > 1:
        dist.barrier()
    return FitResult(state.epoch, state.step, state.history, stopped)


def _track_best(
    state: TrainState,
    record: Mapping[str, float],
    monitor: tuple[str, str],
    best: Path | None,
    model: nn.Module,
) -> None:
    """Update the early-stopping state and the kept weights.

    A strictly better monitored value resets the patience; an equal one counts as no progress
    for early stopping but moves the kept weights to this later epoch. Training is kept unless
    validation says it made things worse: with short runs whose validation success is tied
    (e.g. at 0), the kept network is the trained one, not the starting point. (The paper's early
    stopping never triggered; it used the trained network.)
    """
    value = record.get(monitor[0], math.nan)
    better = state.best is None or (
        value < state.best if monitor[1] == "min" else value > state.best
    )
    if better or value == state.best:
        if best is not None:
            save_weights(best, _unwrap(model))
    if better:
        state.best, state.bad_epochs = value, 0
    else:
        state.bad_epochs += 1


def _log_epoch(live: Any, record: Mapping[str, float], step: int) -> None:
    """Validation numbers of one epoch, logged at the step that ended it (rank 0 only)."""
    if live is None:
        return
    live.step = max(step, 0)
    for name, value in record.items():
        live.log_metric(name, value)
    live.make_summary()
    print("  ".join(f"{k} {v:.4g}" for k, v in record.items()))


@torch.no_grad()
def evaluate(
    model: nn.Module,
    loss_fn: LossFn,
    loader: DataLoader,
    dataset: Dataset,
    device: torch.device,
    cfg: TrainParams,
    metric_fn: MetricFn | None = None,
    summarise: SummaryFn | None = None,
) -> dict[str, float]:
    """Validation losses and metrics over the validation set, in eval mode.

    Losses and float metrics are averaged over batches. Metrics returned as (B,) tensors are
    per-pair values: they are gathered over the whole set and reduced by ``summarise`` (default:
    the mean), so e.g. a median is the median over all pairs. The validation pairs are drawn
    with a fixed epoch (0), so every epoch sees the same pairs.
    """
    dataset.set_epoch(0)
    model.eval()
    sums: dict[str, float] = {}
    per_pair: dict[str, list[Tensor]] = {}
    batches = 0
    for i, batch in enumerate(loader):
        if cfg.val_batches and i >= cfg.val_batches:
            break
        batch = _to(batch, device)
        with autocast(device, cfg.amp):
            out: dict[str, float | Tensor] = {k: float(v) for k, v in loss_fn(model, batch).items()}
            if metric_fn is not None:
                out.update(metric_fn(model, batch))
        for k, v in out.items():
            if isinstance(v, Tensor) and v.ndim == 1:
                per_pair.setdefault(k, []).append(v.detach().float().cpu())
            else:
                sums[k] = sums.get(k, 0.0) + float(v)
        batches += 1
    model.train()
    result = {f"val/{k}": v / max(batches, 1) for k, v in sums.items()}
    gathered = {k: torch.cat(v) for k, v in per_pair.items()}
    if gathered:
        summary = (
            summarise(gathered) if summarise else {k: float(v.mean()) for k, v in gathered.items()}
        )
        result.update({f"val/{k}": v for k, v in summary.items()})
    return result
