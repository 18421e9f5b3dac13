"""SuperPoint (DeTone, Malisiewicz, Rabinovich 2018): MagicLeap's public ``SuperPointNet``.

The pretrained weights (``superpoint_v1.pth``) are not redistributable, so the user gives their
path; nothing is ever downloaded. Without a usable file the method raises :class:`MethodNotRun`.

Detection as in MagicLeap's demo: softmax over the 65 cell logits, dustbin dropped, heatmap
threshold (0.015), non-maximum suppression (radius 4) and a 4 px border removed. Descriptors are
the 256-D map sampled bilinearly at the keypoints (cell centres at 8c + 3.5, our pixel
convention) and re-normalised.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from xspec.methods.base import (
    Features,
    MethodNotRun,
    check_detection,
    check_image,
    check_max_keypoints,
    empty_features,
    heatmap_keypoints,
)
from xspec.methods.registry import METHODS, SuperPointSettings
from xspec.model.network import CELL, logits_to_heatmap, sample_descriptors

DIM = 256
HINT = "set evaluate.methods.superpoint.options.weights to the MagicLeap superpoint_v1.pth"


class SuperPointNet(nn.Module):
    """MagicLeap's layout: conv1a..conv4b (1-64-64-64-64-128-128-128-128, 3x3, ReLU, max-pool
    after 1b, 2b, 3b), detector convPa (3x3, 256) / convPb (1x1, 65), descriptor convDa (3x3,
    256) / convDb (1x1, 256)."""

    def __init__(self) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = 64, 64, 128, 128, 256
        self.relu = nn.ReLU(inplace=True)
        self.pool = nn.MaxPool2d(kernel_size=2, stride=2)
        self.conv1a = nn.Conv2d(1, c1, 3, padding=1)
        self.conv1b = nn.Conv2d(c1, c1, 3, padding=1)
        self.conv2a = nn.Conv2d(c1, c2, 3, padding=1)
        self.conv2b = nn.Conv2d(c2, c2, 3, padding=1)
        self.conv3a = nn.Conv2d(c2, c3, 3, padding=1)
        self.conv3b = nn.Conv2d(c3, c3, 3, padding=1)
        self.conv4a = nn.Conv2d(c3, c4, 3, padding=1)
        self.conv4b = nn.Conv2d(c4, c4, 3, padding=1)
        self.convPa = nn.Conv2d(c4, c5, 3, padding=1)
        self.convPb = nn.Conv2d(c5, 65, 1)
        self.convDa = nn.Conv2d(c4, c5, 3, padding=1)
        self.convDb = nn.Conv2d(c5, DIM, 1)

    def forward(self, image: Tensor) -> dict[str, Tensor]:
        """(B, 1, H, W) in [0, 1], H, W multiples of 8 -> {"logits": (B, 65, H/8, W/8),
        "descriptors": (B, 256, H/8, W/8) unit norm over channels}."""
        x = image
        for a, b in (
            (self.conv1a, self.conv1b),
            (self.conv2a, self.conv2b),
            (self.conv3a, self.conv3b),
        ):
            x = self.pool(self.relu(b(self.relu(a(x)))))
        x = self.relu(self.conv4b(self.relu(self.conv4a(x))))
        logits = self.convPb(self.relu(self.convPa(x)))
        descriptors = F.normalize(self.convDb(self.relu(self.convDa(x))), dim=1)
        return {"logits": logits, "descriptors": descriptors}


def load_superpoint(weights: str | Path | None) -> SuperPointNet:
    """SuperPointNet in eval mode with the weights at ``weights``.

    Accepts a plain state dict (MagicLeap's file) or one under "state_dict" / "model", with or
    without a DataParallel "module." prefix.

    Raises:
        MethodNotRun: no path, a missing or unreadable file, or weights of another architecture.
    """
    if weights is None or str(weights) == "":
        raise MethodNotRun(f"superpoint: no weights file given ({HINT})")
    path = Path(weights)
    if not path.is_file():
        raise MethodNotRun(f"superpoint: weights file {path} does not exist ({HINT})")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise MethodNotRun(f"superpoint: {path} is not a readable torch file: {err}") from err
    for key in ("state_dict", "model"):
        if isinstance(state, Mapping) and isinstance(state.get(key), Mapping):
            state = state[key]
    if not isinstance(state, Mapping):
        raise MethodNotRun(f"superpoint: {path} does not hold a state dict")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    net = SuperPointNet()
    expected, given = set(net.state_dict()), set(state)
    if expected != given:
        missing, unexpected = sorted(expected - given), sorted(given - expected)
        raise MethodNotRun(
            f"superpoint: {path} does not match the SuperPointNet architecture: "
            f"{len(missing)} missing keys {missing[:3]}, {len(unexpected)} unexpected keys "
            f"{unexpected[:3]}"
        )
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError) as err:
        first = str(err).strip().splitlines()[-1].strip()
        raise MethodNotRun(
            f"superpoint: {path} does not match the SuperPointNet architecture: {first}"
        ) from err
    return net.eval()


@METHODS.register("superpoint", settings=SuperPointSettings)
class SuperPoint:
    """SuperPoint with user-supplied weights.

    Args:
        weights: path of the weights file (MagicLeap's ``superpoint_v1.pth``).
        threshold: heatmap detection threshold.
        nms_radius: non-maximum suppression radius in pixels.
        border: keypoints closer than this to the image border are dropped.
        max_keypoints: keep the strongest; None keeps all.
        device: torch device for the network.
    """

    name = "superpoint"

    def __init__(
        self,
        weights: str | Path | None = None,
        threshold: float = 0.015,
        nms_radius: int = 4,
        border: int = 4,
        max_keypoints: int | None = None,
        device: str = "cpu",
    ) -> None:
        check_detection(threshold, nms_radius, border, self.name)
        self.threshold, self.nms_radius, self.border = float(threshold), nms_radius, border
        self.max_keypoints = check_max_keypoints(max_keypoints, self.name)
        self.device = torch.device(device)
        self.net = load_superpoint(weights).to(self.device)

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1] -> Features with (N, 256) float32 descriptors.

        Images whose sides are not multiples of 8 are zero-padded at the bottom and right;
        keypoints are kept inside the original image.
        """
        image = check_image(image, self.name)
        height, width = image.shape
        tensor = torch.from_numpy(image).to(self.device)[None, None]
        tensor = F.pad(tensor, (0, -width % CELL, 0, -height % CELL))
        with torch.inference_mode():
            out = self.net(tensor)
            heatmap = logits_to_heatmap(out["logits"])[0, :height, :width]
            points, scores = heatmap_keypoints(
                heatmap, self.threshold, self.nms_radius, self.border, self.max_keypoints
            )
            if len(points) == 0:
                return empty_features(DIM)
            size = (tensor.shape[2], tensor.shape[3])
            descriptors = sample_descriptors(out["descriptors"], points[None], size)[0]
        return Features(
            keypoints=points.cpu().numpy(),
            scores=scores.float().cpu().numpy(),
            descriptors=descriptors.float().cpu().numpy(),
        )
