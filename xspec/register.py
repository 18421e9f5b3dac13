"""Register a thermal image onto a visible one with a trained checkpoint or a baseline.

The library side of ``xspec register``: read two image files (up to ``MAX_PIXELS``), run a feature
method and one of the evaluation's registration pipelines on them (the evaluation's one path,
:func:`xspec.evaluation.predict.register_pair`, with its settings: source = thermal, target =
visible), and write the homography, an overlay and a match figure.

Conventions:

- The homography maps thermal pixels to visible pixels: ``[x_v, y_v, 1] ~ H [x_t, y_t, 1]``, with
  integer coordinates at pixel centres (OpenCV's convention), as ``h_est`` in the evaluation rows.
- Images are read by :func:`read_image`, at most ``MAX_PIXELS`` pixels each (checked from the
  file's header before decoding, where Pillow knows the format, and again after): 8-bit files
  are scaled by 1/255; 16-bit (or other integer) files, such as radiometric thermal frames, are
  normalised between their 1st and 99th percentiles as in the dataset; float files are used as
  they are when they lie in [0, 1] and are percentile-normalised otherwise; colour is converted
  to grey.
- Learned checkpoints need both sides to be multiples of 8: their images are cropped to the largest
  multiple of 8 by dropping at most 7 rows at the bottom and 7 columns at the right, which leaves
  pixel coordinates, and so the homography, unchanged. Every method needs at least
  ``MIN_SIZE`` x ``MIN_SIZE`` pixels (16 x 16: two cells at the network's coarsest level).
- The weighted pipeline needs a learned method (the two images may differ in size).
- Rotation search (``--rotation-search``, or ``rotation_search`` of an ``evaluate.methods``
  entry): the thermal image is also registered rotated by 90°, 180° and 270° and the estimate
  with the most inliers is kept, composed back to the unrotated thermal image;
  ``homography.json`` records the chosen ``rotation`` in degrees.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from xspec.atomic import atomic_path, write_error
from xspec.errors import UserError, check_output_dir
from xspec.evaluation.predict import register_pair
from xspec.geometry import image_corners_np
from xspec.methods import METHODS, FeatureMethod, Learned
from xspec.methods.registry import build_method, is_dense, method_context
from xspec.model.network import CELL
from xspec.params import EvaluateMethod, EvaluateParams
from xspec.registration.interface import (
    PIPELINES,
    Estimate,
    build_pipeline,
    needs_dense,
    pipeline_settings,
)

MAX_PIXELS = 64_000_000  # per image (64 megapixels): a 30000x30000 PNG of 1 MB decodes to 3.6 GB
MIN_SIZE = 16  # the network's coarsest level (1/8) needs 2 cells for its reflection padding
UNIT_SLACK = 1e-5  # float images within this of [0, 1] are taken as [0, 1] and clipped
MAX_AREA_RATIO = 1000.0  # a plausible estimate changes the thermal image's area by less
DIRECTION = (
    "thermal -> visible: [x_v, y_v, 1] ~ H [x_t, y_t, 1], (x, y) pixels, integer coordinates "
    "at pixel centres"
)


def percentile_normalise(image: np.ndarray, low: float = 1.0, high: float = 99.0) -> np.ndarray:
    """(H, W) array -> (H, W) float32 in [0, 1]: (image - p_low) / (p_high - p_low), clipped."""
    image = np.asarray(image, np.float64)
    lo, hi = np.percentile(image, [low, high])
    return np.clip((image - lo) / max(hi - lo, 1e-6), 0.0, 1.0).astype(np.float32)


def to_unit_grey(image: np.ndarray, name: str = "image") -> np.ndarray:
    """A decoded image (H, W) or (H, W, C) BGR(A), any depth -> (H, W) float32 grey in [0, 1].

    uint8 is scaled by 1/255; other integer types are percentile-normalised (1-99); floats are
    kept when in [0, 1], percentile-normalised otherwise. Raises UserError naming ``name`` for
    NaN/inf or an unsupported layout.
    """
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.floating):
        image = image.astype(np.float32, copy=False)  # cvtColor has no float64
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    elif image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(image, code)
    if image.ndim != 2 or image.size == 0:
        raise UserError(f"{name}: expected a grey or colour image, got an array {image.shape}")
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    if np.issubdtype(image.dtype, np.integer) or image.dtype == np.bool_:
        return percentile_normalise(image)
    if not np.isfinite(image).all():
        raise UserError(f"{name}: the image holds NaN or infinite values")
    if image.min() >= -UNIT_SLACK and image.max() <= 1.0 + UNIT_SLACK:  # rounding of [0, 1]
        return np.clip(image, 0.0, 1.0).astype(np.float32)
    return percentile_normalise(image)


def header_size(path: Path) -> tuple[int, int] | None:
    """(height, width) of an image file from its header alone, without decoding the pixels;
    None when Pillow does not know the format or cannot parse the header (OpenCV may still).

    It asks Pillow's format plugins directly, as ``PIL.Image.open`` does, but without its
    decompression-bomb check, which would refuse the largest files before saying their size.
    """
    from PIL import Image

    Image.init()
    with path.open("rb") as fp:
        prefix = fp.read(16)
        for fmt in Image.ID:
            factory, accept = Image.OPEN[fmt]
            accepted = accept is None or accept(prefix)
            if not accepted or isinstance(accepted, str):  # a str: a reason it is not
                continue
            fp.seek(0)
            try:
                width, height = factory(fp, str(path)).size
            except Exception:  # not this format, or a header Pillow cannot parse
                continue
            return height, width
    return None


def check_pixels(path: Path, size: tuple[int, int]) -> None:
    """UserError naming the file if an image of ``size`` (height, width) has more than
    MAX_PIXELS pixels."""
    h, w = size
    if h * w > MAX_PIXELS:
        raise UserError(
            f"{path}: image of {h}x{w} pixels ({h * w / 1e6:.0f} megapixels) is too large; "
            f"register reads at most {MAX_PIXELS / 1e6:g} megapixels"
        )


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file (PNG, TIFF, JPEG, ... 8/16-bit or float) as (H, W) float32 in [0, 1].

    See :func:`to_unit_grey` for the value mapping. Raises UserError naming the file when it is
    missing, unreadable, not an image or larger than MAX_PIXELS (read from the header, before
    decoding, where Pillow knows the format).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such image file")
    try:
        size = header_size(path)
        if size is not None:
            check_pixels(path, size)
        data = np.fromfile(path, np.uint8)
    except OSError as err:
        raise UserError(f"{path}: cannot read the file: {err}") from err
    image = cv2.imdecode(data, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR) if data.size else None
    if image is None:
        raise UserError(f"{path}: not an image file OpenCV can decode (PNG, TIFF, JPEG, ...)")
    check_pixels(path, image.shape[:2])
    return to_unit_grey(image, str(path))


def crop_to_cells(image: np.ndarray) -> np.ndarray:
    """(H, W) -> (8 floor(H/8), 8 floor(W/8)): the top-left part, pixel coordinates unchanged."""
    h, w = image.shape[:2]
    return image[: h - h % CELL, : w - w % CELL]


def check_size(image: np.ndarray, name: str) -> None:
    """UserError naming ``name`` if the image is smaller than MIN_SIZE x MIN_SIZE (which a crop
    to multiples of 8 keeps at least MIN_SIZE, as MIN_SIZE is a multiple of 8)."""
    h, w = image.shape[:2]
    if h < MIN_SIZE or w < MIN_SIZE:
        raise UserError(
            f"{name}: image of {h}x{w} pixels is too small; registration needs at least "
            f"{MIN_SIZE}x{MIN_SIZE}"
        )


@dataclass(frozen=True)
class Registration(Estimate):
    """Outcome of :func:`register_images`: the pipeline's :class:`Estimate` (thermal -> visible;
    ``dst_points`` are the weighted pipeline's pseudo-targets) and a warning.

    Attributes:
        warning: "" or why the estimate is implausible (see :func:`implausibility`); such an
            estimate is kept, as the evaluation keeps it.
        rotation: the thermal image's rotation the estimate was found at, in degrees (0
            without rotation search); the homography maps the unrotated thermal image.
    """

    warning: str = ""
    rotation: int = 0

    @classmethod
    def of(cls, estimate: Estimate, warning: str = "", rotation: int = 0) -> Registration:
        values = {f.name: getattr(estimate, f.name) for f in fields(estimate)}
        return cls(**values, warning=warning, rotation=rotation)


def check_pipeline(pipeline: str, learned: bool, method: str) -> None:
    """UserError unless ``pipeline`` is registered and, if it needs dense maps, the method is
    learned."""
    if pipeline not in PIPELINES.names():
        raise UserError(f"unknown pipeline {pipeline!r}; known: {', '.join(PIPELINES.names())}")
    if needs_dense(pipeline) and not learned:
        raise UserError(
            f"the {pipeline} pipeline needs a learned checkpoint's dense maps; {method!r} has "
            "none (use --pipeline classical)"
        )


def register_images(
    thermal: np.ndarray,
    visible: np.ndarray,
    method: FeatureMethod,
    pipeline: str,
    params: EvaluateParams,
    names: tuple[str, str] = ("thermal", "visible"),
    rotation_search: bool = False,
) -> Registration:
    """Estimate the thermal -> visible homography of two images.

    Args:
        thermal: (H, W) float32 in [0, 1], the source.
        visible: (H', W') float32 in [0, 1], the target.
        method: a feature method; a :class:`Learned` one gets both images cropped to
            multiples of 8.
        pipeline: a registered pipeline ("classical" for any method, "weighted" for learned
            ones).
        params: the evaluation's settings (``evaluate.<pipeline>``).
        names: the images' names in error messages (e.g. their files).
        rotation_search: also try the thermal image rotated by 90°, 180° and 270°
            (:func:`xspec.evaluation.predict.register_pair`).

    Returns:
        :class:`Registration`; a failed estimate is ``homography=None`` with a reason.

    Raises:
        UserError: an image too small, a pipeline on dense maps without them or with images of
            different sizes.
    """
    learned = isinstance(method, Learned)
    check_pipeline(pipeline, learned, method.name)
    for image, name in zip((thermal, visible), names, strict=True):
        check_size(image, name)
    if learned:
        thermal, visible = crop_to_cells(thermal), crop_to_cells(visible)
    out = register_pair(
        method, {pipeline: build_pipeline(pipeline, params)}, thermal, visible, rotation_search
    )
    est = out.estimates[pipeline]
    warning = "" if est.homography is None else implausibility(est.homography, thermal.shape)
    return Registration.of(est, warning, out.rotations[pipeline])


def implausibility(homography: np.ndarray, source_shape: tuple[int, int]) -> str:
    """Why a (3, 3) source -> target homography cannot be two views of one plane, or "".

    The source image's corners must stay in front of the camera (positive homogeneous w, so
    their image stays a convex quadrilateral), keep their orientation (no mirror image) and
    keep an area within a factor MAX_AREA_RATIO of the source's.
    """
    h, w = source_shape
    corners = image_corners_np((h, w))
    homogeneous = np.c_[corners, np.ones(4)] @ np.asarray(homography, np.float64).T
    if not np.isfinite(homogeneous).all() or (homogeneous[:, 2] <= 0).any():
        return "it maps part of the thermal image through the horizon (to infinity)"
    warped = homogeneous[:, :2] / homogeneous[:, 2:]  # (4, 2), clockwise on screen (y down)
    edges = np.roll(warped, -1, axis=0) - warped  # (4, 2): corner i -> corner i + 1
    following = np.roll(edges, -1, axis=0)
    turns = edges[:, 0] * following[:, 1] - edges[:, 1] * following[:, 0]  # (4,) z of cross
    if not (turns > 0).all():  # with every w > 0 the quadrilateral is convex: all or none
        return "it mirrors the thermal image (or collapses it onto a line)"
    x, y = warped[:, 0], warped[:, 1]
    area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))  # shoelace
    ratio = area / max((w - 1) * (h - 1), 1)
    if not 1 / MAX_AREA_RATIO <= ratio <= MAX_AREA_RATIO:
        return f"it scales the thermal image's area by {ratio:.3g}"
    return ""


@dataclass(frozen=True)
class MethodSpec:
    """A resolved ``--method``: the name in outputs and its ``evaluate.methods``-style entry."""

    name: str
    spec: EvaluateMethod
    fast: bool
    bf16: str = "never"  # evaluate.bf16

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def learned(self) -> bool:
        return is_dense(self.spec.kind)

    def build(self) -> FeatureMethod:
        """The feature method (loads a checkpoint), as the predict stage builds it."""
        return build_method(self.name, self.spec, self.fast, self.bf16)


def resolve_method(method: str, params: EvaluateParams) -> MethodSpec:
    """What ``--method`` names, in this order: a checkpoint file (a path, or a name ending in
    .pt/.ckpt), an entry of params ``evaluate.methods`` (its kind, source and options, as the
    predict stage builds it), or a baseline kind (sift, orb, lghd, superpoint)."""
    fast = params.fast_inference
    if method.endswith((".pt", ".ckpt")) or "/" in method or Path(method).is_file():
        path = Path(method)
        spec = EvaluateMethod(kind="learned", source=str(path), pipelines=["classical"])
        return MethodSpec(path.stem, spec, fast, params.bf16)
    if method in params.methods:
        return MethodSpec(method, params.methods[method], fast, params.bf16)
    baselines = [m for m in METHODS.names() if not method_context(m, m, "", fast)]
    if method in baselines:
        spec = EvaluateMethod(kind=method, source="", pipelines=["classical"])
        return MethodSpec(method, spec, fast)
    raise UserError(
        f"--method {method!r}: not a checkpoint file, an evaluate.methods entry "
        f"({', '.join(sorted(params.methods))}) or a baseline ({', '.join(baselines)})"
    )


@dataclass(frozen=True)
class RegisterOutput:
    """What :func:`register_files` computed and wrote."""

    registration: Registration
    record: dict[str, Any]
    files: dict[str, Path]


def register_files(
    thermal_path: str | Path,
    visible_path: str | Path,
    method: str,
    pipeline: str | None,
    params: EvaluateParams,
    out_dir: str | Path,
    rotation_search: bool | None = None,
) -> RegisterOutput:
    """Register two image files and write ``homography.json``, ``overlay.png`` and
    ``matches.png`` to ``out_dir`` (by :func:`write_outputs`: all or none of them, and no
    earlier run's beside them). ``pipeline`` None picks "weighted" for learned checkpoints,
    "classical" otherwise; ``rotation_search`` None takes the ``evaluate.methods`` entry's
    (off for a checkpoint file or a baseline kind).

    Raises:
        UserError: a bad input (naming the file) before any work, or a failed estimate (after
            writing ``homography.json`` with ``"ok": false`` and ``matches.png``, and removing
            an earlier run's ``overlay.png``).
        WriteError (a UserError): an output could not be written (a full disk); the earlier
            outputs are left as they were.
    """
    from xspec.report.registration_figures import draw_matches, draw_overlay

    check_output_dir(out_dir, "--out")
    spec = resolve_method(method, params)
    pipeline = pipeline or ("weighted" if spec.learned else "classical")
    check_pipeline(pipeline, spec.learned, spec.name)
    names = (str(thermal_path), str(visible_path))
    thermal, visible = read_image(thermal_path), read_image(visible_path)
    for image, name in zip((thermal, visible), names, strict=True):
        check_size(image, name)
    out = Path(out_dir)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UserError(f"--out {out}: cannot create the folder: {err}") from err
    try:
        if rotation_search is None:
            rotation_search = spec.spec.rotation_search
        result = register_images(
            thermal, visible, spec.build(), pipeline, params, names, rotation_search
        )

        files = {"json": out / "homography.json", "matches": out / "matches.png"}
        record = {
            "H": None if result.homography is None else result.homography.tolist(),
            "direction": DIRECTION,
            "ok": result.ok,
            "reason": result.reason,
            "warning": result.warning,
            "method": spec.name,
            "kind": spec.kind,
            "pipeline": pipeline,
            "rotation_search": rotation_search,
            "rotation": result.rotation,
            "n_matches": result.n_matches,
            "n_inliers": result.n_inliers,
            "inputs": {
                "thermal": {"path": names[0], "shape": list(thermal.shape)},
                "visible": {"path": names[1], "shape": list(visible.shape)},
            },
            "settings": pipeline_settings(pipeline, params).model_dump(),
        }
        contents = {
            files["json"]: (json.dumps(record, indent=1) + "\n").encode(),
            files["matches"]: _png(files["matches"], draw_matches(thermal, visible, result)),
        }
        if result.ok:
            files["overlay"] = out / "overlay.png"
            overlay = draw_overlay(visible, thermal, result.homography)
            contents[files["overlay"]] = _png(files["overlay"], overlay)
        write_outputs(contents, stale=[out / name for name in OUTPUTS])
    except BaseException:
        if created:
            with contextlib.suppress(OSError):  # not empty: a failed estimate's outputs
                out.rmdir()  # the folder this run made, left empty
        raise
    if not result.ok:
        raise UserError(
            f"registering {names[0]} onto {names[1]} with {spec.name} ({pipeline}) failed: "
            f"{result.reason} ({result.n_matches} matches, {result.n_inliers} inliers; see "
            f"{files['matches']})"
        )
    return RegisterOutput(result, record, files)


OUTPUTS = ("homography.json", "matches.png", "overlay.png")  # what a run may write to --out


def write_outputs(contents: dict[Path, bytes], stale: list[Path]) -> None:
    """Write the files of one run, all or none: each is written to a temporary file beside it
    (:func:`xspec.atomic.atomic_path`), and they replace the earlier files, the first one last,
    only once every one is complete; then the ``stale`` paths this run did not write are
    removed, so that no earlier run's output is left beside this run's.

    Raises:
        WriteError (a UserError): naming the file that could not be written and the OS reason;
            no file has been replaced or removed.
    """
    with contextlib.ExitStack() as stack:
        for path, data in contents.items():
            tmp = stack.enter_context(atomic_path(path))
            try:
                tmp.write_bytes(data)
            except OSError as err:  # named here: every atomic_path would name its own path
                raise write_error(path, err) from err
    for path in stale:
        if path not in contents:
            try:
                path.unlink(missing_ok=True)
            except OSError as err:
                raise UserError(f"cannot remove {path} of an earlier run: {err.strerror}") from err


def _png(path: Path, image: np.ndarray) -> bytes:
    """``image`` encoded as PNG; UserError naming ``path`` if OpenCV cannot encode it."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise UserError(f"{path}: could not encode the figure")
    return data.tobytes()
