"""dvclive logs of a run: the losses of every step, the validation record of every epoch.

Only rank 0 logs; on other ranks a :class:`TrainLog` does nothing. A resumed run first drops the
rows logged after its checkpoint, so no step appears twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from torch import Tensor

from xspec.params import TrainParams
from xspec.training.checkpoint import TrainState


def truncate_live_logs(live_dir: Path, step: int) -> None:
    """Drop dvclive rows logged at or after ``step``, so a resumed run does not repeat steps."""
    for tsv in (live_dir / "plots").glob("**/*.tsv"):
        lines = tsv.read_text().splitlines()
        kept = [lines[0]] + [ln for ln in lines[1:] if int(ln.split("\t")[0]) < step]
        tsv.write_text("\n".join(kept) + "\n")


class TrainLog:
    """The dvclive folder ``live_dir`` of one run (``enabled`` False: no logging at all).

    A fresh run (``state`` at epoch 0) starts the logs and records ``params``; a resumed one
    continues them at ``state.step``.
    """

    def __init__(
        self, live_dir: Path, state: TrainState, params: TrainParams, enabled: bool = True
    ) -> None:
        self.live = None
        if not enabled:
            return
        from dvclive import Live

        resume = state.epoch > 0
        if resume:
            truncate_live_logs(live_dir, state.step)
        self.live = Live(str(live_dir), resume=resume, save_dvc_exp=False, dvcyaml=None)
        self.live.step = state.step
        if not resume:
            self.live.log_params(params.model_dump())

    def step(self, losses: Mapping[str, Tensor]) -> None:
        """The losses of one optimiser step, then on to the next step."""
        if self.live is None:
            return
        for name, value in losses.items():
            self.live.log_metric(f"train/{name}", float(value.detach()))
        self.live.next_step()

    def epoch(self, record: Mapping[str, float], step: int) -> None:
        """Validation numbers of one epoch, logged (and printed) at the step that ended it."""
        if self.live is None:
            return
        self.live.step = max(step, 0)
        for name, value in record.items():
            self.live.log_metric(name, value)
        self.live.make_summary()
        print("  ".join(f"{k} {v:.4g}" for k, v in record.items()))

    def set_step(self, step: int) -> None:
        """Continue the per-step logs at ``step`` (after an epoch's record)."""
        if self.live is not None:
            self.live.step = step

    def end(self) -> None:
        if self.live is not None:
            self.live.end()
