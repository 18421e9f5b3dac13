"""Why the weighted pipeline fails a pair: the rotation it picked, or RANSAC, or the matches.

For every validation pair (the test protocol on the split's validation keys; never the test set)
and each quarter turn of the source, it runs the weighted pipeline and an oracle on the same soft
matches: the matches within the RANSAC threshold of the ground truth ("true inliers") and the
weighted DLT of those alone. A pair the pipeline fails is then one of

- ``rotation``: another turn's estimate succeeds, but the search kept this one (more inliers);
- ``ransac``: the oracle succeeds on the turn nearest the truth, RANSAC does not;
- ``matches``: even the oracle fails (too few or too biased true inliers).

``--schemes`` also tries other RANSAC sampling weights on the same matches (the weights of the
local optimisation and of the final DLT stay the paper's, s_K s_K s_M): ``paper`` (s_K s_K
s_M), ``paper_10k`` (10000 hypotheses), ``peak`` (times the peak of each soft-matching
distribution), ``mutual`` (mutual nearest neighbours only), ``mutual_peak``, ``sm32`` (s_M^32),
``sm_exp`` (exp(s_M / 0.02)), ``mutual_sm16``. A scheme is a single RANSAC unless it ends in
``@<px>``: then a first RANSAC at that threshold runs first and the second samples only its
inliers (``evaluate.weighted.ransac.wide_threshold``; the study's pipeline is ``paper@24``).
``--temperature`` overrides the soft matching's tau.

    python scripts/weighted_failures.py models/finetune/xfeat_frobenius.pt --schemes paper paper@24

Prints one line per pair and, per scheme, how many pairs fall in each class, with the inliers
of the chosen turn's estimate, of the truth's turn estimate and of the oracle's homography. The
README's "Why the weighted pipeline fails a pair" gives the runs that set
``evaluate.weighted``.
"""

from __future__ import annotations

import argparse
import copy
from collections import Counter

import numpy as np
import torch

from xspec.data.split import read_split
from xspec.evaluation.predict import QUARTER_TURNS, rotated_size, rotation_homography
from xspec.evaluation.protocol import protocol_pairs
from xspec.evaluation.score import pair_ace
from xspec.geometry import transform_points
from xspec.methods.learned import Learned
from xspec.params import load_params
from xspec.registration.estimate import weighted_dlt
from xspec.registration.extract import extract_keypoints
from xspec.registration.match import zncc
from xspec.registration.pipelines import WeightedPipeline, extract_and_match

SCHEMES = ("paper", "paper_10k", "peak", "mutual", "mutual_peak", "sm32", "sm_exp", "mutual_sm16")
SHARP_SM = 0.02  # sm_exp's temperature on s_M
CONFIDENCE_SCHEMES = {"peak", "mutual", "mutual_peak", "mutual_sm16"}  # need confidences()


def confidences(kp, tgt_kp, temperature: float):
    """Per source keypoint: the peak of its soft-matching distribution (B, N) and whether its
    most similar target keypoint has it as its most similar source keypoint (B, N) bool."""
    sim = zncc(kp.descriptors, tgt_kp.descriptors)[0]  # (N, M)
    peak = (sim / temperature).softmax(dim=-1).amax(dim=-1)
    fwd = sim.argmax(dim=1)
    back = sim.argmax(dim=0)
    mutual = back[fwd] == torch.arange(len(sim))
    return peak[None], mutual[None]


def parse_scheme(name: str) -> tuple[str, float | None]:
    """``<sampling>[@<px>]`` -> the sampling scheme and the wide first stage's threshold."""
    sampling, _, wide = name.partition("@")
    if sampling not in SCHEMES:
        raise argparse.ArgumentTypeError(f"unknown sampling {sampling!r} in {name!r}")
    return sampling, float(wide) if wide else None


def scheme_weights(name: str, w, peak, mutual, sm):
    """The sampling weights of a scheme, scaled to a maximum of 1 (the DLT's floors are
    absolute)."""
    w = _scheme_weights(name, w, peak, mutual, sm)
    return w / w.amax().clamp_min(1e-30)


def _scheme_weights(name: str, w, peak, mutual, sm):
    if name in ("paper", "paper_10k"):
        return w
    if name == "peak":
        return w * peak
    if name == "mutual":
        return w * mutual
    if name == "mutual_peak":
        return w * mutual * peak
    if name == "sm32":
        return sm**32
    if name == "sm_exp":
        return torch.exp((sm - sm.amax()) / SHARP_SM)
    if name == "mutual_sm16":
        return mutual * sm**16
    raise ValueError(name)


def turn_report(
    core: WeightedPipeline, src, tgt, size, target_size, truth: np.ndarray, schemes: list[str]
) -> dict:
    """Each sampling scheme and the oracle on one rotated source; ``truth`` maps it to the
    target. Scheme -> inliers, ACE, true inliers (count among the sampled matches, share of the
    sampling weight), oracle ACE."""
    with torch.no_grad():
        kp, m = extract_and_match(src.dense, tgt.dense, size, core.temperature, core.window,
                                  target_size)  # fmt: skip
        if {parse_scheme(n)[0] for n in schemes} & CONFIDENCE_SCHEMES:
            tgt_kp = extract_keypoints(tgt.dense["logits"], tgt.dense["descriptors"], core.window)
            peak, mutual = confidences(kp, tgt_kp, core.temperature)
        else:
            peak = mutual = None
        gt = torch.from_numpy(truth).to(kp.points)[None]
        true = (transform_points(gt, kp.points) - m.points).norm(dim=-1) < core.ransac_threshold
        base = kp.scores * m.scores * m.match_scores
        oracle, oracle_ok = weighted_dlt(kp.points, m.points, base * true)
        oracle_valid = bool(oracle_ok[0]) and int(true.sum()) >= 4
        oracle_ace = pair_ace(oracle[0].double().numpy() if oracle_valid else None, truth, size)
        # the oracle's consensus: what RANSAC's count would give it
        oracle_err = (transform_points(oracle, kp.points) - m.points).norm(dim=-1)
        oracle_inliers = int((oracle_err < core.ransac_threshold).sum()) if oracle_valid else -1
        out = {}
        for name in schemes:
            sampling, wide_px = parse_scheme(name)
            w = scheme_weights(sampling, base, peak, mutual, m.match_scores)
            pipeline = copy.copy(core)
            pipeline.wide_threshold = wide_px
            if sampling == "paper_10k":
                pipeline.max_iters = 10000
            # The scheme changes the sampling only: the final DLT is the paper's.
            est = pipeline.estimate(kp, m, w)
            ok = bool(est.ok[0])
            out[name] = {
                "inliers": int(est.inliers[0].sum()) if ok else -1,
                "ace": pair_ace(est.homography[0].double().numpy() if ok else None, truth, size),
                "true": int((true & (w > 0)).sum()),
                "true_weight": float((w * true).sum() / w.sum().clamp_min(1e-30)),
                "oracle_ace": oracle_ace,
                "oracle_inliers": oracle_inliers,
            }
    return out


def cause(reports: dict, success: float) -> tuple[str, int, int]:
    """What failed, the turn the search chose and the turn nearest the truth."""
    turns = list(reports)
    chosen = max(turns, key=lambda k: (reports[k]["ace"] < np.inf, reports[k]["inliers"]))
    best = max(turns, key=lambda k: reports[k]["true"])
    if reports[chosen]["ace"] < success:
        return "success", chosen, best
    if any(reports[k]["ace"] < success for k in turns):
        return "rotation", chosen, best
    if reports[best]["oracle_ace"] < success:
        return "ransac", chosen, best
    return "matches", chosen, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--split", default="data/split.json")
    ap.add_argument("--pairs", type=int, default=32)
    ap.add_argument("--success", type=float, default=10.0, help="px")
    ap.add_argument("--temperature", type=float, default=None, help="soft matching's tau")
    ap.add_argument("--schemes", nargs="+", default=list(SCHEMES), help=f"{SCHEMES}[@px]")
    args = ap.parse_args()
    try:
        for name in args.schemes:
            parse_scheme(name)
    except argparse.ArgumentTypeError as err:
        ap.error(f"--schemes: {err}")

    params = load_params(args.params)
    s = params.evaluate.weighted
    tau = s.temperature if args.temperature is None else args.temperature
    core = WeightedPipeline.from_params(tau, s.window, s.ransac)
    method = Learned(args.weights)
    split = read_split(args.split)
    pairs = protocol_pairs(split.val, params.evaluate.model_copy(update={"max_pairs": args.pairs}))
    causes = {name: Counter() for name in args.schemes}
    for pair in pairs:
        tgt = method(pair.target)
        per_turn = {}
        for k in QUARTER_TURNS:
            size = rotated_size(pair.size, k)
            src = method(np.ascontiguousarray(np.rot90(pair.source, k)))
            # the truth for the rotated source: H R^-1
            truth = pair.homography @ rotation_homography(-k, size)
            per_turn[k] = turn_report(
                core, src, tgt, size, tuple(pair.target.shape), truth, args.schemes
            )
        line = [f"{pair.key:24s}"]
        for name in args.schemes:
            reports = {k: per_turn[k][name] for k in QUARTER_TURNS}
            c, chosen, best = cause(reports, args.success)
            causes[name][c] += 1
            r, b = reports[chosen], reports[best]
            line.append(
                f"{name}: {c[:4]} {r['ace']:6.0f} true {b['true']:4d}"
                f" ({b['true_weight']:.3f}) oracle {b['oracle_ace']:5.0f}"
                f" inliers {r['inliers']:4d}/{b['inliers']:4d}/{b['oracle_inliers']:4d}"
            )
        print(" | ".join(line), flush=True)
    for name in args.schemes:
        print(name, dict(causes[name]))


if __name__ == "__main__":
    main()
