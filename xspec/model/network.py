"""The MultiPoint feature network (Achermann et al. 2020), one network for both spectra.

A VGG-style encoder reduces a (B, 1, H, W) image to (B, 128, H/8, W/8); a detector head gives 65
logits per 8x8 cell (64 pixel positions plus a dustbin) and a descriptor head a unit-length
D-vector per cell. Every 3x3 convolution is reflection padding 1, conv, ReLU, then BatchNorm.

Cell layout: channel k < 64 of a cell is pixel (y, x) = divmod(k, 8) inside the cell (row-major),
the order of ``pixel_shuffle``; channel 64 is the dustbin.

Pixel convention (OpenCV's): integer pixel coordinates are pixel centres, pixel (x, y) covers
[x - 0.5, x + 0.5) x [y - 0.5, y + 0.5). For an image of width W, x maps to the ``grid_sample``
coordinate (2x + 1) / W - 1 with ``align_corners=False``, whatever the resolution of the sampled
map. Cell c (pixels 8c ... 8c + 7) therefore has its centre at pixel 8c + 3.5, and sampling a
descriptor map at (8c + 3.5, 8r + 3.5) returns exactly cell (r, c).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

CELL = 8
NUM_LOGITS = CELL * CELL + 1  # 64 pixel positions + dustbin
DUSTBIN = CELL * CELL


def scaled_channels(channels: int, width: float) -> int:
    """Hidden channel count for a width multiplier: round(channels * width), at least 8."""
    return max(8, round(channels * width))


class ConvBlock(nn.Sequential):
    """ReflectionPad2d(1), 3x3 conv, ReLU, BatchNorm2d: (B, cin, H, W) -> (B, cout, H, W)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(
            nn.ReflectionPad2d(1),
            nn.Conv2d(cin, cout, kernel_size=3),
            nn.ReLU(inplace=True),
            nn.BatchNorm2d(cout),
        )


def encoder(width: float = 1.0) -> nn.Sequential:
    """VGG-style encoder: (B, 1, H, W) -> (B, c128, H/8, W/8), c128 = scaled_channels(128)."""
    c64, c128 = scaled_channels(64, width), scaled_channels(128, width)
    return nn.Sequential(
        ConvBlock(1, c64),
        ConvBlock(c64, c64),
        nn.MaxPool2d(2),
        ConvBlock(c64, c64),
        ConvBlock(c64, c64),
        nn.MaxPool2d(2),
        ConvBlock(c64, c128),
        ConvBlock(c128, c128),
        nn.MaxPool2d(2),
        ConvBlock(c128, c128),
        ConvBlock(c128, c128),
    )


def head(cin: int, hidden: int, cout: int) -> nn.Sequential:
    """3x3 block cin -> hidden, 1x1 conv hidden -> cout, BatchNorm2d(cout); no ReLU at the end."""
    return nn.Sequential(
        ConvBlock(cin, hidden),
        nn.Conv2d(hidden, cout, kernel_size=1),
        nn.BatchNorm2d(cout),
    )


class MultiPoint(nn.Module):
    """MultiPoint: shared encoder, detector head (65 logits per cell), descriptor head.

    Args:
        width: multiplier of the hidden channel counts (64, 128, 256); 1 is the paper's network.
        descriptor_dim: D, the descriptor length (not scaled by ``width``).
    """

    def __init__(self, width: float = 1.0, descriptor_dim: int = 64) -> None:
        super().__init__()
        if not width > 0:
            raise ValueError(f"MultiPoint: width must be > 0, got {width}")
        if descriptor_dim < 1:
            raise ValueError(f"MultiPoint: descriptor_dim must be >= 1, got {descriptor_dim}")
        self.config = {"width": float(width), "descriptor_dim": int(descriptor_dim)}
        c128, c256 = scaled_channels(128, width), scaled_channels(256, width)
        self.encoder = encoder(width)
        self.detector = head(c128, c256, NUM_LOGITS)
        self.descriptor = head(c128, c256, descriptor_dim)

    def forward(self, image: Tensor) -> dict[str, Tensor]:
        """(B, 1, H, W) in [0, 1], H and W multiples of 8 ->
        {"logits": (B, 65, H/8, W/8), "descriptors": (B, D, H/8, W/8), unit L2 norm over D}."""
        check_image_shape(image)
        features = self.encoder(image)
        descriptors = F.normalize(self.descriptor(features), dim=1)
        return {"logits": self.detector(features), "descriptors": descriptors}

    @property
    def keypoint_head(self) -> nn.Module:
        """The layers only the keypoint logits depend on (the detector head)."""
        return self.detector


@torch.no_grad()
def init_detector_prior(model: MultiPoint, keypoint_share: float) -> None:
    """Start the detector at a known share of cells holding a keypoint (in place).

    The detector's last layer is a BatchNorm, so its bias sets each logit's mean: dustbin
    log(1 - p), each of the 64 positions log(p / 64), making the initial heatmap predict a
    keypoint in about a share p of the cells, uniformly placed (the prior initialisation of
    RetinaNet's classifier). PyTorch's default (all biases 0) predicts a keypoint in 64 of every
    65 cells; Adam then spends its first thousands of steps moving the dustbin bias, which a
    short CPU pretraining does not have.
    """
    if not 0.0 < keypoint_share < 1.0:
        raise ValueError(
            f"init_detector_prior: keypoint_share must be in (0, 1), got {keypoint_share}"
        )
    bias = model.detector[-1].bias
    bias[:DUSTBIN] = math.log(keypoint_share / DUSTBIN)
    bias[DUSTBIN] = math.log(1.0 - keypoint_share)


def check_image_shape(image: Tensor) -> None:
    """Raise ValueError naming the shape unless ``image`` is (B, 1, H, W), H, W multiples of 8."""
    shape = tuple(image.shape)
    if image.ndim != 4 or shape[1] != 1 or shape[2] % CELL or shape[3] % CELL:
        raise ValueError(
            f"MultiPoint expects images (B, 1, H, W) with H and W multiples of {CELL}, "
            f"got shape {shape}"
        )


def train_mode(model: nn.Module, freeze_batchnorm: bool = False) -> nn.Module:
    """``model.train()``; with ``freeze_batchnorm`` every BatchNorm stays in eval mode, so it
    normalises with its running statistics (a pretrained network's) and leaves them as they
    are, while the weights still train. In place; returns the model."""
    model.train()
    if freeze_batchnorm:
        for module in model.modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm):
                module.eval()
    return model


def to_channels_last(model: nn.Module) -> nn.Module:
    """The model with its weights in channels-last memory format (in place; returns it)."""
    return model.to(memory_format=torch.channels_last)


def logits_to_cells(logits: Tensor) -> Tensor:
    """(B, 65, Hc, Wc) logits -> (B, 64, Hc, Wc) keypoint probabilities per cell: softmax over
    the 65, dustbin dropped."""
    return logits.softmax(dim=1)[:, :DUSTBIN]


def cells_to_image(cells: Tensor) -> Tensor:
    """(B, 64, Hc, Wc) -> (B, 8Hc, 8Wc): channel k of cell (r, c) goes to pixel
    (8r + k // 8, 8c + k % 8)."""
    return F.pixel_shuffle(cells, CELL).squeeze(1)


def image_to_cells(image: Tensor) -> Tensor:
    """(B, H, W) -> (B, 64, H/8, W/8), the inverse of :func:`cells_to_image`."""
    return F.pixel_unshuffle(image.unsqueeze(1), CELL)


def logits_to_heatmap(logits: Tensor) -> Tensor:
    """(B, 65, Hc, Wc) logits -> (B, 8Hc, 8Wc) keypoint probability heatmap."""
    return cells_to_image(logits_to_cells(logits))


def cell_centers(hc: int, wc: int) -> Tensor:
    """(hc * wc, 2) float32 (x, y) pixel centres of the cells, row-major over cells."""
    rows, cols = torch.meshgrid(torch.arange(hc), torch.arange(wc), indexing="ij")
    centers = torch.stack([cols, rows], dim=-1).reshape(-1, 2).float()
    return centers * CELL + (CELL - 1) / 2


def pixels_to_grid(points: Tensor, image_size: tuple[int, int]) -> Tensor:
    """(..., 2) (x, y) pixels of an (H, W) image -> (..., 2) grid_sample coordinates
    (align_corners=False)."""
    height, width = image_size
    scale = points.new_tensor([2.0 / width, 2.0 / height])
    return points * scale + (scale / 2 - 1)


def sample_map(values: Tensor, points: Tensor, image_size: tuple[int, int]) -> Tensor:
    """Bilinearly sample a map covering an (H, W) image at sub-pixel points.

    Args:
        values: (B, C, h, w) map at any resolution (e.g. descriptors at H/8, a heatmap at H).
        points: (B, N, 2) (x, y) in pixels of the (H, W) image.
        image_size: (H, W).

    Returns:
        (B, N, C). Points beyond the outermost sample centres take the border value.
    """
    grid = pixels_to_grid(points, image_size).to(values.dtype).unsqueeze(1)  # (B, 1, N, 2)
    sampled = F.grid_sample(
        values, grid, mode="bilinear", padding_mode="border", align_corners=False
    )
    return sampled.squeeze(2).transpose(1, 2)


def sample_descriptors(descriptors: Tensor, points: Tensor, image_size: tuple[int, int]) -> Tensor:
    """(B, D, Hc, Wc) descriptor map, (B, N, 2) (x, y) pixels of the (H, W) image ->
    (B, N, D) bilinearly interpolated descriptors, re-normalised to unit length."""
    return F.normalize(sample_map(descriptors, points, image_size), dim=-1)
