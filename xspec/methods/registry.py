"""The registry of feature methods: name -> (class, pydantic settings of its ``options``).

Adding a method is one module in ``xspec/methods/`` that defines the class and registers it::

    @METHODS.register("mine", settings=MySettings)
    class Mine:
        name = "mine"
        def __call__(self, image: np.ndarray) -> Features: ...

The methods of the package are also declared here, with their settings models (defined here,
the implementing modules import them): validating params checks a method's kind, options and
traits without importing its module (torch, OpenCV, XFeat), which happens when it is built. A
module that is not declared still works; its validation imports the package.

Traits: ``dense`` (bool), the method's Features carry the dense maps the weighted pipeline
needs; ``context`` (tuple of names), constructor arguments that are not ``options`` but come
from the method's entry in params (a learned method's ``checkpoint``, ``name``, ``fast``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, NonNegativeInt, PositiveInt

from xspec.registry import Registry, Settings

if TYPE_CHECKING:
    from xspec.methods.base import FeatureMethod
    from xspec.params import EvaluateMethod

DEFAULT_THRESHOLD = 1.5e-2  # MultiPoint's heatmap detection threshold (learned)
LGHD_PATCH = 40  # LGHD's patch side, pixels (xspec.methods.lghd.PATCH)


class LearnedSettings(Settings):
    """A learned method's ``options``; its checkpoint is the method's ``source``."""

    threshold: Annotated[float, Field(ge=0.0)] = DEFAULT_THRESHOLD
    nms_radius: NonNegativeInt = 4
    max_keypoints: PositiveInt | None = None
    border: NonNegativeInt = 0
    reliability: bool = False
    device: str = "cpu"


class LghdSettings(Settings):
    """FAST threshold (8-bit intensities), the strongest keypoints kept, border dropped."""

    threshold: NonNegativeInt = 10
    max_keypoints: PositiveInt | None = 2000
    border: NonNegativeInt = LGHD_PATCH // 2


class OrbSettings(Settings):
    """``cv2.ORB_create`` arguments (OpenCV's defaults, but 2000 features)."""

    nfeatures: PositiveInt = 2000
    scaleFactor: Annotated[float, Field(gt=1.0)] = 1.2  # noqa: N815 (OpenCV's names)
    nlevels: PositiveInt = 8
    edgeThreshold: NonNegativeInt = 31  # noqa: N815
    firstLevel: NonNegativeInt = 0  # noqa: N815
    WTA_K: Literal[2, 3, 4] = 2  # noqa: N815
    scoreType: Literal[0, 1] = 0  # noqa: N815 (0 Harris, 1 FAST)
    patchSize: Annotated[int, Field(ge=2)] = 31  # noqa: N815
    fastThreshold: NonNegativeInt = 20  # noqa: N815


class SiftSettings(Settings):
    """``cv2.SIFT_create`` arguments (OpenCV's defaults)."""

    nfeatures: NonNegativeInt = 0
    nOctaveLayers: PositiveInt = 3  # noqa: N815 (OpenCV's names)
    contrastThreshold: Annotated[float, Field(ge=0.0)] = 0.04  # noqa: N815
    edgeThreshold: Annotated[float, Field(gt=0.0)] = 10.0  # noqa: N815
    sigma: Annotated[float, Field(gt=0.0)] = 1.6


class SuperPointSettings(Settings):
    """SuperPoint's ``options``: the user's weights file and MagicLeap's detection settings."""

    weights: str | Path | None = None
    threshold: Annotated[float, Field(ge=0.0)] = 0.015
    nms_radius: NonNegativeInt = 4
    border: NonNegativeInt = 4
    max_keypoints: PositiveInt | None = None
    device: str = "cpu"


class XFeatSettings(Settings):
    """XFeat's ``options``: its sparse extraction's defaults (``XFeat(top_k=4096,
    detection_threshold=0.05)``)."""

    top_k: PositiveInt = 4096
    detection_threshold: Annotated[float, Field(ge=0.0)] = 0.05
    device: str = "cpu"


METHODS: Registry[FeatureMethod] = Registry("feature method", "xspec.methods")
# checkpoint, name, fast and bf16 come from the method's source, its name and evaluate's
# fast_inference and bf16.
METHODS.declare(
    "learned", "xspec.methods.learned", LearnedSettings, dense=True,
    context=("checkpoint", "name", "fast", "bf16"),
)  # fmt: skip
METHODS.declare("lghd", "xspec.methods.lghd", LghdSettings)
METHODS.declare("orb", "xspec.methods.orb", OrbSettings)
METHODS.declare("sift", "xspec.methods.sift", SiftSettings)
METHODS.declare("superpoint", "xspec.methods.superpoint", SuperPointSettings)
METHODS.declare("xfeat", "xspec.methods.xfeat", XFeatSettings)


def get_method(kind: str, /, **options: Any) -> FeatureMethod:
    """The feature method ``kind`` built with ``options`` (positional-only ``kind``, so an
    option may itself be called ``name``). Context arguments of the method (a learned method's
    ``checkpoint``, ``name``, ``fast``) may be among the options.

    Raises:
        UserError: an unknown name (the message lists the known ones) or bad options.
        MethodNotRun (a UserError): the method cannot run here, e.g. SuperPoint without weights.
    """
    entry = METHODS.get(kind)
    keys = entry.traits.get("context", ())
    context = {k: options.pop(k) for k in keys if k in options}
    return METHODS.build(kind, options, **context)


def is_dense(kind: str) -> bool:
    """Whether method ``kind`` gives the dense maps of a learned network."""
    return bool(METHODS.get(kind).traits.get("dense", False))


def method_context(
    kind: str, name: str, source: str | Path, fast: bool, bf16: str = "never"
) -> dict[str, Any]:
    """The context arguments method ``kind`` takes: a learned method's checkpoint (its
    ``source``), its ``name`` in results, whether it runs the fast inference copy and its bf16
    mode (``evaluate.bf16``)."""
    known = {"checkpoint": source, "name": name, "fast": fast, "bf16": bf16}
    return {k: known[k] for k in METHODS.get(kind).traits.get("context", ())}


def build_method(name: str, spec: EvaluateMethod, fast: bool, bf16: str = "never") -> FeatureMethod:
    """The method ``name`` of ``evaluate.methods`` as the predict stage builds it (``fast``:
    ``evaluate.fast_inference``; ``bf16``: ``evaluate.bf16``).

    Raises:
        UserError: bad options; MethodNotRun: the method cannot run here.
    """
    return METHODS.build(
        spec.kind, spec.options, **method_context(spec.kind, name, spec.source, fast, bf16)
    )
