"""Registration: keypoint extraction, soft matching, weighted DLT, weighted RANSAC, and the
pipelines (classical, weighted; the differentiable one of training) behind one interface.

Shapes are batch-first, points are (x, y) pixels with integer coordinates at pixel centres (see
``xspec.model.network``); homographies map source pixels to target pixels.

Importing the package imports none of its modules: each name of ``__all__`` is imported from its
module on first use (PEP 562), so that validating params (``xspec.registration.interface``)
costs no torch or OpenCV.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from xspec.registration.estimate import inlier_score, weighted_dlt
    from xspec.registration.extract import Keypoints, extract_keypoints, soft_argmax_windows
    from xspec.registration.interface import (
        PIPELINES,
        Estimate,
        RegistrationPipeline,
        build_pipeline,
        build_pipelines,
    )
    from xspec.registration.match import Matches, soft_match, zncc, zncc_pairs
    from xspec.registration.pipelines import BatchEstimate, DifferentiablePipeline, WeightedPipeline
    from xspec.registration.ransac import (
        RansacResult,
        ransac_iterations,
        sample_minimal_sets,
        weighted_ransac,
        weighted_ransac_batch,
    )

__all__ = [
    "PIPELINES",
    "BatchEstimate",
    "DifferentiablePipeline",
    "Estimate",
    "Keypoints",
    "Matches",
    "RansacResult",
    "RegistrationPipeline",
    "WeightedPipeline",
    "build_pipeline",
    "build_pipelines",
    "extract_keypoints",
    "inlier_score",
    "ransac_iterations",
    "sample_minimal_sets",
    "soft_argmax_windows",
    "soft_match",
    "weighted_dlt",
    "weighted_ransac",
    "weighted_ransac_batch",
    "zncc",
    "zncc_pairs",
]


def __getattr__(name: str) -> Any:
    """A name of ``__all__``, imported from its module (the first time: torch)."""
    if name in ("inlier_score", "weighted_dlt"):
        from xspec.registration import estimate as module
    elif name in ("Keypoints", "extract_keypoints", "soft_argmax_windows"):
        from xspec.registration import extract as module
    elif name in ("PIPELINES", "Estimate", "RegistrationPipeline", "build_pipeline",
                  "build_pipelines"):  # fmt: skip
        from xspec.registration import interface as module
    elif name in ("Matches", "soft_match", "zncc", "zncc_pairs"):
        from xspec.registration import match as module
    elif name in ("BatchEstimate", "DifferentiablePipeline", "WeightedPipeline"):
        from xspec.registration import pipelines as module
    elif name in ("RansacResult", "ransac_iterations", "sample_minimal_sets", "weighted_ransac",
                  "weighted_ransac_batch"):  # fmt: skip
        from xspec.registration import ransac as module
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(module, name)
