"""Differentiable keypoint extraction: one soft-argmax keypoint per window of the detector map.

Shapes: B batch, Hc x Wc cells of 8x8 pixels, H = 8 Hc, W = 8 Wc, N = (H / w)(W / w) keypoints
for windows of w x w pixels, D descriptor channels. Points are (x, y) pixels, integer values at
pixel centres (the convention of ``xspec.model.network``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from xspec.model.network import (
    DUSTBIN,
    cells_to_image,
    logits_to_heatmap,
    sample_descriptors,
    sample_map,
)


@dataclass
class Keypoints:
    """A batch of keypoints with the same count N in every image.

    Attributes:
        points: (B, N, 2) (x, y) sub-pixel positions.
        scores: (B, N) s_K, the keypoint probability heatmap at each point.
        descriptors: (B, N, D) unit descriptors at each point.
    """

    points: Tensor
    scores: Tensor
    descriptors: Tensor


def soft_argmax_windows(response: Tensor, window: int = 8) -> Tensor:
    """Spatial soft-argmax in each non-overlapping window of a response map.

    Args:
        response: (B, H, W) unnormalised scores (logits); H and W multiples of ``window``.
        window: side w of the square windows, in pixels.

    Returns:
        (B, N, 2) (x, y) expected pixel position under the softmax of each window's scores,
        N = (H / w)(W / w), windows in row-major order.
    """
    b, h, w = response.shape
    if h % window or w % window:
        raise ValueError(f"soft_argmax_windows: window {window} must divide the map size {(h, w)}")
    rows, cols = h // window, w // window
    # (B, rows, w, cols, w) -> (B, rows, cols, w * w), each window's pixels row-major.
    tiles = response.reshape(b, rows, window, cols, window).permute(0, 1, 3, 2, 4)
    prob = tiles.reshape(b, rows * cols, window * window).softmax(dim=-1)
    offset = torch.arange(window, device=response.device, dtype=response.dtype)
    dy, dx = torch.meshgrid(offset, offset, indexing="ij")
    expected = prob @ torch.stack([dx.flatten(), dy.flatten()], dim=-1)  # (B, N, 2)
    r, c = torch.meshgrid(
        torch.arange(rows, device=response.device, dtype=response.dtype),
        torch.arange(cols, device=response.device, dtype=response.dtype),
        indexing="ij",
    )
    origin = torch.stack([c.flatten(), r.flatten()], dim=-1) * window  # (N, 2)
    return expected + origin


def extract_keypoints(
    logits: Tensor, descriptors: Tensor, window: int = 8, heatmap: Tensor | None = None
) -> Keypoints:
    """Sub-pixel keypoints of a detector output, one per window, with scores and descriptors.

    The 64 raw pixel logits of each cell (dustbin dropped, not softmax-normalised) are unpacked to
    H x W and soft-argmaxed per window. The score s_K is the normalised heatmap (softmax over the
    65 logits) sampled bilinearly at the point; the descriptor is the descriptor map sampled
    bilinearly there and re-normalised.

    Args:
        logits: (B, 65, Hc, Wc) detector logits.
        descriptors: (B, D, Hc, Wc) descriptor map.
        window: soft-argmax window side in pixels; must divide H = 8 Hc and W = 8 Wc.
        heatmap: (B, H, W) ``logits_to_heatmap(logits)`` if computed before; None computes it.

    Returns:
        :class:`Keypoints` with N = (H / window)(W / window) points per image.
    """
    response = cells_to_image(logits[:, :DUSTBIN])  # (B, H, W)
    image_size = (response.shape[1], response.shape[2])
    points = soft_argmax_windows(response, window)
    if heatmap is None:
        heatmap = logits_to_heatmap(logits)
    scores = sample_map(heatmap[:, None], points, image_size)[..., 0]
    return Keypoints(points, scores, sample_descriptors(descriptors, points, image_size))
