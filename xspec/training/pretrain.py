"""Pretraining MultiPoint and MultiPoint-W: detector and descriptor losses on training pairs."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from xspec.data.dataset import TrainingPairs
from xspec.data.split import Split, Subset
from xspec.evaluation.metrics import label_recall
from xspec.model.network import MultiPoint, init_detector_prior, logits_to_heatmap
from xspec.params import AugmentParams, Params
from xspec.training.device import Batch
from xspec.training.loop import FitResult, Run, fit
from xspec.training.losses import (
    descriptor_loss,
    detector_loss,
    keypoint_class_weights,
    valid_cells,
)
from xspec.training.validation import Validation


def training_pairs(subset: Subset, augment: AugmentParams, seed: int) -> TrainingPairs:
    """The training pairs of a split subset, made as params.yaml `augment` says."""
    if subset.labels is None:
        raise ValueError(f"{subset.images}: training pairs need a label file")
    return TrainingPairs(subset.images, subset.labels, subset.keys, augment, seed)


def forward_pair(model: nn.Module, batch: Batch) -> dict[str, Tensor]:
    """One forward pass over source and target images together: (2B, ...) split in halves."""
    images = torch.cat([batch["source"], batch["target"]]).contiguous(
        memory_format=torch.channels_last
    )
    out = model(images)
    b = batch["source"].shape[0]
    return {
        "logits_s": out["logits"][:b],
        "logits_t": out["logits"][b:],
        "desc_s": out["descriptors"][:b],
        "desc_t": out["descriptors"][b:],
    }


class DirectLosses:
    """MultiPoint's detector and descriptor losses on a forward pass of a training pair."""

    def __init__(self, params: Params, weighted_detector: bool) -> None:
        weights = params.loss.detector_weights
        self.class_weights = (
            keypoint_class_weights(weights.keypoint, weights.dustbin) if weighted_detector else None
        )
        self.desc = params.loss.descriptor

    def __call__(self, out: dict[str, Tensor], batch: Batch) -> tuple[Tensor, Tensor]:
        """(detector, descriptor) losses of :func:`forward_pair`'s output."""
        valid_s = valid_cells(batch["source_valid"])
        valid_t = valid_cells(batch["target_valid"])
        det = detector_loss(
            torch.cat([out["logits_s"], out["logits_t"]]),
            torch.cat([batch["source_labels"], batch["target_labels"]]),
            torch.cat([valid_s, valid_t]),
            self.class_weights,
        )
        desc = descriptor_loss(
            out["desc_s"],
            out["desc_t"],
            batch["homography"].float(),
            valid_s,
            valid_t,
            self.desc.lambda_p,
            self.desc.margin_p,
            self.desc.margin_n,
            self.desc.threshold,
        )
        return det, desc


class PretrainLoss:
    """lambda_K L_K + lambda_D L_D of one pretraining variant, as a picklable callable."""

    def __init__(self, params: Params, variant: str) -> None:
        self.variant = params.pretrain.variants[variant]
        self.direct = DirectLosses(params, self.variant.weighted_detector)

    def __call__(self, model: nn.Module, batch: Batch) -> dict[str, Tensor]:
        det, desc = self.direct(forward_pair(model, batch), batch)
        total = self.variant.detector * det + self.variant.descriptor * desc
        return {"total": total, "detector": det.detach(), "descriptor": desc.detach()}


def detection_metrics(model: nn.Module, batch: Batch) -> dict[str, float]:
    """Label recall of the source images' detections (top-N peaks within 3 px of a label)."""
    out = forward_pair(model, batch)
    return {
        "label_recall": label_recall(logits_to_heatmap(out["logits_s"]), batch["source_labels"])
    }


def pretrain(
    params: Params, variant: str, split: Split, checkpoint: Path, live_dir: Path
) -> tuple[MultiPoint, FitResult]:
    """Train one pretraining variant from scratch (or resume it) and return the network."""
    cfg = params.pretrain.train
    torch.manual_seed(cfg.seed)
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    if params.pretrain.detector_prior is not None:
        init_detector_prior(model, params.pretrain.detector_prior)
    run_config = {
        "stage": f"pretrain@{variant}",
        "model": params.model.model_dump(),
        "augment": params.augment.model_dump(),
        "loss": params.loss.model_dump(),
        "pretrain": params.pretrain.model_dump(exclude={"variants"}),
        "variant": params.pretrain.variants[variant].model_dump(),
        "train_keys": split.train.keys,
        "val_keys": split.val.keys,
    }
    result = fit(
        model,
        PretrainLoss(params, variant),
        training_pairs(split.train, params.augment, cfg.seed),
        training_pairs(split.val, params.augment, cfg.seed + 1),
        cfg,
        Run(run_config, checkpoint, live_dir),
        Validation(metrics=detection_metrics),
    )
    return model, result
