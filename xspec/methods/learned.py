"""Our learned features: a MultiPoint checkpoint (MultiPoint, MultiPoint-W, fine-tuned variants).

Classical-pipeline keypoints are the heatmap's NMS peaks at or above the detection threshold
(1.5e-2 by default, as in MultiPoint); ``Features.dense`` keeps the raw network outputs for the
differentiable and weighted pipelines.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from xspec.errors import UserError
from xspec.methods.base import (
    Features,
    check_detection,
    check_image,
    check_max_keypoints,
    heatmap_keypoints,
)
from xspec.methods.registry import DEFAULT_THRESHOLD, METHODS, LearnedSettings
from xspec.model.fold import fold_batchnorm
from xspec.model.io import load_model
from xspec.model.network import (
    CELL,
    MultiPoint,
    logits_to_heatmap,
    sample_descriptors,
    to_channels_last,
)
from xspec.model.precision import Bf16Mode, inference_autocast, uses_bf16
from xspec.model.xfeat import XFeatBackbone


# checkpoint, name, fast and bf16 come from the method's source, its name and evaluate's
# fast_inference and bf16.
@METHODS.register(
    "learned", settings=LearnedSettings, dense=True, context=("checkpoint", "name", "fast", "bf16")
)
class Learned:
    """A MultiPoint checkpoint as a feature method.

    Args:
        checkpoint: weights or training checkpoint written by ``xspec.model.io``.
        threshold: heatmap detection threshold.
        nms_radius: non-maximum suppression radius in pixels.
        max_keypoints: keep the strongest; None keeps all.
        border: keypoints closer than this to the image border are dropped (0 keeps all).
        reliability: score keypoints by heatmap x the network's reliability map (XFeat's
            detection score; the xfeat architecture only) instead of the heatmap alone.
        device: torch device for the network.
        name: the method's name in results (default "learned").
        fast: run the inference copy of the network with its BatchNorms folded into the
            convolutions, in channels-last memory (:mod:`xspec.model.fold`); the same function
            up to float rounding. False runs the checkpoint's network as it is.
        bf16: ``evaluate.bf16``: run the network under bf16 autocast where ``device`` computes
            bf16 natively ("native"), everywhere ("always") or nowhere ("never",
            :mod:`xspec.model.precision`); its outputs are cast back to float32.

    Raises:
        CheckpointError (a UserError): the checkpoint is missing or not a MultiPoint checkpoint.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        threshold: float = DEFAULT_THRESHOLD,
        nms_radius: int = 4,
        max_keypoints: int | None = None,
        border: int = 0,
        reliability: bool = False,
        device: str = "cpu",
        name: str = "learned",
        fast: bool = True,
        bf16: Bf16Mode = "never",
    ) -> None:
        check_detection(threshold, nms_radius, border, "learned")
        self.threshold, self.nms_radius, self.border = float(threshold), nms_radius, border
        self.max_keypoints = check_max_keypoints(max_keypoints, "learned")
        self.device = torch.device(device)
        model = load_model(checkpoint, map_location=self.device).eval()
        self.reliability = bool(reliability)
        if self.reliability and not isinstance(model, XFeatBackbone):
            raise UserError(
                f"{name}: options.reliability needs an xfeat-architecture checkpoint, "
                f"{checkpoint} is {model.config.get('architecture', 'multipoint')}"
            )
        self.fast = bool(fast)
        if self.fast and isinstance(model, MultiPoint):
            model = fold_batchnorm(model)
        self.model = to_channels_last(model) if self.fast else model
        self.name = name
        self.bf16 = uses_bf16(bf16, self.device)
        self._autocast = lambda: inference_autocast(bf16, self.device)

    def __call__(self, image: np.ndarray) -> Features:
        """(H, W) float32 in [0, 1], H and W multiples of 8 -> Features with (N, D) float32
        descriptors and dense {"logits": (1, 65, H/8, W/8), "descriptors": (1, D, H/8, W/8)}
        (on the method's device)."""
        image = check_image(image, self.name)
        height, width = image.shape
        if height % CELL or width % CELL:
            raise UserError(
                f"{self.name}: image of shape {image.shape}: height and width must be "
                f"multiples of {CELL}"
            )
        tensor = torch.from_numpy(image).to(self.device)[None, None]
        if self.fast:
            tensor = tensor.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            with self._autocast():
                out = self.model(tensor)
            if self.bf16:
                out = {k: v.float() for k, v in out.items()}
            heatmap = logits_to_heatmap(out["logits"])[0]
            if self.reliability:
                heatmap = (
                    heatmap
                    * F.interpolate(
                        out["reliability"].float(), size=(height, width), mode="bilinear"
                    )[0, 0]
                )
            points, scores = heatmap_keypoints(
                heatmap, self.threshold, self.nms_radius, self.border, self.max_keypoints
            )
            descriptors = sample_descriptors(out["descriptors"], points[None], (height, width))[0]
        # Clones made outside inference mode are ordinary tensors, usable by any later code.
        dense = {
            k: out[k].clone(memory_format=torch.contiguous_format)
            for k in ("logits", "descriptors")
        }
        return Features(
            keypoints=points.cpu().numpy(),
            scores=scores.float().cpu().numpy(),
            descriptors=descriptors.float().cpu().numpy(),
            dense=dense,
        )
