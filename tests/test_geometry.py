"""xspec.geometry: one class per function (shape, known answer, gradcheck in float64)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from kornia.geometry.conversions import normalize_homography as kornia_normalize_homography
from kornia.geometry.linalg import transform_points as kornia_transform_points

from xspec.geometry import (
    apply_homography,
    from_homogeneous,
    image_corners,
    image_corners_np,
    mean_corner_error,
    mean_corner_error_np,
    normalization_matrix,
    normalize_homography,
    normalize_points,
    normalized_corners,
    safe_inverse,
    transform_points,
    transform_points_np,
    unit_to_pixels_np,
)

DOUBLE = torch.float64
SIZE = (240, 320)  # (H, W)


def _homography(b: int = 3, perspective: float = 2e-4, seed: int = 0) -> torch.Tensor:
    """(b, 3, 3) float64 near-identity homographies with some perspective."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(b, 3, 3, generator=g, dtype=DOUBLE)
    scale = torch.tensor(
        [[0.1, 0.1, 10.0], [0.1, 0.1, 10.0], [perspective, perspective, 0.0]], dtype=DOUBLE
    )
    return torch.eye(3, dtype=DOUBLE) + noise * scale


def _points(b: int = 3, n: int = 20, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, n, 2, generator=g, dtype=DOUBLE) * torch.tensor([319.0, 239.0])


def _translation(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


class TestImageCorners:
    def test_known_answer(self) -> None:
        expected = [[0.0, 0.0], [319.0, 0.0], [319.0, 239.0], [0.0, 239.0]]
        assert image_corners(SIZE).tolist() == expected
        assert image_corners(SIZE, dtype=DOUBLE).dtype == DOUBLE

    def test_numpy_twin(self) -> None:
        corners = image_corners_np(SIZE)
        assert corners.dtype == np.float64 and corners.shape == (4, 2)
        np.testing.assert_array_equal(corners, image_corners(SIZE, dtype=DOUBLE).numpy())

    def test_normalized_corners_are_the_outer_edges(self) -> None:
        # the corner pixels' outer edges, half a pixel beyond their centres, normalise to +-1
        edges = torch.tensor([[-0.5, -0.5], [319.5, -0.5], [319.5, 239.5], [-0.5, 239.5]])
        torch.testing.assert_close(
            normalize_points(edges.double(), SIZE), normalized_corners(DOUBLE), rtol=0, atol=1e-12
        )


class TestApplyHomography:
    def test_shape(self) -> None:
        h, p = _homography(3), _points(3, 7)
        assert apply_homography(h, p).shape == (3, 7, 3)
        assert apply_homography(h, p[0]).shape == (3, 7, 3)  # shared points
        assert apply_homography(h[0], p[0]).shape == (7, 3)

    def test_shared_points_equal_the_batched_product(self) -> None:
        # Equal up to the rounding of a 3-term dot product, not bit for bit: which BLAS kernel
        # runs each layout, and in which order it sums, depends on the CPU (a Xeon with AVX-512
        # gave equal bits, a Zen 2 EPYC with AVX2 did not). Each result is within 3 eps of the
        # exact sum |h| . |(x, y, 1)|, so two of them are within 6 eps of each other.
        for dtype in (torch.float32, DOUBLE):
            h, p = _homography(16).to(dtype), _points(1, 300)[0].to(dtype)
            shared = apply_homography(h, p)
            batched = apply_homography(h, p.expand(16, -1, -1))
            bound = 6 * torch.finfo(dtype).eps * apply_homography(h.abs(), p.abs())
            assert shared.shape == batched.shape == (16, 300, 3)
            assert ((shared - batched).abs() <= bound).all()

    def test_gradcheck(self) -> None:
        h = _homography(2).requires_grad_()
        p = _points(2, 5).requires_grad_()
        assert torch.autograd.gradcheck(apply_homography, (h, p))


class TestFromHomogeneous:
    def test_known_answer(self) -> None:
        points = torch.tensor([[[2.0, 4.0, 2.0], [2.0, 4.0, -2.0], [3.0, 6.0, 0.0]]], dtype=DOUBLE)
        out = from_homogeneous(points, eps=1e-2)
        expected = torch.tensor([[[1.0, 2.0], [-1.0, -2.0], [300.0, 600.0]]], dtype=DOUBLE)
        torch.testing.assert_close(out, expected)

    def test_the_rule_near_w_zero(self) -> None:
        w = torch.tensor([1e-9, -1e-9, 0.0, 1e-6, -1e-6], dtype=DOUBLE)
        points = torch.stack([torch.ones_like(w), torch.ones_like(w), w], -1)
        x = from_homogeneous(points, eps=1e-8)[:, 0]
        torch.testing.assert_close(x, torch.tensor([1e8, -1e8, 1e8, 1e6, -1e6], dtype=DOUBLE))
        exact = from_homogeneous(points, eps=0.0)[:, 0]
        assert exact[2] == math.inf and torch.equal(exact[3:], x[3:])

    def test_gradients_finite_at_w_zero(self) -> None:
        points = torch.tensor([[1.0, 2.0, 0.0], [1.0, 2.0, 1e-14]], dtype=DOUBLE)
        points.requires_grad_()
        from_homogeneous(points).sum().backward()
        assert points.grad.isfinite().all()

    def test_gradcheck(self) -> None:
        points = torch.rand(2, 5, 3, dtype=DOUBLE) + 0.5
        assert torch.autograd.gradcheck(from_homogeneous, (points.requires_grad_(),))


class TestTransformPoints:
    def test_shape(self) -> None:
        h, p = _homography(3), _points(3, 11)
        assert transform_points(h, p).shape == (3, 11, 2)
        assert transform_points(h, p[0]).shape == (3, 11, 2)
        assert transform_points(h[0], p[0]).shape == (11, 2)
        assert transform_points(h, p, split=True).shape == (3, 11, 2)

    def test_known_answer(self) -> None:
        h = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]]], dtype=DOUBLE)
        p = torch.tensor([[[1.0, 1.0], [0.0, 3.0]]], dtype=DOUBLE)
        expected = torch.tensor([[[3.0, 0.0], [1.0, 2.0]]], dtype=DOUBLE)
        for split in (False, True):
            torch.testing.assert_close(transform_points(h, p, split=split), expected)
        # scale-free
        torch.testing.assert_close(transform_points(-4.0 * h, p), expected)

    def test_matches_opencv_and_kornia(self) -> None:
        h, p = _homography(1, 1e-3), _points(1, 50)
        cv = cv2.perspectiveTransform(p.numpy(), h[0].numpy())
        torch.testing.assert_close(transform_points(h, p), torch.from_numpy(cv))
        torch.testing.assert_close(transform_points(h, p), kornia_transform_points(h, p))

    def test_split_is_the_same_map(self) -> None:
        h, p = _homography(4, 1e-3), _points(4, 100)
        torch.testing.assert_close(transform_points(h, p, split=True), transform_points(h, p))

    def test_inverse_round_trip(self) -> None:
        h, p = _homography(3), _points(3)
        back = transform_points(torch.linalg.inv(h), transform_points(h, p))
        torch.testing.assert_close(back, p)

    def test_point_on_the_horizon_stays_finite(self) -> None:
        h = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.0, -1.0]]], dtype=DOUBLE)
        p = torch.tensor([[[2.0, 5.0], [1.0, 1.0]]], dtype=DOUBLE, requires_grad=True)
        for split in (False, True):
            out = transform_points(h, p, split=split)
            (grad,) = torch.autograd.grad(out.sum(), p)
            assert out.isfinite().all() and grad.isfinite().all()
            assert out[0, 0, 0].item() == pytest.approx(2.0 / 1e-12, rel=1e-6)  # w = 0 -> +eps
        assert transform_points(h, p.detach(), eps=0.0)[0, 0, 0] == math.inf

    @pytest.mark.parametrize("split", [False, True])
    def test_gradcheck(self, split: bool) -> None:
        h = _homography(2, 1e-3).requires_grad_()
        p = _points(2, 6).requires_grad_()
        assert torch.autograd.gradcheck(lambda a, b: transform_points(a, b, split=split), (h, p))


class TestTransformPointsNp:
    def test_translation(self) -> None:
        out = transform_points_np(_translation(3.0, -2.0), np.array([[1.0, 1.0], [0.0, 5.0]]))
        np.testing.assert_allclose(out, [[4.0, -1.0], [3.0, 3.0]])

    def test_matches_opencv_inverse_and_torch(self) -> None:
        h = _homography(1, 1e-3)[0].numpy()
        pts = np.random.default_rng(0).uniform(0, 200, (50, 2))
        cv = cv2.perspectiveTransform(pts[None], h)[0]
        np.testing.assert_allclose(transform_points_np(h, pts), cv, atol=1e-9)
        back = transform_points_np(np.linalg.inv(h), transform_points_np(h, pts))
        np.testing.assert_allclose(back, pts)
        torch_out = transform_points(torch.from_numpy(h), torch.from_numpy(pts))
        np.testing.assert_allclose(transform_points_np(h, pts), torch_out.numpy(), rtol=1e-12)

    def test_empty(self) -> None:
        assert transform_points_np(np.eye(3), np.zeros((0, 2))).shape == (0, 2)

    def test_exact_division_at_infinity(self) -> None:
        h = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.0, -1.0]])
        out = transform_points_np(h, np.array([[2.0, 5.0], [0.0, 0.0]]))
        assert np.isinf(out[0]).all() and np.isfinite(out[1]).all()


class TestNormalizationMatrix:
    def test_known_answer(self) -> None:
        t = normalization_matrix((4, 5), torch.zeros(1, dtype=DOUBLE))
        expected = torch.tensor([[0.4, 0.0, -0.8], [0.0, 0.5, -0.75], [0.0, 0.0, 1.0]])
        torch.testing.assert_close(t, expected.to(DOUBLE))

    @pytest.mark.parametrize("dtype", [torch.float32, DOUBLE])
    def test_bit_identical_to_the_formula(self, dtype: torch.dtype) -> None:
        # (1 - W) / W (kornia) and 1 / W - 1 (the code before kornia) give the same bits
        like = torch.zeros(1, dtype=dtype)
        for h, w in ((240, 320), (512, 640), (128, 160), (64, 96), (256, 320)):
            formula = like.new_tensor(
                [[2.0 / w, 0.0, 1.0 / w - 1.0], [0.0, 2.0 / h, 1.0 / h - 1.0], [0, 0, 1]]
            )
            assert torch.equal(normalization_matrix((h, w), like), formula)


class TestNormalizePoints:
    def test_known_answer(self) -> None:
        p = torch.tensor([[-0.5, -0.5], [319.5, 239.5], [159.5, 119.5]])
        expected = torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]])
        torch.testing.assert_close(normalize_points(p, SIZE), expected, rtol=0, atol=1e-6)

    def test_agrees_with_the_matrix(self) -> None:
        p = _points(2, 10)
        t = normalization_matrix(SIZE, p)
        torch.testing.assert_close(normalize_points(p, SIZE), transform_points(t, p))

    def test_gradcheck(self) -> None:
        p = _points(1, 5).requires_grad_()
        assert torch.autograd.gradcheck(lambda x: normalize_points(x, SIZE), (p,))


class TestNormalizeHomography:
    def test_shape(self) -> None:
        assert normalize_homography(_homography(5), SIZE).shape == (5, 3, 3)

    def test_commutes_with_points(self) -> None:
        h, p = _homography(), _points()
        lhs = transform_points(normalize_homography(h, SIZE), normalize_points(p, SIZE))
        rhs = normalize_points(transform_points(h, p), SIZE)
        torch.testing.assert_close(lhs, rhs)

    def test_scale_free(self) -> None:
        h = _homography()
        a, b = normalize_homography(h, SIZE), normalize_homography(-3.0 * h, SIZE)
        torch.testing.assert_close(a, b)
        torch.testing.assert_close(a[:, 2, 2], torch.ones(3, dtype=DOUBLE))

    def test_agrees_with_kornia(self) -> None:
        h = _homography()
        ours = normalize_homography(h, SIZE)
        theirs = kornia_normalize_homography(h, SIZE, SIZE, align_corners=False)
        torch.testing.assert_close(ours, theirs / theirs[:, 2:, 2:])

    def test_gradcheck(self) -> None:
        h = _homography(2).requires_grad_()
        assert torch.autograd.gradcheck(lambda x: normalize_homography(x, SIZE), (h,))


class TestUnitToPixelsNp:
    def test_edges(self) -> None:
        np.testing.assert_allclose(
            unit_to_pixels_np(np.array([[0.0, 0.0], [1.0, 1.0], [0.5, 0.5]]), (4, 6)),
            [[-0.5, -0.5], [5.5, 3.5], [2.5, 1.5]],
        )


class TestSafeInverse:
    def test_known_answer(self) -> None:
        h = _homography()
        torch.testing.assert_close(safe_inverse(h), torch.linalg.inv(h))
        diagonal = torch.diag(torch.tensor([2.0, 4.0, 0.5], dtype=DOUBLE))[None]
        expected = torch.diag(torch.tensor([0.5, 0.25, 2.0], dtype=DOUBLE))[None]
        torch.testing.assert_close(safe_inverse(diagonal), expected)

    def test_singular_is_finite(self) -> None:
        singular = torch.zeros(2, 3, 3, dtype=DOUBLE, requires_grad=True)
        out = safe_inverse(singular)
        out.sum().backward()
        assert out.isfinite().all() and singular.grad.isfinite().all()

    def test_gradcheck(self) -> None:
        h = _homography(2).requires_grad_()
        assert torch.autograd.gradcheck(safe_inverse, (h,))


class TestMeanCornerError:
    truth = torch.tensor([[[1.02, 0.05, 7.0], [-0.03, 0.98, -4.0], [1e-4, -2e-4, 1.0]]])

    def test_shape(self) -> None:
        ace = mean_corner_error(_homography(4), _homography(4, seed=1), (512, 640))
        assert ace.shape == (4,) and ace.dtype == DOUBLE

    def test_truth_is_zero(self) -> None:
        ace = mean_corner_error(self.truth, self.truth, (512, 640))
        assert ace.item() == pytest.approx(0.0, abs=1e-9)

    def test_translation_in_target(self) -> None:
        # H_est = T H_true, T a (3, 4) px shift of the target. ACE pulls the corners back into
        # the source (H_true^-1 T^-1 H_true c), so the error is exactly |t| = 5 px when the
        # truth is an isometry (rotation + translation).
        c, s = math.cos(0.3), math.sin(0.3)
        rigid = torch.tensor([[[c, -s, 12.0], [s, c, -7.0], [0.0, 0.0, 1.0]]], dtype=DOUBLE)
        shift = torch.tensor(_translation(3.0, 4.0))[None]
        ace = mean_corner_error(shift @ rigid, rigid, (512, 640))
        assert ace.item() == pytest.approx(5.0, abs=1e-9)

    def test_translation_in_source(self) -> None:
        # H_est = H_true T: H_est^-1 H_true = T^-1, 5 px at every corner for any truth.
        shift = torch.tensor(_translation(3.0, 4.0))[None]
        truth = self.truth.double()
        ace = mean_corner_error(truth @ shift, truth, (512, 640))
        assert ace.item() == pytest.approx(5.0, abs=1e-9)

    def test_failure_and_infinity_are_inf(self) -> None:
        ace = mean_corner_error(self.truth, self.truth, (512, 640), torch.tensor([False]))
        assert math.isinf(ace.item())
        # H_est^-1 sends the corner (0, 0) to w = 0, exactly
        swap = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]])
        assert math.isinf(mean_corner_error(swap, torch.eye(3)[None], (512, 640)).item())


class TestMeanCornerErrorNp:
    def test_known_answers(self) -> None:
        h = _homography(1, seed=4)[0].numpy()
        assert mean_corner_error_np(h, h, (512, 640)) == pytest.approx(0.0, abs=1e-6)
        shift = _translation(3.0, 4.0)
        assert mean_corner_error_np(np.eye(3), shift, (512, 640)) == pytest.approx(5.0)

    def test_agrees_with_torch(self) -> None:
        est, truth = _homography(4, seed=5), _homography(4, seed=6)
        ace = mean_corner_error(est, truth, (512, 640))
        for e, t, a in zip(est.numpy(), truth.numpy(), ace.tolist(), strict=True):
            assert mean_corner_error_np(e, t, (512, 640)) == pytest.approx(a, rel=1e-9)

    def test_failures_are_inf(self) -> None:
        assert mean_corner_error_np(None, np.eye(3), (512, 640)) == math.inf
        assert mean_corner_error_np(np.zeros((3, 3)), np.eye(3), (512, 640)) == math.inf
        assert mean_corner_error_np(np.full((3, 3), np.nan), np.eye(3), (512, 640)) == math.inf
        swap = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # (0, 0) to w = 0
        assert mean_corner_error_np(swap, np.eye(3), (512, 640)) == math.inf
