"""Differentiable soft matching by zero-normalised cross-correlation (ZNCC) of descriptors.

Shapes: B batch, N source and M target keypoints, D descriptor channels, H x W image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from xspec.model.network import sample_descriptors, sample_map
from xspec.registration.extract import Keypoints

_EPS = 1e-8
_ROWS_PER_BLOCK = 128


def _standardise(x: Tensor, eps: float = _EPS) -> Tensor:
    """Centre each vector over its last dimension and scale it to unit length (0 if constant)."""
    centred = x - x.mean(dim=-1, keepdim=True)
    # sqrt(. + eps^2), not a clamped norm: finite gradients for zero-variance vectors too.
    return centred / (centred.square().sum(dim=-1, keepdim=True) + eps * eps).sqrt()


def zncc(a: Tensor, b: Tensor, eps: float = _EPS) -> Tensor:
    """ZNCC of every pair of descriptors.

    Args:
        a: (B, N, D).
        b: (B, M, D).
        eps: regulariser of the scale; a zero-variance descriptor correlates 0 with everything.

    Returns:
        (B, N, M) in [-1, 1].
    """
    return _standardise(a, eps) @ _standardise(b, eps).transpose(-1, -2)


def zncc_pairs(a: Tensor, b: Tensor, eps: float = _EPS) -> Tensor:
    """ZNCC of corresponding descriptors: (B, N, D), (B, N, D) -> (B, N) in [-1, 1]."""
    return (_standardise(a, eps) * _standardise(b, eps)).sum(dim=-1)


@dataclass
class Matches:
    """One pseudo-target per source keypoint.

    Attributes:
        points: (B, N, 2) (x, y) pseudo-target positions q_t-hat in the target image.
        scores: (B, N) s_K of the pseudo-targets, the target heatmap sampled there.
        descriptors: (B, N, D) target descriptors sampled at the pseudo-targets (unit length).
        match_scores: (B, N) s_M = (zncc(d_s, d_t-hat) + 1) / 2 in [0, 1].
    """

    points: Tensor
    scores: Tensor
    descriptors: Tensor
    match_scores: Tensor


def _pseudo_targets(scaled: Tensor, keys: Tensor, values: Tensor) -> Tensor:
    """softmax(scaled @ keys) @ values: (B, n, D), (B, D, M), (B, M, 2) -> (B, n, 2)."""
    return (scaled @ keys).softmax(dim=-1) @ values


def soft_match(
    src: Keypoints,
    tgt: Keypoints,
    heatmap_t: Tensor,
    desc_map_t: Tensor,
    image_size: tuple[int, int],
    temperature: float = 0.01,
) -> Matches:
    """Pseudo-target of each source keypoint: the softmax-weighted mean of the target keypoints.

    q_t-hat^i = sum_j softmax_j((zncc(d_s^i, d_t^j) + 1) / temperature) q_t^j.

    Args:
        src: source keypoints (B, N, ...).
        tgt: target keypoints (B, M, ...).
        heatmap_t: (B, H, W) target keypoint probability heatmap.
        desc_map_t: (B, D, Hc, Wc) target descriptor map.
        image_size: (H, W) of the target image.
        temperature: softmax temperature tau.

    Returns:
        :class:`Matches` with N pseudo-targets.
    """
    # softmax((zncc + 1) / tau) = softmax(zncc / tau): the +1 cancels, and 1/tau scales the N x D
    # source side instead of the N x M similarities, sparing two passes over them each way.
    scaled = _standardise(src.descriptors) / temperature
    keys = _standardise(tgt.descriptors).transpose(-1, -2)  # (B, D, M)
    values = tgt.points.to(scaled.dtype)  # (B, M, 2)
    if torch.is_grad_enabled() and any(t.requires_grad for t in (scaled, keys, values)):
        points = _pseudo_targets(scaled, keys, values)
    else:
        # Without autograd, blocks of source rows: 2.5 MB of similarities at a time (128 rows
        # at M = 4800) instead of two fresh N x M arrays (105 MB each at 512 x 640, N = M =
        # 5120). The same numbers, bit for bit, less memory traffic: a block and its softmax
        # stay in cache (5120 x 4800 on a Zen 2 EPYC, 16 MB L3: 97 ms at 128 rows, 146 ms at
        # 512; benchmarks/speed.py section 5 times it against one block).
        blocks = scaled.split(_ROWS_PER_BLOCK, dim=1)
        points = torch.cat([_pseudo_targets(block, keys, values) for block in blocks], dim=1)
    scores = sample_map(heatmap_t[:, None], points, image_size)[..., 0]
    descriptors = sample_descriptors(desc_map_t, points, image_size)
    match_scores = (zncc_pairs(src.descriptors, descriptors) + 1) / 2
    return Matches(points, scores, descriptors, match_scores)
