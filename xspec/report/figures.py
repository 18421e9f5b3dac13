"""The report's figures from the results database: ACE box plots and success-rate curves.

The image figures (alignment overlays, matches) are in :mod:`xspec.report.overlays`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import duckdb  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from xspec.atomic import atomic_path  # noqa: E402
from xspec.evaluation.results import query  # noqa: E402

# The cross-spectral learned methods: learned, evaluated on more than one pipeline.
ACE_SQL = """
SELECT r.method, r.pipeline, r.ace
FROM registration r JOIN methods m USING (method)
WHERE m.kind = 'learned' AND len(m.pipelines) > 1
ORDER BY r.pipeline, m.position, r.pair
"""
CURVE_SQL = """
SELECT r.method, r.pipeline, t.eps, avg((NOT r.failed AND r.ace < t.eps)::DOUBLE) AS success
FROM registration r JOIN methods m USING (method)
CROSS JOIN (SELECT generate_series::DOUBLE AS eps FROM generate_series(1, ?)) t
GROUP BY r.method, r.pipeline, m.position, t.eps
ORDER BY m.position, r.pipeline, t.eps
"""
LINEAR_MAX_PX = 25.0


def save(fig: plt.Figure, path: str | Path, dpi: int = 100) -> Path:
    """Write a figure as PNG atomically (parent folders are created) and close it.

    Raises:
        WriteError: the disk refused it (one line naming the file; nothing partial left).
    """
    path = Path(path)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight", pad_inches=0.1, format="png")
    finally:
        plt.close(fig)
    return path


def _groups(rows: Sequence[tuple]) -> dict[tuple[str, str], np.ndarray]:
    groups: dict[tuple[str, str], list[float]] = {}
    for method, pipeline, ace in rows:
        groups.setdefault((method, pipeline), []).append(ace)
    return {k: np.asarray(v, np.float64) for k, v in groups.items()}


def _boxes(ax: plt.Axes, data: Sequence[np.ndarray], labels: Sequence[str]) -> None:
    positions = np.arange(1, len(data) + 1)
    shown = [d if len(d) else np.array([np.nan]) for d in data]
    ax.boxplot(shown, positions=positions, whis=(0, 100), widths=0.6)
    ax.set_xticks(positions, labels, fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def ace_boxplot(con: duckdb.DuckDBPyConnection, path: str | Path) -> Path:
    """Box plots of ACE for the cross-spectral learned methods on both pipelines.

    Top: every finite error, log scale (failures, ACE = inf, are counted under each box);
    bottom: the errors below 25 px, linear scale. Whiskers extend to all data points.
    """
    groups = _groups(query(con, ACE_SQL).rows)
    labels = [f"{m}\n{p}" for m, p in groups]
    finite = [a[np.isfinite(a)] for a in groups.values()]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(6.0, 1.3 * len(groups)), 7.5))
    if not groups:
        for ax in (top, bottom):
            ax.text(0.5, 0.5, "no learned method on both pipelines", ha="center", va="center")
            ax.set_axis_off()
        return save(fig, path)
    _boxes(top, finite, labels)
    if any(len(f) and (f > 0).any() for f in finite):
        top.set_yscale("log")
    top.set_ylabel("ACE (px), log scale")
    top.set_title("all estimates (failures counted below each box)", fontsize=9)
    for x, (a, f) in enumerate(zip(groups.values(), finite, strict=True), start=1):
        top.annotate(
            f"n={len(a)}, failed {len(a) - len(f)}", (x, 0), xycoords=("data", "axes fraction"),
            xytext=(0, 3), textcoords="offset points", ha="center", fontsize=7,
        )  # fmt: skip
    low = [f[f < LINEAR_MAX_PX] for f in finite]
    counts = [
        f"{lab}\n({len(v)} < {LINEAR_MAX_PX:g} px)" for lab, v in zip(labels, low, strict=True)
    ]
    _boxes(bottom, low, counts)
    bottom.set_ylim(0, LINEAR_MAX_PX)
    if not any(len(v) for v in low):
        bottom.text(
            0.5, 0.5, f"no estimate below {LINEAR_MAX_PX:g} px", ha="center", va="center",
            transform=bottom.transAxes,
        )  # fmt: skip
    bottom.set_ylabel("ACE (px)")
    bottom.set_title(f"estimates below {LINEAR_MAX_PX:g} px, linear scale", fontsize=9)
    fig.tight_layout()
    return save(fig, path)


def success_curves(con: duckdb.DuckDBPyConnection, path: str | Path, max_px: int = 50) -> Path:
    """Success rate (ACE < t) against the threshold t = 1..max_px px, every method and
    pipeline (solid: classical, dashed: weighted)."""
    curves: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for method, pipeline, eps, success in query(con, CURVE_SQL, [max_px]).rows:
        curves.setdefault((method, pipeline), []).append((eps, success))
    methods = list(dict.fromkeys(m for m, _ in curves))
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(methods), 1)))
    fig, ax = plt.subplots(figsize=(8, 5))
    for (method, pipeline), points in curves.items():
        eps, success = np.array(points).T
        ax.plot(
            eps, success, color=colours[methods.index(method)],
            linestyle="-" if pipeline == "classical" else "--", label=f"{method} ({pipeline})",
        )  # fmt: skip
    ax.set_xlim(1, max_px)
    ax.set_ylim(0, 1)
    ax.set_xlabel("threshold t (px)")
    ax.set_ylabel("share of test pairs with ACE < t")
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=7, ncol=2, loc="upper left")
    else:
        ax.text(0.5, 0.5, "no registration rows", ha="center", va="center")
    fig.tight_layout()
    return save(fig, path)
