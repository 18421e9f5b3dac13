"""The robust estimators of both pipelines against OpenCV's MAGSAC++ on synthetic matches.

    python benchmarks/estimator_stress.py [--n 1000] [--trials 60] [--outliers 0.3 0.6 0.8]
        [--seed 0] [--default ESTIMATOR] [--json PATH]

Each trial draws a homography from MultiPoint's sampling (``xspec.data.homography``, the
study's defaults) on 512x640 images and ``--n`` matches: a share ``--outliers`` of them uniform
in both images, the others target points uniform in the target image whose source points are
their image under H^-1, with N(0, 1 px) noise added to the target point. Every match has a
score, log-normal with sigma 0.5 and a median ``--score-gap`` (e-based, log units) higher on
the inliers: a moderately informative match score, which PROSAC samples by and the weighted
pipeline weighs its samples with; the other estimators ignore it.

Estimators, each on the same matches of every trial, interleaved, with its seed 0 (as the
pipelines run every pair):

- ``lo_ransac``, ``opencv_ransac``, ``magsac``, ``prosac``: the classical pipeline's estimate
  for each ``estimator`` setting (:func:`xspec.registration.ransac.robust_homography`: the
  project's LO-RANSAC with uniform weights; ``cv2.RANSAC`` with LM refinement; OpenCV's
  MAGSAC++ and PROSAC, ``cv2.USAC_MAGSAC``'s / ``cv2.USAC_PROSAC``'s settings), 3 px,
  confidence 0.999, at most 2000 iterations (``evaluate.classical``'s values);
- ``weighted:<estimator>``: the weighted pipeline's full estimate
  (:meth:`xspec.registration.pipelines.WeightedPipeline.estimate`: a 24 px stage, a 6 px stage
  sampling its inliers, the weighted DLT; ``evaluate.weighted.ransac``'s values), sampling
  weights the scores.

Per estimator and outlier share: failures (no estimate, or a mean corner error, the study's
ACE in source pixels, above ``--fail-px``, 10 px), the CPU time of one call
(``time.process_time``: every thread of the process; median and 90th percentile) and the
median corner error of the successes. The last
lines are the verdicts against MAGSAC++ (the issue's criterion: CPU time at most 1.5x
MAGSAC++'s in every regime and no more failures in any): first the weighted pipeline's
``estimator`` in ``--params`` against ``weighted:magsac``, then each classical estimator against
``magsac``, the last one ``--default`` (the classical pipeline's ``estimator`` in
``--params``; MAGSAC++ itself, 1.00x, when it is the default).

Measures and prints; asserts nothing. Run it alone on the machine: the times are CPU times,
but a busy machine still slows them (caches, frequency).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

from xspec.data.homography import sample_homography
from xspec.geometry import mean_corner_error_np
from xspec.registration.extract import Keypoints
from xspec.registration.match import Matches
from xspec.registration.pipelines import WeightedPipeline
from xspec.registration.ransac import ESTIMATORS, robust_homography

HEIGHT, WIDTH = 512, 640
CLASSICAL = ("lo_ransac", "opencv_ransac", "magsac", "prosac")
WEIGHTED = ("lo_ransac", "magsac", "prosac")
REFERENCE = "magsac"
TIME_RATIO = 1.5  # the issue's bound on the CPU time against MAGSAC++'s


def problem(
    rng: np.random.Generator, n: int, outliers: float, score_gap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One trial: H (3, 3), source and target points (n, 2) float64, scores (n,) float64."""
    H = sample_homography(rng, HEIGHT, WIDTH)
    n_out = int(round(outliers * n))
    size = np.array([WIDTH - 1.0, HEIGHT - 1.0])
    dst = rng.uniform(0.0, 1.0, (n, 2)) * size
    src = cv2.perspectiveTransform(dst[None], np.linalg.inv(H))[0]
    dst += rng.normal(0.0, 1.0, (n, 2))
    is_out = np.zeros(n, dtype=bool)
    is_out[rng.permutation(n)[:n_out]] = True
    src[is_out] = rng.uniform(0.0, 1.0, (n_out, 2)) * size
    dst[is_out] = rng.uniform(0.0, 1.0, (n_out, 2)) * size
    scores = np.exp(rng.normal(0.0, 0.5, n) + score_gap * ~is_out)
    return H, src, dst, scores


def corner_error(estimate: np.ndarray | None, truth: np.ndarray) -> float:
    """The study's ACE (:func:`xspec.geometry.mean_corner_error_np`: the source's corners
    mapped by the truth and back by the estimate, in source pixels; inf for none)."""
    return mean_corner_error_np(estimate, truth, (HEIGHT, WIDTH))


def estimators(n: int) -> dict[str, Callable]:
    """name -> step(src, dst, scores) -> homography or None."""
    steps: dict[str, Callable] = {}
    for name in CLASSICAL:

        def classical(src, dst, scores, e=name) -> np.ndarray | None:
            return robust_homography(src, dst, e, 3.0, 0.999, 2000, 0, quality=scores).homography

        steps[name] = classical
    descriptors = torch.zeros(1, n, 1)
    ones = torch.ones(1, n)
    for name in WEIGHTED:
        core = WeightedPipeline(
            ransac_threshold=6.0, confidence=0.999, max_iters=2000, seed=0,
            wide_threshold=24.0, estimator=name,
        )  # fmt: skip

        def weighted(src, dst, scores, core=core) -> np.ndarray | None:
            kp = Keypoints(torch.from_numpy(src)[None], torch.from_numpy(scores)[None], descriptors)
            est = core.estimate(kp, Matches(torch.from_numpy(dst)[None], ones, descriptors, ones))
            return est.homography[0].numpy() if bool(est.ok[0]) else None

        steps[f"weighted:{name}"] = weighted
    return steps


def run(args: argparse.Namespace) -> dict[str, dict[str, dict[str, float]]]:
    """results[estimator][outlier share] = {failures, trials, cpu_ms, cpu_ms_p90, ace_px}."""
    steps = estimators(args.n)
    results: dict[str, dict[str, dict[str, float]]] = {name: {} for name in steps}
    for k, share in enumerate(args.outliers):
        rng = np.random.default_rng([args.seed, k])
        trials = [problem(rng, args.n, share, args.score_gap) for _ in range(args.trials)]
        for step in steps.values():  # warm-up (imports, first-call allocations)
            step(*trials[0][1:])
        times = {name: [] for name in steps}
        errors = {name: [] for name in steps}
        for H, src, dst, scores in trials:
            for name, step in steps.items():
                start = time.process_time()
                estimate = step(src, dst, scores)
                times[name].append(1000.0 * (time.process_time() - start))
                errors[name].append(corner_error(estimate, H))
        for name in steps:
            err = np.array(errors[name])
            ok = err <= args.fail_px
            results[name][f"{share:g}"] = {
                "trials": len(err),
                "failures": int((~ok).sum()),
                "cpu_ms": float(np.median(times[name])),
                "cpu_ms_p90": float(np.percentile(times[name], 90)),
                "ace_px": float(np.median(err[ok])) if ok.any() else float("inf"),
            }
    return results


def verdict(results: dict, name: str, reference: str = REFERENCE) -> tuple[bool, str]:
    """Whether ``name`` is within TIME_RATIO of ``reference``'s (MAGSAC++'s) CPU time in every
    regime with no more failures in any, and the line that says so."""
    ref = results[reference]
    ratios = [results[name][s]["cpu_ms"] / ref[s]["cpu_ms"] for s in ref]
    fails = [(results[name][s]["failures"], ref[s]["failures"]) for s in ref]
    ok = all(r <= TIME_RATIO for r in ratios) and all(a <= b for a, b in fails)
    shares = "/".join(f"{100 * float(s):g}" for s in ref)
    line = (
        f"verdict: {name} vs {reference} at {shares} % outliers: CPU time "
        + "/".join(f"{r:.2f}x" for r in ratios)
        + f" (bound {TIME_RATIO}x), failures "
        + "/".join(f"{a} vs {b}" for a, b in fails)
        + (" -> PASS" if ok else " -> FAIL")
    )
    return ok, line


def default_estimators(params: str) -> tuple[str, str]:
    """The classical and the weighted pipeline's ``estimator`` in ``params``."""
    from xspec.params import load_params

    evaluate = load_params(params).evaluate
    return evaluate.classical.estimator, evaluate.weighted.ransac.estimator


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=1000, help="correspondences per trial")
    parser.add_argument("--trials", type=int, default=60, help="trials per outlier share")
    parser.add_argument("--outliers", type=float, nargs="+", default=[0.3, 0.6, 0.8])
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic trials")
    parser.add_argument("--score-gap", type=float, default=1.0, help="inliers' log-score lead")
    parser.add_argument("--fail-px", type=float, default=10.0, help="corner error of a failure")
    parser.add_argument("--params", default="params.yaml", help="for the default estimator")
    parser.add_argument(
        "--default", choices=ESTIMATORS, default=None,
        help="the estimator judged last (default: the params' classical one)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    classical, weighted = default_estimators(args.params)
    default = args.default or classical
    torch.set_num_threads(1)
    results = run(args)
    print(
        f"N = {args.n} matches, {args.trials} trials per outlier share, seed {args.seed}, "
        f"score gap {args.score_gap:g}, "
        f"failure: no estimate or corner error > {args.fail_px:g} px; "
        f"CPU ms per call (process_time), OpenCV {cv2.__version__}, "
        f"cv2 threads {cv2.getNumThreads()}"
    )
    header = ("estimator", "outliers", "failures", "CPU ms", "p90 ms", "vs magsac", "ACE px")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for name, by_share in results.items():
        for share, r in by_share.items():
            ratio = r["cpu_ms"] / results[REFERENCE][share]["cpu_ms"]
            print(
                f"| {name} | {100 * float(share):g} % | {r['failures']}/{r['trials']} | "
                f"{r['cpu_ms']:.2f} | {r['cpu_ms_p90']:.2f} | {ratio:.2f}x | {r['ace_px']:.2f} |"
            )
    if args.json is not None:
        args.json.write_text(json.dumps({"default": default, "results": results}, indent=1))
    print(verdict(results, f"weighted:{weighted}", f"weighted:{REFERENCE}")[1])
    for name in [e for e in CLASSICAL if e not in (REFERENCE, default)] + [default]:
        print(verdict(results, name)[1])


if __name__ == "__main__":
    main()
