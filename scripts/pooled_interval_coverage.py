"""The coverage of the pooled comparison's bootstrap interval, and the size of its exact test,
by simulation at the study's sizes.

Model (one scenario): each test pair has a difficulty z_i ~ N(0, 1) and its own method effect
u_i ~ N(0, 1); a training of the reference succeeds on it with probability
sigmoid(mu + sigma z_i), a training of the method with sigmoid(mu + delta + sigma z_i + tau u_i),
every training independently (what differs between trainings is their seed). The true pooled
difference is E[p_method - p_reference] over pairs (from 2 million pairs). A simulated study
draws n pairs, K trainings of the method and K_ref of the reference, and computes
:func:`xspec.report.pooled_tests.pooled_difference`; coverage is the share of studies whose
interval holds the true difference, size the share with p < 0.05 when delta = tau = 0.

    python scripts/pooled_interval_coverage.py [--studies 400] [--draws 2000] [--pairs 48 480]
        [--null-only]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from xspec.report.pooled_tests import pooled_difference  # noqa: E402


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def true_difference(mu: float, sigma: float, delta: float, tau: float, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    z, u = rng.standard_normal((2, 2_000_000))
    return float((_sigmoid(mu + delta + sigma * z + tau * u) - _sigmoid(mu + sigma * z)).mean())


def simulate(
    pairs: int,
    trainings: int,
    reference_trainings: int,
    mu: float,
    sigma: float,
    delta: float,
    tau: float,
    studies: int,
    draws: int,
    seed: int,
) -> tuple[float, float, float]:
    """(coverage of the interval, share of p < 0.05, mean interval half-width)."""
    truth = true_difference(mu, sigma, delta, tau)
    rng = np.random.default_rng(seed)
    covered = rejected = 0
    widths = []
    for study in range(studies):
        z, u = rng.standard_normal((2, pairs))
        p_ref = _sigmoid(mu + sigma * z)
        p_method = _sigmoid(mu + delta + sigma * z + tau * u)
        method = rng.random((trainings, pairs)) < p_method
        reference = rng.random((reference_trainings, pairs)) < p_ref
        d = pooled_difference(method, reference, draws=draws, seed=study)
        covered += d.low <= truth <= d.high
        rejected += d.p < 0.05
        widths.append((d.high - d.low) / 2)
    return covered / studies, rejected / studies, float(np.mean(widths))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--studies", type=int, default=400)
    parser.add_argument("--draws", type=int, default=2000)
    parser.add_argument("--pairs", type=int, nargs="+", default=[48, 480])
    parser.add_argument(
        "--null-only", action="store_true", help="only the regimes without a method effect"
    )
    args = parser.parse_args()
    print(f"{args.studies} simulated studies per row, {args.draws} bootstrap draws each")
    print("pairs  K  K_ref   mu  sigma  delta  tau   coverage  p<0.05  half-width")
    scenarios = [
        # (mu, sigma, delta, tau): the study's regime is about 2/3 success with strong pair
        # effects (mu 1, sigma 2); tau 0.5 adds pair-specific method effects.
        (1.0, 2.0, 0.0, 0.0),
        (1.0, 2.0, 0.0, 0.5),
        (1.0, 2.0, 0.3, 0.5),
        (1.0, 3.0, 0.0, 0.0),
        (-2.0, 2.0, 0.0, 0.0),
        (3.0, 1.0, 0.0, 0.0),
    ]
    if args.null_only:
        scenarios = [s for s in scenarios if s[2] == 0.0 and s[3] == 0.0]
    for pairs, (k, k_ref) in itertools.product(args.pairs, ((3, 1), (3, 3), (1, 1))):
        for mu, sigma, delta, tau in scenarios:
            cov, rej, half = simulate(
                pairs, k, k_ref, mu, sigma, delta, tau, args.studies, args.draws, seed=1
            )
            print(
                f"{pairs:5d} {k:2d} {k_ref:5d} {mu:5.1f} {sigma:6.1f} {delta:6.1f} {tau:4.1f}"
                f"   {cov:8.3f}  {rej:6.3f}  {half:10.3f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
