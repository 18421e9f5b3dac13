"""Registration pipelines on the dense outputs of a learned feature network.

Both take the network's output dicts {"logits": (B, 65, Hc, Wc), "descriptors": (B, D, Hc, Wc)}
of a source and a target image and return an :class:`BatchEstimate`. They share keypoint extraction
and soft matching (:func:`extract_and_match`) and differ in outlier rejection:

- :class:`DifferentiablePipeline` (training) scores matches with the soft inlier score s_I of
  their error under the ground-truth homography;
- :class:`WeightedPipeline` (inference) runs RANSAC whose samples are drawn in proportion to
  s_K s_K s_M (optionally only among the inliers of a first, wider RANSAC) and sets s_I = 1
  for its inliers, 0 otherwise.

Both end with the weighted DLT, weights s_K(src) s_K(pseudo-target) s_M s_I.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from xspec.geometry import transform_points
from xspec.model.network import logits_to_heatmap
from xspec.params import PipelineParams, WeightedRansacParams
from xspec.registration.estimate import inlier_score, weighted_dlt
from xspec.registration.extract import Keypoints, extract_keypoints
from xspec.registration.match import Matches, soft_match
from xspec.registration.ransac import ESTIMATORS, opencv_ransac_batch, weighted_ransac_batch


@dataclass
class BatchEstimate:
    """Registration of a batch of B pairs with N matches each.

    Attributes:
        homography: (B, 3, 3) source -> target pixels, H[2, 2] = 1 (identity where failed).
        ok: (B,) bool; False is a recorded failure.
        src_points: (B, N, 2) source keypoints.
        dst_points: (B, N, 2) pseudo-targets.
        weights: (B, N) the DLT weights used.
        match_scores: (B, N) s_M.
        inliers: (B, N) float: s_I in training, 0/1 in inference.
    """

    homography: Tensor
    ok: Tensor
    src_points: Tensor
    dst_points: Tensor
    weights: Tensor
    match_scores: Tensor
    inliers: Tensor


@dataclass
class TargetSide:
    """The target image's half of :func:`extract_and_match`, the same for every source matched
    onto it (each rotation of a rotation search): its keypoints, heatmap and descriptor map.

    Attributes:
        keypoints: :class:`Keypoints` (B, M).
        heatmap: (B, H, W) keypoint probability heatmap.
        descriptors: (B, D, Hc, Wc) descriptor map.
        size: (H, W) of the target image.
    """

    keypoints: Keypoints
    heatmap: Tensor
    descriptors: Tensor
    size: tuple[int, int]


def extract_target(
    tgt_out: dict[str, Tensor], target_size: tuple[int, int], window: int = 8
) -> TargetSide:
    """The target's soft-argmax keypoints and heatmap (``tgt_out`` a network output dict)."""
    target_size = (int(target_size[0]), int(target_size[1]))
    _check_size(tgt_out, target_size)
    heatmap = logits_to_heatmap(tgt_out["logits"])
    # One heatmap for the keypoint scores and the matching without autograd; with it, two, so
    # that the gradients sum as they always have (bit for bit).
    shared = None if torch.is_grad_enabled() else heatmap
    keypoints = extract_keypoints(tgt_out["logits"], tgt_out["descriptors"], window, shared)
    return TargetSide(keypoints, heatmap, tgt_out["descriptors"], target_size)


def extract_and_match(
    src_out: dict[str, Tensor],
    tgt_out: dict[str, Tensor],
    image_size: tuple[int, int],
    temperature: float = 0.01,
    window: int = 8,
    target_size: tuple[int, int] | None = None,
    target: TargetSide | None = None,
) -> tuple[Keypoints, Matches]:
    """Soft-argmax keypoints of both images and the pseudo-target of every source keypoint.

    Args:
        src_out, tgt_out: network outputs {"logits": (B, 65, Hc, Wc), "descriptors":
            (B, D, Hc, Wc)}.
        image_size: (H, W) = (8 Hc, 8 Wc) of the source.
        target_size: (H, W) of the target if it differs from the source's (a source rotated
            by 90°); None: ``image_size``.
        target: :func:`extract_target` of ``tgt_out`` computed before (the same numbers);
            None computes it.

    Returns:
        source :class:`Keypoints` (B, N) and their :class:`Matches` (B, N).
    """
    target_size = tuple(image_size) if target_size is None else tuple(target_size)
    _check_size(src_out, image_size)
    if target is None:
        target = extract_target(tgt_out, target_size, window)
    elif target.size != target_size:
        raise ValueError(f"registration: target of size {target.size}, expected {target_size}")
    src = extract_keypoints(src_out["logits"], src_out["descriptors"], window)
    t = target
    matches = soft_match(src, t.keypoints, t.heatmap, t.descriptors, target_size, temperature)
    return src, matches


def _check_size(out: dict[str, Tensor], image_size: tuple[int, int]) -> None:
    hc, wc = out["logits"].shape[-2:]
    if (8 * hc, 8 * wc) != tuple(image_size):
        raise ValueError(
            f"registration: image_size {tuple(image_size)} does not match logits of "
            f"{hc} x {wc} cells ({8 * hc} x {8 * wc} pixels)"
        )


class DifferentiablePipeline:
    """Training pipeline: soft inlier scores from the ground-truth homography, weighted DLT.

    Args:
        temperature: soft-matching temperature tau.
        inlier_threshold: a, the error (pixels) at which s_I = 1/2.
        inlier_sharpness: b, the sharpness of s_I.
        window: keypoint extraction window in pixels.
    """

    def __init__(
        self,
        temperature: float = 0.01,
        inlier_threshold: float = 50.0,
        inlier_sharpness: float = 5.0,
        window: int = 8,
    ) -> None:
        self.temperature = temperature
        self.inlier_threshold = inlier_threshold
        self.inlier_sharpness = inlier_sharpness
        self.window = window

    @classmethod
    def from_params(cls, params: PipelineParams) -> DifferentiablePipeline:
        """The pipeline of ``finetune.pipeline``."""
        return cls(
            params.temperature, params.inlier_threshold, params.inlier_sharpness, params.window
        )

    def __call__(
        self,
        src_out: dict[str, Tensor],
        tgt_out: dict[str, Tensor],
        image_size: tuple[int, int],
        gt_homography: Tensor,
    ) -> BatchEstimate:
        """Differentiable estimate of the (B, 3, 3) source -> target homography."""
        src, matches = extract_and_match(
            src_out, tgt_out, image_size, self.temperature, self.window
        )
        warped = transform_points(gt_homography.to(src.points), src.points)
        err = (warped - matches.points).square().sum(dim=-1).add(1e-12).sqrt()
        s_i = inlier_score(err, self.inlier_threshold, self.inlier_sharpness)
        weights = src.scores * matches.scores * matches.match_scores * s_i
        homography, ok = weighted_dlt(src.points, matches.points, weights)
        return BatchEstimate(
            homography, ok, src.points, matches.points, weights, matches.match_scores, s_i
        )


class WeightedPipeline:
    """Inference pipeline: RANSAC with weighted sampling, then the weighted DLT of its inliers.

    Each pair's RANSAC has its own generator seeded with ``seed``, so results depend only on
    the pair and the seed. Runs without autograd.

    Args:
        temperature: soft-matching temperature tau.
        ransac_threshold: inlier threshold on the reprojection error, in pixels.
        confidence: RANSAC confidence of the adaptive stopping.
        max_iters: most RANSAC hypotheses per pair.
        window: keypoint extraction window in pixels.
        seed: seed of the RANSAC sampling.
        batch_hypotheses: RANSAC hypotheses solved at once.
        wide_threshold: threshold (pixels) of a first RANSAC whose inliers are the only matches
            the RANSAC at ``ransac_threshold`` samples; None: a single RANSAC (the paper's).
        estimator: ``lo_ransac`` (the project's weighted LO-RANSAC) or one of OpenCV's,
            ``opencv_ransac``, ``magsac``, ``prosac`` (:func:`opencv_ransac_batch`).
    """

    def __init__(
        self,
        temperature: float = 0.01,
        ransac_threshold: float = 3.0,
        confidence: float = 0.999,
        max_iters: int = 2000,
        window: int = 8,
        seed: int = 0,
        batch_hypotheses: int = 256,
        wide_threshold: float | None = None,
        estimator: str = "lo_ransac",
    ) -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator {estimator!r} is not one of {ESTIMATORS}")
        self.temperature = temperature
        self.ransac_threshold = ransac_threshold
        self.confidence = confidence
        self.max_iters = max_iters
        self.window = window
        self.seed = seed
        self.batch_hypotheses = batch_hypotheses
        self.wide_threshold = wide_threshold
        self.estimator = estimator

    @classmethod
    def from_params(
        cls, temperature: float, window: int, ransac: WeightedRansacParams
    ) -> WeightedPipeline:
        """The pipeline with a params section's soft matching and ``ransac`` settings."""
        r = ransac
        return cls(
            temperature, r.threshold, r.confidence, r.max_iters, window, r.seed,
            wide_threshold=r.wide_threshold, estimator=r.estimator,
        )  # fmt: skip

    @torch.no_grad()
    def __call__(
        self,
        src_out: dict[str, Tensor],
        tgt_out: dict[str, Tensor],
        image_size: tuple[int, int],
        target_size: tuple[int, int] | None = None,
        target: TargetSide | None = None,
    ) -> BatchEstimate:
        """Estimate of the (B, 3, 3) source -> target homography, without ground truth.
        ``image_size`` is the source's, ``target_size`` the target's if different; ``target``
        the target's :func:`extract_target` if computed before."""
        src, matches = extract_and_match(
            src_out, tgt_out, image_size, self.temperature, self.window, target_size, target
        )
        return self.estimate(src, matches)

    @torch.no_grad()
    def estimate(
        self, src: Keypoints, matches: Matches, sample_weights: Tensor | None = None
    ) -> BatchEstimate:
        """RANSAC on the soft matches, its minimal samples drawn in proportion to
        ``sample_weights`` ((B, N); None: s_K s_K s_M, the paper's), then the weighted DLT of its
        inliers with weights s_K s_K s_M (also those of RANSAC's local optimisation).

        With ``wide_threshold`` a first RANSAC at that threshold runs on the same weights, and
        the one at ``ransac_threshold`` draws its samples from the first one's inliers only
        (where it found at least 4 with positive weight); it counts inliers on all matches.

        OpenCV's estimators (``estimator`` other than ``lo_ransac``) see only the matches with
        positive sampling weight, unweighted (PROSAC: the heaviest sampled first); their inliers
        are counted on all matches (:func:`opencv_ransac_batch`).
        """
        scores = src.scores * matches.scores * matches.match_scores
        sampling = scores if sample_weights is None else sample_weights
        fit = None if sample_weights is None else scores
        if self.wide_threshold is not None:
            _, wide, wide_ok, _ = self._ransac(src, matches, sampling, self.wide_threshold, fit)
            restricted = sampling * wide
            usable = wide_ok & ((restricted > 0).sum(dim=-1) >= 4)
            sampling = torch.where(usable[:, None], restricted, sampling)
            fit = scores
        _, inliers, ransac_ok, _ = self._ransac(src, matches, sampling, self.ransac_threshold, fit)
        s_i = inliers.to(scores.dtype)
        weights = scores * s_i
        homography, ok = weighted_dlt(src.points, matches.points, weights)
        ok = ok & ransac_ok
        eye = torch.eye(3, dtype=homography.dtype, device=homography.device)
        homography = torch.where(ok[:, None, None], homography, eye)
        return BatchEstimate(
            homography, ok, src.points, matches.points, weights, matches.match_scores, s_i
        )

    def _ransac(
        self,
        src: Keypoints,
        matches: Matches,
        sampling: Tensor,
        threshold: float,
        fit: Tensor | None,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """:func:`weighted_ransac_batch` (or, with one of OpenCV's estimators,
        :func:`opencv_ransac_batch`) with this pipeline's settings at ``threshold``."""
        if self.estimator != "lo_ransac":
            return opencv_ransac_batch(
                src.points, matches.points, sampling, threshold, self.confidence,
                self.max_iters, self.seed, self.estimator,
            )  # fmt: skip
        return weighted_ransac_batch(
            src.points,
            matches.points,
            sampling,
            threshold,
            self.confidence,
            self.max_iters,
            self.seed,
            self.batch_hypotheses,
            fit_weights=fit,
        )
