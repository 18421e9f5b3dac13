"""Pretraining MultiPoint and MultiPoint-W: detector and descriptor losses on training pairs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from xspec.data.dataset import TrainingPairs
from xspec.data.split import Split, Subset
from xspec.digest import file_digest
from xspec.evaluation.metrics import label_recall
from xspec.model.io import build_model
from xspec.model.network import MultiPoint, init_detector_prior, logits_to_heatmap
from xspec.params import AugmentParams, Params
from xspec.training.checkpoint import state_digest
from xspec.training.device import Batch
from xspec.training.interpolation import initial_weights, interpolate_weights
from xspec.training.loop import FitResult, Run, fit
from xspec.training.losses import (
    descriptor_loss,
    detector_loss,
    dual_softmax_loss,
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

    def __init__(
        self, params: Params, weighted_detector: bool, descriptor_loss: str = "hinge"
    ) -> None:
        weights = params.loss.detector_weights
        self.class_weights = (
            keypoint_class_weights(weights.keypoint, weights.dustbin) if weighted_detector else None
        )
        self.desc = params.loss.descriptor
        self.descriptor_loss = descriptor_loss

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
        homography = batch["homography"].float()
        d = self.desc
        if self.descriptor_loss == "dual_softmax":
            desc = dual_softmax_loss(
                out["desc_s"],
                out["desc_t"],
                homography,
                valid_s,
                valid_t,
                d.temperature,
                d.threshold,
            )
        else:
            desc = descriptor_loss(
                out["desc_s"],
                out["desc_t"],
                homography,
                valid_s,
                valid_t,
                d.lambda_p,
                d.margin_p,
                d.margin_n,
                d.threshold,
            )
        return det, desc


class PretrainLoss:
    """lambda_K L_K + lambda_D L_D of one pretraining variant, as a picklable callable."""

    def __init__(self, params: Params, variant: str) -> None:
        self.variant = params.pretrain.variants[variant]
        self.direct = DirectLosses(
            params, self.variant.weighted_detector, self.variant.descriptor_loss
        )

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


def initial_network(params: Params, variant: str) -> nn.Module:
    """The network a pretraining variant starts from: MultiPoint from scratch (its detector
    prior set), or XFeat's network from the packaged weights."""
    if params.pretrain.variants[variant].architecture == "xfeat":
        return build_model({"architecture": "xfeat"}, pretrained=True)
    model = MultiPoint(params.model.width, params.model.descriptor_dim)
    if params.pretrain.detector_prior is not None:
        init_detector_prior(model, params.pretrain.detector_prior)
    return model


def input_digests(split: Split, model: nn.Module) -> dict[str, Any]:
    """What a run starts from, by content: the MD5 of every data file its train and validation
    pairs are read from, and the digest of its initial weights (part of the run's fingerprint,
    so a checkpoint made from other data or another init is not resumed)."""
    files = sorted({f for s in (split.train, split.val) for f in (s.images, s.labels) if f})
    return {"data": {f: file_digest(f) for f in files}, "init": state_digest(model.state_dict())}


def pretrain_run_config(
    params: Params, variant: str, split: Split, model: nn.Module
) -> dict[str, Any]:
    """What defines a pretraining run (its checkpoint's fingerprint): every params key the
    stage reads (``weight_interpolation`` acts after training, on the saved network), the
    split's keys, and the content of the data and of ``model``'s initial weights."""
    spec = params.pretrain.variants[variant]
    multipoint = spec.architecture == "multipoint"
    return {
        "stage": f"pretrain@{variant}",
        "model": params.model.model_dump() if multipoint else spec.architecture,
        "augment": spec.augment.apply(params.augment).model_dump(),
        "loss": params.loss.model_dump(),
        "pretrain": params.pretrain.model_dump(exclude={"variants", "train"}),
        "train": spec.train.apply(params.pretrain.train).model_dump(),
        "variant": spec.model_dump(exclude={"weight_interpolation"}),
        "train_keys": split.train.keys,
        "val_keys": split.val.keys,
        **input_digests(split, model),
    }


def pretrain(
    params: Params, variant: str, split: Split, checkpoint: Path, live_dir: Path
) -> tuple[nn.Module, FitResult]:
    """Train one pretraining variant (or resume it) and return the network: the trained one,
    or with ``weight_interpolation`` < 1 the interpolation between the initial and the trained
    weights (:mod:`xspec.training.interpolation`; the checkpoint and the validation log hold the
    trained network)."""
    spec = params.pretrain.variants[variant]
    cfg = spec.train.apply(params.pretrain.train)
    augment = spec.augment.apply(params.augment)
    torch.manual_seed(cfg.seed)
    model = initial_network(params, variant)
    initial = initial_weights(model) if spec.weight_interpolation < 1.0 else None
    run_config = pretrain_run_config(params, variant, split, model)
    result = fit(
        model,
        PretrainLoss(params, variant),
        training_pairs(split.train, augment, cfg.seed),
        training_pairs(split.val, augment, cfg.seed + 1),
        cfg,
        Run(run_config, checkpoint, live_dir),
        Validation(metrics=detection_metrics),
    )
    if initial is not None:
        interpolate_weights(model, initial, spec.weight_interpolation)
    return model, result
