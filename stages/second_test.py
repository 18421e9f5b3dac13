"""DVC stage `second_test`: render the second, held-out test set and predict on it.

Renders the flights of ``second_test`` with its seed at ``synthesize.height`` x
``synthesize.width`` (the synthesize stage's renderer and writer, the MultiPoint layout, the
same bytes for the same params; synthetic also with ``data.source: multipoint``) to
``<data>/test.hdf5`` and ``test_labels.hdf5``, then runs each method of ``second_test.methods``
over all its pairs with the predict stage's code and the test protocol of ``evaluate``
(``<predictions>/<method>/predictions.h5``; a method that cannot run is recorded "not run").
The ``second_test_score`` stage scores them (``stages/score.py --second-test``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xspec.errors import reports_user_errors
from xspec.params import load_params


@reports_user_errors
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--data", required=True, help="output folder of the two HDF5 files")
    parser.add_argument("--predictions", required=True, help="output folder of <method>/")
    parser.add_argument("--workers", type=int, default=0, help="render processes (0: per CPU)")
    args = parser.parse_args(argv)
    params = load_params(args.params)

    from xspec.data.generate import FILE_NAMES, generate_test_set
    from xspec.data.hdf5 import check_image_file
    from xspec.data.split import Subset
    from xspec.evaluation.runner import predict_method

    second, synth = params.second_test, params.synthesize
    data = Path(args.data)
    counts = generate_test_set(
        second.seed, synth.height, synth.width, second.flights, data, args.workers
    )
    print(f"second test set: {counts['test_pairs']} pairs to {data}")
    images = data / FILE_NAMES["test_images"]
    keys = list(check_image_file(images))
    subset = Subset(str(images), str(data / FILE_NAMES["test_labels"]), keys)
    for name in second.methods:
        spec = params.evaluate.methods[name]
        run = predict_method(name, spec, params.evaluate, subset, Path(args.predictions) / name)
        done = f"not run: {run.not_run}" if run.not_run else f"{run.pairs} pairs -> {run.path}"
        print(f"second_test {name}: {done}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
