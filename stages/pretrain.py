"""DVC stage `pretrain@<variant>`: train MultiPoint (or MultiPoint-W) from scratch, resumably.

With `pretrain.train.processes > 1` the script relaunches itself under torchrun (DDP).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from xspec.errors import reports_user_errors
from xspec.params import load_params, pick


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--variant", required=True)
    parser.add_argument("--split", required=True, help="the split manifest (JSON)")
    parser.add_argument("--checkpoint", required=True, help="resumable checkpoint (persisted)")
    parser.add_argument("--out", required=True, help="the trained network's weights")
    parser.add_argument("--live", required=True, help="dvclive folder")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    pick(params.pretrain.variants, args.variant, "pretrain.variants", args.params)
    from xspec.training.distributed import relaunch_with_torchrun

    if relaunch_with_torchrun(params.pretrain.train.processes, __file__, argv):
        return 0

    from xspec.data.split import read_split
    from xspec.model.io import save_weights
    from xspec.training.pretrain import pretrain

    split = read_split(args.split)
    model, result = pretrain(params, args.variant, split, Path(args.checkpoint), Path(args.live))
    if int(os.environ.get("RANK", "0")) == 0:
        save_weights(args.out, model.cpu())
        print(f"pretrain@{args.variant}: {result.epochs} epochs, {result.steps} steps: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
