from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from xspec.evaluation.metrics import nms_peaks, window_max


@pytest.mark.parametrize(("shape", "radius"), [((1, 64, 80), 4), ((3, 17, 9), 2), ((2, 6, 7), 0)])
def test_window_max_equals_max_pool(shape: tuple[int, ...], radius: int) -> None:
    values = torch.randn(shape, generator=torch.Generator().manual_seed(0))
    values[0, :3, :3] = 1.5  # a plateau: ties must give the same maxima too
    pooled = F.max_pool2d(values[:, None], 2 * radius + 1, stride=1, padding=radius)[:, 0]
    assert torch.equal(window_max(values, radius), pooled)


def test_window_max_radius_beyond_the_image_is_the_global_max() -> None:
    values = torch.randn(2, 4, 5, generator=torch.Generator().manual_seed(1))
    out = window_max(values, 6)
    assert torch.equal(out, values.amax(dim=(1, 2), keepdim=True).expand_as(values))


def test_nms_peaks_keeps_strict_local_maxima_only() -> None:
    heat = torch.zeros(1, 12, 12)
    heat[0, 2, 2], heat[0, 2, 4], heat[0, 9, 9] = 0.9, 0.5, 0.3
    peaks = nms_peaks(heat, radius=2)
    # (2, 4) lies within 2 px of the stronger (2, 2); zeros are never peaks
    assert torch.nonzero(peaks[0]).tolist() == [[2, 2], [9, 9]]
