"""The optimiser: Adam, with the keypoint head at its own learning rate if asked."""

from __future__ import annotations

import torch
from torch import nn


def adam(model: nn.Module, lr: float, keypoint_lr_factor: float = 1.0) -> torch.optim.Adam:
    """Adam over ``model``'s parameters at ``lr``, its ``keypoint_head``'s at
    ``lr * keypoint_lr_factor`` (a second parameter group; one group when the factor is 1).

    Raises:
        ValueError: a factor other than 1 for a model without a ``keypoint_head``.
    """
    if keypoint_lr_factor == 1.0:
        return torch.optim.Adam(model.parameters(), lr=lr)
    head = getattr(model, "keypoint_head", None)
    if not isinstance(head, nn.Module):
        raise ValueError(
            f"train.keypoint_lr_factor = {keypoint_lr_factor}: {type(model).__name__} has no "
            "keypoint_head to give its own learning rate"
        )
    head_params = list(head.parameters())
    in_head = {id(p) for p in head_params}
    rest = [p for p in model.parameters() if id(p) not in in_head]
    groups = [{"params": rest}, {"params": head_params, "lr": lr * keypoint_lr_factor}]
    return torch.optim.Adam(groups, lr=lr)
