"""Where the evaluate stages' time went, in two results databases, method by method.

    python benchmarks/study_timing.py BEFORE.duckdb AFTER.duckdb

Each registration row holds the seconds its method took for the features of the pair's two images
(``seconds_features``, the same on each of the method's pipelines) and for the pipeline
(``seconds_registration``). This sums them per method in both databases, e.g. the committed
``reports/results.duckdb`` of two commits (``git show REV:reports/results.duckdb > before.duckdb``),
and prints the differences: the measured counterpart of what ``benchmarks/speed.py`` section 5
predicts. Process start-up and model loading are not in the rows. Measures and prints; asserts
nothing.
"""

from __future__ import annotations

import argparse

import duckdb

PER_METHOD = """
with features as (  -- one value per pair: each of the method's pipeline rows repeats it
    select method, sum(seconds) as features
    from (select method, pair, any_value(seconds_features) as seconds
          from registration group by method, pair)
    group by method
)
select method, any_value(f.features),
       coalesce(sum(seconds_registration) filter (where pipeline = 'classical'), 0),
       coalesce(sum(seconds_registration) filter (where pipeline = 'weighted'), 0)
from registration join features f using (method)
group by method order by method
"""


def seconds(path: str) -> dict[str, tuple[float, float, float]]:
    """{method: (features, classical, weighted) seconds summed over the test pairs}."""
    with duckdb.connect(path, read_only=True) as db:
        return {m: (f, c, w) for m, f, c, w in db.sql(PER_METHOD).fetchall()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    args = parser.parse_args()
    before, after = seconds(args.before), seconds(args.after)
    parts = ("features", "classical", "weighted")
    print(f"{'method':<20}" + "".join(f"{p + ' s':>26}" for p in parts))
    print(f"{'':<20}" + f"{'before -> after':>26}" * 3)
    totals = [[0.0, 0.0] for _ in parts]
    for method in sorted(before.keys() & after.keys()):
        cells = []
        for i, (b, a) in enumerate(zip(before[method], after[method], strict=True)):
            totals[i][0] += b
            totals[i][1] += a
            cells.append(f"{b:8.1f} -> {a:6.1f} ({a - b:+6.1f})")
        print(f"{method:<20}" + "".join(f"{c:>26}" for c in cells))
    print(
        f"{'all methods':<20}"
        + "".join(f"{b:8.1f} -> {a:6.1f} ({a - b:+6.1f})".rjust(26) for b, a in totals)
    )
    saved = sum(b - a for b, a in totals)
    print(f"saved in all: {saved:.1f} s")
    only = sorted(before.keys() ^ after.keys())
    if only:
        print(f"in one database only (not compared): {', '.join(only)}")


if __name__ == "__main__":
    main()
