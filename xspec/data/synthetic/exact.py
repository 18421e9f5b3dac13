"""Bit-reproducible numerics for the renderer: the same bytes on every machine.

Everything here is built from numpy operations that IEEE 754 defines to the last bit (``+ - * /``,
``sqrt``, ``floor``, comparisons, ``frexp``/``ldexp``), one at a time and in a fixed order, and
from gathers and slices. Nothing here calls

- OpenCV's filters or resize: they dispatch at run time to Intel IPP (AVX-512 ``k0`` or AVX2
  ``l9`` code) or to OpenCV's own SSE4/AVX2/AVX-512 kernels, which round differently. Issue 14:
  IPP's cubic resize (the thermal image's smooth noise) gave other bits on the AVX-512 Xeon than
  on the Zen 1 that made the committed dvc.lock, so ``training.hdf5`` and ``test.hdf5`` differed;
- numpy's ``exp``, ``log``, ``power``, ``arctan2``, ``arcsin``: their AVX2 and AVX-512 loops give
  other last bits than their SSE ones;
- BLAS (``@``, ``dot``, ``einsum``, ``linalg.norm``: the kernel depends on the CPU) or the
  platform's libm.

So a rendered pair depends on the numpy version (the random streams and these operations), not
on the CPU, its SIMD width, FMA, the BLAS kernel or the operating system. The elementary functions
are accurate to a few units in the last place, the filters agree with OpenCV's to about 1e-7;
what matters is that they are the same everywhere.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

# Cody-Waite splits: the high parts have trailing zero bits, so k * HI is exact for moderate k.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
_PI = 3.14159265358979311600e00
_PIO2 = 1.57079632679489655800e00
_PIO4 = 7.85398163397448278999e-01
_SQRT_HALF = 7.07106781186547524401e-01
_TAN_PI_8 = 4.14213562373095034500e-01

_INV_FACT = tuple(1.0 / float(np.prod(np.arange(1, n + 1, dtype=np.float64))) for n in range(19))
_EXP_COEF = _INV_FACT[:14]  # to r**13
_SIN_COEF = tuple(_INV_FACT[2 * k + 1] * (1.0 if k % 2 == 0 else -1.0) for k in range(9))  # r**17
_COS_COEF = tuple(_INV_FACT[2 * k] * (1.0 if k % 2 == 0 else -1.0) for k in range(9))  # r**16
_LOG_COEF = tuple(1.0 / (2 * k + 1) for k in range(12))  # atanh series, odd powers
_ATAN_COEF = tuple((1.0 if k % 2 == 0 else -1.0) / (2 * k + 1) for k in range(13))


def _f64(x: float | np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _horner(coef: tuple[float, ...], x: np.ndarray) -> np.ndarray:
    """sum_i coef[i] * x**i, by Horner's rule (one multiply, then one add, per step)."""
    acc = np.full_like(x, coef[-1])
    for c in reversed(coef[:-1]):
        acc = acc * x + c
    return acc


# Each function has a scalar path in Python floats (C doubles, one IEEE operation per Python
# operator) that performs the same operations as its array path, so both give the same bits; the
# scalar path only saves the overhead of numpy calls on 0-d arrays. Scalars come back as
# np.float64, as from numpy's own functions.


def _horner_s(coef: tuple[float, ...], x: float) -> float:
    acc = coef[-1]
    for c in reversed(coef[:-1]):
        acc = acc * x + c
    return acc


def _exp_s(x: float) -> float:
    if x != x:
        return x
    x = min(max(x, -745.0), 709.0)
    k = float(math.floor(x * _INV_LN2 + 0.5))
    r = (x - k * _LN2_HI) - k * _LN2_LO
    return math.ldexp(_horner_s(_EXP_COEF, r), int(k))


def _log_s(x: float) -> float:
    if not x > 0.0:
        return -math.inf if x == 0.0 else math.nan
    m, e = math.frexp(x)
    if m < _SQRT_HALF:
        m, e = m * 2.0, e - 1
    ef = float(e)
    s = (m - 1.0) / (m + 1.0)
    return ef * _LN2_HI + (2.0 * s * _horner_s(_LOG_COEF, s * s) + ef * _LN2_LO)


def _sincos_s(x: float) -> tuple[float, float]:
    n = float(math.floor(x * _TWO_OVER_PI + 0.5))
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    q = n % 4.0
    r2 = r * r
    s, c = r * _horner_s(_SIN_COEF, r2), _horner_s(_COS_COEF, r2)
    return ((s, c), (c, -s), (-s, -c), (-c, s))[int(q)]


def _atan2_s(y: float, x: float) -> float:
    ay, ax = abs(y), abs(x)
    hi, lo = max(ay, ax), min(ay, ax)
    t = lo / hi if hi > 0.0 else 0.0
    big = t > _TAN_PI_8
    u = (t - 1.0) / (t + 1.0) if big else t
    v = u / (1.0 + math.sqrt(1.0 + u * u))
    a = 2.0 * (v * _horner_s(_ATAN_COEF, v * v))
    a = _PIO4 + a if big else a
    a = _PIO2 - a if ay > ax else a
    a = _PI - a if x < 0.0 else a
    return -a if y < 0.0 else a


def _scalar(x: object) -> bool:
    return np.ndim(x) == 0


def exp(x: float | np.ndarray) -> np.ndarray:
    """e**x, float64, for any shape (x clipped to [-745, 709])."""
    if _scalar(x):
        return np.float64(_exp_s(float(x)))
    x = np.clip(_f64(x), -745.0, 709.0)
    k = np.floor(x * _INV_LN2 + 0.5)
    r = (x - k * _LN2_HI) - k * _LN2_LO  # |r| <= ln2 / 2
    return np.ldexp(_horner(_EXP_COEF, r), k.astype(np.int32))


def log(x: float | np.ndarray) -> np.ndarray:
    """Natural logarithm, float64; -inf at 0, nan below."""
    if _scalar(x):
        return np.float64(_log_s(float(x)))
    x = _f64(x)
    safe = np.where(x > 0.0, x, 1.0)
    m, e = np.frexp(safe)  # safe = m * 2**e, m in [0.5, 1)
    low = m < _SQRT_HALF
    m = np.where(low, m * 2.0, m)  # m in [sqrt(1/2), sqrt(2))
    e = (e - low).astype(np.float64)
    s = (m - 1.0) / (m + 1.0)  # |s| <= 0.172; log(m) = 2 atanh(s)
    out = e * _LN2_HI + (2.0 * s * _horner(_LOG_COEF, s * s) + e * _LN2_LO)
    return np.where(x > 0.0, out, np.where(x == 0.0, -np.inf, np.nan))


def power(x: float | np.ndarray, p: float) -> np.ndarray:
    """x**p for x >= 0, float64 (0**p = 0 for p > 0)."""
    if _scalar(x):
        x = float(x)
        return np.float64(_exp_s(p * _log_s(x)) if x > 0.0 else 0.0)
    x = _f64(x)
    return np.where(x > 0.0, exp(p * log(x)), 0.0)


def _reduce_half_pi(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x = n * pi/2 + r with |r| <= pi/4 (for |x| well below 2**20 * pi/2); (r, n mod 4)."""
    n = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    return r, np.mod(n, 4.0)


def _sin_kernel(r: np.ndarray) -> np.ndarray:
    r2 = r * r
    return r * _horner(_SIN_COEF, r2)


def _cos_kernel(r: np.ndarray) -> np.ndarray:
    r2 = r * r
    return _horner(_COS_COEF, r2)


def sin(x: float | np.ndarray) -> np.ndarray:
    """Sine, float64."""
    if _scalar(x):
        return np.float64(_sincos_s(float(x))[0])
    r, q = _reduce_half_pi(_f64(x))
    s, c = _sin_kernel(r), _cos_kernel(r)
    return np.where(q == 0.0, s, np.where(q == 1.0, c, np.where(q == 2.0, -s, -c)))


def cos(x: float | np.ndarray) -> np.ndarray:
    """Cosine, float64."""
    if _scalar(x):
        return np.float64(_sincos_s(float(x))[1])
    r, q = _reduce_half_pi(_f64(x))
    s, c = _sin_kernel(r), _cos_kernel(r)
    return np.where(q == 0.0, c, np.where(q == 1.0, -s, np.where(q == 2.0, -c, s)))


def _atan_unit(t: np.ndarray) -> np.ndarray:
    """atan(t) for t in [0, 1]."""
    big = t > _TAN_PI_8
    u = np.where(big, (t - 1.0) / (t + 1.0), t)  # atan(t) = pi/4 + atan((t-1)/(t+1))
    v = u / (1.0 + np.sqrt(1.0 + u * u))  # atan(u) = 2 atan(v), |v| <= 0.199
    a = 2.0 * (v * _horner(_ATAN_COEF, v * v))
    return np.where(big, _PIO4 + a, a)


def arctan2(y: float | np.ndarray, x: float | np.ndarray) -> np.ndarray:
    """atan2(y, x) in [-pi, pi], float64; 0 at the origin."""
    if _scalar(y) and _scalar(x):
        return np.float64(_atan2_s(float(y), float(x)))
    y, x = np.broadcast_arrays(_f64(y), _f64(x))
    ay, ax = np.abs(y), np.abs(x)
    hi, lo = np.maximum(ay, ax), np.minimum(ay, ax)
    a = _atan_unit(np.where(hi > 0.0, lo / np.where(hi > 0.0, hi, 1.0), 0.0))
    a = np.where(ay > ax, _PIO2 - a, a)
    a = np.where(x < 0.0, _PI - a, a)
    return np.where(y < 0.0, -a, a)


def arcsin(x: float | np.ndarray) -> np.ndarray:
    """asin(x) for x in [-1, 1], float64."""
    if _scalar(x):
        x = float(x)
        return np.float64(_atan2_s(x, math.sqrt(max((1.0 - x) * (1.0 + x), 0.0))))
    x = _f64(x)
    return arctan2(x, np.sqrt(np.clip((1.0 - x) * (1.0 + x), 0.0, None)))


def rotate(points: np.ndarray, theta: float) -> np.ndarray:
    """Points (..., 2) (x, y) rotated by ``theta`` radians about the origin (no BLAS)."""
    s, c = _sincos_s(float(theta))
    points = _f64(points)
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot products over the last axis of (..., 3) arrays (broadcast), summed x, y, z in that
    order; ``@`` and ``einsum`` would leave the order and the use of FMA to BLAS or SIMD code."""
    a, b = _f64(a), _f64(b)
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def norm2(v: np.ndarray) -> float:
    """Euclidean length of a 2-vector (no BLAS, no libm hypot)."""
    x, y = float(v[0]), float(v[1])
    return math.sqrt(x * x + y * y)


# --- image filters: float32, REFLECT_101 borders (OpenCV's default), blocks of rows -----------
#
# The filters work on blocks of BLOCK_ROWS output rows so that the operands stay in the cache;
# each output pixel gets the same operations in the same order whatever the block size.

BLOCK_ROWS = 64


@lru_cache(maxsize=16)
def gaussian_kernel(sigma: float) -> np.ndarray:
    """The normalised 1-D Gaussian (K,) float32, K = 2 * round(4 sigma) + 1 (OpenCV's size for
    float images). Read-only."""
    radius = max(int(np.floor(4.0 * sigma + 0.5)), 1)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    w = exp(-(x * x) / (2.0 * sigma * sigma))
    w = (w / w.sum()).astype(np.float32)
    w.setflags(write=False)
    return w


def _take(x: np.ndarray, start: int, n: int, axis: int) -> np.ndarray:
    """x[..., start : start + n] along ``axis`` (-1 or -2), a view."""
    return x[..., start : start + n] if axis == -1 else x[..., start : start + n, :]


def correlate_valid(x: np.ndarray, kernel: np.ndarray, axis: int) -> np.ndarray:
    """``x`` (..., h, w) float32 correlated with the symmetric ``kernel`` (2r+1,) float32 along
    ``axis`` (-1 or -2), 'valid' part only (that axis shrinks by 2r):
    w_r * x_c + sum_{k=1..r} w_{r+k} * (x_{c-k} + x_{c+k}), in that order."""
    r = len(kernel) // 2
    n = x.shape[axis] - 2 * r
    out = _take(x, r, n, axis) * kernel[r]
    tmp = np.empty_like(out)
    for k in range(1, r + 1):
        np.add(_take(x, r - k, n, axis), _take(x, r + k, n, axis), out=tmp)
        np.multiply(tmp, kernel[r + k], out=tmp)
        np.add(out, tmp, out=out)
    return out


def box_valid(x: np.ndarray, size: int, axis: int) -> np.ndarray:
    """Unnormalised running sum of ``size`` along ``axis`` (-1 or -2), 'valid' part only."""
    n = x.shape[axis] - size + 1
    out = _take(x, 0, n, axis).copy()
    for k in range(1, size):
        out += _take(x, k, n, axis)
    return out


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of (H, W) float32 (rows first, then columns; REFLECT_101 border,
    H and W larger than the kernel's radius)."""
    kernel = gaussian_kernel(float(sigma))
    r = len(kernel) // 2
    padded = np.pad(np.asarray(image, dtype=np.float32), r, mode="reflect")
    h = image.shape[0]
    out = np.empty(image.shape, np.float32)
    for i in range(0, h, BLOCK_ROWS):
        j = min(i + BLOCK_ROWS, h)
        rows = correlate_valid(padded[i : j + 2 * r], kernel, -1)
        out[i:j] = correlate_valid(rows, kernel, -2)
    return out


def patches(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, radius: int) -> np.ndarray:
    """The (N, 2 radius + 1, 2 radius + 1) windows of (H, W) ``image`` centred on (rows, cols),
    the image extended by REFLECT_101 (radius < H, W)."""
    padded = np.pad(np.asarray(image, dtype=np.float32), radius, mode="reflect")
    size = 2 * radius + 1
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
    return windows[np.asarray(rows), np.asarray(cols)]


def min_eigenvalue_valid(x: np.ndarray, block_size: int) -> np.ndarray:
    """Smaller eigenvalue of the structure tensor of ``x`` (..., h, w) float32, 'valid' part
    (..., h - block_size - 1, w - block_size - 1): 3x3 Sobel derivatives, their products summed
    over ``block_size`` x ``block_size``, scaled as OpenCV's ``cornerMinEigenVal(x, block_size,
    ksize=3)`` (so thresholds carry over)."""
    scale = np.float32(1.0 / (4.0 * block_size))
    smooth = np.array([1.0, 2.0, 1.0], np.float32)  # correlate_valid's symmetric [1, 2, 1]
    h, w = x.shape[-2] - 2, x.shape[-1] - 2
    ddx = _take(x, 2, w, -1) - _take(x, 0, w, -1)  # [-1, 0, 1] along x
    ddy = _take(x, 2, h, -2) - _take(x, 0, h, -2)  # [-1, 0, 1] along y
    dx = correlate_valid(ddx, smooth, -2) * scale  # [1, 2, 1] along y
    dy = correlate_valid(ddy, smooth, -1) * scale  # [1, 2, 1] along x

    def box(v: np.ndarray) -> np.ndarray:
        return box_valid(box_valid(v, block_size, -1), block_size, -2)

    a = box(dx * dx) * np.float32(0.5)
    b = box(dx * dy)
    c = box(dy * dy) * np.float32(0.5)
    d = a - c
    return (a + c) - np.sqrt(d * d + b * b)


# --- resampling: one axis at a time, weights computed in float64 and applied in float32 -------


def _taps_linear(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    scale = n_in / n_out
    src = (np.arange(n_out, dtype=np.float64) + 0.5) * scale - 0.5
    i0 = np.floor(src)
    t = src - i0
    i0 = i0.astype(np.int64)
    t = np.where(i0 < 0, 0.0, np.where(i0 >= n_in - 1, 0.0, t))
    i0 = np.clip(i0, 0, n_in - 1)
    return np.stack([i0, np.minimum(i0 + 1, n_in - 1)]), np.stack([1.0 - t, t])


def _taps_cubic(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    a = -0.75  # OpenCV's INTER_CUBIC
    scale = n_in / n_out
    src = (np.arange(n_out, dtype=np.float64) + 0.5) * scale - 0.5
    i0 = np.floor(src)
    t = src - i0
    t1, u = t + 1.0, 1.0 - t
    w0 = ((a * t1 - 5.0 * a) * t1 + 8.0 * a) * t1 - 4.0 * a
    w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
    w2 = ((a + 2.0) * u - (a + 3.0)) * u * u + 1.0
    w3 = 1.0 - w0 - w1 - w2
    idx = np.clip(i0.astype(np.int64) + np.arange(-1, 3)[:, None], 0, n_in - 1)
    return idx, np.stack([w0, w1, w2, w3])


def _taps_area(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Each output pixel the mean of the input interval it covers (downsampling)."""
    scale = n_in / n_out
    lo = np.arange(n_out, dtype=np.float64) * scale
    hi = lo + scale
    first = np.floor(lo).astype(np.int64)
    k = int(np.ceil(scale)) + 1
    idx = first + np.arange(k)[:, None]  # (K, n_out)
    left = np.maximum(idx.astype(np.float64), lo)
    right = np.minimum(idx.astype(np.float64) + 1.0, hi)
    w = np.clip(right - left, 0.0, None) / scale
    w = np.where(idx < n_in, w, 0.0)
    return np.clip(idx, 0, n_in - 1), w


_TAPS = {"linear": _taps_linear, "cubic": _taps_cubic, "area": _taps_area}


@lru_cache(maxsize=64)
def _taps(kind: str, n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
    """Source indices (K, n_out) and float32 weights (K, n_out) of one axis; read-only."""
    idx, w = _TAPS[kind](n_in, n_out)
    idx, w = np.ascontiguousarray(idx), w.astype(np.float32)
    idx.setflags(write=False)
    w.setflags(write=False)
    return idx, w


def _resample_columns(image: np.ndarray, kind: str, width: int) -> np.ndarray:
    idx, w = _taps(kind, image.shape[1], width)
    out = np.take(image, idx[0], axis=1) * w[0]
    for k in range(1, len(idx)):
        out += np.take(image, idx[k], axis=1) * w[k]
    return out


def _resample_rows(image: np.ndarray, kind: str, height: int) -> np.ndarray:
    idx, w = _taps(kind, image.shape[0], height)
    out = np.empty((height, image.shape[1]), np.float32)
    for i in range(0, height, BLOCK_ROWS):
        j = min(i + BLOCK_ROWS, height)
        block = np.take(image, idx[0, i:j], axis=0) * w[0, i:j, None]
        for k in range(1, len(idx)):
            block += np.take(image, idx[k, i:j], axis=0) * w[k, i:j, None]
        out[i:j] = block
    return out


def resize(image: np.ndarray, height: int, width: int, kind: str) -> np.ndarray:
    """(h, w) float32 resampled to (height, width) float32; ``kind``: "linear", "cubic" (both
    with OpenCV's pixel-centre alignment and clamped borders) or "area" (the mean over each
    output pixel's footprint, for downsampling). Columns first, then rows; "area" rows first."""
    image = np.asarray(image, dtype=np.float32)
    if kind == "area":
        return _resample_columns(_resample_rows(image, kind, height), kind, width)
    return _resample_rows(_resample_columns(image, kind, width), kind, height)


@lru_cache(maxsize=8)
def _power_table(p: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(n + 1, dtype=np.float64) / n
    values = power(s * s, p)
    base, slope = values[:-1].astype(np.float32), (values[1:] - values[:-1]).astype(np.float32)
    base.setflags(write=False)
    slope.setflags(write=False)
    return base, slope


def unit_power(x: np.ndarray, p: float, intervals: int = 4096) -> np.ndarray:
    """x**p (float32) for x (H, W) in [0, 1], fast: linear between the values at ``intervals``
    + 1 points evenly spaced in sqrt(x). For p = 1/2.2 the error is below 2e-5 near 0 and below
    2e-7 above x = 1e-4."""
    x = np.asarray(x)
    base, slope = _power_table(float(p), intervals)
    out = np.empty(x.shape, np.float32)
    for i in range(0, x.shape[0], BLOCK_ROWS):
        t = np.sqrt(np.clip(x[i : i + BLOCK_ROWS], 0.0, 1.0).astype(np.float32))
        t *= np.float32(intervals)
        k = t.astype(np.int32)
        np.minimum(k, intervals - 1, out=k)
        t -= k.astype(np.float32)  # the position within the interval, exact
        t *= np.take(slope, k)
        t += np.take(base, k)
        out[i : i + BLOCK_ROWS] = t
    return out
