"""Task-oriented fine-tuning: the paper's contribution.

The network's outputs on a training pair go through the differentiable registration pipeline
(soft-argmax keypoints, soft matching, inlier scores from the ground-truth H, weighted DLT); the
corner, Frobenius and transfer losses on its estimate and matches join MultiPoint's detector and
descriptor losses: L = lambda_C L_C + lambda_F L_F + lambda_T L_T + lambda_D L_D + lambda_K L_K.
Each epoch the weighted pipeline (RANSAC, no ground truth) registers the validation pairs; its
success rate drives early stopping and picks the weights kept.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from xspec.data.split import Split
from xspec.geometry import mean_corner_error
from xspec.model.io import load_model
from xspec.params import Params
from xspec.registration.pipelines import DifferentiablePipeline, WeightedPipeline
from xspec.training.device import Batch
from xspec.training.early_stopping import Monitor
from xspec.training.loop import FitResult, Run, fit
from xspec.training.losses import corner_loss, frobenius_loss, transfer_loss
from xspec.training.pretrain import DirectLosses, forward_pair, input_digests, training_pairs
from xspec.training.validation import Validation


def _halves(out: dict[str, Tensor]) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    return (
        {"logits": out["logits_s"], "descriptors": out["desc_s"]},
        {"logits": out["logits_t"], "descriptors": out["desc_t"]},
    )


class FinetuneLoss:
    """The total fine-tuning loss of one variant, as a picklable callable."""

    def __init__(self, params: Params, variant: str) -> None:
        self.variant = params.finetune.variants[variant]
        self.weights = self.variant.loss
        self.direct = DirectLosses(
            params, self.variant.weighted_detector, self.variant.descriptor_loss
        )
        p = params.finetune.pipeline
        self.pipeline = DifferentiablePipeline.from_params(p)
        self.welsch = params.loss.welsch

    @property
    def needs_pipeline(self) -> bool:
        w = self.weights
        return w.corner > 0 or w.frobenius > 0 or w.transfer > 0

    def __call__(self, model: nn.Module, batch: Batch) -> dict[str, Tensor]:
        out = forward_pair(model, batch)
        det, desc = self.direct(out, batch)
        w = self.weights
        total = w.detector * det + w.descriptor * desc
        parts = {"detector": det.detach(), "descriptor": desc.detach()}
        if self.needs_pipeline:
            size = tuple(batch["source"].shape[-2:])
            gt = batch["homography"].float()
            src, tgt = _halves(out)
            est = self.pipeline(src, tgt, size, gt)
            task = {
                "corner": corner_loss(est.homography, gt, size, c=self.welsch, mask=est.ok),
                "frobenius": frobenius_loss(est.homography, gt, size, c=self.welsch, mask=est.ok),
                "transfer": transfer_loss(gt, est.src_points, est.dst_points, size, c=self.welsch),
            }
            for name, value in task.items():
                weight = getattr(w, name)
                if weight > 0:
                    total = total + weight * value
                parts[name] = value.detach()
        return {"total": total, **parts}


class ValidationRegistration:
    """Per-pair mean corner error of the weighted pipeline on validation pairs (no ground truth
    enters the estimate; it only scores it)."""

    def __init__(self, params: Params) -> None:
        p = params.finetune.pipeline
        self.pipeline = WeightedPipeline.from_params(
            p.temperature, p.window, params.finetune.validation.ransac
        )
        self.success_px = params.finetune.validation.success_px

    def __call__(self, model: nn.Module, batch: Batch) -> dict[str, Tensor]:
        size = tuple(batch["source"].shape[-2:])
        src, tgt = _halves(forward_pair(model, batch))
        est = self.pipeline(
            {k: v.float() for k, v in src.items()}, {k: v.float() for k, v in tgt.items()}, size
        )
        return {"ace": mean_corner_error(est.homography, batch["homography"], size, est.ok)}

    def summarise(self, per_pair: dict[str, Tensor]) -> dict[str, float]:
        ace = per_pair["ace"]
        return {
            "success": float((ace < self.success_px).double().mean()),
            "ace_median": float(ace.median()),
        }


def finetune_run_config(
    params: Params, variant: str, init: Path, split: Split, model: nn.Module
) -> dict[str, Any]:
    """What defines a fine-tuning run (its checkpoint's fingerprint): every params key the
    stage reads, the split's keys, and the content of the data and of the initial network
    ``model`` loaded from ``init``."""
    spec = params.finetune.variants[variant]
    return {
        "stage": f"finetune@{variant}",
        "init_file": str(init),
        "augment": spec.augment.apply(params.augment).model_dump(),
        "loss": params.loss.model_dump(),
        "finetune": params.finetune.model_dump(exclude={"variants", "train"}),
        "train": spec.train.apply(params.finetune.train).model_dump(),
        "variant": spec.model_dump(),
        "train_keys": split.train.keys,
        "val_keys": split.val.keys,
        **input_digests(split, model),
    }


def finetune(
    params: Params,
    variant: str,
    init: Path,
    split: Split,
    checkpoint: Path,
    live_dir: Path,
    best: Path,
) -> tuple[nn.Module, FitResult]:
    """Fine-tune one variant from its pretrained network; the best epoch's weights go to
    ``best`` (by validation registration success, the pretrained network included)."""
    cfg = params.finetune.variants[variant].train.apply(params.finetune.train)
    augment = params.finetune.variants[variant].augment.apply(params.augment)
    torch.manual_seed(cfg.seed)
    model = load_model(init).train()
    validation = ValidationRegistration(params)
    run_config = finetune_run_config(params, variant, init, split, model)
    result = fit(
        model,
        FinetuneLoss(params, variant),
        training_pairs(split.train, augment, cfg.seed),
        training_pairs(split.val, augment, cfg.seed + 1),
        cfg,
        Run(run_config, checkpoint, live_dir, best),
        Validation(validation, validation.summarise, Monitor("val/success", "max")),
    )
    return model, result
