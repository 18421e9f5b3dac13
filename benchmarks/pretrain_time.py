"""Wall time of a short pretraining per variant, start-up included, as the study's stage runs it.

    python benchmarks/pretrain_time.py [--epochs 2] [--variants xfeat_thermal multipoint_w]

Runs ``stages/pretrain.py`` for each variant with the params' settings but ``--epochs`` epochs,
on the split of the last ``dvc repro`` (``data/split.json``), into a temporary folder, and prints
the seconds. To compare two versions of the code, run it in a checkout of each, alternating
(old, new, new, old), since this VM's speed moves by 10-20 % between minutes. Measures and
prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", default="data/split.json")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=["xfeat_thermal", "multipoint_w"])
    args = parser.parse_args()
    params = yaml.safe_load(Path(args.params).read_text())
    params["pretrain"]["train"]["epochs"] = args.epochs
    for variant in params["pretrain"]["variants"].values():
        variant.get("train", {}).pop("epochs", None)
    with tempfile.TemporaryDirectory() as tmp:
        short = Path(tmp) / "params.yaml"
        short.write_text(yaml.safe_dump(params, sort_keys=False))
        for name in args.variants:
            out = Path(tmp) / name
            start = time.perf_counter()
            subprocess.run(
                [sys.executable, "stages/pretrain.py", "--params", str(short), "--variant", name,
                 "--split", args.split, "--checkpoint", f"{out}.ckpt", "--out", f"{out}.pt",
                 "--live", f"{out}_live"],
                check=True, capture_output=True,
            )  # fmt: skip
            print(f"{name}: {args.epochs} epochs in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
