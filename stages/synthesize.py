"""DVC stage `synthesize`: render the embedded cross-spectral dataset (data.source: synthetic)."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from xspec.errors import reports_user_errors
from xspec.params import load_params


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", required=True, help="output folder of the four HDF5 files")
    args = parser.parse_args(argv)
    params = load_params(args.params)
    out = Path(args.out)
    if params.data.source != "synthetic":
        # The stage stays in the graph; with real data it only leaves a note, no images.
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        (out / "NOT_GENERATED.txt").write_text(
            f"data.source is {params.data.source!r}: the study reads the files named in "
            "params.yaml `data`, nothing synthetic was generated.\n"
        )
        print(f"data.source is {params.data.source!r}: nothing to synthesize")
        return 0
    from xspec.data.generate import generate_dataset

    counts = generate_dataset(params.synthesize, out)
    print(
        f"wrote {counts['train_pairs']} training and {counts['test_pairs']} test pairs to {out} "
        f"({counts['bytes'] / 2**20:.0f} MiB)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
