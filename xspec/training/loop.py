"""One training loop for pretraining and fine-tuning.

Adam; a checkpoint (model, optimiser, epoch, RNG states, early-stopping state) written atomically
after every epoch, and once by a run of 0 epochs, whose result is the initial network; an
interrupted run resumes from it and ends with the same weights as an uninterrupted one on CPU,
because every random draw is a function of (seed, epoch, index): the data order by
:class:`~xspec.training.sampler.EpochSampler`, the pairs by the dataset's ``set_epoch``. dvclive
logs the losses per step and the validation metrics per epoch. With ``WORLD_SIZE > 1``
(torchrun) the model is wrapped in DistributedDataParallel and each process takes its share of
every global batch.

The parts, a module each: ``device`` (device, AMP), ``distributed`` (torchrun, DDP),
``sampler`` (data order), ``checkpoint`` (save, resume), ``live`` (dvclive logs),
``early_stopping`` (the monitored number, patience), ``validation`` (the per-epoch validation),
``optimizer`` (Adam, the keypoint head at its own learning rate if asked).
With ``average_from`` set, :class:`torch.optim.swa_utils.AveragedModel` averages the weights after
every step from that epoch on, and the run ends with the average.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from torch.optim.swa_utils import AveragedModel
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from xspec.model.io import save_state
from xspec.model.network import train_mode
from xspec.params import TrainParams
from xspec.training.checkpoint import TrainState, fingerprint, save_checkpoint, try_resume
from xspec.training.device import autocast, resolve_device, to_device
from xspec.training.distributed import (
    Distributed,
    barrier,
    init_distributed,
    process_device,
    unwrap,
    wrap_ddp,
)
from xspec.training.early_stopping import should_stop
from xspec.training.live import TrainLog
from xspec.training.optimizer import adam
from xspec.training.sampler import EpochSampler
from xspec.training.validation import LossFn, Validation, validate


@dataclass(frozen=True)
class Run:
    """One training run: what defines it, and the files it writes.

    Attributes:
        config: everything that defines the run (JSON-able): the params it reads and the
            digests of its inputs' content (data files, initial weights); a checkpoint of
            another run is not resumed.
        checkpoint: the resumable checkpoint (a DVC ``persist: true`` out).
        live: the dvclive folder.
        best: where the weights of the best epoch by the validation's monitor go when the run
            finishes (None: not kept).
    """

    config: Mapping[str, Any]
    checkpoint: Path
    live: Path
    best: Path | None = None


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
    params: TrainParams,
    run: Run,
    validation: Validation | None = None,
) -> FitResult:
    """Train ``model`` with Adam on ``loss_fn`` (which returns a dict with ``"total"``).

    Args:
        train_set, val_set: datasets of dict items with a ``set_epoch(epoch)`` method.
        params: the loop's params (epochs, batch, lr, keypoint_lr_factor, seed, device, amp,
            workers, patience).
        run: what defines the run and its files (checkpoint, dvclive folder, best weights).
        validation: extra validation metrics and the monitored number (early stopping with
            ``params.patience`` > 0, and the best weights); None: the losses only, judged by
            ``val/total``, minimised.
    Returns:
        What was trained; the model holds the final weights (also in the checkpoint), or with
        ``params.average_from`` their average over the steps from that epoch on (the checkpoint
        holds both; the per-epoch validation judges the trained weights, not the average). With
        ``params.epochs`` 0 that is the initial network, validated once, and the run writes
        every file a trained one does.
    """
    validation = Validation() if validation is None else validation
    device = resolve_device(params.device)
    ddp = init_distributed(device)
    device = process_device(device, ddp)
    torch.manual_seed(params.seed)
    model.to(device)
    if params.channels_last:
        model.to(memory_format=torch.channels_last)
    optimizer = adam(model, params.lr, params.keypoint_lr_factor)
    run_id = fingerprint(run.config)
    resumed = try_resume(run.checkpoint, model, optimizer, run_id, run.config)
    state = resumed.state if resumed else TrainState()
    kept = resumed.best if resumed else None  # the weights of the best epoch so far
    average = _weight_average(model, params, resumed.average if resumed else None)
    if resumed is not None and ddp.main:
        done = "finished" if state.finished else f"after epoch {state.epoch} (step {state.step})"
        print(f"resuming {run.checkpoint} {done}")
    train_model = model
    if ddp.world > 1:
        train_model = wrap_ddp(model, device)
        if ddp.main:
            print(f"DDP: {ddp.world} processes ({dist.get_backend()})")

    sampler = EpochSampler(len(train_set), params.seed, ddp.rank, ddp.world)
    loader, val_loader = _loaders(train_set, val_set, sampler, params, device, ddp)
    scaler = torch.amp.GradScaler("cuda", enabled=params.amp == "fp16")
    log = TrainLog(run.live, state, params, enabled=ddp.main)
    best = run.best if ddp.main else None

    def judge(record: dict[str, float], step: int) -> None:
        """The epoch's record into the history, the early-stopping state and the kept weights."""
        nonlocal kept
        state.history.append(record)
        state.history_steps.append(step)
        if validation.monitor.update(state, record) and best is not None:
            kept = {k: v.detach().cpu().clone() for k, v in unwrap(model).state_dict().items()}

    if not state.history:
        # The untrained network's validation numbers: the reference every epoch is judged by.
        record = {
            "epoch": 0,
            **validate(model, loss_fn, val_loader, val_set, device, params, validation),
        }
        log.epoch(record, step=0)
        judge(record, step=0)

    stopped = state.finished
    while state.epoch < params.epochs and not stopped:
        epoch = state.epoch
        sampler.set_epoch(epoch)
        train_set.set_epoch(epoch)
        train_mode(train_model, params.freeze_batchnorm)
        bar = tqdm(
            loader, desc=f"epoch {epoch + 1}/{params.epochs}", unit="batch", disable=not ddp.main
        )
        for batch in bar:
            batch = to_device(batch, device)
            with autocast(device, params.amp):
                losses = loss_fn(train_model, batch)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(losses["total"]).backward()
            scaler.step(optimizer)
            scaler.update()
            if average is not None and epoch >= params.average_from:
                average.update_parameters(model)
            state.step += 1
            state.steps.append(log.step(losses))
            if ddp.main:
                bar.set_postfix(loss=f"{float(losses['total'].detach()):.4f}")
        val = validate(model, loss_fn, val_loader, val_set, device, params, validation)
        barrier(ddp)
        state.epoch += 1
        record = {"epoch": state.epoch, **val}
        judge(record, step=state.step - 1)
        stopped = should_stop(state, params.patience)
        state.finished = state.epoch >= params.epochs or stopped
        log.epoch(record, step=state.step - 1)
        if ddp.main:
            log.set_step(state.step)
            save_checkpoint(
                run.checkpoint, model, optimizer, state, run_id, kept, _state(average), run.config
            )
        if stopped and ddp.main:
            print(
                f"early stop: {validation.monitor.name} did not improve for {params.patience} "
                "epochs"
            )
    if not state.finished:  # epochs 0: the untrained network is the result
        state.finished = True
        if ddp.main:
            save_checkpoint(
                run.checkpoint, model, optimizer, state, run_id, kept, _state(average), run.config
            )
    log.end()
    if average is not None and int(average.n_averaged) > 0:
        model.load_state_dict(average.module.state_dict())
    if best is not None and kept is not None:  # only a finished run writes its kept weights
        save_state(best, unwrap(model).config, kept)
    barrier(ddp)
    return FitResult(state.epoch, state.step, state.history, should_stop(state, params.patience))


def _weight_average(
    model: nn.Module, params: TrainParams, resumed: Mapping[str, torch.Tensor] | None
) -> AveragedModel | None:
    """The running uniform average of ``model``'s parameters (None without ``average_from``).
    Its buffers (BatchNorm's statistics) follow the trained network's: frozen BatchNorms keep
    the initial ones; training ones end at the last step's, not recomputed for the average."""
    if params.average_from is None:
        return None
    average = AveragedModel(model, use_buffers=False)
    if resumed is not None:
        average.load_state_dict(resumed)
    return average


def _state(average: AveragedModel | None) -> dict[str, torch.Tensor] | None:
    return None if average is None else average.state_dict()


def _loaders(
    train_set: Dataset,
    val_set: Dataset,
    sampler: EpochSampler,
    params: TrainParams,
    device: torch.device,
    ddp: Distributed,
) -> tuple[DataLoader, DataLoader]:
    """The training loader (this rank's share of each global batch) and the validation one."""
    per_rank = max(1, min(params.batch_size, len(train_set)) // ddp.world)
    loader = DataLoader(
        train_set,
        batch_size=per_rank,
        sampler=sampler,
        num_workers=params.workers,
        pin_memory=device.type == "cuda",
        # A last partial batch would be a different global batch on each world size, and a
        # batch of one pair gives BatchNorm almost no statistics.
        drop_last=len(sampler) >= per_rank,
    )
    val_loader = DataLoader(val_set, batch_size=per_rank, shuffle=False, num_workers=params.workers)
    return loader, val_loader
