"""Losses of pretraining (MultiPoint) and fine-tuning (task-oriented), as the paper states them.

Shapes: B batch, Hc x Wc cells of 8x8 pixels, D descriptor channels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from xspec.model.network import DUSTBIN, cell_centers


def keypoint_class_weights(keypoint: float = 64 / 65, dustbin: float = 1 / 65) -> Tensor:
    """The paper's detector class weights rho: (65,), ``keypoint`` for the 64 positions."""
    weights = torch.full((65,), keypoint)
    weights[DUSTBIN] = dustbin
    return weights


def valid_cells(valid: Tensor, cell: int = 8) -> Tensor:
    """A cell counts only if all its pixels are valid: (B, H, W) bool -> (B, H/8, W/8) bool."""
    return -F.max_pool2d(-valid.float()[:, None], cell)[:, 0] > 0.5


def detector_loss(
    logits: Tensor, labels: Tensor, valid: Tensor, class_weights: Tensor | None = None
) -> Tensor:
    """Cross-entropy per cell over 65 classes, optionally weighted by the label's class.

    L_i = -rho[y_i] log softmax(k_i)[y_i], averaged over the valid cells (the paper's formula: a
    plain mean of the weighted cell losses, not torch's mean normalised by the summed weights).

    Args:
        logits: (B, 65, Hc, Wc) detector logits.
        labels: (B, Hc, Wc) int64 in [0, 64]; 64 is the dustbin (no keypoint).
        valid: (B, Hc, Wc) bool, the cells that count.
        class_weights: (65,) rho, or None for MultiPoint's unweighted loss.
    Returns:
        () the mean loss; 0 if no cell is valid.
    """
    ce = F.cross_entropy(logits.float(), labels, reduction="none")
    if class_weights is not None:
        ce = ce * class_weights.to(ce)[labels]
    mask = valid.to(ce.dtype)
    return (ce * mask).sum() / mask.sum().clamp(min=1.0)


def descriptor_correspondence(
    homography: Tensor, shape: tuple[int, int], threshold: float = 4.0
) -> Tensor:
    """Which source and target cells see the same place.

    Source cell centres are warped by H (source -> target pixels) and compared with the target
    cell centres (pixel-centre convention, see ``xspec.model.network``).

    Args:
        homography: (B, 3, 3) source -> target pixels.
        shape: (Hc, Wc) cells.
    Returns:
        (B, Hc*Wc, Hc*Wc) bool, s_ij = ||H p_i - p_j|| <= threshold (row-major cells).
    """
    centres = cell_centers(*shape).to(homography)  # (N, 2)
    ones = torch.ones_like(centres[:, :1])
    warped = torch.cat([centres, ones], -1) @ homography.transpose(1, 2)  # (B, N, 3)
    # Points behind the camera (w <= 0) correspond to nothing.
    w = warped[..., 2:]
    in_front = w > 1e-8
    warped = warped[..., :2] / torch.where(in_front, w, torch.ones_like(w))
    dist = torch.cdist(warped, centres[None].expand_as(warped))
    return (dist <= threshold) & in_front


def descriptor_loss(
    source: Tensor,
    target: Tensor,
    homography: Tensor,
    source_valid: Tensor,
    target_valid: Tensor,
    lambda_p: float = 250.0,
    margin_p: float = 1.0,
    margin_n: float = 0.2,
    threshold: float = 4.0,
) -> Tensor:
    """MultiPoint's contrastive hinge loss over all source-target cell pairs.

    L_ij = lambda_p s_ij max(0, m_p - d_i.d_j) + (1 - s_ij) max(0, d_i.d_j - m_n), averaged over
    the pairs whose two cells are both valid.

    Args:
        source, target: (B, D, Hc, Wc) unit descriptors.
        homography: (B, 3, 3) source -> target pixels.
        source_valid, target_valid: (B, Hc, Wc) bool.
    Returns:
        () the mean loss; 0 if no pair is valid.
    """
    hc, wc = source.shape[-2:]
    s = descriptor_correspondence(homography, (hc, wc), threshold).float()
    dot = source.float().flatten(2).transpose(1, 2) @ target.float().flatten(2)  # (B, N, N)
    loss = lambda_p * s * F.relu(margin_p - dot) + (1 - s) * F.relu(dot - margin_n)
    mask = source_valid.flatten(1)[:, :, None] & target_valid.flatten(1)[:, None, :]
    mask = mask.to(loss.dtype)
    return (loss * mask).sum() / mask.sum().clamp(min=1.0)
