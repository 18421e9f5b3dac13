"""Registration: keypoint extraction, soft matching, weighted DLT, weighted RANSAC, and the
pipelines (classical, weighted; the differentiable one of training) behind one interface.

Shapes are batch-first, points are (x, y) pixels with integer coordinates at pixel centres (see
``xspec.model.network``); homographies map source pixels to target pixels.
"""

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
