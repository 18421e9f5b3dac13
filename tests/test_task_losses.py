from __future__ import annotations

import pytest
import torch

from xspec.geometry import transform_points
from xspec.registration import weighted_dlt
from xspec.training.losses import corner_loss, frobenius_loss, transfer_loss, welsch

DOUBLE = torch.float64
SIZE = (240, 320)


def _homography(b: int = 3) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(b, 3, 3, generator=g, dtype=DOUBLE)
    scale = torch.tensor([[0.1, 0.1, 10.0], [0.1, 0.1, 10.0], [2e-4, 2e-4, 0.0]], dtype=DOUBLE)
    return torch.eye(3, dtype=DOUBLE) + noise * scale


def _perturbed(h: torch.Tensor, size: float) -> torch.Tensor:
    """H followed by a translation of ``size`` pixels and a small rotation growing with it."""
    angle = torch.tensor(size * 1e-3, dtype=DOUBLE)
    c, s = torch.cos(angle), torch.sin(angle)
    delta = torch.stack(
        [
            torch.stack([c, -s, torch.tensor(size, dtype=DOUBLE)]),
            torch.stack([s, c, torch.tensor(-size / 2, dtype=DOUBLE)]),
            torch.tensor([0.0, 0.0, 1.0], dtype=DOUBLE),
        ]
    )
    return delta @ h


class TestWelsch:
    def test_known_values(self) -> None:
        x = torch.tensor([0.0, 0.1, -0.1, 10.0])
        out = welsch(x, c=0.1)
        assert out[0] == 0 and out[3].item() == pytest.approx(1.0)
        assert out[1].item() == pytest.approx(1 - torch.exp(torch.tensor(-0.5)).item())
        assert out[1] == out[2]

    def test_gradcheck(self) -> None:
        x = torch.randn(8, dtype=DOUBLE, requires_grad=True)
        assert torch.autograd.gradcheck(welsch, (x,))


class TestHomographyLosses:
    @pytest.mark.parametrize("loss", [corner_loss, frobenius_loss])
    def test_zero_at_ground_truth(self, loss) -> None:  # noqa: ANN001
        h = _homography()
        assert loss(h, h, SIZE).item() == pytest.approx(0.0, abs=1e-12)
        assert loss(2.5 * h, h, SIZE).item() == pytest.approx(0.0, abs=1e-12)  # scale-free

    @pytest.mark.parametrize("loss", [corner_loss, frobenius_loss])
    def test_monotone_in_the_error(self, loss) -> None:  # noqa: ANN001
        h = _homography()
        values = [loss(_perturbed(h, s), h, SIZE).item() for s in (0.0, 0.5, 2.0, 5.0, 20.0, 80.0)]
        assert all(b > a for a, b in zip(values, values[1:], strict=False))
        assert values[-1] <= 1.0

    @pytest.mark.parametrize("loss", [corner_loss, frobenius_loss])
    def test_mask_excludes_failures(self, loss) -> None:  # noqa: ANN001
        h = _homography()
        est = h.clone()
        est[1] = torch.eye(3)
        mask = torch.tensor([True, False, True])
        assert loss(est, h, SIZE, mask=mask).item() == pytest.approx(0.0, abs=1e-12)
        assert loss(est, h, SIZE).item() > 0.01
        assert loss(est, h, SIZE, mask=torch.zeros(3, dtype=torch.bool)).item() == 0.0

    @pytest.mark.parametrize("loss", [corner_loss, frobenius_loss])
    def test_gradcheck(self, loss) -> None:  # noqa: ANN001
        h = _homography(2)
        est = _perturbed(h, 3.0).requires_grad_()
        assert torch.autograd.gradcheck(lambda e: loss(e, h, SIZE), (est,))

    @pytest.mark.parametrize("loss", [corner_loss, frobenius_loss])
    def test_singular_estimate_is_finite(self, loss) -> None:  # noqa: ANN001
        est = torch.zeros(2, 3, 3, requires_grad=True)
        value = loss(est, _homography(2).float(), SIZE)
        value.backward()
        assert value.isfinite() and est.grad.isfinite().all()


class TestTransferLoss:
    def _points(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        src = torch.rand(h.shape[0], 30, 2, dtype=DOUBLE) * torch.tensor([319.0, 239.0])
        return src, transform_points(h, src)

    def test_zero_at_ground_truth(self) -> None:
        h = _homography()
        src, dst = self._points(h)
        assert transfer_loss(h, src, dst, SIZE).item() == pytest.approx(0.0, abs=1e-12)

    def test_monotone_in_the_error(self) -> None:
        h = _homography()
        src, dst = self._points(h)
        offsets = (0.0, 0.5, 2.0, 5.0, 20.0, 80.0)
        values = [transfer_loss(h, src, dst + s, SIZE).item() for s in offsets]
        assert all(b > a for a, b in zip(values, values[1:], strict=False))

    def test_gradcheck(self) -> None:
        h = _homography(2)
        src, dst = self._points(h)
        src = src[:, :5].requires_grad_()
        dst = (dst[:, :5] + 2.0).requires_grad_()
        assert torch.autograd.gradcheck(lambda s, d: transfer_loss(h, s, d, SIZE), (src, dst))


def test_degenerate_batch_finite_losses_and_gradients() -> None:
    """All-zero weights: ok False, identity estimate, finite losses and gradients upstream."""
    h = _homography(2).float()
    src = (torch.rand(2, 50, 2) * 300).requires_grad_()
    dst_offset = torch.zeros(2, 50, 2, requires_grad=True)
    scores = torch.rand(2, 50, requires_grad=True)
    dst = transform_points(h, src) + dst_offset
    weights = scores * torch.tensor([[0.0], [1.0]])  # the first pair has no weight
    est, ok = weighted_dlt(src, dst, weights)
    assert ok.tolist() == [False, True]
    total = (
        corner_loss(est, h, SIZE, mask=ok)
        + frobenius_loss(est, h, SIZE, mask=ok)
        + transfer_loss(h, src, dst, SIZE)
        + corner_loss(est, h, SIZE)  # unmasked: the failure's identity counts, still finite
    )
    total.backward()
    assert total.isfinite()
    for t in (src, dst_offset, scores):
        assert t.grad.isfinite().all()
