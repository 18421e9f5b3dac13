from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from xspec.geometry import mean_corner_error, transform_points
from xspec.model.network import CELL, DUSTBIN, image_to_cells
from xspec.registration import (
    BatchEstimate,
    DifferentiablePipeline,
    Keypoints,
    WeightedPipeline,
    extract_keypoints,
    inlier_score,
    ransac_iterations,
    sample_minimal_sets,
    soft_argmax_windows,
    soft_match,
    weighted_dlt,
    weighted_ransac,
    zncc,
)
from xspec.registration.match import Matches
from xspec.registration.pipelines import extract_and_match
from xspec.registration.ransac import (
    _triplet_check,
    all_inlier_probability,
    minimal_homographies,
    opencv_ransac_batch,
    reprojection_errors,
    weighted_ransac_batch,
)

DOUBLE = torch.float64


def _homography(dtype: torch.dtype = DOUBLE) -> torch.Tensor:
    return torch.tensor([[1.05, 0.08, 4.0], [-0.06, 0.97, 3.0], [2e-4, -3e-4, 1.0]], dtype=dtype)


def _spike_logits(points: torch.Tensor, size: tuple[int, int], high: float = 30.0) -> torch.Tensor:
    """(B, N, 2) integer pixels -> (B, 65, Hc, Wc) logits with a spike at each point."""
    b = points.shape[0]
    image = torch.zeros(b, *size)
    batch = torch.arange(b)[:, None].expand(points.shape[:2])
    image[batch, points[..., 1].long(), points[..., 0].long()] = high
    cells = image_to_cells(image)
    return torch.cat([cells, torch.zeros_like(cells[:, :1])], dim=1)


class TestSoftArgmax:
    def test_spike_gives_its_pixel(self) -> None:
        size = (16, 24)
        points = torch.tensor([[[3, 5], [10, 1], [21, 14], [8, 8]]])
        logits = _spike_logits(points, size, high=40.0)
        kp = extract_keypoints(logits, F.normalize(torch.randn(1, 4, 2, 3), dim=1))
        assert kp.points.shape == (1, 6, 2)
        assert kp.scores.shape == (1, 6) and kp.descriptors.shape == (1, 6, 4)
        found = torch.cdist(points.float(), kp.points).min(dim=-1).values
        assert found.max() < 1e-4
        # Windows are row-major: (3, 5) is in window (row 0, col 0), (21, 14) in (1, 2).
        assert torch.allclose(kp.points[0, 0], torch.tensor([3.0, 5.0]), atol=1e-4)
        assert torch.allclose(kp.points[0, 5], torch.tensor([21.0, 14.0]), atol=1e-4)

    def test_uniform_window_gives_its_centre(self) -> None:
        points = soft_argmax_windows(torch.zeros(1, 8, 16))
        expected = torch.tensor([[[3.5, 3.5], [11.5, 3.5]]])
        assert torch.allclose(points, expected)

    def test_other_window_sizes(self) -> None:
        response = torch.zeros(2, 16, 16)
        response[:, 9, 2] = 50.0
        points = soft_argmax_windows(response, window=4)
        assert points.shape == (2, 16, 2)
        assert torch.allclose(points[:, 8], torch.tensor([2.0, 9.0]).expand(2, 2), atol=1e-4)
        with pytest.raises(ValueError, match="window"):
            soft_argmax_windows(response, window=5)

    def test_scores_are_the_heatmap(self) -> None:
        size = (8, 8)
        logits = _spike_logits(torch.tensor([[[2, 6]]]), size, high=40.0)
        kp = extract_keypoints(logits, torch.ones(1, 3, 1, 1))
        assert kp.scores.item() == pytest.approx(1.0, abs=1e-4)
        logits[:, DUSTBIN] = 40.0  # as likely as the pixel: half the mass
        assert extract_keypoints(logits, torch.ones(1, 3, 1, 1)).scores.item() == pytest.approx(
            0.5, abs=1e-4
        )

    def test_gradcheck(self) -> None:
        logits = torch.randn(1, 65, 2, 2, dtype=DOUBLE, requires_grad=True)
        desc = torch.randn(1, 3, 2, 2, dtype=DOUBLE, requires_grad=True)

        def fn(lg: torch.Tensor, d: torch.Tensor) -> tuple[torch.Tensor, ...]:
            kp = extract_keypoints(lg, d)
            return kp.points, kp.scores, kp.descriptors

        assert torch.autograd.gradcheck(fn, (logits, desc))


class TestZncc:
    def test_known_values(self) -> None:
        a = torch.tensor([[[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]]])
        b = torch.tensor([[[2.0, 4.0, 6.0], [3.0, 2.0, 1.0], [5.0, 5.0, 5.0]]])
        out = zncc(a, b)
        assert out.shape == (1, 2, 3)
        assert torch.allclose(out[0, 0], torch.tensor([1.0, -1.0, 0.0]), atol=1e-6)
        assert torch.equal(out[0, 1], torch.zeros(3))  # zero variance correlates 0

    def test_invariant_to_offset_and_gain(self) -> None:
        a, b = torch.randn(2, 5, 8), torch.randn(2, 7, 8)
        assert torch.allclose(zncc(a, b), zncc(3 * a + 1, 0.5 * b - 2), atol=1e-5)

    def test_finite_gradient_at_zero_variance(self) -> None:
        a = torch.ones(1, 2, 4, requires_grad=True)
        zncc(a, torch.randn(1, 3, 4)).sum().backward()
        assert a.grad.isfinite().all()


def _keypoints(points: torch.Tensor, desc: torch.Tensor) -> Keypoints:
    return Keypoints(points, torch.ones(points.shape[:2], dtype=points.dtype), desc)


class TestSoftMatch:
    def test_identical_descriptors_find_the_true_point(self) -> None:
        torch.manual_seed(0)
        size, n = (32, 48), 24
        points = torch.rand(1, n, 2) * torch.tensor([47.0, 31.0])
        desc = F.normalize(torch.randn(1, n, 64), dim=-1)  # near-orthogonal
        perm = torch.randperm(n)
        src = _keypoints(points, desc)
        tgt = _keypoints(points[:, perm], desc[:, perm])
        heat = torch.rand(1, *size)
        desc_map = F.normalize(torch.randn(1, 64, 4, 6), dim=1)
        m = soft_match(src, tgt, heat, desc_map, size, temperature=0.01)
        assert m.points.shape == (1, n, 2) and m.scores.shape == (1, n)
        assert m.descriptors.shape == (1, n, 64) and m.match_scores.shape == (1, n)
        assert torch.allclose(m.points, points, atol=1e-3)
        assert ((m.match_scores >= 0) & (m.match_scores <= 1)).all()

    def test_match_score_of_the_sampled_descriptor(self) -> None:
        size = (8, 8)
        d = F.normalize(torch.randn(1, 16), dim=-1)
        src = _keypoints(torch.tensor([[[3.5, 3.5]]]), d[:, None])
        tgt = _keypoints(torch.tensor([[[2.0, 5.0]]]), d[:, None])
        m = soft_match(src, tgt, torch.full((1, 8, 8), 0.25), d[:, :, None, None], size)
        assert torch.allclose(m.points, tgt.points)
        assert m.scores.item() == pytest.approx(0.25)
        assert m.match_scores.item() == pytest.approx(1.0, abs=1e-5)

    def test_blocked_inference_equals_the_autograd_path(self) -> None:
        # N = 1100 spans three blocks of source rows; without autograd soft_match takes them
        # block by block, with autograd in one product: the numbers must not differ.
        g = torch.Generator().manual_seed(2)
        size, n, m = (64, 80), 1100, 700
        src = _keypoints(torch.rand(2, n, 2, generator=g) * 60, torch.randn(2, n, 16, generator=g))
        tgt = _keypoints(torch.rand(2, m, 2, generator=g) * 60, torch.randn(2, m, 16, generator=g))
        heat, dmap = torch.rand(2, *size, generator=g), torch.randn(2, 16, 8, 10, generator=g)
        with torch.no_grad():
            blocked = soft_match(src, tgt, heat, dmap, size)
        tgt.points.requires_grad_()
        whole = soft_match(src, tgt, heat, dmap, size)
        assert torch.equal(blocked.points, whole.points.detach())
        assert torch.equal(blocked.match_scores, whole.match_scores.detach())

    def test_gradcheck(self) -> None:
        torch.manual_seed(1)
        size = (16, 16)
        args = (
            torch.rand(1, 3, 2, dtype=DOUBLE) * 14 + 0.7,
            torch.randn(1, 3, 5, dtype=DOUBLE),
            torch.rand(1, 4, 2, dtype=DOUBLE) * 14 + 0.7,
            torch.randn(1, 4, 5, dtype=DOUBLE),
            torch.rand(1, 16, 16, dtype=DOUBLE),
            torch.randn(1, 5, 2, 2, dtype=DOUBLE),
        )
        args = tuple(a.requires_grad_() for a in args)

        def fn(ps, ds, pt, dt, heat, dmap) -> tuple[torch.Tensor, ...]:  # noqa: ANN001
            src, tgt = _keypoints(ps, ds), _keypoints(pt, dt)
            m = soft_match(src, tgt, heat, dmap, size, temperature=0.5)
            return m.points, m.scores, m.descriptors, m.match_scores

        assert torch.autograd.gradcheck(fn, args)


class TestInlierScore:
    def test_known_values(self) -> None:
        err = torch.tensor([0.0, 50.0, 500.0])
        s = inlier_score(err, a=50.0, b=5.0)
        assert s[0].item() == pytest.approx(1 / (1 + math.exp(-5)))
        assert s[1].item() == pytest.approx(0.5)
        assert s[2].item() < 1e-15
        assert (inlier_score(torch.linspace(0, 200, 50)).diff() < 0).all()

    def test_gradcheck(self) -> None:
        err = (torch.rand(10, dtype=DOUBLE) * 100).requires_grad_()
        assert torch.autograd.gradcheck(inlier_score, (err,))


def _correspondences(
    b: int = 2, n: int = 20, noise: float = 0.0, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    h = _homography().expand(b, 3, 3).clone()
    h[b // 2, 0, 2] = -6.0
    src = torch.rand(b, n, 2, generator=g, dtype=DOUBLE) * torch.tensor(
        [320.0, 240.0], dtype=DOUBLE
    )
    dst = transform_points(h, src) + noise * torch.randn(b, n, 2, generator=g, dtype=DOUBLE)
    return h, src, dst


class TestWeightedDlt:
    def test_exact_correspondences(self) -> None:
        h, src, dst = _correspondences()
        weights = torch.rand(2, 20, dtype=DOUBLE) + 0.1
        est, ok = weighted_dlt(src, dst, weights)
        assert est.shape == (2, 3, 3) and ok.all()
        assert torch.allclose(est, h, atol=1e-9)
        assert torch.allclose(est[:, 2, 2], torch.ones(2, dtype=DOUBLE))

    def test_matches_opencv(self) -> None:
        h, src, dst = _correspondences()
        est, ok = weighted_dlt(src.float(), dst.float(), torch.ones(2, 20))
        assert est.dtype == torch.float32 and ok.all()
        for i in range(2):
            ref, _ = cv2.findHomography(src[i].numpy(), dst[i].numpy(), 0)
            np.testing.assert_allclose(est[i].numpy(), ref, rtol=1e-4, atol=1e-5)

    def test_close_to_opencv_on_noisy_points(self) -> None:
        # OpenCV refines the DLT by Levenberg-Marquardt: not identical, but close.
        _, src, dst = _correspondences(noise=0.5)
        est, _ = weighted_dlt(src, dst, torch.ones(2, 20, dtype=DOUBLE))
        ref = torch.stack(
            [
                torch.from_numpy(cv2.findHomography(s.numpy(), d.numpy(), 0)[0])
                for s, d in zip(src, dst, strict=True)
            ]
        )
        assert (mean_corner_error(est, ref, (240, 320)) < 0.1).all()

    def test_four_points(self) -> None:
        _, src, dst = _correspondences(n=4)
        est, ok = weighted_dlt(src, dst, torch.ones(2, 4, dtype=DOUBLE))
        ref = torch.from_numpy(
            cv2.getPerspectiveTransform(
                src[0].numpy().astype(np.float32), dst[0].numpy().astype(np.float32)
            )
        )
        assert ok.all() and torch.allclose(est[0], ref.to(DOUBLE), atol=1e-4)

    def test_weight_scale_invariance(self) -> None:
        _, src, dst = _correspondences(noise=2.0)
        weights = torch.rand(2, 20, dtype=DOUBLE)
        a, _ = weighted_dlt(src, dst, weights)
        b, _ = weighted_dlt(src, dst, weights * 1e-3)
        c, _ = weighted_dlt(src, dst, weights * 1e4)
        assert torch.allclose(a, b, atol=1e-10) and torch.allclose(a, c, atol=1e-10)

    def test_zero_weights_remove_points(self) -> None:
        h, src, dst = _correspondences(n=30)
        dst = dst.clone()
        dst[:, 20:] += 40.0  # outliers
        weights = torch.ones(2, 30, dtype=DOUBLE)
        weights[:, 20:] = 0.0
        est, ok = weighted_dlt(src, dst, weights)
        assert ok.all() and torch.allclose(est, h, atol=1e-9)

    def test_degenerate_inputs(self) -> None:
        _, src, dst = _correspondences(b=1, n=10)
        src, dst = src.repeat(7, 1, 1), dst.repeat(7, 1, 1)
        weights = torch.rand(7, 10, dtype=DOUBLE) + 0.1
        weights[0] = 0.0  # no weight
        weights[1] = 1e-12  # next to none
        weights[2, 3:] = 0.0  # three points
        src[3, :, 1] = 0.5 * src[3, :, 0] + 7.0  # collinear source
        dst[4, :, 1] = 100.0  # collinear destination
        src[5] = 12.0  # coincident
        weights[6] = 0.0
        weights[6, :4] = 1.0  # fine: four points
        src, dst, weights = (t.clone().requires_grad_() for t in (src, dst, weights))
        est, ok = weighted_dlt(src, dst, weights)
        assert ok.tolist() == [False] * 6 + [True]
        assert torch.equal(est[:6], torch.eye(3, dtype=DOUBLE).expand(6, 3, 3))
        (est * torch.randn_like(est)).sum().backward()
        for t in (src, dst, weights):
            assert t.grad.isfinite().all()

    def test_float32_degenerate_gradients_finite(self) -> None:
        src = torch.zeros(3, 50, 2, requires_grad=True)
        dst = torch.zeros(3, 50, 2, requires_grad=True)
        weights = torch.zeros(3, 50, requires_grad=True)
        est, ok = weighted_dlt(src, dst, weights)
        est.sum().backward()
        assert not ok.any() and est.isfinite().all()
        assert src.grad.isfinite().all() and weights.grad.isfinite().all()

    def test_symmetric_grid_gradients_finite(self) -> None:
        # The identity on a grid gives repeated eigenvalues, where plain eigh backward gives NaN.
        grid = torch.stack(torch.meshgrid(torch.arange(4.0), torch.arange(4.0), indexing="xy"), -1)
        src = grid.reshape(1, 16, 2).to(DOUBLE).requires_grad_()
        est, ok = weighted_dlt(src, src.detach().clone(), torch.ones(1, 16, dtype=DOUBLE))
        (est * torch.randn_like(est)).sum().backward()
        assert ok.all() and torch.allclose(est[0], torch.eye(3, dtype=DOUBLE), atol=1e-12)
        assert src.grad.isfinite().all()

    def test_gradcheck_through_inlier_score(self) -> None:
        h, src, dst = _correspondences(b=1, n=6, noise=3.0, seed=3)
        src, dst = src.requires_grad_(), dst.requires_grad_()
        scores = (torch.rand(1, 6, dtype=DOUBLE) + 0.5).requires_grad_()

        def fn(s: torch.Tensor, d: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            err = (transform_points(h, s) - d).norm(dim=-1)
            return weighted_dlt(s, d, k * inlier_score(err, a=5.0, b=2.0))[0]

        assert torch.autograd.gradcheck(fn, (src, dst, scores))

    def test_shape_errors(self) -> None:
        with pytest.raises(ValueError, match="weights"):
            weighted_dlt(torch.zeros(1, 5, 2), torch.zeros(1, 5, 2), torch.zeros(1, 4))


def _ransac_problem(
    n: int = 100, inlier_ratio: float = 0.4, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    h = _homography()
    src = torch.rand(n, 2, generator=g, dtype=DOUBLE) * torch.tensor([320.0, 240.0], dtype=DOUBLE)
    dst = transform_points(h[None], src[None])[0]
    dst = dst + 0.3 * torch.randn(n, 2, generator=g, dtype=DOUBLE)
    is_inlier = torch.zeros(n, dtype=torch.bool)
    is_inlier[: int(n * inlier_ratio)] = True
    outliers = torch.rand(n, 2, generator=g, dtype=DOUBLE) * torch.tensor([320.0, 240.0])
    dst = torch.where(is_inlier[:, None], dst, outliers)
    return h, src, dst, is_inlier


# A miss of the RANSAC trials: a mean corner error above the study's strictest success
# threshold (2 px at 640 x 512). The failures of the issue were above 100 px; OpenCV's worst
# over the same 60 trials was 1.7 px, ours 1.2 px.
MISS_PX = 2.0
_TRIAL_H = torch.tensor([[1.1, 0.1, 5.0], [-0.05, 0.95, 3.0], [1e-4, 2e-4, 1.0]], dtype=DOUBLE)


def _outlier_trial(n: int, inliers: int, seed: int) -> tuple[torch.Tensor, ...]:
    """``n`` matches in a 640 x 512 image, the first ``inliers`` of them under _TRIAL_H with
    0.7 px noise, the others uniform (the benchmark's problem)."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, [640, 512], (n, 2))
    dst = rng.uniform(0, [640, 512], (n, 2))
    exact = transform_points(_TRIAL_H[None], torch.from_numpy(src[None, :inliers]))[0].numpy()
    dst[:inliers] = exact + rng.normal(0, 0.7, (inliers, 2))
    is_inlier = torch.arange(n) < inliers
    return torch.from_numpy(src), torch.from_numpy(dst), is_inlier


def _soft_match_trial(seed: int, inliers: int = 20) -> tuple[torch.Tensor, ...]:
    """The weighted pipeline's regime at 640 x 512: one source point per 8 x 8 window (5,120),
    ``inliers`` of them matched under _TRIAL_H with 1 px noise, the others anywhere; log-normal
    weights, sigma 1 on the outliers and 0.5 on the inliers, the inliers' median e^5 times
    higher (the inliers then carry about 0.28 of the weight: a weighted minimal sample is all
    inliers about 1 time in 200, where a uniform one would be 1 time in 10^10)."""
    rng = np.random.default_rng(seed)
    gy, gx = np.mgrid[0:512:8, 0:640:8]
    src = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(0, 8, (gx.size, 2))
    n = len(src)
    dst = rng.uniform(0, [640, 512], (n, 2))
    is_inlier = np.zeros(n, dtype=bool)
    is_inlier[rng.choice(n, inliers, replace=False)] = True
    exact = transform_points(_TRIAL_H[None], torch.from_numpy(src[None, is_inlier]))[0].numpy()
    dst[is_inlier] = exact + rng.normal(0, 1.0, (inliers, 2))
    weights = np.exp(rng.normal(0, 1, n) * np.where(is_inlier, 0.5, 1.0) + 5.0 * is_inlier)
    return (
        torch.from_numpy(src),
        torch.from_numpy(dst),
        torch.from_numpy(weights),
        torch.from_numpy(is_inlier),
    )


def _trial_ace(homography: torch.Tensor) -> float:
    return mean_corner_error(homography[None].double(), _TRIAL_H[None], (512, 640)).item()


class TestMinimalHomographies:
    def test_exact_through_four_points(self) -> None:
        h = _homography()
        g = torch.Generator().manual_seed(0)
        src = torch.rand(16, 4, 2, generator=g, dtype=DOUBLE) * torch.tensor([640.0, 512.0])
        dst = transform_points(h[None].expand(16, -1, -1), src)
        est, ok = minimal_homographies(src, dst)
        assert est.shape == (16, 3, 3) and ok.all()
        torch.testing.assert_close(est, h.expand(16, -1, -1), rtol=1e-7, atol=1e-9)

    def test_collinear_samples_are_not_ok(self) -> None:
        src = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]]], dtype=DOUBLE)
        est, ok = minimal_homographies(src, src + 1.0)
        assert not ok[0] and torch.equal(est[0], torch.eye(3, dtype=DOUBLE))
        # ... on the destination side too
        good = torch.tensor([[[0.0, 0.0], [4.0, 0.0], [0.0, 3.0], [5.0, 6.0]]], dtype=DOUBLE)
        assert not minimal_homographies(good, src)[1][0]
        assert minimal_homographies(good, good * 2.0)[1][0]

    def test_reprojection_errors_known_answer(self) -> None:
        h = torch.eye(3, dtype=DOUBLE)[None].repeat(2, 1, 1)
        h[1, 0, 2] = 3.0  # shift x by 3
        src = torch.tensor([[0.0, 0.0], [1.0, 2.0]], dtype=DOUBLE)
        dst = torch.tensor([[3.0, 4.0], [1.0, 2.0]], dtype=DOUBLE)
        torch.testing.assert_close(
            reprojection_errors(h, src, dst), torch.tensor([[5.0, 0.0], [4.0, 3.0]], dtype=DOUBLE)
        )


class TestWeightedRansac:
    def test_iterations_formula(self) -> None:
        assert ransac_iterations(0.5, 0.99) == pytest.approx(math.log(0.01) / math.log(1 - 1 / 16))
        assert ransac_iterations(0.0, 0.99) == math.inf
        assert ransac_iterations(1.0, 0.99) == 1.0

    def test_recovers_homography(self) -> None:
        h, src, dst, is_inlier = _ransac_problem()
        gen = torch.Generator().manual_seed(0)
        est, inliers, ok, iterations = weighted_ransac(
            src, dst, torch.ones(100, dtype=DOUBLE), 3.0, generator=gen
        )
        assert ok and 0 < iterations < 2000
        assert inliers.shape == (100,) and inliers.dtype == torch.bool
        assert (inliers == is_inlier).float().mean() > 0.95
        assert mean_corner_error(est[None], h[None], (240, 320)).item() < 1.0

    def test_fit_weights_weigh_the_refits(self) -> None:
        """Sampling weights on 4 noisy matches: as refit weights they let those 4 fix the model;
        uniform ``fit_weights`` refit on all 400 inliers (1 px noise) instead."""
        src, dst, _ = _outlier_trial(600, 400, seed=3)
        dst[:4] += torch.tensor([[4.0, -4.0], [-4.0, 4.0], [4.0, 4.0], [-4.0, -4.0]], dtype=DOUBLE)
        sampling = torch.full((600,), 1e-9, dtype=DOUBLE)
        sampling[:4] = 1.0
        fits = {"sampling": None, "uniform": torch.ones(600, dtype=DOUBLE)}
        runs = {
            name: weighted_ransac(
                src, dst, sampling, 6.0, generator=torch.Generator().manual_seed(0), fit_weights=fit
            )
            for name, fit in fits.items()
        }
        assert all(r.ok for r in runs.values())
        uniform, sampled = (_trial_ace(runs[k].homography) for k in ("uniform", "sampling"))
        assert uniform < 1.0 < sampled, (uniform, sampled)

    def test_deterministic_for_a_seed(self) -> None:
        _, src, dst, _ = _ransac_problem()
        runs = [
            weighted_ransac(src, dst, torch.ones(100), generator=torch.Generator().manual_seed(5))
            for _ in range(2)
        ]
        assert torch.equal(runs[0].homography, runs[1].homography)
        assert runs[0].iterations == runs[1].iterations

    def test_weights_favour_inlier_samples(self) -> None:
        _, src, dst, is_inlier = _ransac_problem()
        weighted = torch.where(is_inlier, 1.0, 0.05).to(DOUBLE)
        uniform = torch.ones(100, dtype=DOUBLE)

        def all_inlier_share(w: torch.Tensor) -> float:
            idx = sample_minimal_sets(w, 2000, torch.Generator().manual_seed(0))
            assert idx.shape == (2000, 4)
            assert (idx.sort(dim=1).values.diff(dim=1) > 0).all()  # distinct indices
            return is_inlier[idx].all(dim=1).float().mean().item()

        assert all_inlier_share(weighted) > 0.5 > 0.1 > all_inlier_share(uniform)
        iters = {
            name: weighted_ransac(
                src, dst, w, 3.0, batch_hypotheses=8, generator=torch.Generator().manual_seed(0)
            ).iterations
            for name, w in (("weighted", weighted), ("uniform", uniform))
        }
        assert iters["weighted"] < iters["uniform"]

    def test_zero_weights_never_sampled(self) -> None:
        weights = torch.zeros(50, dtype=DOUBLE)
        weights[[3, 17, 20, 41, 44]] = torch.tensor([1.0, 2.0, 0.5, 1.0, 3.0], dtype=DOUBLE)
        idx = sample_minimal_sets(weights, 500, torch.Generator().manual_seed(0))
        assert set(idx.unique().tolist()) == {3, 17, 20, 41, 44}
        assert (idx.sort(dim=1).values.diff(dim=1) > 0).all()
        exactly_four = torch.zeros(50, dtype=DOUBLE)
        exactly_four[[1, 2, 3, 4]] = 1.0
        idx = sample_minimal_sets(exactly_four, 20, torch.Generator().manual_seed(0))
        assert (idx.sort(dim=1).values == torch.tensor([1, 2, 3, 4])).all()

    def test_many_matches(self) -> None:
        n = 640
        h, src, dst, is_inlier = _ransac_problem(n=n, inlier_ratio=0.3)
        result = weighted_ransac(
            src, dst, torch.ones(n, dtype=DOUBLE), 3.0, generator=torch.Generator().manual_seed(0)
        )
        assert result.ok
        assert (result.inliers == is_inlier).float().mean() > 0.97
        assert mean_corner_error(result.homography[None], h[None], (240, 320)).item() < 1.0

    @pytest.mark.parametrize("n", [500, 1000])
    def test_no_misses_at_80_percent_outliers(self, n: int) -> None:
        # The case: 60 seeded trials, 80 % outliers, OpenCV's settings.
        aces = []
        for trial in range(60):
            src, dst, _ = _outlier_trial(n, n // 5, seed=1000 + trial)
            gen = torch.Generator().manual_seed(trial)
            result = weighted_ransac(src, dst, torch.ones(n), 3.0, 0.999, 2000, gen)
            aces.append(_trial_ace(result.homography) if result.ok else math.inf)
        assert max(aces) < MISS_PX, sorted(aces)[-3:]

    def test_soft_match_regime(self) -> None:
        # 99.6 % outliers: 20 inliers among 5,120 soft matches, weights favouring the inliers.
        for trial in range(12):
            src, dst, weights, is_inlier = _soft_match_trial(seed=trial)
            gen = torch.Generator().manual_seed(trial)
            result = weighted_ransac(src, dst, weights, 6.0, 0.999, 2000, gen)
            assert result.ok and _trial_ace(result.homography) < 5.0
            # outliers land within 6 px of any model about 1.8 times in 5,100 by chance
            found, chance = result.inliers & is_inlier, result.inliers & ~is_inlier
            assert int(found.sum()) >= 18 and int(chance.sum()) <= 6

    def test_all_inlier_probability(self) -> None:
        uniform = np.ones(1000)
        inliers = np.arange(1000) < 200
        expected = math.comb(200, 4) / math.comb(1000, 4)
        assert all_inlier_probability(uniform, inliers) == pytest.approx(expected, rel=1e-12)
        # weighted: the 4-subsets in proportion to their weight products, by enumeration
        probs = np.array([3.0, 0.5, 2.0, 1.0, 0.1, 4.0, 0.7, 1.5])
        inliers = np.array([True, False, True, True, False, True, True, False])
        subsets = list(itertools.combinations(range(8), 4))
        mass = np.array([np.prod(probs[list(c)]) for c in subsets])
        good = np.array([inliers[list(c)].all() for c in subsets])
        exact = mass[good].sum() / mass.sum()
        assert all_inlier_probability(probs, inliers) == pytest.approx(exact, rel=1e-9)
        # ... which is what the sampler draws
        idx = sample_minimal_sets(torch.from_numpy(probs), 40000, torch.Generator().manual_seed(0))
        share = torch.from_numpy(inliers)[idx].all(dim=1).double().mean().item()
        assert share == pytest.approx(exact, abs=0.01)
        # the weighted share of inliers to the 4th would overrate it
        assert (probs[inliers].sum() / probs.sum()) ** 4 > 1.2 * exact

    def test_adaptive_count_stops_early(self) -> None:
        src, dst, _ = _outlier_trial(1000, 700, seed=0)
        weights = torch.ones(1000)
        result = weighted_ransac(src, dst, weights, 3.0, 0.999, 2000, torch.Generator())
        p_good = all_inlier_probability(weights.double().numpy(), result.inliers.numpy())
        needed = ransac_iterations(p_good**0.25, 0.999)  # 26 for 700 inliers of 1000
        assert result.ok and int(result.inliers.sum()) >= 695
        assert math.floor(needed) <= result.iterations <= needed + 16  # one part of 16 at most
        # a stricter confidence needs more, and nothing to find runs to the cap
        strict = weighted_ransac(src, dst, weights, 3.0, 1 - 1e-9, 2000, torch.Generator())
        assert strict.iterations > 2 * result.iterations
        noise = torch.rand(300, 2, generator=torch.Generator().manual_seed(1), dtype=DOUBLE)
        hopeless = weighted_ransac(noise * 500, src[:300].flip(0), torch.ones(300), 3.0, 0.999, 300)
        assert hopeless.iterations == 300

    def test_local_optimisation_reaches_all_inlier_dlt(self) -> None:
        for seed in range(8):
            src, dst, is_inlier = _outlier_trial(1000, 200, seed=seed)
            result, plain = (
                weighted_ransac(
                    src,
                    dst,
                    torch.ones(1000),
                    generator=torch.Generator().manual_seed(seed),
                    refine=refine,
                )
                for refine in (True, False)
            )
            reference, ok = weighted_dlt(src[None], dst[None], is_inlier[None].double())
            assert ok[0] and int((result.inliers & is_inlier).sum()) >= 199
            assert int((result.inliers & ~is_inlier).sum()) <= 2  # outliers within 3 px
            # the same fit where the sets agree (up to the DLT's frame), close where one
            # outlier within 3 px joined
            between = mean_corner_error(result.homography[None], reference, (512, 640)).item()
            assert between < (0.01 if torch.equal(result.inliers, is_inlier) else 0.1)
            best = _trial_ace(reference[0])  # 0.13 to 0.5 px
            assert _trial_ace(result.homography) < best + 0.05
            assert _trial_ace(plain.homography) > 2.0 * best  # the minimal fit alone: ~1-3 px

    def test_deterministic_for_a_seed_and_batch_position(self) -> None:
        src, dst, weights, _ = _soft_match_trial(seed=3)
        runs = [
            weighted_ransac(src, dst, weights, 6.0, generator=torch.Generator().manual_seed(7))
            for _ in range(2)
        ]
        assert torch.equal(runs[0].homography, runs[1].homography)
        assert torch.equal(runs[0].inliers, runs[1].inliers)
        assert runs[0].iterations == runs[1].iterations
        other = weighted_ransac(src, dst, weights, 6.0, generator=torch.Generator().manual_seed(8))
        assert other.ok and not torch.equal(other.homography, runs[0].homography)
        # each pair of a batch has its own generator seeded alike: position does not matter
        s2, d2, w2, _ = _soft_match_trial(seed=4)
        one = weighted_ransac_batch(src[None], dst[None], weights[None], 6.0, seed=7)
        two = weighted_ransac_batch(
            torch.stack([s2, src]), torch.stack([d2, dst]), torch.stack([w2, weights]), 6.0, seed=7
        )
        assert torch.equal(one[0][0], two[0][1]) and torch.equal(one[1][0], two[1][1])

    def test_orientation_check(self) -> None:
        square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
        mirrored = square * np.array([-1.0, 1.0])
        twisted = square[
            :, [0, 1, 3, 2]
        ]  # a bow tie: a homography would send part through infinity
        for dst, ok, consistent in (
            (square * 2, True, True),
            (mirrored, True, True),
            (twisted, True, False),
        ):
            coords = square[..., 0], square[..., 1], dst[..., 0], dst[..., 1]
            _, got_ok, got_consistent = _triplet_check(*coords)
            assert (bool(got_ok[0]), bool(got_consistent[0])) == (ok, consistent)

    def test_result_is_the_weighted_dlt_of_its_inliers(self) -> None:
        src, dst, weights, _ = _soft_match_trial(seed=5)
        result = weighted_ransac(src, dst, weights, 6.0, generator=torch.Generator())
        refit, ok = weighted_dlt(src[None], dst[None], (weights * result.inliers)[None])
        # the same fit up to the DLT's normalisation (all matches here, the inliers there)
        assert ok[0] and mean_corner_error(result.homography[None], refit, (512, 640)).item() < 0.1

    def test_non_finite_points_are_never_inliers(self) -> None:
        h, src, dst, is_inlier = _ransac_problem()
        src, dst = src.clone(), dst.clone()
        src[3, 0], dst[5, 1] = math.nan, math.inf  # two inliers lose a coordinate
        result = weighted_ransac(src, dst, torch.ones(100), 3.0, generator=torch.Generator())
        assert result.ok and not result.inliers[[3, 5]].any()
        assert mean_corner_error(result.homography[None], h[None], (240, 320)).item() < 1.0

    def test_too_few_weighted_matches_fail(self) -> None:
        _, src, dst, _ = _ransac_problem(n=10)
        weights = torch.zeros(10)
        weights[:3] = 1.0
        est, inliers, ok, iterations = weighted_ransac(src, dst, weights)
        assert not ok and iterations == 0 and not inliers.any()
        assert torch.equal(est, torch.eye(3, dtype=DOUBLE))

    def test_batch(self) -> None:
        h, src, dst, _ = _ransac_problem()
        src2, dst2 = src.expand(2, -1, -1), dst.expand(2, -1, -1)
        est, inliers, ok, iters = weighted_ransac_batch(src2, dst2, torch.ones(2, 100), seed=1)
        assert est.shape == (2, 3, 3) and inliers.shape == (2, 100)
        assert ok.all() and torch.equal(est[0], est[1]) and iters.shape == (2,)


def _synthetic_pair(
    size: tuple[int, int] = (128, 160), seed: int = 0
) -> tuple[dict, dict, torch.Tensor]:
    """Network outputs of a source and a target image related by a known homography.

    Source keypoints sit near the centres of every other cell (isolated cells), each with its
    own one-hot descriptor; the target has the same descriptor in the cell its warped position
    falls into and logits whose window soft-argmax is that sub-pixel position exactly. Other
    cells are empty: dustbin logit high, a shared background descriptor (not zero: renormalised
    blends of zero and a code would copy the code to the empty neighbours).
    """
    height, width = size
    hc, wc = height // CELL, width // CELL
    h = torch.tensor([[0.97, 0.06, 5.0], [-0.05, 1.02, -3.0], [1e-4, -2e-4, 1.0]], dtype=DOUBLE)
    rows, cols = torch.meshgrid(
        torch.arange(1, hc - 1, 2), torch.arange(1, wc - 1, 2), indexing="ij"
    )
    src_pix = torch.stack([cols.flatten() * CELL + 3, rows.flatten() * CELL + 4], -1)
    dst = transform_points(h[None], src_pix[None].to(DOUBLE))[0]
    base = dst.floor().long()
    inside = (base[:, 0] >= CELL) & (base[:, 0] < width - CELL)
    inside &= (base[:, 1] >= CELL) & (base[:, 1] < height - CELL)
    # Within 2 px of the cell centre, so the sampled descriptor is mostly the cell's own.
    inside &= ((base % CELL >= 1) & (base % CELL <= CELL - 3)).all(dim=1)
    cell = base // CELL
    keep: list[int] = []
    for i in torch.nonzero(inside)[:, 0].tolist():  # target cells isolated from each other
        if all((cell[i] - cell[j]).abs().max() > 1 for j in keep):
            keep.append(i)
    n = len(keep)
    src_pix, dst, base, cell = src_pix[keep], dst[keep], base[keep], cell[keep]

    def empty(d: int) -> tuple[torch.Tensor, torch.Tensor]:
        logits = torch.zeros(1, 65, hc, wc, dtype=DOUBLE)
        logits[:, DUSTBIN] = 30.0
        desc = torch.zeros(1, d, hc, wc, dtype=DOUBLE)
        desc[:, -1] = 1.0
        return logits, desc

    src_logits, src_desc = empty(n + 1)
    tgt_logits, tgt_desc = empty(n + 1)
    codes = torch.eye(n + 1, n, dtype=DOUBLE)
    src_cell = src_pix // CELL
    src_logits[0, :, src_cell[:, 1], src_cell[:, 0]] = -30.0
    src_logits[
        0, (src_pix[:, 1] % CELL) * CELL + src_pix[:, 0] % CELL, src_cell[:, 1], src_cell[:, 0]
    ] = 10.0
    src_desc[0, :, src_cell[:, 1], src_cell[:, 0]] = codes
    frac = dst - base
    tgt_logits[0, :, cell[:, 1], cell[:, 0]] = -30.0
    for dx in (0, 1):
        for dy in (0, 1):
            w = (frac[:, 0] if dx else 1 - frac[:, 0]) * (frac[:, 1] if dy else 1 - frac[:, 1])
            k = ((base[:, 1] + dy) % CELL) * CELL + (base[:, 0] + dx) % CELL
            tgt_logits[0, k, cell[:, 1], cell[:, 0]] = w.clamp_min(1e-12).log() + 10.0
    tgt_desc[0, :, cell[:, 1], cell[:, 0]] = codes
    src_out = {"logits": src_logits, "descriptors": src_desc}
    tgt_out = {"logits": tgt_logits, "descriptors": tgt_desc}
    return src_out, tgt_out, h[None]


class TestPipelines:
    size = (128, 160)

    def test_synthetic_pair_is_consistent(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        src, matches = extract_and_match(src_out, tgt_out, self.size)
        strong = src.scores > 0.5
        assert strong.sum() >= 12
        warped = transform_points(h, src.points)
        assert (warped - matches.points).norm(dim=-1)[strong].max() < 1e-3
        assert (matches.match_scores[strong] > 0.85).all()

    def test_differentiable_recovers_homography(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        est = DifferentiablePipeline()(src_out, tgt_out, self.size, h)
        assert isinstance(est, BatchEstimate) and est.ok.all()
        n = (self.size[0] // 8) * (self.size[1] // 8)
        assert est.homography.shape == (1, 3, 3)
        for t in (est.weights, est.match_scores, est.inliers):
            assert t.shape == (1, n)
        assert est.src_points.shape == est.dst_points.shape == (1, n, 2)
        assert mean_corner_error(est.homography, h, self.size).item() < 1.0

    def test_differentiable_gradients(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        src_out = {k: (v + 0.1 * torch.randn_like(v)).requires_grad_() for k, v in src_out.items()}
        est = DifferentiablePipeline()(src_out, tgt_out, self.size, h)
        (est.homography * torch.randn(3, 3, dtype=DOUBLE)).sum().backward()
        assert all(v.grad.isfinite().all() for v in src_out.values())
        assert src_out["logits"].grad.abs().sum() > 0

    def test_degenerate_batch_is_a_failure(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        src_out = {k: v.float().requires_grad_() for k, v in src_out.items()}
        tgt_out = {k: v.float() for k, v in tgt_out.items()}
        # An inlier threshold of ~0 px with maximal sharpness zeroes every weight.
        est = DifferentiablePipeline(inlier_threshold=1e-6, inlier_sharpness=1e4)(
            src_out, tgt_out, self.size, h.float() + torch.tensor([[0, 0, 30.0]]).T
        )
        assert not est.ok.any() and torch.equal(est.homography[0], torch.eye(3))
        est.homography.sum().backward()
        assert all(v.grad.isfinite().all() for v in src_out.values())

    def test_weighted_recovers_homography(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        est = WeightedPipeline(seed=0)(src_out, tgt_out, self.size)
        assert est.ok.all()
        assert set(est.inliers.unique().tolist()) <= {0.0, 1.0}
        assert est.inliers.sum() >= 12
        assert mean_corner_error(est.homography, h, self.size).item() < 1.0

    def test_weighted_estimate_with_other_sampling_weights(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        pipeline = WeightedPipeline(seed=0)
        src, matches = extract_and_match(src_out, tgt_out, self.size)
        full = pipeline(src_out, tgt_out, self.size)
        default = pipeline.estimate(src, matches)
        assert torch.equal(default.homography, full.homography)
        assert torch.equal(default.inliers, full.inliers)
        # Half of the true matches never sampled: the DLT still weighs every inlier with
        # s_K s_K s_M, whatever the sampling weights.
        scores = src.scores * matches.scores * matches.match_scores
        unsampled = full.inliers[0].nonzero().flatten()[::2]
        sampling = scores.clone()
        sampling[0, unsampled] = 0.0
        est = pipeline.estimate(src, matches, sampling)
        assert est.ok.all()
        assert torch.equal(est.weights, scores * est.inliers)
        assert (est.inliers[0, unsampled] > 0).all()
        assert mean_corner_error(est.homography, h, self.size).item() < 1.0

    def test_wide_first_stage_finds_noisy_inliers(self) -> None:
        """200 of 3000 matches near the truth (4 px noise), the rest uniform: at 6 px a single
        RANSAC of 2000 hypotheses misses the model on some seeds, a first stage at 24 px (where
        most of the 200 count) finds the basin and the 6 px stage then samples its inliers."""
        h = _homography().float()
        single, wide = [], []
        for seed in range(4):
            rng = np.random.default_rng(seed)
            src = rng.uniform(0, [640, 512], (3000, 2))
            dst = rng.uniform(0, [640, 512], (3000, 2))
            exact = transform_points(h.double()[None], torch.from_numpy(src[None, :200]))[0]
            dst[:200] = exact.numpy() + rng.normal(0, 4.0, (200, 2))
            ones = torch.ones(1, 3000)
            kp = Keypoints(torch.from_numpy(src).float()[None], ones, torch.zeros(1, 3000, 1))
            matches = Matches(torch.from_numpy(dst).float()[None], ones, kp.descriptors, ones)
            for errors, pipeline in (
                (single, WeightedPipeline(ransac_threshold=6.0)),
                (wide, WeightedPipeline(ransac_threshold=6.0, wide_threshold=24.0)),
            ):
                est = pipeline.estimate(kp, matches)
                ok = bool(est.ok[0])
                errors.append(mean_corner_error(est.homography, h[None], (512, 640)).item() if ok
                              else math.inf)  # fmt: skip
        assert max(wide) < 3.0, wide
        assert max(single) > 10.0, single  # the case needs the first stage

    def test_size_mismatch(self) -> None:
        src_out, tgt_out, h = _synthetic_pair(self.size)
        with pytest.raises(ValueError, match="image_size"):
            WeightedPipeline()(src_out, tgt_out, (64, 64))


def _noisy_soft_matches(seed: int, n: int = 3000, good: int = 600, noise: float = 4.0):
    """(h, Keypoints, Matches): ``good`` of ``n`` matches near the truth (``noise`` px), the
    rest uniform in 640x512, in a random order, all scores 1."""
    h = _homography().float()
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, [640, 512], (n, 2))
    dst = rng.uniform(0, [640, 512], (n, 2))
    near = rng.permutation(n)[:good]
    exact = transform_points(h.double()[None], torch.from_numpy(src[None, near]))[0]
    dst[near] = exact.numpy() + rng.normal(0, noise, (good, 2))
    ones = torch.ones(1, n)
    kp = Keypoints(torch.from_numpy(src).float()[None], ones, torch.zeros(1, n, 1))
    return h, kp, Matches(torch.from_numpy(dst).float()[None], ones, kp.descriptors, ones)


OPENCV_ESTIMATORS = ("opencv_ransac", "magsac", "prosac")


class TestWeightedEstimators:
    """The weighted pipeline's ``estimator`` setting (``WeightedRansacParams.estimator``)."""

    @pytest.mark.parametrize("estimator", ("lo_ransac", *OPENCV_ESTIMATORS))
    def test_recovers_homography(self, estimator: str) -> None:
        """The synthetic pair's soft matches, those of its empty cells (all mapped to one
        pseudo-target, score ~1e-26) given no sampling weight: OpenCV's estimators do not
        weigh samples, and on those matches they find only degenerate models."""
        size = (128, 160)
        src_out, tgt_out, h = _synthetic_pair(size)
        src, matches = extract_and_match(src_out, tgt_out, size)
        scores = src.scores * matches.scores * matches.match_scores
        sampling = torch.where(scores > 1e-6, scores, 0.0)
        est = WeightedPipeline(seed=0, estimator=estimator).estimate(src, matches, sampling)
        assert est.ok.all()
        assert set(est.inliers.unique().tolist()) <= {0.0, 1.0} and est.inliers.sum() >= 12
        assert mean_corner_error(est.homography, h, size).item() < 1.0

    @pytest.mark.parametrize("estimator", ("lo_ransac", *OPENCV_ESTIMATORS))
    def test_wide_stage_with_each_estimator(self, estimator: str) -> None:
        """Noisy matches (600 of 3000 within 4 px): 24 px, then 6 px, then the DLT; the same
        result for the same seed."""
        for seed in range(2):
            h, kp, matches = _noisy_soft_matches(seed)
            pipeline = WeightedPipeline(
                ransac_threshold=6.0, wide_threshold=24.0, seed=seed, estimator=estimator
            )
            est = pipeline.estimate(kp, matches)
            assert est.ok.all(), (estimator, seed)
            assert mean_corner_error(est.homography, h[None], (512, 640)).item() < 3.0
            again = pipeline.estimate(kp, matches)
            assert torch.equal(est.homography, again.homography)
            assert torch.equal(est.inliers, again.inliers)

    def test_from_params(self) -> None:
        from xspec.params import WeightedRansacParams

        assert WeightedRansacParams().estimator == "lo_ransac"  # today's pipeline unchanged
        ransac = WeightedRansacParams(threshold=6.0, wide_threshold=24.0, estimator="magsac")
        assert WeightedPipeline.from_params(0.001, 8, ransac).estimator == "magsac"
        with pytest.raises(ValueError, match="estimator 'magsac\\+\\+'"):
            WeightedPipeline(estimator="magsac++")

    @pytest.mark.parametrize("estimator", OPENCV_ESTIMATORS)
    def test_batch_contract(self, estimator: str) -> None:
        h, src, dst, _ = _ransac_problem()
        src, dst = src[None], dst[None]
        n = src.shape[1]
        weights = torch.ones(2, n)
        weights[0, ::2] = 0.0  # half the matches never seen by the estimator: still inliers
        weights[1, 3:] = 0.0  # three usable matches: a failure
        est, inliers, ok, iters = opencv_ransac_batch(
            src.expand(2, -1, -1), dst.expand(2, -1, -1), weights, 3.0, estimator=estimator
        )
        assert est.shape == (2, 3, 3) and inliers.shape == (2, n) and iters.tolist() == [0, 0]
        assert ok.tolist() == [True, False]
        assert torch.equal(est[1], torch.eye(3, dtype=est.dtype)) and not inliers[1].any()
        errors = reprojection_errors(est[:1], src[0], dst[0])[0]
        assert torch.equal(inliers[0], errors < 3.0)
        assert inliers[0, ::2].sum() > 0  # counted on all matches
        assert mean_corner_error(est[:1], h[None], (240, 320)).item() < 1.0
