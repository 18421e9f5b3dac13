"""Feature methods behind one interface: ``get_method(name, **options)(image) -> Features``.

=========== ======================================================== =======================
name        method                                                   descriptors
=========== ======================================================== =======================
sift        OpenCV SIFT                                              (N, 128) float32
orb         OpenCV ORB                                               (N, 32) uint8, Hamming
lghd        FAST + Log-Gabor Histogram Descriptor                    (N, 384) float32
superpoint  MagicLeap SuperPoint, user-given weights                 (N, 256) float32
learned     a MultiPoint checkpoint of ours (+ dense maps)           (N, D) float32
=========== ======================================================== =======================
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from xspec.errors import UserError
from xspec.methods.base import FeatureMethod, Features, MethodNotRun
from xspec.methods.learned import Learned
from xspec.methods.lghd import Lghd, lghd_descriptors
from xspec.methods.orb import Orb
from xspec.methods.sift import Sift
from xspec.methods.superpoint import SuperPoint

METHODS: dict[str, Callable[..., FeatureMethod]] = {
    "sift": Sift,
    "orb": Orb,
    "lghd": Lghd,
    "superpoint": SuperPoint,
    "learned": Learned,
}


def get_method(kind: str, /, **options: Any) -> FeatureMethod:
    """The feature method ``kind`` built with ``options`` (its constructor's keyword arguments;
    positional-only, so an option may itself be called ``name``).

    Raises:
        UserError: an unknown name (the message lists the known ones) or bad options.
        MethodNotRun (a UserError): the method cannot run here, e.g. SuperPoint without weights.
    """
    if kind not in METHODS:
        raise UserError(f"unknown feature method {kind!r}; known: {', '.join(METHODS)}")
    factory = METHODS[kind]
    try:
        inspect.signature(factory).bind(**options)
    except TypeError as err:  # an option the constructor does not take, or a missing one
        raise UserError(f"{kind}: bad options {sorted(options)}: {err}") from err
    return factory(**options)


__all__ = [
    "METHODS",
    "FeatureMethod",
    "Features",
    "Learned",
    "Lghd",
    "MethodNotRun",
    "Orb",
    "SuperPoint",
    "Sift",
    "get_method",
    "lghd_descriptors",
]
