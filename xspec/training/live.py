"""dvclive logs of a run: the losses of every step, the validation record of every epoch.

Only rank 0 logs; on other ranks a :class:`TrainLog` does nothing. A resumed run rebuilds the
logs from its checkpoint (every step's losses and every epoch's record are in the
:class:`~xspec.training.checkpoint.TrainState`) before it goes on: DVC deletes a stage's
outputs before it reruns it, so the logs of the interrupted run may be gone, and a resumed run's
plots equal an uninterrupted run's.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from torch import Tensor

from xspec.params import TrainParams
from xspec.training.checkpoint import TrainState


class TrainLog:
    """The dvclive folder ``live_dir`` of one run (``enabled`` False: no logging at all).

    It starts the logs and records ``params``; for a resumed ``state`` it then replays the
    state's history up to ``state.step``.
    """

    def __init__(
        self, live_dir: Path, state: TrainState, params: TrainParams, enabled: bool = True
    ) -> None:
        self.live = None
        if not enabled:
            return
        from dvclive import Live

        self.live = Live(str(live_dir), resume=False, save_dvc_exp=False, dvcyaml=None)
        self.live.log_params(params.model_dump())
        self._replay(state)

    def _replay(self, state: TrainState) -> None:
        """Log the history of ``state`` in the order the run logged it: the untrained network's
        record first, then each step's losses, each epoch's record after its last step."""
        records = list(zip(state.history_steps, state.history, strict=True))
        if records and records[0][1].get("epoch") == 0:
            self.epoch(records.pop(0)[1], step=0, echo=False)
        for step, losses in enumerate(state.steps):
            self.live.step = step
            for name, value in losses.items():
                self.live.log_metric(f"train/{name}", value)
            while records and records[0][0] == step:
                self.epoch(records.pop(0)[1], step=step, echo=False)
        self.live.step = state.step

    def step(self, losses: Mapping[str, Tensor]) -> dict[str, float]:
        """The losses of one optimiser step, then on to the next step; returns them as floats."""
        values = {name: float(value.detach()) for name, value in losses.items()}
        if self.live is None:
            return values
        for name, value in values.items():
            self.live.log_metric(f"train/{name}", value)
        self.live.next_step()
        return values

    def epoch(self, record: Mapping[str, float], step: int, echo: bool = True) -> None:
        """Validation numbers of one epoch, logged (and printed) at the step that ended it."""
        if self.live is None:
            return
        self.live.step = max(step, 0)
        for name, value in record.items():
            self.live.log_metric(name, value)
        self.live.make_summary()
        if echo:
            print("  ".join(f"{k} {v:.4g}" for k, v in record.items()))

    def set_step(self, step: int) -> None:
        """Continue the per-step logs at ``step`` (after an epoch's record)."""
        if self.live is not None:
            self.live.step = step

    def end(self) -> None:
        if self.live is not None:
            self.live.end()
