"""Weight-space interpolation between a network's initial and trained weights (WiSE-FT).

Wortsman et al., "Robust fine-tuning of zero-shot models" (CVPR 2022): fine-tuning a pretrained
network on a narrow distribution gains there and can lose elsewhere; the weights
theta_0 + alpha (theta - theta_0) between the two often keep most of the gain and the
pretrained network's robustness. Here it is what ``pretrain.variants.<v>.weight_interpolation``
does to an XFeat network taught thermal on the training flights' hours.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn


def initial_weights(model: nn.Module) -> dict[str, Tensor]:
    """A detached CPU copy of ``model``'s floating-point state (the theta_0 to interpolate from)."""
    return {
        k: v.detach().cpu().clone() for k, v in model.state_dict().items() if v.is_floating_point()
    }


def interpolate_weights(model: nn.Module, initial: Mapping[str, Tensor], alpha: float) -> None:
    """Set ``model``'s floating-point state to initial + alpha (current - initial), in place.

    Integer buffers (BatchNorm's ``num_batches_tracked``) keep the trained values. BatchNorm's
    running statistics are interpolated like the weights; with ``freeze_batchnorm`` they are the
    initial ones on both ends.

    Raises:
        ValueError: ``alpha`` outside [0, 1], or ``initial`` not the floating-point state of a
            network of ``model``'s shapes.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"weight interpolation alpha = {alpha} must lie in [0, 1]")
    state = model.state_dict()
    floating = {k for k, v in state.items() if v.is_floating_point()}
    if floating != set(initial) or any(state[k].shape != initial[k].shape for k in floating):
        raise ValueError("the initial weights do not match the network's floating-point state")
    with torch.no_grad():
        for k in floating:
            start = initial[k].to(state[k].device, state[k].dtype)
            state[k].copy_(torch.lerp(start, state[k], alpha))
