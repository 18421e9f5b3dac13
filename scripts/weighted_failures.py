"""Why the weighted pipeline fails a pair: the rotation it picked, or RANSAC, or the matches.

For every validation pair (the test protocol on the split's validation keys; never the test set)
and each quarter turn of the source, it runs the weighted pipeline and an oracle on the same soft
matches: the matches within the RANSAC threshold of the ground truth ("true inliers") and the
weighted DLT of those alone. A pair the pipeline fails is then one of

- ``rotation``: another turn's estimate succeeds, but the search kept this one (more inliers);
- ``ransac``: the oracle succeeds on the turn nearest the truth, RANSAC does not;
- ``matches``: even the oracle fails (too few or too biased true inliers).

``--schemes`` also tries other RANSAC sampling weights on the same matches (the final DLT stays
the paper's, s_K s_K s_M of the inliers): ``paper_10k`` (10000 hypotheses), ``peak`` (times the
peak of each soft-matching distribution), ``mutual`` (mutual nearest neighbours only),
``mutual_peak``. ``--temperature`` overrides the soft matching's tau.

    python scripts/weighted_failures.py models/finetune/xfeat_frobenius.pt --temperature 0.001

Prints one line per pair and, per scheme, how many pairs fall in each class. The README's
"Why the weighted pipeline fails a pair" gives the runs that set ``evaluate.weighted``.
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

SCHEMES = ("paper", "paper_10k", "peak", "mutual", "mutual_peak")
CONFIDENCE_SCHEMES = {"peak", "mutual", "mutual_peak"}  # those that need confidences()


def confidences(kp, tgt_kp, temperature: float):
    """Per source keypoint: the peak of its soft-matching distribution (B, N) and whether its
    most similar target keypoint has it as its most similar source keypoint (B, N) bool."""
    sim = zncc(kp.descriptors, tgt_kp.descriptors)[0]  # (N, M)
    peak = (sim / temperature).softmax(dim=-1).amax(dim=-1)
    fwd = sim.argmax(dim=1)
    back = sim.argmax(dim=0)
    mutual = back[fwd] == torch.arange(len(sim))
    return peak[None], mutual[None]


def scheme_weights(name: str, w, peak, mutual):
    """The sampling weights of a scheme, scaled to a maximum of 1 (the DLT's floors are
    absolute)."""
    w = _scheme_weights(name, w, peak, mutual)
    return w / w.amax().clamp_min(1e-30)


def _scheme_weights(name: str, w, peak, mutual):
    if name in ("paper", "paper_10k"):
        return w
    if name == "peak":
        return w * peak
    if name == "mutual":
        return w * mutual
    if name == "mutual_peak":
        return w * mutual * peak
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
        if set(schemes) & CONFIDENCE_SCHEMES:
            tgt_kp = extract_keypoints(tgt.dense["logits"], tgt.dense["descriptors"], core.window)
            peak, mutual = confidences(kp, tgt_kp, core.temperature)
        else:
            peak = mutual = None
        gt = torch.from_numpy(truth).to(kp.points)[None]
        true = (transform_points(gt, kp.points) - m.points).norm(dim=-1) < core.ransac_threshold
        base = kp.scores * m.scores * m.match_scores
        oracle, oracle_ok = weighted_dlt(kp.points, m.points, base * true)
        oracle_ace = pair_ace(
            oracle[0].double().numpy() if bool(oracle_ok[0]) and int(true.sum()) >= 4 else None,
            truth,
            size,
        )
        out = {}
        for name in schemes:
            w = scheme_weights(name, base, peak, mutual)
            pipeline = copy.copy(core)
            if name == "paper_10k":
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
    ap.add_argument("--schemes", nargs="+", default=list(SCHEMES), choices=SCHEMES)
    args = ap.parse_args()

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
            )
        print(" | ".join(line), flush=True)
    for name in args.schemes:
        print(name, dict(causes[name]))


if __name__ == "__main__":
    main()
