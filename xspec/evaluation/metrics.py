"""Detection metrics: window maxima, NMS peaks, the label recall of training. (The registration
error, ACE, is ``xspec.geometry.mean_corner_error``.)

Shapes: B batch, H x W pixels, Hc x Wc cells of 8x8 pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from xspec.model.network import CELL, DUSTBIN


def window_max(values: Tensor, radius: int) -> Tensor:
    """Maximum over each (2r+1)^2 window, the image border padded with -inf: (B, H, W) -> same.

    ``F.max_pool2d(x, 2r + 1, stride=1, padding=r)`` computes the same values, but its CPU kernel
    visits all (2r+1)^2 neighbours of every pixel. The window max is separable, and each 1-D pass
    is 2r elementwise maxima of shifted views: O(r) work per pixel instead of O(r^2), and
    vectorised (``benchmarks/speed.py`` times both).
    """
    height, width = values.shape[-2:]
    rows = F.pad(values, (radius, radius), value=float("-inf"))
    out = rows[..., 0:width]
    for shift in range(1, 2 * radius + 1):
        out = torch.maximum(out, rows[..., shift : shift + width])
    cols = F.pad(out, (0, 0, radius, radius), value=float("-inf"))
    out = cols[..., 0:height, :]
    for shift in range(1, 2 * radius + 1):
        out = torch.maximum(out, cols[..., shift : shift + height, :])
    return out


def nms_peaks(heatmap: Tensor, radius: int = 4) -> Tensor:
    """Local maxima of a heatmap in a (2r+1)^2 window: (B, H, W) -> (B, H, W) bool."""
    return (heatmap == window_max(heatmap, radius)) & (heatmap > 0)


def label_pixels(labels: Tensor) -> list[Tensor]:
    """Cell labels (B, Hc, Wc) in [0, 64] -> per image (N, 2) float (x, y) keypoint pixels."""
    out = []
    for lab in labels:
        rows, cols = torch.nonzero(lab != DUSTBIN, as_tuple=True)
        k = lab[rows, cols]
        out.append(torch.stack([cols * CELL + k % CELL, rows * CELL + k // CELL], -1).float())
    return out


def label_recall(heatmap: Tensor, labels: Tensor, radius: float = 3.0, nms: int = 4) -> float:
    """Share of labelled keypoints with a detection within ``radius`` pixels.

    Detections are the top-N NMS peaks of each heatmap, N the image's number of labels, so the
    score needs no detection threshold and an untrained network scores near chance.

    Args:
        heatmap: (B, H, W) keypoint probabilities.
        labels: (B, H/8, W/8) int64 cell labels (64 = no keypoint).
    Returns:
        recall over all labels of the batch (0 if there are none).
    """
    peaks = nms_peaks(heatmap.float(), nms)
    hits, total = 0, 0
    for heat, peak, points in zip(heatmap, peaks, label_pixels(labels), strict=True):
        if len(points) == 0:
            continue
        scores = torch.where(peak, heat.float(), torch.zeros_like(heat, dtype=torch.float32))
        top = torch.topk(scores.flatten(), min(len(points), int(peak.sum()))).indices
        width = heat.shape[1]
        detections = torch.stack([top % width, top // width], -1).float()
        if len(detections):
            nearest = torch.cdist(points, detections).min(dim=1).values
            hits += int((nearest <= radius).sum())
        total += len(points)
    return hits / total if total else 0.0
