"""Early stopping and the kept weights: judging each epoch by one monitored validation number.

A strictly better value resets the patience; an equal one counts as no progress for early
stopping but moves the kept weights to this later epoch. Training is kept unless validation says
it made things worse: with short runs whose validation success is tied (e.g. at 0), the kept
network is the trained one, not the starting point. (The paper's early stopping never triggered;
it used the trained network.)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from xspec.training.checkpoint import TrainState


@dataclass(frozen=True)
class Monitor:
    """The validation number (a key of an epoch's record) that epochs are judged by."""

    name: str = "val/total"
    mode: Literal["min", "max"] = "min"

    def update(self, state: TrainState, record: Mapping[str, float]) -> bool:
        """Judge the epoch of ``record``: update ``state.best`` and ``state.bad_epochs``.

        Returns:
            Whether this epoch's weights are to be kept (better than, or as good as, the best).
        """
        value = record.get(self.name, math.nan)
        better = state.best is None or (
            value < state.best if self.mode == "min" else value > state.best
        )
        keep = better or value == state.best
        if better:
            state.best, state.bad_epochs = value, 0
        else:
            state.bad_epochs += 1
        return keep


def should_stop(state: TrainState, patience: int) -> bool:
    """``patience`` epochs without progress (patience 0: never)."""
    return patience > 0 and state.bad_epochs >= patience
