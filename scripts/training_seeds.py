"""Several trainings of one network on both test sets: how much of a test-set ordering is the
training's own noise? Reporting only; nothing here chooses anything.

    python scripts/training_seeds.py --study /work/study \\
        --networks seed1=/tmp/wi/s1_raw/alpha_0.75.pt seed2=/tmp/wi/s2_raw/alpha_0.75.pt \\
        [--like xfeat_thermal] [--seeds 0 1 2] [--out /tmp/training_seeds]

``--study`` is a project after ``dvc repro`` (its ``params.yaml``, ``data/split.json`` and the
second test set the ``second_test`` stage rendered into ``data/second_test``). Each network runs
as the study's method ``--like`` does (its kind, pipelines, options and rotation search, with
``source`` replaced) on the first test set (the split's test keys) and the second, under the
study's evaluation protocol (``evaluate``) with the weighted RANSAC seed set to each of
``--seeds``, through the predict stage's code (:func:`xspec.evaluation.runner.predict_method`).
Prints the successes at each ``evaluate.thresholds.success_px`` per network, test set, pipeline
and seed. The networks are other trainings of one recipe (``pretrain.train.seed``; README,
"Weight averaging and three trainings, judged at other hours"); the study's own network at
seed 0 reproduces its rows in ``reports/results.duckdb``, which checks the path.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from xspec.data.generate import FILE_NAMES
from xspec.data.hdf5 import check_image_file
from xspec.data.split import Subset, read_split
from xspec.evaluation.predict import read_predictions
from xspec.evaluation.runner import predict_method
from xspec.evaluation.score import pair_ace
from xspec.params import load_params


def test_sets(study: Path) -> dict[str, Subset]:
    """The study's first test set (the split's) and its second (``data/second_test``)."""
    test = read_split(study / "data/split.json").test  # its paths are the study's, relative
    labels = None if test.labels is None else str(study / test.labels)
    first = Subset(str(study / test.images), labels, test.keys)
    second = study / "data/second_test"  # the second_test stage's --data
    images, labels = second / FILE_NAMES["test_images"], second / FILE_NAMES["test_labels"]
    keys = list(check_image_file(images))
    return {"first": first, "second": Subset(str(images), str(labels), keys)}


def successes(path: Path, thresholds: list[float]) -> dict[str, list[int]]:
    """pipeline -> successes at each threshold, from a predictions file."""
    out: dict[str, list[int]] = {}
    for p in read_predictions(path):
        for pipeline, est in p.estimates.items():
            ace = pair_ace(est.homography, p.homography_gt, p.size)
            row = out.setdefault(pipeline, [0] * len(thresholds))
            for i, t in enumerate(thresholds):
                row[i] += int(math.isfinite(ace) and ace < t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", type=Path, required=True)
    ap.add_argument("--networks", nargs="+", required=True, help="name=weights.pt")
    ap.add_argument("--like", default="xfeat_thermal", help="the study method they run as")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--sets", nargs="+", default=["second", "first"])
    ap.add_argument("--out", type=Path, default=Path("/tmp/training_seeds"))
    args = ap.parse_args()

    params = load_params(args.study / "params.yaml")
    like = params.evaluate.methods[args.like]
    thresholds = params.evaluate.thresholds.success_px
    subsets = test_sets(args.study)
    networks = dict(n.split("=", 1) for n in args.networks)
    print(f"successes at {', '.join(f'{t:g}' for t in thresholds)} px, as {args.like}", flush=True)
    for test_set in args.sets:
        for seed in args.seeds:
            ransac = params.evaluate.weighted.ransac.model_copy(update={"seed": seed})
            weighted = params.evaluate.weighted.model_copy(update={"ransac": ransac})
            evaluate = params.evaluate.model_copy(update={"weighted": weighted})
            for name, weights in networks.items():
                spec = like.model_copy(update={"source": weights})
                out = args.out / test_set / f"seed{seed}" / name
                run = predict_method(name, spec, evaluate, subsets[test_set], out)
                for pipeline, counts in successes(run.path, thresholds).items():
                    print(f"{test_set} seed {seed} {name} {pipeline}: "
                          f"{' '.join(map(str, counts))} of {run.pairs}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
