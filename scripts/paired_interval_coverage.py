"""Exact coverage of candidate intervals for a paired difference of success rates, at the
study's numbers of test pairs (issue 37: the interval shown must have checked coverage).

    python scripts/paired_interval_coverage.py [--pairs 48 480] [--step 0.02] [--max-discordant 0.5]

For each candidate and n it enumerates every outcome (wins, losses, concordant) and sums the
multinomial probability of those whose interval holds the true difference
(:func:`xspec.report.exact_tests.paired_coverage`), over a lattice of true (p_win, p_loss) with
at most ``--max-discordant`` of the pairs discordant. Prints the minimum and mean coverage and
where the minimum lies. Candidates:

- ``tango``: Tango's score interval, the report's today (``xspec.report.intervals``).
- Newcombe's hybrid score interval (1998, method 10) is not among them: it depends on the
  concordant pairs' split (both succeed / both fail) as well, which this enumeration over
  (wins, losses) does not fix.
- ``bonett_price``: Bonett & Price's adjusted Wald interval (2012, Stat Med 31:1, the
  "Wald + 2" kind): (b + 1, c + 1, n + 2).
- ``conditional``: the exact conditional interval (Clopper–Pearson for wins of the
  discordant pairs, mapped with the observed discordant share).
- ``wald``: the plain Wald interval, for contrast.
"""

from __future__ import annotations

import argparse
import math
import sys

from scipy.stats import beta, norm

from xspec.report.exact_tests import discordance_grid, paired_coverage, tango_interval

Z = float(norm.ppf(0.975))


def bonett_price(b: int, c: int, n: int) -> tuple[float, float]:
    p12, p21 = (b + 1) / (n + 2), (c + 1) / (n + 2)
    d = p12 - p21
    se = math.sqrt(max(p12 + p21 - d * d, 0.0) / (n + 2))
    return max(d - Z * se, -1.0), min(d + Z * se, 1.0)


def conditional(b: int, c: int, n: int) -> tuple[float, float]:
    m = b + c
    if m == 0:
        return 0.0, 0.0
    lo = 0.0 if b == 0 else float(beta.ppf(0.025, b, m - b + 1))
    hi = 1.0 if b == m else float(beta.ppf(0.975, b + 1, m - b))
    share = m / n
    return share * (2 * lo - 1), share * (2 * hi - 1)


def wald(b: int, c: int, n: int) -> tuple[float, float]:
    d = (b - c) / n
    se = math.sqrt(max((b + c) / n - d * d, 0.0) / n)
    return d - Z * se, d + Z * se


CANDIDATES = {
    "tango": tango_interval,
    "bonett_price": bonett_price,
    "conditional": conditional,
    "wald": wald,
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[48, 480])
    parser.add_argument("--step", type=float, default=0.02)
    parser.add_argument("--max-discordant", type=float, default=0.5)
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=CANDIDATES)
    args = parser.parse_args(argv)
    grid = discordance_grid(args.step, args.max_discordant)
    print(f"{len(grid)} grid points (step {args.step}, discordant share <= {args.max_discordant})")
    print(f"{'interval':14s} {'n':>5s} {'minimum':>8s} {'mean':>7s}  worst (p_win, p_loss)")
    for n in args.pairs:
        for name in args.candidates:
            cov = paired_coverage(CANDIDATES[name], n, grid)
            print(f"{name:14s} {n:5d} {cov.minimum:8.3f} {cov.mean:7.3f}  {cov.worst}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
