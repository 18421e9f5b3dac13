"""The resumable checkpoint: model, optimiser, loop state and RNG states, written atomically.

A checkpoint belongs to one run, named by the :func:`fingerprint` of what defines it; a
checkpoint of another run is not resumed. It also holds the weights kept so far (the best epoch
by the validation's monitor), the running weight average (``TrainParams.average_from``) and
every logged number, so a resumed run rebuilds its logs and writes the kept weights only when it
finishes, and a finished one just writes its outputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from xspec.training.distributed import unwrap


@dataclass
class TrainState:
    """What a resumed run needs besides model and optimiser."""

    epoch: int = 0  # epochs completed
    step: int = 0  # optimiser steps completed
    best: float | None = None  # best monitored value so far (see early_stopping)
    bad_epochs: int = 0  # epochs since it last improved
    finished: bool = False
    history: list[dict[str, float]] = field(default_factory=list)  # validation record per epoch
    history_steps: list[int] = field(default_factory=list)  # the step each record was logged at
    steps: list[dict[str, float]] = field(default_factory=list)  # the losses of every step


@dataclass
class Resumed:
    """What :func:`try_resume` restored: the loop state, the kept weights and the weight
    average's state dict (each None if none)."""

    state: TrainState
    best: dict[str, torch.Tensor] | None
    average: dict[str, torch.Tensor] | None = None


def fingerprint(config: Mapping[str, Any]) -> str:
    """A hash of what defines a run; a checkpoint from another run is not resumed."""
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()


def _rng_states() -> dict[str, Any]:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),  # noqa: NPY002 - libraries may draw from it
        "python": random.getstate(),
    }


def _set_rng_states(states: Mapping[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])  # noqa: NPY002
    random.setstate(states["python"])


def save_checkpoint(
    path: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    state: TrainState,
    run: str,
    best: Mapping[str, torch.Tensor] | None = None,
    average: Mapping[str, torch.Tensor] | None = None,
) -> None:
    """Write the resumable checkpoint of run ``run`` atomically (temp file + rename), with the
    kept weights ``best`` and the weight average ``average`` (state dicts) if any.

    Its ``config`` is the network's (``model.config``), so :func:`xspec.model.io.load_model`
    reads the checkpoint as a model too.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    net = unwrap(model)
    torch.save(
        {
            "config": dict(net.config),
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "state": state.__dict__,
            "rng": _rng_states(),
            "run": run,
            "best": None if best is None else dict(best),
            "average": None if average is None else dict(average),
        },
        tmp,
    )
    os.replace(tmp, path)


def try_resume(
    path: Path, model: nn.Module, optimizer: torch.optim.Optimizer, run: str
) -> Resumed | None:
    """Load a checkpoint of run ``run`` (finished or not) into model, optimiser and the RNGs;
    None (nothing loaded) for a missing, unreadable or foreign checkpoint."""
    if not path.is_file():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:  # a torn or foreign file: say so, start afresh
        print(f"ignoring unreadable checkpoint {path}: {err}")
        return None
    if ckpt.get("run") != run:
        return None
    state = TrainState(**ckpt["state"])
    unwrap(model).load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    _set_rng_states(ckpt["rng"])
    return Resumed(state, ckpt.get("best"), ckpt.get("average"))
