"""Does teaching XFeat thermal gain from more rendered training pairs? One held-out validation
set for both arms, so that their curves compare.

    python scripts/more_data_experiment.py --root /tmp/more_data [--pairs 96] [--run]

Renders the embedded default with ``--pairs`` pairs per training flight (96: 480 pairs, three
times the default's 32) into ``ROOT/data/synthetic``. A pair's seed depends on its flight and
index alone (:func:`xspec.data.generate.pair_seed`), so the first 32 pairs of each flight are
the default's own, byte for byte. Then it writes two split manifests that share one validation
set ``V``: the validation keys of the larger split (its own seeded 80/20 split) whose index is 32
or more, so that neither arm trained on them:

- ``splitA.json``: the default split's 128 training keys (``--default-split``), val ``V``;
- ``splitB.json``: the larger split's training keys, val ``V``.

With ``--run`` it trains both arms with the study's recipe for ``pretrain@xfeat_thermal``
(:data:`RECIPE`) through ``scripts/xfeat_recipe.py`` (working directory ``ROOT``, so the runs
land in ``ROOT/runs/recipe/data<train pairs>_V<validation pairs>``); without it, it prints the
two commands. Never reads the test set. The runs kept in ``runs/recipe/`` (README, "The XFeat
backbone") are ``data128_V60`` (300 steps) and ``data384_V60`` (``--steps 600``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import yaml

from xspec.data.generate import generate_dataset
from xspec.data.split import build_split, read_split, write_split
from xspec.params import validate_params

DEFAULT_PAIRS = 32  # synthesize.flights[*].pairs of the default training flights
# The evaluation of the study's XFeat methods (rotation search, XFeat-like classical keypoints)
# and the study's training recipe for pretrain@xfeat_thermal, as scripts/xfeat_recipe.py flags.
EVALUATION = "--rotation-search --top-k 4096 --nms-radius 2 --reliability"
RECIPE = (
    "--desc dual_softmax --det 0 --lr 3e-4 --freeze-bn --rotation 0.785 --eval-every 150 "
    + EVALUATION
)
SCRIPT = Path(__file__).resolve().parent / "xfeat_recipe.py"


def index(key: str) -> int:
    """The pair index of a key ``<flight>_<index:05d>``."""
    return int(key.rsplit("_", 1)[1])


def run_name(train_pairs: int, val_pairs: int) -> str:
    """The recipe run's name, e.g. ``data128_V60``."""
    return f"data{train_pairs}_V{val_pairs}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", required=True, type=Path)
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--default-split", default="data/split.json")
    ap.add_argument("--pairs", type=int, default=96, help="pairs per training flight")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--run", action="store_true")
    args = ap.parse_args()

    default = read_split(args.default_split)
    raw = yaml.safe_load(Path(args.params).read_text())
    for flight in raw["synthesize"]["flights"]:
        if flight["split"] == "train":
            flight["pairs"] = args.pairs
    args.root.mkdir(parents=True, exist_ok=True)
    os.chdir(args.root)  # the data paths of params and manifests are relative to ROOT
    Path("params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    params = validate_params(raw, "params.yaml")
    if not Path("data/synthetic").exists():
        generate_dataset(params.synthesize, "data/synthetic")

    more = build_split(params.data, params.split)
    held_out = [k for k in more.val.keys if index(k) >= DEFAULT_PAIRS]
    if set(held_out) & set(default.train.keys):
        raise SystemExit(f"{args.default_split}: its training keys overlap the held-out set")
    arms = {"A": default.train.keys, "B": more.train.keys}
    for arm, train_keys in arms.items():
        split = replace(
            more, train=replace(more.train, keys=train_keys), val=replace(more.val, keys=held_out)
        )
        write_split(split, f"split{arm}.json")
    print(json.dumps({arm: len(k) for arm, k in arms.items()} | {"validation": len(held_out)}))

    for arm, train_keys in arms.items():
        name = run_name(len(train_keys), len(held_out))
        cmd = (
            f"{sys.executable} {SCRIPT} --name {name} --split split{arm}.json "
            f"--steps {args.steps} --val-pairs {len(held_out)} {RECIPE}"
        )
        if args.run:
            subprocess.run(cmd.split(), check=True)
        else:
            print(f"(cd {args.root} && {cmd})")


if __name__ == "__main__":
    main()
