"""Model checkpoints: {"config", "state_dict"} written atomically with ``torch.save``.

Every file is read with ``weights_only=True``: tensors and plain containers, never code. A
training checkpoint ({"config", "model", "optimizer", "run", ...}, for resuming) is refused by
:func:`load_model`, naming the weights file its stage wrote.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from xspec.atomic import atomic_path
from xspec.errors import UserError
from xspec.model.network import MultiPoint

ARCHITECTURES = ("multipoint", "xfeat")


class CheckpointError(UserError, ValueError):
    """A file that is missing or is not a MultiPoint checkpoint; names the file."""


def save_weights(path: str | Path, model: nn.Module) -> None:
    """Write {"config": model.config, "state_dict": ...} to ``path`` via a temp file + os.replace,
    so a reader never sees a half-written file."""
    save_state(path, model.config, model.state_dict())


def save_state(path: str | Path, config: Mapping[str, Any], state_dict: Mapping[str, Any]) -> None:
    """:func:`save_weights` of a network given by its ``config`` and ``state_dict``.

    Raises:
        WriteError: the file could not be written (one line naming it and the OS reason);
            nothing partial is left and an earlier file at ``path`` stays.
    """
    state = {k: v.detach().cpu() for k, v in state_dict.items()}
    buffer = io.BytesIO()  # serialised first, so a full disk fails in a plain write (OSError)
    torch.save({"config": dict(config), "state_dict": state}, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getbuffer())


def load_model(path: str | Path, map_location: Any = "cpu") -> nn.Module:
    """Rebuild the network (MultiPoint or XFeat backbone) saved at ``path`` (a weights file),
    in eval mode.

    Raises:
        CheckpointError (a ValueError): the file is missing, unreadable or not a checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"model checkpoint {path} does not exist")
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{path} is not a readable torch checkpoint: {err}") from err
    if isinstance(checkpoint, Mapping) and {"optimizer", "run"} <= checkpoint.keys():
        raise CheckpointError(
            f"{path} is a training checkpoint (optimiser and RNG states, for resuming); "
            f"use the weights file its stage wrote (e.g. {path.with_suffix('.pt')})"
        )
    model = model_from_checkpoint(checkpoint, name=str(path))
    if isinstance(map_location, (str, torch.device)):
        model = model.to(map_location)
    return model


def model_from_checkpoint(checkpoint: Mapping[str, Any], name: str = "checkpoint") -> nn.Module:
    """The network in eval mode from a loaded {"config", "state_dict" | "model"} mapping.

    Keys of "config" other than MultiPoint's arguments are ignored; ``name`` goes in errors.
    """
    if not isinstance(checkpoint, Mapping) or "config" not in checkpoint:
        raise CheckpointError(f"{name} is not a MultiPoint checkpoint (no 'config')")
    state = checkpoint.get("state_dict", checkpoint.get("model"))
    config = checkpoint["config"]
    if not isinstance(state, Mapping) or not isinstance(config, Mapping):
        raise CheckpointError(
            f"{name} is not a MultiPoint checkpoint (need a 'config' mapping and a "
            "'state_dict' or 'model' state dict)"
        )
    architecture = config.get("architecture", "multipoint")
    if architecture not in ARCHITECTURES:
        raise CheckpointError(
            f"{name}: unknown architecture {architecture!r} (known: {', '.join(ARCHITECTURES)})"
        )
    try:
        model = build_model(config, pretrained=False)
        model.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError) as err:
        raise CheckpointError(
            f"{name} does not match {architecture} {dict(config)}: {err}"
        ) from err
    return model.eval()


def build_model(config: Mapping[str, Any], pretrained: bool = True) -> nn.Module:
    """A network from its ``config``: MultiPoint(width, descriptor_dim) (no "architecture" key
    or "multipoint"), or XFeat's backbone ("xfeat"), from the packaged weights if
    ``pretrained``."""
    if config.get("architecture", "multipoint") == "xfeat":
        from xspec.model.xfeat import XFeatBackbone

        return XFeatBackbone(pretrained=pretrained)
    return MultiPoint(**{k: config[k] for k in ("width", "descriptor_dim") if k in config})
