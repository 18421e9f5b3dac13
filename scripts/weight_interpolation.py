"""Weight interpolation (WiSE-FT) between XFeat's packaged weights and ours, judged at hours
that no training or test flight has.

    python scripts/weight_interpolation.py models/pretrain/xfeat_thermal.ckpt \
        [--root /tmp/weight_interpolation] [--alphas 0 0.25 0.5 0.75 1] [--seeds 3] [--average] \
        [--flights hours|haze|second_conditions]

The held-out validation pairs of the split come from the training flights, at their hours; the
test sets' flights have other hours, and there our training's lead on those pairs did not hold
(README, "Held-out validation and the test sets disagree"). So this renders a validation set of
its own (:data:`FLIGHTS`, seed :data:`SEED`: four flights at 9:00, 13:30, 18:18 and 21:00, 24
pairs each, at ``synthesize``'s size) into ``ROOT/valhours`` (``--flights haze``:
:data:`HAZE_FLIGHTS`, the haze extremes 0.25 and 0.05 at 6:00, 11:00, 16:00 and 20:00, into
``ROOT/valhaze``; ``--flights second_conditions``: :data:`SECOND_CONDITIONS`, a diagnostic
that chooses nothing), writes the networks
theta_0 + alpha (theta - theta_0) of the packaged weights theta_0 and the trained theta
(:func:`xspec.training.interpolation.interpolate_weights`) to ``ROOT/alpha_<a>.pt``, and runs
the study's weighted pipeline on them with ``scripts/consensus_variants.py --variants paper``
(every pair, rotation search, ``--seeds`` RANSAC seeds; logs ``ROOT/alpha_<a>.log``). Prints the
successes at 10 px per alpha, seed and flight. Never reads either test set.

``trained``: the trained network, a ``.pt`` or the pretraining stage's training checkpoint
(``models/pretrain/xfeat_thermal.ckpt`` holds the trained weights; the stage's ``.pt`` is
already interpolated when ``weight_interpolation`` < 1). The README's "Weight interpolation,
judged at other hours" gives the run (logs in ``runs/weight_interpolation/``), and "At the haze
extremes" the haze flights' (``runs/haze_validation/``).
"""

from __future__ import annotations

import argparse
import copy
import json
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import torch
from torch import nn

from xspec.data.generate import FILE_NAMES, generate_test_set
from xspec.data.hdf5 import check_image_file
from xspec.model.io import load_model, model_from_checkpoint, save_weights
from xspec.model.xfeat import XFeatBackbone
from xspec.params import FlightParams, load_params
from xspec.training.interpolation import initial_weights, interpolate_weights

SEED = 2  # synthesize.seed is 0, second_test.seed 1
# Hours between the training flights' (8, 12.5, 15.5, 19.3, 22.5) and apart from the test sets'
# (10, 17.5; 7, 16.5).
FLIGHTS = [
    FlightParams(name="v01_morning9", hour=9.0, split="test", pairs=24, haze=0.12),
    FlightParams(name="v02_noon13", hour=13.5, split="test", pairs=24, haze=0.10),
    FlightParams(name="v03_evening18", hour=18.3, split="test", pairs=24, haze=0.15),
    FlightParams(name="v04_night21", hour=21.0, split="test", pairs=24, haze=0.10),
]
# The haze extremes that the flights of params.yaml span (0.05 and 0.25), which FLIGHTS
# (0.10-0.15) lacks, at hours no other flight has (runs/haze_validation/decision_rule.txt).
HAZE_FLIGHTS = [
    FlightParams(name="v05_dawn6", hour=6.0, split="test", pairs=24, haze=0.25),
    FlightParams(name="v06_morning11", hour=11.0, split="test", pairs=24, haze=0.05),
    FlightParams(name="v07_afternoon16", hour=16.0, split="test", pairs=24, haze=0.05),
    FlightParams(name="v08_dusk20", hour=20.0, split="test", pairs=24, haze=0.25),
]
# A diagnostic, not a validation set for choices: the second test set's late-afternoon conditions
# (second_test.flights in params.yaml) with this seed's scenes, to tell whether a deficit on that
# flight belongs to the condition or to its 24 scenes.
SECOND_CONDITIONS = [
    FlightParams(name="v09_lateafternoon16h30", hour=16.5, split="test", pairs=48, haze=0.05),
]
FLIGHT_SETS = {"hours": FLIGHTS, "haze": HAZE_FLIGHTS, "second_conditions": SECOND_CONDITIONS}
CONSENSUS = Path(__file__).resolve().parent / "consensus_variants.py"
PAIR_LINE = re.compile(r"^(\S+)_\d{5} paper=(\S+)$")


def render(root: Path, params_path: str, flight_set: str = "hours") -> Path:
    """The validation set of ``FLIGHT_SETS[flight_set]`` and a split manifest whose ``val`` is
    all of it."""
    synth = load_params(params_path).synthesize
    data = root / f"val{flight_set}"  # valhours, valhaze, valsecond_conditions
    if not (data / FILE_NAMES["test_images"]).is_file():
        generate_test_set(SEED, synth.height, synth.width, FLIGHT_SETS[flight_set], data)
    images, labels = data / FILE_NAMES["test_images"], data / FILE_NAMES["test_labels"]
    subset = {"images": str(images), "labels": str(labels), "keys": list(check_image_file(images))}
    split = data.with_name(f"split_{data.name}.json")
    split.write_text(json.dumps({"source": "synthetic", "train": subset, "val": subset,
                                 "test": subset}))  # fmt: skip
    return split


def trained_network(path: str, average: bool = False) -> nn.Module:
    """The network of a weights file, or of this project's own training checkpoint (which
    :func:`load_model` refuses, as it is for resuming; read here with ``weights_only=True``, as
    everywhere). ``average``: the checkpoint's weight average (``train.average_from``) instead
    of its last weights."""
    if not path.endswith(".ckpt"):
        if average:
            sys.exit(f"{path}: --average needs the training checkpoint (.ckpt)")
        return load_model(path)
    ckpt = torch.load(path, weights_only=True)
    if average:
        if ckpt.get("average") is None:
            sys.exit(f"{path}: the run kept no weight average (train.average_from was null)")
        prefix = "module."
        averaged = {k[len(prefix) :]: v for k, v in ckpt["average"].items() if k.startswith(prefix)}
        ckpt = {"config": ckpt["config"], "model": averaged}
    return model_from_checkpoint(ckpt, name=path)


def successes(log: Path, px: float) -> dict[str, list[int]]:
    """flight -> successes at ``px`` per seed, from a consensus_variants log."""
    out: dict[str, list[int]] = defaultdict(list)
    for line in log.read_text().splitlines():
        m = PAIR_LINE.match(line)
        if not m:
            continue
        hits = [e != "F" and float(e) < px for e in m.group(2).split("/")]
        counts = out[m.group(1)] or [0] * len(hits)
        out[m.group(1)] = [c + h for c, h in zip(counts, hits, strict=True)]
    return dict(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trained", help="the trained network (.pt, or the pretraining .ckpt)")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--root", default="/tmp/weight_interpolation")
    ap.add_argument("--alphas", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--success", type=float, default=10.0, help="px")
    ap.add_argument(
        "--average", action="store_true", help="the checkpoint's weight average (average_from)"
    )
    ap.add_argument(
        "--flights", choices=sorted(FLIGHT_SETS), default="hours",
        help="the validation flights: FLIGHTS (hours), HAZE_FLIGHTS (haze) or the diagnostic "
        "SECOND_CONDITIONS (second_conditions)",
    )  # fmt: skip
    args = ap.parse_args()
    flights_judged = FLIGHT_SETS[args.flights]

    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    split = render(root, args.params, args.flights)
    trained = trained_network(args.trained, args.average)
    if not isinstance(trained, XFeatBackbone):
        sys.exit(f"{args.trained}: not an XFeat network; theta_0 here is XFeat's packaged weights")
    packaged = initial_weights(XFeatBackbone(pretrained=True))
    rows = []
    for alpha in args.alphas:
        net = copy.deepcopy(trained)
        interpolate_weights(net, packaged, alpha)
        weights, log = root / f"alpha_{alpha:g}.pt", root / f"alpha_{alpha:g}.log"
        save_weights(weights, net)
        cmd = [sys.executable, str(CONSENSUS), str(weights), "--params", args.params,
               "--split", str(split), "--pairs", str(sum(f.pairs for f in flights_judged)),
               "--variants", "paper", "--seeds", str(args.seeds),
               "--success", str(args.success)]  # fmt: skip
        with log.open("w") as f:
            subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True)
        flights = successes(log, args.success)
        total = [sum(c) for c in zip(*flights.values(), strict=True)]
        rows.append((alpha, total, flights))
        print(f"alpha {alpha:g}: {total} (mean {sum(total) / len(total):.1f})", flush=True)
    pairs = sum(f.pairs for f in flights_judged)
    print(f"\nsuccesses at {args.success:g} px of {pairs} per RANSAC seed")
    names = sorted(rows[0][2])
    print("| alpha | " + " | ".join(names) + " | all | mean |")
    print("| --- " * (len(names) + 3) + "|")
    for alpha, total, flights in rows:
        cells = " | ".join(", ".join(map(str, flights[n])) for n in names)
        print(f"| {alpha:g} | {cells} | {', '.join(map(str, total))} | "
              f"{sum(total) / len(total):.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
