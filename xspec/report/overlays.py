"""Image figures of the report: alignment overlays at given ACE levels, and the matches of
two methods on one thermal-visible test pair.

Both reproduce the test protocol from the rows: the pair's images from the test HDF5, the
stored ground-truth homography ``h_gt`` (source -> target) applied to the image that is not the
source spectrum (:func:`xspec.evaluation.evaluate.protocol_pairs`), and the stored estimate
``h_est``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import duckdb  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from xspec.data.hdf5 import read_pair  # noqa: E402
from xspec.data.homography import warp_image  # noqa: E402
from xspec.evaluation.results import query  # noqa: E402
from xspec.report.figures import save  # noqa: E402

ACE_TARGETS = (5.0, 20.0, 100.0)
_H = ", ".join([f"h_gt_{i}" for i in range(9)] + [f"h_est_{i}" for i in range(9)])
NEAREST_SQL = f"""
SELECT method, pipeline, pair, ace, {_H}
FROM registration
WHERE NOT failed AND isfinite(ace)
ORDER BY abs(ace - ?), method, pipeline, pair
LIMIT 1
"""


@dataclass(frozen=True)
class ProtocolImages:
    """A test pair as the protocol saw it.

    Attributes:
        source: (H, W) float32, the source-spectrum image (never warped).
        other: (H, W) float32, the other spectrum before warping ("rectified").
        target: (H, W) float32, ``other`` warped by ``homography`` (what the methods saw).
        homography: (3, 3) float64 ground truth source -> target.
    """

    source: np.ndarray
    other: np.ndarray
    target: np.ndarray
    homography: np.ndarray


def protocol_images(
    images: str | Path, key: str, homography: np.ndarray, source_spectrum: str
) -> ProtocolImages:
    """Read pair ``key`` and warp its non-source image by ``homography`` as the protocol does."""
    pair = read_pair(images, key)
    if source_spectrum == "thermal":
        source, other = pair.thermal, pair.optical
    else:
        source, other = pair.optical, pair.thermal
    target, _ = warp_image(other, homography, other.shape)
    return ProtocolImages(source, other, target.astype(np.float32), homography)


def overlay(rectified: np.ndarray, recovered: np.ndarray) -> np.ndarray:
    """(H, W), (H, W) in [0, 1] -> (H, W, 3) RGB: the rectified image in green, the recovered
    one in purple (red + blue); aligned structure turns grey."""
    return np.clip(np.stack([recovered, rectified, recovered], axis=-1), 0.0, 1.0)


def _nearest_rows(con: duckdb.DuckDBPyConnection, targets: Sequence[float]) -> list[dict]:
    rows = []
    for target in targets:
        result = query(con, NEAREST_SQL, [float(target)])
        rows.extend(dict(zip(result.columns, r, strict=True)) for r in result.rows)
    return rows


def alignment_overlays(
    con: duckdb.DuckDBPyConnection,
    images: str | Path,
    source_spectrum: str,
    path: str | Path,
    targets: Sequence[float] = ACE_TARGETS,
) -> Path:
    """One panel per ACE level: the estimate (any method, pipeline and pair) whose ACE is
    nearest the level; the rectified image (green) over it recovered by ``h_est^-1`` (purple).
    """
    rows = _nearest_rows(con, targets)
    fig, axes = plt.subplots(1, len(targets), figsize=(4.2 * len(targets), 3.8), squeeze=False)
    for ax, target in zip(axes[0], targets, strict=True):
        ax.set_axis_off()
        ax.set_title(f"ACE ≈ {target:g} px", fontsize=9)
    if not rows:
        axes[0][0].text(0.5, 0.5, "no successful estimate to show", ha="center", va="center")
    for ax, row, target in tqdm(
        list(zip(axes[0], rows, targets, strict=False)), desc="overlays", unit="panel"
    ):
        h_gt = np.array([row[f"h_gt_{i}"] for i in range(9)], np.float64).reshape(3, 3)
        h_est = np.array([row[f"h_est_{i}"] for i in range(9)], np.float64).reshape(3, 3)
        pair = protocol_images(images, row["pair"], h_gt, source_spectrum)
        recovered, _ = warp_image(
            pair.target, np.linalg.inv(h_est), pair.other.shape, border_reflect=False
        )
        ax.imshow(overlay(pair.other, recovered))
        ax.set_title(
            f"ACE = {row['ace']:.1f} px (target {target:g})\n"
            f"{row['method']} / {row['pipeline']} / {row['pair']}",
            fontsize=8,
        )
    fig.tight_layout()
    return save(fig, path, dpi=80)


def _build_method(name: str, evaluate: dict[str, Any]) -> Any:
    """The feature method as the evaluate stage builds it, from the run's ``evaluate`` params."""
    from xspec.params import EvaluateParams
    from xspec.register import resolve_method

    return resolve_method(name, EvaluateParams.model_validate(evaluate)).build()


def _pick_pair(con: duckdb.DuckDBPyConnection, method: str) -> str | None:
    rows = query(
        con,
        "SELECT pair FROM registration WHERE method = ? AND pipeline = 'classical' "
        "ORDER BY ace, pair LIMIT 1",
        [method],
    ).rows
    if not rows:
        rows = query(con, "SELECT min(pair) FROM registration").rows
    return rows[0][0] if rows else None


def _draw_matches(ax: plt.Axes, pair: ProtocolImages, fs: Any, ft: Any, result: Any) -> None:
    """The source | target canvas of :func:`draw_matches` (inliers green, others red)."""
    from xspec.register import Registration
    from xspec.report.registration_figures import draw_matches

    shown = Registration(
        result.homography, result.reason, fs.keypoints[result.matches[:, 0]],
        ft.keypoints[result.matches[:, 1]], result.inliers,
    )  # fmt: skip
    ax.imshow(draw_matches(pair.source, pair.target, shown)[..., ::-1])
    ax.set_axis_off()


def matches_figure(
    con: duckdb.DuckDBPyConnection,
    images: str | Path,
    source_spectrum: str,
    methods: Sequence[str],
    path: str | Path,
    pair_key: str | None = None,
) -> Path:
    """The classical pipeline's matches of each method on one test pair, one row per method:
    source | target, RANSAC inliers green, other mutual nearest neighbours red.

    Features are recomputed with the methods' params (``methods`` table) and matched with
    ``evaluate.classical`` (``runs.params``). ``pair_key`` defaults to the pair on which the
    last method has its smallest classical ACE.
    """
    from xspec.evaluation.feature_metrics import correct_matches
    from xspec.geometry import mean_corner_error
    from xspec.registration.classical import classical_register

    params = json.loads(query(con, "SELECT params FROM runs").rows[0][0])
    ransac = params["evaluate"]["classical"]
    key = pair_key or _pick_pair(con, methods[-1])
    fig, axes = plt.subplots(len(methods), 1, figsize=(11, 4.4 * len(methods)), squeeze=False)
    if key is None:
        axes[0][0].text(0.5, 0.5, "no registration rows", ha="center", va="center")
        return save(fig, path)
    h_gt = query(
        con, f"SELECT {', '.join(f'h_gt_{i}' for i in range(9))} FROM registration "
        "WHERE pair = ? LIMIT 1", [key],
    ).rows[0]  # fmt: skip
    pair = protocol_images(images, key, np.array(h_gt, np.float64).reshape(3, 3), source_spectrum)
    specs = query(con, "SELECT method, kind, source, options, not_run FROM methods")
    by_name = {r[0]: dict(zip(specs.columns, r, strict=True)) for r in specs.rows}
    for ax, name in tqdm(
        list(zip(axes[:, 0], methods, strict=True)), desc="matches", unit="method"
    ):
        spec = by_name.get(name)
        if spec is None or spec["not_run"] is not None:
            ax.text(0.5, 0.5, f"{name}: not run", ha="center", va="center")
            ax.set_axis_off()
            continue
        method = _build_method(name, params["evaluate"])
        fs, ft = method(pair.source), method(pair.target)
        result = classical_register(
            fs.keypoints, fs.descriptors, ft.keypoints, ft.descriptors, fs.binary,
            ransac["threshold"], ransac["confidence"], ransac["max_iters"], ransac["seed"],
        )  # fmt: skip
        _draw_matches(ax, pair, fs, ft, result)
        correct = correct_matches(
            fs.keypoints, ft.keypoints, result.matches, pair.homography,
            params["evaluate"]["thresholds"]["correct_px"],
        )  # fmt: skip
        ace = "failed"
        if result.homography is not None:
            import torch

            value = mean_corner_error(
                torch.from_numpy(result.homography)[None],
                torch.from_numpy(pair.homography)[None],
                pair.source.shape,
            )[0]
            ace = f"{float(value):.1f} px"
        ax.set_title(
            f"{name}: {len(fs)} / {len(ft)} keypoints, {result.n_matches} mutual NN matches, "
            f"{result.n_inliers} RANSAC inliers (green), {int(correct.sum())} correct; ACE {ace}"
            f"\n{key}: {source_spectrum} source (left), warped target (right)",
            fontsize=9,
        )
    fig.tight_layout()
    return save(fig, path, dpi=80)
