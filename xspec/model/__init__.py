"""The MultiPoint feature network, dense-map helpers and checkpoint io."""

from xspec.model.io import CheckpointError, load_model, model_from_checkpoint, save_weights
from xspec.model.network import (
    CELL,
    DUSTBIN,
    NUM_LOGITS,
    MultiPoint,
    cell_centers,
    cells_to_image,
    check_image_shape,
    image_to_cells,
    logits_to_cells,
    logits_to_heatmap,
    sample_descriptors,
    sample_map,
    to_channels_last,
)

__all__ = [
    "CELL",
    "DUSTBIN",
    "NUM_LOGITS",
    "CheckpointError",
    "MultiPoint",
    "cell_centers",
    "cells_to_image",
    "check_image_shape",
    "image_to_cells",
    "load_model",
    "logits_to_cells",
    "logits_to_heatmap",
    "model_from_checkpoint",
    "sample_descriptors",
    "sample_map",
    "save_weights",
    "to_channels_last",
]
