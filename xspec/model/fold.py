"""An inference copy of MultiPoint with every BatchNorm folded into a convolution.

In eval mode a BatchNorm is a per-channel affine map y = a x + b. MultiPoint applies it after the
ReLU (pad, conv, ReLU, BN), so it cannot fold into the convolution before it; it folds into the
next one instead: reflection padding copies values, so it commutes with a per-channel map, and

    conv(W, a x + b) = conv(W a, x) + sum_{c,i,j} W[:, c, i, j] b[c].

A max-pool commutes with the map only where a > 0 (a negative scale turns max into min); a BN
whose scale has a non-positive entry before a pool stays as an explicit affine layer. The heads'
final BNs follow a 1x1 convolution directly and fold into it the usual way. The result computes
the same function up to float rounding and skips every BN's memory pass.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from xspec.model.network import MultiPoint, check_image_shape


class ChannelAffine(nn.Module):
    """y = scale * x + shift per channel: (B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, scale: Tensor, shift: Tensor) -> None:
        super().__init__()
        self.register_buffer("scale", scale.reshape(1, -1, 1, 1).clone())
        self.register_buffer("shift", shift.reshape(1, -1, 1, 1).clone())

    def forward(self, x: Tensor) -> Tensor:
        return torch.addcmul(self.shift, x, self.scale)


def batchnorm_affine(bn: nn.BatchNorm2d) -> tuple[Tensor, Tensor]:
    """(scale, shift), each (C,), of an eval-mode BatchNorm2d."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return scale, bn.bias - bn.running_mean * scale


def fold_into_input(conv: nn.Conv2d, scale: Tensor, shift: Tensor) -> nn.Conv2d:
    """A conv computing conv(scale * x + shift) from x (per input channel, no padding inside)."""
    if conv.padding not in ((0, 0), "valid"):
        raise ValueError("fold_into_input: the convolution must not pad (a zero pad breaks it)")
    folded = copy.deepcopy(conv)
    weight = conv.weight
    bias = conv.bias if conv.bias is not None else weight.new_zeros(weight.shape[0])
    folded.weight = nn.Parameter(weight * scale.reshape(1, -1, 1, 1))
    folded.bias = nn.Parameter(bias + (weight * shift.reshape(1, -1, 1, 1)).sum(dim=(1, 2, 3)))
    return folded


def fold_into_output(conv: nn.Conv2d, scale: Tensor, shift: Tensor) -> nn.Conv2d:
    """A conv computing scale * conv(x) + shift (per output channel)."""
    folded = copy.deepcopy(conv)
    bias = conv.bias if conv.bias is not None else conv.weight.new_zeros(conv.weight.shape[0])
    folded.weight = nn.Parameter(conv.weight * scale.reshape(-1, 1, 1, 1))
    folded.bias = nn.Parameter(bias * scale + shift)
    return folded


Affine = tuple[Tensor, Tensor] | None


def _flatten(module: nn.Module) -> list[nn.Module]:
    if isinstance(module, nn.Sequential):
        return [leaf for child in module for leaf in _flatten(child)]
    return [module]


def fold_sequence(
    modules: list[nn.Module], pending: Affine = None
) -> tuple[list[nn.Module], Affine]:
    """Fold the BNs of a flat list of layers.

    Args:
        modules: layers among ReflectionPad2d, Conv2d, ReLU, MaxPool2d, BatchNorm2d.
        pending: an affine map (scale, shift) still to apply to the input, or None.
    Returns:
        (layers without BatchNorm, the affine map still to apply to the output or None).
    """
    out: list[nn.Module] = []
    for layer in modules:
        if isinstance(layer, nn.BatchNorm2d):
            scale, shift = batchnorm_affine(layer)
            if pending is None and out and isinstance(out[-1], nn.Conv2d):
                out[-1] = fold_into_output(out[-1], scale, shift)
            elif pending is None:
                pending = (scale, shift)
            else:
                pending = (pending[0] * scale, pending[1] * scale + shift)
        elif isinstance(layer, nn.Conv2d):
            out.append(fold_into_input(layer, *pending) if pending is not None else layer)
            pending = None
        elif isinstance(layer, nn.ReflectionPad2d):
            out.append(layer)
        elif isinstance(layer, nn.MaxPool2d):
            if pending is not None and not bool((pending[0] > 0).all()):
                out.append(ChannelAffine(*pending))
                pending = None
            out.append(layer)
        elif isinstance(layer, nn.ReLU):
            if pending is not None:
                out.append(ChannelAffine(*pending))
                pending = None
            out.append(nn.ReLU(inplace=False))
        else:
            raise TypeError(f"fold_sequence: cannot fold through {type(layer).__name__}")
    return out, pending


class FoldedMultiPoint(nn.Module):
    """MultiPoint's forward with BatchNorm-free layers; build it with :func:`fold_batchnorm`."""

    def __init__(
        self,
        encoder: nn.Sequential,
        detector: nn.Sequential,
        descriptor: nn.Sequential,
        config: dict,
    ) -> None:
        super().__init__()
        self.encoder, self.detector, self.descriptor = encoder, detector, descriptor
        self.config = dict(config)

    def forward(self, image: Tensor) -> dict[str, Tensor]:
        """As :meth:`MultiPoint.forward`: (B, 1, H, W) -> {"logits", "descriptors"}."""
        check_image_shape(image)
        features = self.encoder(image)
        descriptors = F.normalize(self.descriptor(features), dim=1)
        return {"logits": self.detector(features), "descriptors": descriptors}


@torch.no_grad()
def fold_batchnorm(model: MultiPoint) -> FoldedMultiPoint:
    """An eval-only copy of ``model`` with every BatchNorm folded (``model`` is not changed)."""
    encoder, pending = fold_sequence(_flatten(model.encoder))
    heads = []
    for head in (model.detector, model.descriptor):
        layers, rest = fold_sequence(_flatten(head), pending)
        if rest is not None:
            layers.append(ChannelAffine(*rest))
        heads.append(nn.Sequential(*layers))
    folded = FoldedMultiPoint(nn.Sequential(*encoder), heads[0], heads[1], model.config)
    for p in folded.parameters():
        p.requires_grad_(False)
    return folded.eval()
