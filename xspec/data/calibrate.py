"""Measure the domain gap of a cross-spectral dataset with a visible-spectrum baseline.

For every pair a seeded random homography H warps the visible image; SIFT with mutual nearest
neighbour matching and RANSAC (3 px) then registers (a) the visible image and (b) the thermal
image onto the warped visible one. The mean corner error (ACE) of each estimate is recorded; a
failure counts as ACE = inf. A meaningful stand-in for the MultiPoint data has (a) succeed almost
always and (b) rarely (the paper's SIFT reaches 0.276 at ACE < 10 px on the real data).

    python -m xspec.data.calibrate [--params params.yaml] [--images FILE] [--split test|train]
                                   [--pairs N] [--seed 0]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from xspec.data.generate import flights_from_params
from xspec.data.hdf5 import iter_pairs
from xspec.data.synthetic import iter_flight
from xspec.errors import reports_user_errors
from xspec.geometry import image_corners_np, mean_corner_error_np
from xspec.params import SynthesizeParams, load_params

ACE_THRESHOLD = 10.0
MIN_MATCHES = 4


def random_homography(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A well-conditioned random homography (3, 3) float64 mapping source to target pixels (x, y).

    The four image corners move independently by up to 12 % of the image size, then the quad is
    rotated by up to +-20 degrees and scaled by [0.85, 1.15] about the image centre. Draws are
    repeated until the target quad is convex and its area within [0.5, 2] of the image's.
    """
    src = image_corners_np((height, width))
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    for _ in range(100):
        jitter = rng.uniform(-0.12, 0.12, size=(4, 2)) * np.array([width, height])
        angle = np.deg2rad(rng.uniform(-20.0, 20.0))
        scale = rng.uniform(0.85, 1.15)
        c, s = np.cos(angle), np.sin(angle)
        rot = scale * np.array([[c, -s], [s, c]])
        dst = (src + jitter - centre) @ rot.T + centre
        if _is_convex(dst) and 0.5 < _area(dst) / _area(src) < 2.0:
            return cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    raise RuntimeError("random_homography: no well-conditioned homography in 100 draws")


def _area(quad: np.ndarray) -> float:
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _is_convex(quad: np.ndarray) -> bool:
    edges = np.roll(quad, -1, axis=0) - quad
    cross = (
        edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1]
        - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    )
    return bool(np.all(cross > 0) or np.all(cross < 0))


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)


def sift_register(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray | None, int]:
    """SIFT + mutual nearest neighbours + RANSAC (3 px).

    ``source``, ``target``: (H, W) float in [0, 1].

    Returns the estimated source-to-target homography (3, 3) or None, and the number of matches.
    """
    sift = cv2.SIFT_create()
    kp_s, desc_s = sift.detectAndCompute(_to_uint8(source), None)
    kp_t, desc_t = sift.detectAndCompute(_to_uint8(target), None)
    if desc_s is None or desc_t is None or len(kp_s) < MIN_MATCHES or len(kp_t) < MIN_MATCHES:
        return None, 0
    matches = cv2.BFMatcher(cv2.NORM_L2, crossCheck=True).match(desc_s, desc_t)
    if len(matches) < MIN_MATCHES:
        return None, len(matches)
    pts_s = np.float32([kp_s[m.queryIdx].pt for m in matches])
    pts_t = np.float32([kp_t[m.trainIdx].pt for m in matches])
    h_est, _ = cv2.findHomography(pts_s, pts_t, cv2.RANSAC, 3.0)
    return h_est, len(matches)


def measure_domain_gap(pairs: Iterable[tuple[np.ndarray, np.ndarray]], seed: int) -> dict:
    """Register visible->warped visible and thermal->warped visible with SIFT for each pair.

    ``pairs``: (optical, thermal), each (H, W) float in [0, 1]. Pair i uses the i-th homography of
    one generator seeded by ``seed``, so a given seed always gives the same ground truth.
    Returns per-case ACE arrays, match counts, and success shares at ACE < 10 px.
    """
    cv2.setRNGSeed(seed)  # RANSAC sampling
    rng = np.random.default_rng(seed)
    ace: dict[str, list[float]] = {"visible-visible": [], "thermal-visible": []}
    n_matches: dict[str, list[int]] = {"visible-visible": [], "thermal-visible": []}
    for optical, thermal in pairs:
        height, width = optical.shape
        h_true = random_homography(rng, height, width)
        warped = cv2.warpPerspective(
            optical.astype(np.float32), h_true, (width, height), flags=cv2.INTER_LINEAR
        )
        for case, source in (("visible-visible", optical), ("thermal-visible", thermal)):
            h_est, count = sift_register(source, warped)
            ace[case].append(mean_corner_error_np(h_est, h_true, (height, width)))
            n_matches[case].append(count)
    result: dict = {"pairs": len(ace["visible-visible"])}
    for case in ace:
        errors = np.asarray(ace[case], np.float64)
        result[case] = {
            "success": float(np.mean(errors < ACE_THRESHOLD)) if errors.size else float("nan"),
            "median_ace": float(np.median(errors)) if errors.size else float("nan"),
            "median_matches": float(np.median(n_matches[case])) if errors.size else float("nan"),
            "ace": errors,
        }
    return result


def _pairs(
    images: Path | None, params: SynthesizeParams, split: str, limit: int | None
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(optical, thermal) pairs: read from an image file, or rendered from the params' flights."""
    if images is not None:
        pairs = ((p.optical, p.thermal) for p in iter_pairs(images))
    else:
        pairs = (
            (pair.optical, pair.thermal)
            for flight in flights_from_params(params)
            if flight.split == split
            for _, pair in iter_flight(params.seed, flight, params.height, params.width)
        )
    yield from itertools.islice(pairs, limit)


def format_report(result: dict, label: str) -> str:
    lines = [f"domain gap on {label}: {result['pairs']} pairs, SIFT + mutual NN + RANSAC(3 px)"]
    for case in ("visible-visible", "thermal-visible"):
        r = result[case]
        lines.append(
            f"  {case:16s} success(ACE<{ACE_THRESHOLD:g}) = {r['success']:.3f}   "
            f"median ACE = {r['median_ace']:.2f} px   median matches = {r['median_matches']:.0f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m xspec.data.calibrate", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--params", default="params.yaml", help="the study's params file")
    parser.add_argument(
        "--images",
        type=Path,
        default=None,
        help="an image file in the MultiPoint layout (default: the synthesize stage's test "
        "file if it exists, else the params' flights rendered on the fly)",
    )
    parser.add_argument("--split", choices=["train", "test"], default="test")
    parser.add_argument("--pairs", type=int, default=None, help="use at most this many pairs")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random homographies")
    args = parser.parse_args(argv)
    if args.pairs is not None and args.pairs < 1:
        parser.error(f"--pairs must be >= 1, got {args.pairs}")
    params = load_params(args.params)
    images = args.images
    if images is None and params.data.source == "synthetic":
        generated = Path(
            params.data.test_images if args.split == "test" else params.data.train_images
        )
        images = generated if generated.is_file() else None
    start = time.perf_counter()
    result = measure_domain_gap(
        _pairs(images, params.synthesize, args.split, args.pairs), args.seed
    )
    source = (
        images
        if images is not None
        else f"synthetic {args.split} flights rendered from {args.params}"
    )
    print(format_report(result, f"{source} (homography seed {args.seed})"))
    print(f"  ({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(reports_user_errors(main)())
