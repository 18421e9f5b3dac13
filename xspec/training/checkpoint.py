"""The resumable checkpoint: model, optimiser, loop state and RNG states, written atomically.

A checkpoint belongs to one run, named by the :func:`fingerprint` of what defines it: the params
the run reads and the *content* of its inputs (the data files' digests, the initial weights'
digest; :func:`file_digest`, :func:`state_digest`), so a checkpoint made from other data or
another init is never resumed. It also holds the weights kept so far (the best epoch by the
validation's monitor), the running weight average (``TrainParams.average_from``) and every logged
number, so a resumed run rebuilds its logs and writes the kept weights only when it finishes, and
a finished one just writes its outputs.

The file holds tensors and plain containers only, and is read with ``weights_only=True``: a
planted pickle runs no code, it is refused with a line naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from xspec.atomic import atomic_path
from xspec.digest import file_digest  # noqa: F401 - part of this module's interface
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
    return hashlib.sha256(_canonical(config).encode()).hexdigest()


def _canonical(config: Mapping[str, Any]) -> str:
    return json.dumps(config, sort_keys=True, default=str)


def state_digest(state_dict: Mapping[str, torch.Tensor]) -> str:
    """A SHA-256 of a state dict's names, dtypes, shapes and values: the weights a run
    starts from, whatever file (or package) they came from."""
    h = hashlib.sha256()
    for name, tensor in sorted(state_dict.items()):
        t = tensor.detach().cpu().contiguous().reshape(-1)
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _rng_states() -> dict[str, Any]:
    """The RNG states as tensors and plain containers (``weights_only`` reads them)."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 - libraries draw
    return {
        "torch": torch.get_rng_state(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), pos, has_gauss, gauss],
        "python": random.getstate(),
    }


def _set_rng_states(states: Mapping[str, Any]) -> None:
    torch.set_rng_state(states["torch"])
    kind, keys, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))  # noqa: NPY002
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))


def save_checkpoint(
    path: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    state: TrainState,
    run: str,
    best: Mapping[str, torch.Tensor] | None = None,
    average: Mapping[str, torch.Tensor] | None = None,
    config: Mapping[str, Any] | None = None,
) -> None:
    """Write the resumable checkpoint of run ``run`` atomically (temp file + rename), with the
    kept weights ``best`` and the weight average ``average`` (state dicts) if any, and the run's
    ``config`` (what :func:`fingerprint` hashed, so a refused resume can say what changed).

    Its ``"config"`` entry is the network's (``model.config``).

    Raises:
        WriteError: the file could not be written (a full disk): one line naming it and the
            OS reason; no partial file is left and the previous checkpoint stays.
    """
    net = unwrap(model)
    buffer = io.BytesIO()  # serialised first, so a full disk fails in a plain write (OSError)
    torch.save(
        {
            "config": dict(net.config),
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "state": state.__dict__,
            "rng": _rng_states(),
            "run": run,
            "run_config": _canonical(config if config is not None else {}),
            "best": None if best is None else dict(best),
            "average": None if average is None else dict(average),
        },
        buffer,
    )
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getbuffer())


def try_resume(
    path: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    run: str,
    config: Mapping[str, Any] | None = None,
) -> Resumed | None:
    """Load a checkpoint of run ``run`` (finished or not) into model, optimiser and the RNGs;
    None (nothing loaded) for a missing, unreadable or foreign checkpoint, saying in one line
    why it was not resumed (for another run: which parts of ``config`` differ).

    The file is read with ``weights_only=True``: one that holds anything but tensors and plain
    containers (a pickled object, which could run code) is refused, not executed.
    """
    if not path.is_file():
        return None
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torn, foreign or holding code: say so, start afresh
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        print(f"starting afresh: not resuming {path}: unreadable with weights_only=True ({reason})")
        return None
    if not isinstance(ckpt, Mapping) or ckpt.get("run") != run:
        print(f"starting afresh: {path} is a checkpoint of another run ({_changed(ckpt, config)})")
        return None
    state = TrainState(**ckpt["state"])
    unwrap(model).load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    _set_rng_states(ckpt["rng"])
    return Resumed(state, ckpt.get("best"), ckpt.get("average"))


def _changed(ckpt: object, config: Mapping[str, Any] | None) -> str:
    """Which top-level parts of the run's config differ from the checkpoint's."""
    old = ckpt.get("run_config") if isinstance(ckpt, Mapping) else None
    if not isinstance(old, str) or config is None:
        return "written by an older xspec or another program"
    try:
        before = json.loads(old)
    except json.JSONDecodeError:
        return "its run config is unreadable"
    now = json.loads(_canonical(config))
    parts = sorted(k for k in before.keys() | now.keys() if before.get(k) != now.get(k))
    return "changed: " + ", ".join(parts) if parts else "same config, other fingerprint"
