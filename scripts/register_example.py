"""The README's `xspec register` example on one embedded test pair, in one command.

    python scripts/register_example.py            # from the repository root, after `dvc repro`

Takes evaluation protocol pair ``--index`` (the unwarped thermal image and the visible image
warped by that pair's seeded ground-truth homography, exactly as ``evaluate`` sees it), writes
them as 8-bit PNG files, runs ``xspec register`` with each method, and compares every estimate
with the ground truth (ACE, mean corner error in pixels). Everything lands in ``--out``:
``thermal.png``, ``visible.png``, ``truth.json``, one folder per run with ``homography.json``,
``overlay.png`` and ``matches.png``, and ``summary.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from xspec.cli import main as xspec
from xspec.data.split import read_split
from xspec.evaluation.protocol import protocol_pairs
from xspec.geometry import mean_corner_error
from xspec.methods.base import to_uint8
from xspec.params import load_params

RUNS = (  # (folder, --method, --pipeline, further options)
    ("sift", "sift", "classical", ()),
    ("transfer_weighted", "models/finetune/transfer.pt", "weighted", ()),
    ("transfer_classical", "models/finetune/transfer.pt", "classical", ()),
    # the best of ours in the committed study, as the study runs it
    ("xfeat_thermal_weighted", "models/pretrain/xfeat_thermal.pt", "weighted",
     ("--rotation-search",)),
)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", default="data/split.json")
    parser.add_argument("--index", type=int, default=0, help="protocol pair (test key order)")
    parser.add_argument("--out", default="reports/register_example")
    args = parser.parse_args(argv)

    missing = sorted({m for _, m, _, _ in RUNS if m.endswith(".pt") and not Path(m).is_file()})
    if missing:  # before anything is written: a failed run must not leave an old result standing
        print(f"error: {', '.join(missing)} not found: run `dvc repro` first", file=sys.stderr)
        return 2
    params = load_params(args.params).evaluate
    pairs = protocol_pairs(read_split(args.split).test, params)
    pair = next(itertools.islice(pairs, args.index, None))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    thermal, visible = out / "thermal.png", out / "visible.png"
    cv2.imwrite(str(thermal), to_uint8(pair.source))
    cv2.imwrite(str(visible), to_uint8(pair.target))
    truth = {"pair": pair.key, "index": args.index, "H": pair.homography.tolist()}
    (out / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")

    summary = {"pair": pair.key, "runs": {}}
    for folder, method, pipeline, options in RUNS:
        command = [
            "register", str(thermal), str(visible), "--method", method, "--pipeline", pipeline,
            *options, "--params", args.params, "--out", str(out / folder),
        ]  # fmt: skip
        result = out / folder / "homography.json"
        result.unlink(missing_ok=True)  # so that a run that writes nothing is not read as one
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr):
            code = xspec(command)
        if not result.is_file():
            print(f"error: xspec {' '.join(command)}: {stderr.getvalue().strip()}", file=sys.stderr)
            return 2
        record = json.loads(result.read_text())
        ace = math.inf
        if record["H"] is not None:
            h = torch.tensor([record["H"]], dtype=torch.float64)
            gt = torch.from_numpy(np.asarray(pair.homography))[None]
            ace = float(mean_corner_error(h, gt, pair.source.shape)[0])
        summary["runs"][folder] = {
            "command": "xspec " + " ".join(command),
            "exit_code": code,
            "ace_px": ace if math.isfinite(ace) else None,
            "n_matches": record["n_matches"],
            "n_inliers": record["n_inliers"],
            "warning": record["warning"],
            "stderr": stderr.getvalue().strip(),
        }
        print(
            f"{folder:20s} exit {code}  ACE {ace:9.2f} px  "
            f"{record['n_inliers']}/{record['n_matches']} inliers  {record['warning']}"
        )
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
