from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from xspec.geometry import apply_homography, from_homogeneous
from xspec.model.network import cell_centers
from xspec.training.losses import (
    DUSTBIN,
    descriptor_correspondence,
    descriptor_loss,
    descriptor_positives,
    detector_loss,
    dual_softmax_loss,
    keypoint_class_weights,
    valid_cells,
)


def _labels() -> torch.Tensor:
    return torch.tensor([[[5, DUSTBIN], [DUSTBIN, 63]]])  # (1, 2, 2)


class TestDetectorLoss:
    def test_perfect_prediction_scores_lower(self) -> None:
        labels, valid = _labels(), torch.ones(1, 2, 2, dtype=torch.bool)
        perfect = F.one_hot(labels, 65).permute(0, 3, 1, 2).float() * 20
        wrong = torch.roll(perfect, 1, dims=1)
        assert detector_loss(perfect, labels, valid) < 1e-6
        assert detector_loss(wrong, labels, valid) > 10

    def test_weights_follow_the_formula(self) -> None:
        labels, valid = _labels(), torch.ones(1, 2, 2, dtype=torch.bool)
        logits = torch.zeros(1, 65, 2, 2)  # uniform: every cell costs log 65
        plain = detector_loss(logits, labels, valid)
        weighted = detector_loss(logits, labels, valid, keypoint_class_weights())
        assert plain.item() == pytest.approx(math.log(65))
        # two keypoint cells (64/65) and two dustbin cells (1/65), a plain mean over 4 cells
        assert weighted.item() == pytest.approx((2 * 64 / 65 + 2 / 65) / 4 * math.log(65))

    def test_masked_cells_contribute_nothing(self) -> None:
        labels = _labels()
        valid = torch.tensor([[[True, False], [True, False]]])
        logits = torch.randn(1, 65, 2, 2, generator=torch.Generator().manual_seed(0))
        changed = logits.clone()
        changed[..., 1] = 100 * torch.randn(1, 65, 2)
        assert torch.equal(
            detector_loss(logits, labels, valid), detector_loss(changed, labels, valid)
        )
        expected = F.cross_entropy(logits[..., 0], labels[..., 0])
        assert detector_loss(logits, labels, valid).item() == pytest.approx(expected.item())

    def test_no_valid_cell_is_zero_not_nan(self) -> None:
        labels = _labels()
        loss = detector_loss(torch.randn(1, 65, 2, 2), labels, torch.zeros(1, 2, 2, dtype=bool))
        assert loss.item() == 0.0


class TestValidCells:
    def test_one_invalid_pixel_invalidates_its_cell(self) -> None:
        valid = torch.ones(1, 16, 24, dtype=torch.bool)
        valid[0, 9, 17] = False
        cells = valid_cells(valid)
        assert cells.shape == (1, 2, 3)
        assert cells.sum() == 5 and not cells[0, 1, 2]


def _orthonormal(n: int, d: int, hc: int, wc: int) -> torch.Tensor:
    q, _ = torch.linalg.qr(torch.randn(d, n, generator=torch.Generator().manual_seed(1)))
    return q.T.reshape(hc, wc, d).permute(2, 0, 1)[None]  # (1, D, Hc, Wc)


class TestDescriptorLoss:
    EYE = torch.eye(3)[None]

    def test_correspondence_identity_and_shift(self) -> None:
        assert torch.equal(descriptor_correspondence(self.EYE, (2, 3))[0], torch.eye(6, dtype=bool))
        shift = torch.tensor([[[1.0, 0, 8], [0, 1, 0], [0, 0, 1]]])  # one cell to the right
        s = descriptor_correspondence(shift, (1, 3))[0]
        assert s.tolist() == [[False, True, False], [False, False, True], [False] * 3]
        near = torch.tensor([[[1.0, 0, 3.9], [0, 1, 0], [0, 0, 1]]])  # within 4 px of itself
        assert torch.equal(descriptor_correspondence(near, (1, 3))[0], torch.eye(3, dtype=bool))

    def test_zero_when_positives_agree_and_negatives_apart(self) -> None:
        desc = _orthonormal(6, 8, 2, 3)
        valid = torch.ones(1, 2, 3, dtype=torch.bool)
        assert descriptor_loss(desc, desc, self.EYE, valid, valid).item() == pytest.approx(
            0, abs=1e-4
        )

    def test_known_value_all_equal_descriptors(self) -> None:
        desc = F.normalize(torch.ones(1, 8, 2, 3), dim=1)
        valid = torch.ones(1, 2, 3, dtype=torch.bool)
        # positives: dot 1 = m_p, no loss; 30 negatives of 36 pairs each cost 1 - 0.2
        loss = descriptor_loss(desc, desc, self.EYE, valid, valid)
        assert loss.item() == pytest.approx(0.8 * 30 / 36, rel=1e-5)

    def test_positive_weight(self) -> None:
        desc = _orthonormal(6, 8, 2, 3)
        valid = torch.ones(1, 2, 3, dtype=torch.bool)
        # target = negated source: 6 positives cost lambda_p * (1 - (-1)), negatives dot 0
        loss = descriptor_loss(desc, -desc, self.EYE, valid, valid, lambda_p=250.0)
        assert loss.item() == pytest.approx(6 * 250 * 2 / 36)

    def test_invalid_cells_are_masked(self) -> None:
        desc = _orthonormal(6, 8, 2, 3)
        valid = torch.ones(1, 2, 3, dtype=torch.bool)
        target_valid = valid.clone()
        target_valid[0, 0, 0] = False
        bad = desc.clone()
        bad[:, :, 0, 0] = -bad[:, :, 0, 0]  # would be a costly positive if it counted
        loss = descriptor_loss(desc, bad, self.EYE, valid, target_valid)
        assert loss.item() == pytest.approx(0, abs=1e-4)


def _within(h: torch.Tensor, shape: tuple[int, int], threshold: float) -> torch.Tensor:
    """(B, N, N): warped source centre i within ``threshold`` of target centre j, in front."""
    centres = cell_centers(*shape).to(h)
    mapped = apply_homography(h, centres.expand(len(h), -1, -1))
    dist = (from_homogeneous(mapped, 1e-8)[:, :, None] - centres).norm(dim=-1)
    return (dist <= threshold) & (mapped[..., 2:] > 1e-8)


def _random_homographies(b: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([[0.1, 0.1, 20.0], [0.1, 0.1, 20.0], [1e-3, 1e-3, 0.0]])
    return torch.eye(3) + torch.randn(b, 3, 3, generator=g) * scale


@pytest.mark.parametrize("threshold", [2.0, 4.0, 9.0])
def test_positives_are_the_pairs_within_the_threshold(threshold: float) -> None:
    """The grid search finds every pair whose distance, computed directly, is within the
    threshold, and no other, in ``nonzero``'s order; points behind the camera match nothing."""
    hc, wc = 9, 11
    h = _random_homographies(6, seed=int(threshold))
    h[5, 2] = torch.tensor([0.0, 0.0, -1.0])  # every point behind the camera
    want = _within(h, (hc, wc), threshold)
    assert int(want.sum()) > 50 and not want[5].any()
    got = descriptor_positives(h, (hc, wc), threshold)
    assert all(torch.equal(a, w) for a, w in zip(got, want.nonzero(as_tuple=True), strict=True))
    assert torch.equal(descriptor_correspondence(h, (hc, wc), threshold), want)


def _hinge_by_definition(source, target, h, vs, vt, margin_n):
    """The docstring's mean of L_ij over the valid pairs, every pair computed."""
    s = _within(h, source.shape[-2:], 4.0).to(source.dtype)
    dot = source.flatten(2).transpose(1, 2) @ target.flatten(2)
    loss = 250.0 * s * F.relu(1.0 - dot) + (1 - s) * F.relu(dot - margin_n)
    mask = vs.flatten(1)[:, :, None] & vt.flatten(1)[:, None, :]
    return loss[mask].mean()


@pytest.mark.parametrize("margin_n", [0.2, -0.1])
def test_hinge_loss_equals_its_definition(margin_n: float) -> None:
    """Dense negatives and sparse positives give the loss over every valid pair, and its
    gradients; with m_n < 0 the invalid cells' pairs still cost nothing."""
    g = torch.Generator().manual_seed(5)
    shape = (2, 16, 6, 7)
    source = F.normalize(torch.randn(shape, generator=g, dtype=torch.float64), dim=1)
    target = F.normalize(torch.randn(shape, generator=g, dtype=torch.float64), dim=1)
    source.requires_grad_(True)
    target.requires_grad_(True)
    h = _random_homographies(2, seed=6)
    vs, vt = torch.rand(2, 6, 7, generator=g) > 0.2, torch.rand(2, 6, 7, generator=g) > 0.2
    got = descriptor_loss(source, target, h, vs, vt, margin_n=margin_n)
    want = _hinge_by_definition(source, target, h, vs, vt, margin_n)
    torch.testing.assert_close(got, want)
    got_grads = torch.autograd.grad(got, (source, target))
    want_grads = torch.autograd.grad(want, (source, target))
    for a, w in zip(got_grads, want_grads, strict=True):
        torch.testing.assert_close(a, w)


@pytest.mark.parametrize("loss", ["hinge", "dual_softmax"])
def test_descriptor_losses_pass_gradcheck(loss: str) -> None:
    """Finite differences in float64 agree with both losses' backward passes (the dual
    softmax's normalisers have a hand-written one), invalid cells on both sides."""
    g = torch.Generator().manual_seed(7)
    source = torch.randn(2, 8, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    target = torch.randn(2, 8, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    h = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1)
    h[:, 0, 2] = 3.0
    vs, vt = torch.ones(2, 3, 4, dtype=torch.bool), torch.ones(2, 3, 4, dtype=torch.bool)
    vs[0, 0, 0], vt[1, 2, 3] = False, False
    if loss == "hinge":
        fn = lambda a, b: descriptor_loss(a, b, h, vs, vt, margin_n=-0.1)  # noqa: E731
    else:
        fn = lambda a, b: dual_softmax_loss(a, b, h, vs, vt, temperature=0.5)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (source, target))
