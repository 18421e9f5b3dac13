"""Flights: the conditions shared by all pairs of one flight, and the seed of each pair."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FlightConditions:
    """Conditions shared by all pairs of one flight.

    ``hour`` is local solar time in [0, 24); it sets the sun position (shading, shadows) and the
    material temperatures. ``haze`` in [0, 1] veils the visible image.
    """

    name: str
    hour: float
    split: str
    pairs: int
    haze: float = 0.1

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("FlightConditions.name must be a non-empty string")
        if not 0.0 <= self.hour < 24.0:
            raise ValueError(f"FlightConditions {self.name!r}: hour={self.hour} not in [0, 24)")
        if self.split not in ("train", "test"):
            raise ValueError(
                f"FlightConditions {self.name!r}: split={self.split!r} must be 'train' or 'test'"
            )
        if self.pairs < 0:
            raise ValueError(f"FlightConditions {self.name!r}: pairs={self.pairs} must be >= 0")
        if not 0.0 <= self.haze <= 1.0:
            raise ValueError(f"FlightConditions {self.name!r}: haze={self.haze} not in [0, 1]")


def pair_seed(seed: int, flight_name: str, index: int) -> int:
    """Seed of pair ``index`` of a flight from (seed, name, index) via SeedSequence.

    Unlike the salted ``hash()``, this is the same in every process.
    """
    name = list(flight_name.encode("utf-8"))
    state = np.random.SeedSequence([seed, index, len(name), *name]).generate_state(2, np.uint32)
    return int(state[0]) << 32 | int(state[1])
