"""Validation after every epoch: the losses and extra metrics over the validation set.

Losses and float metrics are averaged over batches. Metrics returned as (B,) tensors are per-pair
values: they are gathered over the whole set and reduced by the validation's ``summarise``
(default: the mean), so e.g. a median is the median over all pairs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

from xspec.model.network import train_mode
from xspec.params import TrainParams
from xspec.training.device import Batch, autocast, to_device
from xspec.training.early_stopping import Monitor

LossFn = Callable[[nn.Module, Batch], dict[str, Tensor]]
MetricFn = Callable[[nn.Module, Batch], dict[str, "float | Tensor"]]
SummaryFn = Callable[[dict[str, Tensor]], dict[str, float]]


@dataclass(frozen=True)
class Validation:
    """What validation measures besides the losses, and what epochs are judged by.

    Attributes:
        metrics: extra metrics of a batch: floats (averaged over batches) or (B,) per-pair
            tensors (gathered and reduced by ``summarise``).
        summarise: reduces the gathered per-pair metrics (None: the mean of each).
        monitor: the number early stopping and the kept weights go by.
    """

    metrics: MetricFn | None = None
    summarise: SummaryFn | None = None
    monitor: Monitor = field(default_factory=Monitor)


@torch.no_grad()
def validate(
    model: nn.Module,
    loss_fn: LossFn,
    loader: DataLoader,
    dataset: Dataset,
    device: torch.device,
    params: TrainParams,
    validation: Validation,
) -> dict[str, float]:
    """Validation losses and metrics (``"val/<name>"``) over ``loader``, in eval mode.

    The validation pairs are drawn with a fixed epoch (0), so every epoch sees the same pairs;
    ``params.val_batches`` > 0 caps the number of batches.
    """
    dataset.set_epoch(0)
    model.eval()
    sums: dict[str, float] = {}
    per_pair: dict[str, list[Tensor]] = {}
    batches = 0
    for i, batch in enumerate(loader):
        if params.val_batches and i >= params.val_batches:
            break
        batch = to_device(batch, device)
        with autocast(device, params.amp):
            out: dict[str, float | Tensor] = {k: float(v) for k, v in loss_fn(model, batch).items()}
            if validation.metrics is not None:
                out.update(validation.metrics(model, batch))
        for k, v in out.items():
            if isinstance(v, Tensor) and v.ndim == 1:
                per_pair.setdefault(k, []).append(v.detach().float().cpu())
            else:
                sums[k] = sums.get(k, 0.0) + float(v)
        batches += 1
    train_mode(model, params.freeze_batchnorm)
    result = {f"val/{k}": v / max(batches, 1) for k, v in sums.items()}
    gathered = {k: torch.cat(v) for k, v in per_pair.items()}
    if gathered:
        summarise = validation.summarise or (lambda g: {k: float(v.mean()) for k, v in g.items()})
        result.update({f"val/{k}": v for k, v in summarise(gathered).items()})
    return result
