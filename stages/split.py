"""DVC stage `split`: check the data files and split the training pairs into train / val."""

from __future__ import annotations

import argparse
import sys

from xspec.errors import reports_user_errors
from xspec.params import load_params


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", required=True, help="the split manifest (JSON)")
    parser.add_argument("--figure", required=True, help="PNG of example training pairs")
    args = parser.parse_args(argv)
    params = load_params(args.params)

    from xspec.data.hdf5 import iter_pairs, read_labels
    from xspec.data.split import build_split, write_split
    from xspec.report.dataset_figure import plot_example_pairs

    split = build_split(params.data, params.split, params.augment.crop, params.test_side_multiple())
    write_split(split, args.out)
    print(
        f"{len(split.train.keys)} train, {len(split.val.keys)} val, "
        f"{len(split.test.keys)} test pairs -> {args.out}"
    )
    # Spread the examples over the training set, so several flights appear.
    keys = split.train.keys
    n = min(params.split.example_pairs, len(keys))
    chosen = [keys[round(i * (len(keys) - 1) / max(n - 1, 1))] for i in range(n)]
    labels = read_labels(split.train.labels, chosen)
    examples = [(p, labels[p.key]) for p in iter_pairs(split.train.images, chosen)]
    plot_example_pairs(examples, args.figure, title=f"training pairs ({params.data.source})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
