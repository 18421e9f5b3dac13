"""DVC stage `finetune@<variant>`: task-oriented fine-tuning of a pretrained network, resumably.

Writes the best epoch's weights (by validation registration success, the pretrained network
included) and their numbers as DVC metrics. With `finetune.train.processes > 1` the script
relaunches itself under torchrun (DDP).
"""

from __future__ import annotations

import argparse
import json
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
    parser.add_argument("--init", required=True, help="the pretrained network's weights")
    parser.add_argument("--split", required=True, help="the split manifest (JSON)")
    parser.add_argument("--checkpoint", required=True, help="resumable checkpoint (persisted)")
    parser.add_argument("--out", required=True, help="the best epoch's weights")
    parser.add_argument("--live", required=True, help="dvclive folder")
    parser.add_argument("--metrics", required=True, help="JSON of the best epoch's numbers")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    pick(params.finetune.variants, args.variant, "finetune.variants", args.params)
    from xspec.training.distributed import relaunch_with_torchrun

    if relaunch_with_torchrun(params.finetune.train.processes, __file__, argv):
        return 0

    from xspec.data.split import read_split
    from xspec.model.io import load_model
    from xspec.training.finetune import finetune

    init = Path(args.init)
    load_model(init)  # a missing or broken checkpoint fails here, naming the file
    split = read_split(args.split)
    out = Path(args.out)
    _, result = finetune(
        params, args.variant, init, split, Path(args.checkpoint), Path(args.live), out
    )
    if int(os.environ.get("RANK", "0")) == 0:
        # The epoch whose weights fit kept: the best success, the latest of equals.
        best = max(reversed(result.history), key=lambda r: r.get("val/success", -1.0))
        Path(args.metrics).parent.mkdir(parents=True, exist_ok=True)
        Path(args.metrics).write_text(json.dumps({"best": best}, indent=1) + "\n")
        print(
            f"finetune@{args.variant}: {result.epochs} epochs; best epoch {best['epoch']:.0f}, "
            f"val success {best['val/success']:.3f}: {out}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
