"""Figure of example pairs: visible | thermal | keypoint labels."""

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
    """One row per pair: the visible image, the thermal image, and the labels on both.

    Args:
        pairs: (pair, keypoints) with keypoints (N, 2) int64 (row, col).
        path: the PNG to write (parent folders are created).
    """
    rows = len(pairs)
    fig, axes = plt.subplots(rows, 3, figsize=(12, 3.1 * rows), squeeze=False)
    for ax_row, (pair, kp) in zip(axes, pairs, strict=True):
        flight = pair.attrs.get("flight", "")
        ax_row[0].imshow(pair.optical, cmap="gray", vmin=0, vmax=1)
        ax_row[0].set_title(f"visible  {pair.key}", fontsize=9)
        ax_row[1].imshow(pair.thermal, cmap="inferno", vmin=0, vmax=1)
        ax_row[1].set_title(f"thermal  {flight}", fontsize=9)
        side = np.concatenate([pair.optical, pair.thermal], axis=1)
        ax_row[2].imshow(side, cmap="gray", vmin=0, vmax=1)
        w = pair.optical.shape[1]
        for dx in (0, w):
            ax_row[2].scatter(kp[:, 1] + dx, kp[:, 0], s=4, c="lime", linewidths=0)
        ax_row[2].set_title(f"labels ({len(kp)} keypoints, both spectra)", fontsize=9)
        for ax in ax_row:
            ax.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
