"""The registration-pipeline interface: the features of two images in, an :class:`Estimate` out.

Every pipeline of the evaluation (and of ``xspec register``) is a class registered in
:data:`PIPELINES` under its name, with a pydantic settings model; its settings in params.yaml are
the section ``evaluate.<name>`` (the model's defaults when there is none). Adding a pipeline is
one module in ``xspec/registration/`` that defines the class and registers it::

    @PIPELINES.register("mine", settings=MySettings, needs_dense=False)
    class Mine:
        def __init__(self, settings: MySettings) -> None: ...
        def __call__(self, source: Features, target: Features, image_size) -> Estimate: ...

The package's pipelines are also declared here (name, module, settings, traits), so that
validating params checks a pipeline's name and traits without importing its module (torch,
OpenCV), which happens when it is built; a module that is not declared still works.

Traits: ``needs_dense`` (bool), the pipeline needs a learned method's dense maps
(``Features.dense``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from pydantic import BaseModel

from xspec.params import RansacParams, WeightedEvalParams
from xspec.registry import Registry

if TYPE_CHECKING:
    import numpy as np

    from xspec.methods.base import Features
    from xspec.params import EvaluateParams


@dataclass(frozen=True)
class Estimate:
    """One pair's registration: a source -> target homography or a recorded failure.

    Attributes:
        homography: (3, 3) float64, ``H[2, 2] = 1``; None on failure.
        reason: "" on success, else why it failed.
        src_points: (M, 2) float source points of the matches, (x, y) pixels.
        dst_points: (M, 2) float their target points (a soft match's pseudo-target).
        inliers: (M,) bool.
        matches: (M, 2) int64 (source, target) keypoint indices of discrete matches, or None.
        distances: (M,) float64 descriptor distances of discrete matches (L2 or Hamming bits),
            or None.
        weights: (M,) float final DLT weights of a weighted estimate, or None.
    """

    homography: np.ndarray | None
    reason: str
    src_points: np.ndarray
    dst_points: np.ndarray
    inliers: np.ndarray
    matches: np.ndarray | None = None
    distances: np.ndarray | None = None
    weights: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.homography is not None

    @property
    def n_matches(self) -> int:
        return len(self.src_points)

    @property
    def n_inliers(self) -> int:
        import numpy as np  # here: validating params imports this module, and needs no numpy

        return int(np.count_nonzero(self.inliers))


class RegistrationPipeline(Protocol):
    """Registers a source image onto a target from their features."""

    def __call__(self, source: Features, target: Features, image_size: tuple[int, int]) -> Estimate:
        """``image_size`` (H, W) of the source image; a hard pair is a failed Estimate."""
        ...


PIPELINES: Registry[RegistrationPipeline] = Registry("registration pipeline", "xspec.registration")
PIPELINES.declare("classical", "xspec.registration.classical", RansacParams, needs_dense=False)
PIPELINES.declare("weighted", "xspec.registration.weighted", WeightedEvalParams, needs_dense=True)


def pipeline_settings(name: str, params: EvaluateParams) -> BaseModel:
    """The settings of pipeline ``name``: the section ``evaluate.<name>`` or the defaults."""
    entry = PIPELINES.get(name)
    section = getattr(params, name, None)
    if isinstance(section, entry.settings):
        return section
    return entry.settings()


def build_pipeline(name: str, params: EvaluateParams) -> RegistrationPipeline:
    """Pipeline ``name`` with the evaluation's settings for it (UserError if unknown)."""
    return PIPELINES.factory(name)(pipeline_settings(name, params))


def build_pipelines(
    names: Sequence[str], params: EvaluateParams
) -> dict[str, RegistrationPipeline]:
    """Each named pipeline with its settings, in the order given."""
    return {name: build_pipeline(name, params) for name in names}


def needs_dense(name: str) -> bool:
    """Whether pipeline ``name`` needs a learned method's dense maps."""
    return bool(PIPELINES.get(name).traits.get("needs_dense", False))
