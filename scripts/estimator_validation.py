"""Which robust estimator should a pipeline use? Every estimator on the study's methods, on
validation pairs (the test protocol on the split's validation keys; never the test set).

    python scripts/estimator_validation.py --pipeline classical \
        [--estimators opencv_ransac magsac prosac] [--methods sift orb ...] [--pairs 32] \
        [--params params.yaml] [--split data/split.json] [--out runs/estimator_validation]

Run from a study clone's root (its networks under ``models/``). For each method of
``evaluate.methods`` that has the pipeline (``--methods`` picks some), it runs the predict
stage's code (:func:`xspec.evaluation.runner.predict_method`, that pipeline only, rotation search
as the method has it) once per estimator, with ``evaluate.classical.estimator`` or
``evaluate.weighted.ransac.estimator`` set, and scores each pair as the score stage does. It
prints, per method and estimator, the successes at every ``evaluate.thresholds.success_px``,
each candidate's exact McNemar test against the first estimator (the default) at 10 px, and the
decision of the rule below. Per-pair corner errors go to ``<out>/<pipeline>_ace.csv``.

The decision rule, fixed before the runs (``runs/estimator_validation/decision_rule.txt``):
a candidate may replace the default when (1) its successes at 10 px summed over the methods are
at least the default's and (2) no method's exact two-sided McNemar test (binomial on the
discordant pairs) against the default, Holm-corrected over all methods and candidates, finds
it worse at family-wise alpha 0.05. Among the candidates that may, the default becomes the one
with the smallest worst-regime CPU time in ``benchmarks/estimator_stress.py``
(``STRESS_WORST_MS``, passed as ``--stress``); if none may, the default stays.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("TQDM_DISABLE", "1")

SUCCESS_PX = 10.0


def with_estimator(evaluate, pipeline: str, estimator: str):
    """``evaluate`` with the pipeline's estimator set (pydantic copies, validated)."""
    if pipeline == "classical":
        return evaluate.model_copy(
            update={"classical": evaluate.classical.model_copy(update={"estimator": estimator})}
        )
    ransac = evaluate.weighted.ransac.model_copy(update={"estimator": estimator})
    return evaluate.model_copy(
        update={"weighted": evaluate.weighted.model_copy(update={"ransac": ransac})}
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pipeline", choices=["classical", "weighted"], required=True)
    parser.add_argument("--estimators", nargs="+", default=None)
    parser.add_argument("--methods", nargs="+", default=None)
    parser.add_argument("--pairs", type=int, default=32)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", default="data/split.json")
    parser.add_argument("--out", default="runs/estimator_validation")
    parser.add_argument(
        "--stress", nargs="+", default=[], metavar="NAME=MS",
        help="worst-regime CPU ms of each estimator in benchmarks/estimator_stress.py",
    )  # fmt: skip
    args = parser.parse_args(argv)

    from xspec.data.split import Subset, read_split
    from xspec.evaluation.predict import read_predictions
    from xspec.evaluation.runner import predict_method
    from xspec.evaluation.score import pair_ace
    from xspec.params import load_params
    from xspec.report.exact_tests import holm_adjusted, mcnemar_exact

    params = load_params(args.params)
    evaluate = params.evaluate
    default = (
        evaluate.classical.estimator
        if args.pipeline == "classical"
        else evaluate.weighted.ransac.estimator
    )
    others = ["opencv_ransac", "magsac", "prosac"] if args.pipeline == "classical" else [
        "lo_ransac", "magsac", "prosac"]  # fmt: skip
    estimators = args.estimators or [default, *[e for e in others if e != default]]
    split = read_split(args.split)
    keys = list(split.val.keys[: args.pairs])
    subset = Subset(split.val.images, split.val.labels, keys)
    evaluate = evaluate.model_copy(update={"max_pairs": None})
    names = args.methods or [n for n, s in evaluate.methods.items() if args.pipeline in s.pipelines]
    thresholds = list(evaluate.thresholds.success_px)
    ace: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name in names:
            spec = evaluate.methods[name].model_copy(update={"pipelines": [args.pipeline]})
            for estimator in estimators:
                run = predict_method(
                    name, spec, with_estimator(evaluate, args.pipeline, estimator), subset,
                    Path(scratch) / name / estimator,
                )  # fmt: skip
                if run.not_run:
                    print(f"{name}: not run ({run.not_run})", flush=True)
                    break
                ace[name, estimator] = [
                    pair_ace(p.estimates[args.pipeline].homography, p.homography_gt, p.size)
                    for p in read_predictions(run.path)
                ]
                wins = {t: sum(a <= t for a in ace[name, estimator]) for t in thresholds}
                print(f"{name:20s} {estimator:14s} " + " ".join(
                    f"@{t:g}:{wins[t]:3d}" for t in thresholds), flush=True)  # fmt: skip
    names = [n for n in names if (n, estimators[0]) in ace]

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{args.pipeline}_ace.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "estimator", "pair", "ace"])
        for (name, estimator), values in ace.items():
            writer.writerows([name, estimator, k, v] for k, v in zip(keys, values, strict=True))

    ok = {n: [a <= SUCCESS_PX for a in ace[n, estimators[0]]] for n in names}
    tests = []
    for candidate in estimators[1:]:
        for n in names:
            cand = [a <= SUCCESS_PX for a in ace[n, candidate]]
            wins = sum(c and not d for c, d in zip(cand, ok[n], strict=True))
            losses = sum(d and not c for c, d in zip(cand, ok[n], strict=True))
            tests.append((candidate, n, wins, losses, mcnemar_exact(wins, losses)))
    rejected = [p <= 0.05 for p in holm_adjusted([t[4] for t in tests])]
    print(f"\n{len(keys)} validation pairs, successes at {SUCCESS_PX:g} px; McNemar against "
          f"{estimators[0]} (Holm over {len(tests)} tests):")  # fmt: skip
    for (candidate, n, wins, losses, p), rej in zip(tests, rejected, strict=True):
        flag = " significant" if rej else ""
        print(f"  {candidate:14s} {n:20s} +{wins} -{losses}  p = {p:.3g}{flag}")
    totals = {e: sum(sum(a <= SUCCESS_PX for a in ace[n, e]) for n in names) for e in estimators}
    print("totals: " + ", ".join(f"{e} {totals[e]}" for e in estimators))
    worse = {c for (c, _n, w, l_, _p), r in zip(tests, rejected, strict=True) if r and l_ > w}
    eligible = [e for e in estimators[1:] if totals[e] >= totals[estimators[0]] and e not in worse]
    stress = {k: float(v) for k, v in (s.split("=") for s in args.stress)}
    if not eligible:
        print(f"decision: {estimators[0]} stays (no candidate passes the rule)")
    else:
        best = min(eligible, key=lambda e: stress.get(e, math.inf))
        given = stress or "(none given)"
        print(f"decision: eligible {eligible}; by worst-regime stress ms {given} -> {best}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
