"""Measure the domain gap of a cross-spectral dataset with a visible-spectrum baseline.

It runs the evaluation's own protocol (:mod:`xspec.evaluation.protocol`): every test pair gets
its seeded ground-truth homography (``evaluate.seed``, ``evaluate.homography``, the pair's
index), which warps the visible image; SIFT (``evaluate.methods.sift``'s options, the defaults
without one) and the classical pipeline (``evaluate.classical``) then register (a) the visible
image and (b) the thermal image onto the warped visible one, and the ACE is the score stage's
(a failure is +inf, counted). (b) is therefore the SIFT row of Table I. A meaningful stand-in
for the MultiPoint data has (a) succeed almost always and (b) rarely (the paper's SIFT reaches
0.276 at ACE < 10 px on the real data).

    python -m xspec.data.calibrate [--params params.yaml] [--images FILE] [--pairs N]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from xspec.data.hdf5 import list_keys
from xspec.data.split import Subset
from xspec.errors import UserError, reports_user_errors
from xspec.evaluation.predict import predict_pair
from xspec.evaluation.protocol import ProtocolPair, protocol_pairs
from xspec.evaluation.score import pair_ace
from xspec.methods.registry import build_method
from xspec.params import EvaluateMethod, EvaluateParams, load_params
from xspec.registration.interface import build_pipelines

CASES = ("visible-visible", "thermal-visible")


def visible_to_visible(pair: ProtocolPair) -> ProtocolPair:
    """The protocol pair with the unwarped visible image as its source."""
    return dataclasses.replace(pair, source=pair.other)


def measure_domain_gap(pairs: Iterable[ProtocolPair], params: EvaluateParams) -> dict:
    """Register visible -> warped visible and thermal -> warped visible with SIFT per pair.

    Args:
        pairs: protocol pairs whose source is the thermal image and target the warped visible.
        params: the evaluation's settings (SIFT's options, the classical pipeline, the success
            thresholds ``thresholds.success_px``).

    Returns:
        ``{"pairs": P, case: {"success": {eps: share}, "median_ace", "median_matches", "ace":
        (P,) array}}`` for both cases.
    """
    spec = params.methods.get("sift") or EvaluateMethod(
        kind="sift", source="", pipelines=["classical"]
    )
    sift = build_method("sift", spec, params.fast_inference)
    pipelines = build_pipelines(["classical"], params)
    ace: dict[str, list[float]] = {case: [] for case in CASES}
    matches: dict[str, list[int]] = {case: [] for case in CASES}
    for pair in pairs:
        for case, shown in zip(CASES, (visible_to_visible(pair), pair), strict=True):
            est = predict_pair(sift, pipelines, shown).estimates["classical"]
            ace[case].append(pair_ace(est.homography, shown.homography, shown.size))
            matches[case].append(est.n_matches)
    result: dict = {"pairs": len(ace[CASES[0]])}
    for case in CASES:
        errors = np.asarray(ace[case], np.float64)
        some = errors.size > 0
        result[case] = {
            "success": {
                eps: float(np.mean(errors < eps)) if some else float("nan")
                for eps in params.thresholds.success_px
            },
            "median_ace": float(np.median(errors)) if some else float("nan"),
            "median_matches": float(np.median(matches[case])) if some else float("nan"),
            "ace": errors,
        }
    return result


def format_report(result: dict, label: str) -> str:
    lines = [f"domain gap on {label}: {result['pairs']} pairs, SIFT + the classical pipeline"]
    for case in CASES:
        r = result[case]
        rates = "  ".join(f"@{eps:g} {share:.3f}" for eps, share in r["success"].items())
        lines.append(
            f"  {case:16s} success {rates}   median ACE = {r['median_ace']:.2f} px   "
            f"median matches = {r['median_matches']:.0f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m xspec.data.calibrate", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--params", default="params.yaml", help="the study's params file")
    parser.add_argument(
        "--images", type=Path, default=None,
        help="an image file in the MultiPoint layout (default: the params' data.test_images)",
    )  # fmt: skip
    parser.add_argument("--pairs", type=int, default=None, help="use at most this many pairs")
    args = parser.parse_args(argv)
    if args.pairs is not None and args.pairs < 1:
        parser.error(f"--pairs must be >= 1, got {args.pairs}")
    params = load_params(args.params)
    images = args.images or Path(params.data.test_images)
    if not images.is_file():
        raise UserError(
            f"{images}: no test image file (run `dvc repro synthesize` or give --images)"
        )
    evaluate = params.evaluate.model_copy(
        update={"max_pairs": args.pairs or params.evaluate.max_pairs, "source_spectrum": "thermal"}
    )
    start = time.perf_counter()
    subset = Subset(str(images), None, list_keys(images))
    result = measure_domain_gap(protocol_pairs(subset, evaluate), evaluate)
    print(format_report(result, f"{images} (evaluate.seed {evaluate.seed})"))
    print(f"  ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(reports_user_errors(main)())
