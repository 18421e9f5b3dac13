"""Image figures of the report: alignment overlays at given ACE levels, and the matches of
some methods on one thermal-visible test pair.

Both read what was stored and never re-run a network: the pair's images from the test HDF5
warped by the stored ground-truth homography ``h_gt`` as the protocol does
(:func:`xspec.evaluation.protocol.read_protocol_pair`), the estimate ``h_est`` from the
database and the matches from the methods' exported predictions
(:mod:`xspec.evaluation.predict`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import duckdb  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from xspec.data.homography import warp_image  # noqa: E402
from xspec.evaluation.predict import FILE, read_header, read_predictions  # noqa: E402
from xspec.evaluation.protocol import ProtocolPair, read_protocol_pair  # noqa: E402
from xspec.evaluation.results import query  # noqa: E402
from xspec.registration.interface import Estimate  # noqa: E402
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
        pair = read_protocol_pair(images, row["pair"], h_gt, source_spectrum)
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


def _draw_matches(ax: plt.Axes, pair: ProtocolPair, estimate: Estimate) -> None:
    """The source | target canvas of :func:`draw_matches` (inliers green, others red)."""
    from xspec.report.registration_figures import draw_matches

    ax.imshow(draw_matches(pair.source, pair.target, estimate)[..., ::-1])
    ax.set_axis_off()


def matches_figure(
    con: duckdb.DuckDBPyConnection,
    images: str | Path,
    predictions: str | Path,
    source_spectrum: str,
    methods: Sequence[str],
    path: str | Path,
    pair_key: str | None = None,
) -> Path:
    """The classical pipeline's matches of each method on one test pair, one row per method:
    source | target, RANSAC inliers green, other mutual nearest neighbours red.

    Matches, inliers and estimates are the methods' exported predictions
    (``<predictions>/<method>/predictions.h5``); ACE and correct matches are the pair's rows in
    the database. ``pair_key`` defaults to the pair on which the last method has its smallest
    classical ACE.
    """
    key = pair_key or _pick_pair(con, methods[-1])
    fig, axes = plt.subplots(len(methods), 1, figsize=(11, 4.4 * len(methods)), squeeze=False)
    if key is None:
        axes[0][0].text(0.5, 0.5, "no registration rows", ha="center", va="center")
        return save(fig, path)
    h_gt = query(
        con, f"SELECT {', '.join(f'h_gt_{i}' for i in range(9))} FROM registration "
        "WHERE pair = ? LIMIT 1", [key],
    ).rows[0]  # fmt: skip
    pair = read_protocol_pair(
        images, key, np.array(h_gt, np.float64).reshape(3, 3), source_spectrum
    )
    for ax, name in tqdm(
        list(zip(axes[:, 0], methods, strict=True)), desc="matches", unit="method"
    ):
        file = Path(predictions) / name / FILE
        header = read_header(file) if file.is_file() else None
        if header is None or header.not_run or "classical" not in header.pipelines:
            why = "not run" if header is None or header.not_run else "no classical pipeline"
            ax.text(0.5, 0.5, f"{name}: {why}", ha="center", va="center")
            ax.set_axis_off()
            continue
        (predicted,) = read_predictions(file, [key])
        estimate = predicted.estimates["classical"]
        _draw_matches(ax, pair, estimate)
        row = query(
            con,
            "SELECT r.ace, (SELECT count_if(correct) FROM matches m WHERE m.method = r.method "
            "AND m.pair = r.pair) FROM registration r "
            "WHERE r.method = ? AND r.pipeline = 'classical' AND r.pair = ?",
            [name, key],
        ).rows
        ace, correct = row[0] if row else (float("inf"), 0)
        n_s = 0 if predicted.source is None else len(predicted.source)
        n_t = 0 if predicted.target is None else len(predicted.target)
        shown = f"{ace:.1f} px" if np.isfinite(ace) else "failed"
        ax.set_title(
            f"{name}: {n_s} / {n_t} keypoints, {estimate.n_matches} mutual NN matches, "
            f"{estimate.n_inliers} RANSAC inliers (green), {correct} correct; ACE {shown}"
            f"\n{key}: {source_spectrum} source (left), warped target (right)",
            fontsize=9,
        )
    fig.tight_layout()
    return save(fig, path)
