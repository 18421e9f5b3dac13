"""Figure of example pairs: visible | thermal | keypoint labels on each."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from xspec.data.hdf5 import ImagePair  # noqa: E402


def plot_example_pairs(
    pairs: Sequence[tuple[ImagePair, np.ndarray]], path: str | Path, title: str = ""
) -> None:
    """One row per pair: visible, thermal, and the shared labels drawn on each.

    Args:
        pairs: (pair, keypoints) with keypoints (N, 2) int64 (row, col).
        path: the PNG to write (parent folders are created).
    """
    rows = len(pairs)
    fig, axes = plt.subplots(rows, 4, figsize=(16, 3.4 * rows), squeeze=False)
    for ax_row, (pair, kp) in zip(axes, pairs, strict=True):
        flight = pair.attrs.get("flight", "")
        panels = (
            (pair.optical, "gray", f"visible  {pair.key}", False),
            (pair.thermal, "inferno", f"thermal  {flight}", False),
            (pair.optical, "gray", f"labels on visible ({len(kp)})", True),
            (pair.thermal, "gray", "the same labels on thermal", True),
        )
        for ax, (image, cmap, label, dots) in zip(ax_row, panels, strict=True):
            ax.imshow(image, cmap=cmap, vmin=0, vmax=1)
            if dots:
                ax.scatter(kp[:, 1], kp[:, 0], s=9, c="lime", linewidths=0)
            ax.set_title(label, fontsize=9)
            ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
