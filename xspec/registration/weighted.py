"""The weighted pipeline at test time, on a learned method's dense maps.

Soft-argmax keypoints and soft matching as in training, then RANSAC whose minimal samples are
drawn in proportion to s_K s_K s_M, and the weighted DLT of its inliers
(:class:`xspec.registration.pipelines.WeightedPipeline`; its RANSAC is the LO-RANSAC of
:mod:`xspec.registration.ransac`), behind the registration-pipeline interface. With
``evaluate.weighted.ransac.wide_threshold`` a first RANSAC at that threshold picks the matches
the second one samples (not in the paper; measured in the README, "Why the weighted pipeline
fails a pair").
"""

from __future__ import annotations

import numpy as np
import torch

from xspec.methods.base import Features
from xspec.params import WeightedEvalParams
from xspec.registration.interface import PIPELINES, Estimate
from xspec.registration.pipelines import TargetSide, WeightedPipeline, extract_target

FAILED = "weighted RANSAC or DLT failed"


@PIPELINES.register("weighted", settings=WeightedEvalParams, needs_dense=True)
class Weighted:
    """Weighted RANSAC and DLT on ``Features.dense``.

    Args:
        settings: ``evaluate.weighted`` (temperature, window, RANSAC).
    """

    def __init__(self, settings: WeightedEvalParams | None = None) -> None:
        self.settings = s = settings or WeightedEvalParams()
        self.core = WeightedPipeline.from_params(s.temperature, s.window, s.ransac)
        self._target: tuple[torch.Tensor, TargetSide] | None = None

    def _target_side(self, dense: dict[str, torch.Tensor], size: tuple[int, int]) -> TargetSide:
        """The target's keypoints and heatmap, kept for the next call on the same target (the
        rotations of a rotation search register every rotated source onto one target)."""
        logits = dense["logits"]
        if self._target is None or self._target[0] is not logits:
            with torch.no_grad():
                self._target = (logits, extract_target(dense, size, self.settings.window))
        return self._target[1]

    def __call__(self, source: Features, target: Features, image_size: tuple[int, int]) -> Estimate:
        """Dense maps of both images -> :class:`Estimate` over every soft match.
        ``image_size`` is the source's; the target's is that of its dense maps."""
        if source.dense is None or target.dense is None:
            raise ValueError("the weighted pipeline needs a learned method's dense maps")
        hc, wc = target.dense["logits"].shape[-2:]
        size = (8 * hc, 8 * wc)
        side = self._target_side(target.dense, size)
        est = self.core(source.dense, target.dense, image_size, size, side)
        ok = bool(est.ok[0])
        return Estimate(
            homography=est.homography[0].double().cpu().numpy() if ok else None,
            reason="" if ok else FAILED,
            src_points=est.src_points[0].cpu().numpy(),
            dst_points=est.dst_points[0].cpu().numpy(),
            inliers=est.inliers[0].cpu().numpy() > 0.5,
            weights=est.weights[0].cpu().numpy().astype(np.float32),
        )
