"""The speed figures of the study beside their references, measured in one run on this machine.

    python benchmarks/speed.py [--params params.yaml] [--repeats 5] [--agreement-pairs 16]

1. Inference per 512x640 image (eval, inference mode, median of the repeats) for the paper's
   width-1 network and the params' width: fp32 NCHW (the reference), channels-last, the fast path
   (BatchNorms folded, channels-last; ``xspec.model.fold``) and bf16 autocast where the CPU has
   native bf16. Target: <= 100 ms and >= 8x the reference.
2. Agreement of the fast path with the reference on the embedded test set: success@10 of both
   pipelines with ``fast`` on and off for one checkpoint, and the largest keypoint and descriptor
   differences. Target: success@10 within 0.01.
3. A fine-tuning step at 240x320, batch 8, the transfer loss, at the params' width and at the
   paper's width 1: where the time
   goes (network forward + backward with the direct losses, then extraction, matching, DLT and the
   task losses forward + backward). Target: the differentiable registration <= 10 % of the step.
4. Weighted RANSAC against OpenCV's ``findHomography`` RANSAC on the same matches at the same
   threshold, confidence and iteration cap: ms per call (medians of interleaved calls), their
   ratio and both corner errors, from 30 % to 99.6 % outliers (the last with the soft matches'
   weights, which OpenCV cannot use). Target: <= 2x OpenCV in every case.
5. One test pair of the evaluation, a learned checkpoint at 512x640: the features of both images
   and the weighted pipeline, now and with each speed-up undone (the network as trained, NMS by
   ``max_pool2d``, soft matching in one block), and the time this predicts the evaluate stages
   save. ``benchmarks/study_timing.py`` measures what they did save, from two results databases.
6. The classical pipeline's mutual nearest neighbours (``mutual_nearest_neighbours``: float32
   products, OpenCV's kernel only for near ties) against OpenCV's ``BFMatcher(crossCheck)``,
   and the feature metrics' nearest keypoint (a k-d tree) against the N x K differences they
   replaced, for XFeat's 4096 keypoints and fewer: ms (median of the repeats), whether the
   results are identical, and the floor of the products at the measured matmul rate.

7. Both descriptor losses at 240x320 crops, batch 8 (30 x 40 cells), forward + backward: now
   (the positives found on the cell grid, the dual softmax's two normalisers in one
   hand-written autograd function, the hinge loss's positives summed sparsely) against the forms
   they replaced, which found the positives in a dense ``torch.cdist`` (the dual softmax's also
   its fully dense form: log-softmax both ways, then a masked log-sum-exp over each similarity
   matrix), and the largest differences of the loss and its gradients.

The header measures the machine's fp32 matrix-multiply rate; section 1 divides the network's
multiply-adds (counted from its layers at 512x640) by it: the time no fp32 implementation of the
network can beat on this CPU.

Measures and prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from network_speed import cpu_model, matmul_gflops, median_seconds, native_bf16  # noqa: E402

from xspec.model.fold import fold_batchnorm  # noqa: E402
from xspec.model.network import MultiPoint, to_channels_last  # noqa: E402


def median_ms(step: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    return 1000 * median_seconds(step, repeats, warmup)


def conv_gflop(model: torch.nn.Module, height: int, width: int) -> float:
    """GFLOP (2 per multiply-add) of the model's convolutions on one (1, 1, H, W) image."""
    flops = []

    def count(conv: torch.nn.Module, _inputs: object, output: torch.Tensor) -> None:
        per_output = conv.in_channels // conv.groups * conv.kernel_size[0] * conv.kernel_size[1]
        flops.append(2 * per_output * output.numel())

    hooks = [
        m.register_forward_hook(count) for m in model.modules() if isinstance(m, torch.nn.Conv2d)
    ]
    with torch.inference_mode():
        model(torch.zeros(1, 1, height, width))
    for hook in hooks:
        hook.remove()
    return sum(flops) / 1e9


def row(name: str, value: str, reference: str = "", note: str = "") -> None:
    print(f"  {name:<44} {value:>12} {reference:>14}  {note}", flush=True)


# --- 1. inference -------------------------------------------------------------------------------


def inference_ms(width: float, variant: str, repeats: int) -> float:
    torch.manual_seed(0)
    model = MultiPoint(width).eval()
    image = torch.rand(1, 1, 512, 640)
    bf16 = variant == "bf16 autocast, folded, channels-last"
    if variant != "fp32 NCHW":
        if "folded" in variant:
            model = fold_batchnorm(model)
        model = to_channels_last(model)
        image = image.contiguous(memory_format=torch.channels_last)
    cast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()

    def step() -> None:
        with torch.inference_mode(), cast:
            model(image)

    return median_ms(step, repeats)


def inference(widths: list[float], repeats: int, bf16: bool, peak_gflops: float) -> None:
    variants = ["fp32 NCHW", "fp32 channels-last", "fp32 folded, channels-last (fast path)"]
    if bf16:
        variants.append("bf16 autocast, folded, channels-last")
    for width in widths:
        print(f"\n1. inference, width {width:g}, 1x1x512x640, median of {repeats}")
        row("variant", "ms/image", "vs reference", "target: <= 100 ms, >= 8x")
        reference = None
        for variant in variants:
            ms = inference_ms(width, variant, repeats)
            reference = reference or ms
            row(variant, f"{ms:.1f}", f"{reference / ms:.2f}x")
        gflop = conv_gflop(MultiPoint(width).eval(), 512, 640)
        floor = 1000 * gflop / peak_gflops
        row(
            f"floor: {gflop:.2f} GFLOP at the matmul rate",
            f"{floor:.1f}",
            f"{reference / floor:.2f}x",
        )


# --- 2. agreement ---------------------------------------------------------------------------------


def agreement(params_path: str, checkpoint: str, pairs: int) -> None:
    from xspec.data.split import read_split
    from xspec.evaluation.predict import predict
    from xspec.evaluation.protocol import protocol_pairs
    from xspec.evaluation.score import score
    from xspec.methods.learned import Learned
    from xspec.params import load_params
    from xspec.registration.interface import build_pipelines

    params = load_params(params_path)
    split = read_split("data/split.json")
    test = list(itertools.islice(protocol_pairs(split.test, params.evaluate), pairs))
    print(f"\n2. fast path vs reference: {checkpoint}, {len(test)} test pairs")
    success, features = {}, {}
    pipelines = build_pipelines(["classical", "weighted"], params.evaluate)
    for fast in (False, True):
        method = Learned(checkpoint, name="agreement", fast=fast)
        predictions = predict("agreement", method, pipelines, iter(test), len(test))
        rows = score("agreement", predictions, params.evaluate.thresholds).registration
        for pipeline in pipelines:
            ace = np.array([r["ace"] for r in rows if r["pipeline"] == pipeline])
            success[fast, pipeline] = float((ace < 10).mean())
        features[fast] = [method(p.source) for p in test[:4]]
    row("figure", "fast", "reference", "target: success@10 within 0.01")
    for pipeline in pipelines:
        fast, ref = success[True, pipeline], success[False, pipeline]
        row(f"success@10, {pipeline}", f"{fast:.3f}", f"{ref:.3f}")
    same_points = all(
        np.array_equal(np.sort(a.keypoints, axis=0), np.sort(b.keypoints, axis=0))
        for a, b in zip(features[True], features[False], strict=True)
    )
    desc = max(
        float(np.abs(np.sort(a.descriptors, 0) - np.sort(b.descriptors, 0)).max(initial=0))
        for a, b in zip(features[True], features[False], strict=True)
    )
    row("keypoints identical (4 images)", str(same_points), "")
    row("max |descriptor difference| (4 images)", f"{desc:.1e}", "")


# --- 3. fine-tuning step --------------------------------------------------------------------------


def finetune_step(params_path: str, repeats: int, width: float) -> None:
    from xspec.data.split import read_split
    from xspec.geometry import transform_points
    from xspec.model.network import logits_to_heatmap
    from xspec.params import load_params
    from xspec.registration.estimate import inlier_score, weighted_dlt
    from xspec.registration.extract import extract_keypoints
    from xspec.registration.match import soft_match
    from xspec.training.finetune import FinetuneLoss, _halves
    from xspec.training.losses import transfer_loss
    from xspec.training.pretrain import DirectLosses, forward_pair, training_pairs

    params = load_params(params_path)
    split = read_split("data/split.json")
    pairs = training_pairs(split.train, params.augment, 0)
    batch = torch.utils.data.default_collate([pairs[i] for i in range(8)])
    torch.manual_seed(0)
    model = to_channels_last(MultiPoint(width, params.model.descriptor_dim)).train()
    direct = DirectLosses(params, weighted_detector=True)
    full = FinetuneLoss(params, "transfer")
    p = params.finetune.pipeline
    size = tuple(batch["source"].shape[-2:])
    gt = batch["homography"].float()

    def network_step() -> None:
        model.zero_grad(set_to_none=True)
        det, desc = direct(forward_pair(model, batch), batch)
        (det + desc).backward()

    def full_step() -> None:
        model.zero_grad(set_to_none=True)
        full(model, batch)["total"].backward()

    with torch.no_grad():
        out = forward_pair(model, batch)
    leaves = {k: v.detach().float().contiguous().requires_grad_() for k, v in out.items()}

    def parts() -> dict[str, float]:
        src, tgt = _halves(leaves)
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        ks = extract_keypoints(src["logits"], src["descriptors"], p.window)
        kt = extract_keypoints(tgt["logits"], tgt["descriptors"], p.window)
        t1 = time.perf_counter()
        heat_t = logits_to_heatmap(tgt["logits"])
        m = soft_match(ks, kt, heat_t, tgt["descriptors"], size, p.temperature)
        t2 = time.perf_counter()
        err = (transform_points(gt, ks.points) - m.points).square().sum(-1).add(1e-12).sqrt()
        s_i = inlier_score(err, p.inlier_threshold, p.inlier_sharpness)
        weights = ks.scores * m.scores * m.match_scores * s_i
        h, _ = weighted_dlt(ks.points, m.points, weights)
        t3 = time.perf_counter()
        loss = transfer_loss(gt, ks.points, m.points, size, c=params.loss.welsch) + h.sum() * 0
        loss.backward()
        t4 = time.perf_counter()
        times.update(extract=t1 - t0, match=t2 - t1, dlt=t3 - t2, backward=t4 - t3)
        return times

    net = median_ms(network_step, repeats)
    total = median_ms(full_step, repeats)
    samples = [parts() for _ in range(repeats + 1)][1:]
    pipe = {k: 1000 * statistics.median(s[k] for s in samples) for k in samples[0]}
    pipeline_ms = sum(pipe.values())
    print(f"\n3. fine-tuning step, width {width:g}, 8 pairs of 240x320, transfer loss")
    row("part", "ms", "share of step", "target: registration <= 10 %")
    row("network forward + backward, direct losses", f"{net:.0f}", f"{net / total:.1%}")
    for name, ms in pipe.items():
        row(f"  registration: {name}", f"{ms:.0f}", f"{ms / total:.1%}")
    row("differentiable registration, all", f"{pipeline_ms:.0f}", f"{pipeline_ms / total:.1%}")
    row("whole step (FinetuneLoss forward + backward)", f"{total:.0f}", "100%")


# --- 4. RANSAC ------------------------------------------------------------------------------------

RANSAC_H = np.array([[1.1, 0.1, 5.0], [-0.05, 0.95, 3.0], [1e-4, 2e-4, 1.0]])


def ransac_problem(
    rng: np.random.Generator, n: int, inliers: int, soft: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` matches in a 640x512 image, the first ``inliers`` of them under RANSAC_H with
    0.7 px noise, the others uniform; uniform weights, or (``soft``) the soft matches' regime:
    one source point per 8x8 window, 1 px noise, log-normal weights (sigma 1 on the outliers,
    0.5 on the inliers) whose median is e^5 times higher on the inliers (the inliers' share of
    the weight about 0.28; a weighted minimal sample is all inliers about 1 time in 200)."""
    if soft:
        gy, gx = np.mgrid[0:512:8, 0:640:8]
        src = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(0, 8, (gx.size, 2))
        src = src[rng.permutation(len(src))[:n]]
    else:
        src = rng.uniform(0, [640, 512], size=(n, 2))
    dst = rng.uniform(0, [640, 512], size=(n, 2))
    noise = 1.0 if soft else 0.7
    dst[:inliers] = cv2.perspectiveTransform(src[None, :inliers], RANSAC_H)[0]
    dst[:inliers] += rng.normal(0, noise, (inliers, 2))
    is_inlier = np.arange(n) < inliers
    spread = np.where(is_inlier, 0.5, 1.0)
    weights = np.exp(rng.normal(0, 1, n) * spread + 5.0 * is_inlier) if soft else np.ones(n)
    return src.astype(np.float32), dst.astype(np.float32), weights.astype(np.float32)


def _corner_error(homography: np.ndarray | None) -> float:
    """ACE of an estimate against RANSAC_H at 640x512 (inf for none)."""
    if homography is None:
        return float("inf")
    corners = np.array([[[0.0, 0.0], [639.0, 0.0], [639.0, 511.0], [0.0, 511.0]]])
    back = cv2.perspectiveTransform(
        cv2.perspectiveTransform(corners, RANSAC_H), np.linalg.inv(homography)
    )
    return float(np.linalg.norm(back - corners, axis=-1).mean())


def ransac(repeats: int) -> None:
    from xspec.registration.ransac import weighted_ransac

    repeats = max(repeats, 21)
    print(
        "\n4. weighted RANSAC vs OpenCV findHomography RANSAC (confidence 0.999, 2000 "
        f"iterations), ms per call, median of {repeats} interleaved calls"
    )
    row("matches, inlier share, threshold", "ours ms", "OpenCV ms", "ratio (target <= 2x); ACE px")
    rng = np.random.default_rng(0)
    cases = [
        (1000, 700, 3.0, False),  # 30 % outliers: the fixed cost
        (500, 100, 3.0, False),  # 80 % outliers
        (1000, 200, 3.0, False),
        (5120, 20, 6.0, True),  # 99.6 %: the weighted pipeline's soft matches, its threshold
        (300, 90, 3.0, False),
        (1200, 600, 3.0, False),
        (1200, 240, 3.0, False),
        (5120, 1536, 3.0, False),
        (5120, 512, 3.0, False),
    ]
    for n, inliers, threshold, soft in cases:
        s32, d32, w32 = ransac_problem(rng, n, inliers, soft)
        ts, td, tw = torch.from_numpy(s32), torch.from_numpy(d32), torch.from_numpy(w32)

        def ours(s=ts, d=td, w=tw, t=threshold) -> object:
            return weighted_ransac(s, d, w, t, 0.999, 2000, torch.Generator().manual_seed(0))

        def opencv(s=s32, d=d32, t=threshold) -> object:
            return cv2.findHomography(s, d, cv2.RANSAC, t, maxIters=2000, confidence=0.999)

        for _ in range(3):
            ours(), opencv()
        times = np.empty((repeats, 2))
        for i in range(repeats):
            for j, step in enumerate((ours, opencv)):
                start = time.perf_counter()
                step()
                times[i, j] = time.perf_counter() - start
        ours_ms, cv_ms = 1000 * np.median(times, axis=0)
        result = ours()
        ace = _corner_error(result.homography.double().numpy() if result.ok else None)
        ace_cv = _corner_error(opencv()[0])
        label = f"{n}, {inliers / n:.1%}, {threshold:g} px" + (", soft weights" if soft else "")
        row(
            label,
            f"{ours_ms:.2f}",
            f"{cv_ms:.2f}",
            f"{ours_ms / cv_ms:.2f}x; {ace:.2f} / {ace_cv:.2f}",
        )


# --- 5. one evaluation pair ----------------------------------------------------------------------


def _max_pool_window(values: torch.Tensor, radius: int) -> torch.Tensor:
    """The window max as it was computed before ``xspec.evaluation.metrics.window_max``."""
    kernel = 2 * radius + 1
    return torch.nn.functional.max_pool2d(values[:, None], kernel, 1, radius)[:, 0]


def evaluation_pair(params_path: str, checkpoint: str, pairs: int, repeats: int) -> None:
    from unittest import mock

    from xspec.data.split import read_split
    from xspec.evaluation import metrics
    from xspec.evaluation.protocol import protocol_pairs
    from xspec.methods.learned import Learned
    from xspec.params import load_params
    from xspec.registration import match
    from xspec.registration.weighted import Weighted

    params = load_params(params_path)
    split = read_split("data/split.json")
    test = list(itertools.islice(protocol_pairs(split.test, params.evaluate), pairs))
    size = test[0].source.shape
    undo_nms = mock.patch.object(metrics, "window_max", _max_pool_window)
    one_block = mock.patch.object(match, "_ROWS_PER_BLOCK", 1 << 30)

    def features_ms(fast: bool, nms: contextlib.AbstractContextManager) -> float:
        method = Learned(checkpoint, name="benchmark", fast=fast)
        with nms:
            step = lambda: [(method(p.source), method(p.target)) for p in test]  # noqa: E731
            return median_ms(step, repeats) / len(test)

    method = Learned(checkpoint)
    feats = [(method(p.source), method(p.target)) for p in test]
    pipeline = Weighted(params.evaluate.weighted).core

    def weighted_ms(blocks: contextlib.AbstractContextManager) -> float:
        with blocks:
            step = lambda: [pipeline(fs.dense, ft.dense, size) for fs, ft in feats]  # noqa: E731
            return median_ms(step, repeats) / len(test)

    print(
        f"\n5. one evaluation pair at {size[0]}x{size[1]}: {checkpoint}, mean of {len(test)} pairs"
    )
    row("part", "ms/pair", "vs reference", "reference: each speed-up undone")
    ref = features_ms(False, undo_nms)
    fast_only = features_ms(True, undo_nms)
    now = features_ms(True, contextlib.nullcontext())
    row("features, 2 images: network as trained, max_pool2d NMS", f"{ref:.1f}", "1.00x")
    row("  + fast path (folded, channels-last)", f"{fast_only:.1f}", f"{ref / fast_only:.2f}x")
    row("  + separable window-max NMS (now)", f"{now:.1f}", f"{ref / now:.2f}x")
    w_ref, w_now = weighted_ms(one_block), weighted_ms(contextlib.nullcontext())
    w_512 = weighted_ms(mock.patch.object(match, "_ROWS_PER_BLOCK", 512))
    row("weighted pipeline: soft matching in one block", f"{w_ref:.1f}", "1.00x")
    row("  blocks of 512 source rows (before)", f"{w_512:.1f}", f"{w_ref / w_512:.2f}x")
    rows_now = match._ROWS_PER_BLOCK
    row(f"  blocks of {rows_now} source rows (now)", f"{w_now:.1f}", f"{w_ref / w_now:.2f}x")

    n_pairs = len(
        split.test.keys[: params.evaluate.max_pairs]
        if params.evaluate.max_pairs
        else split.test.keys
    )
    learned = [m for m in params.evaluate.methods.values() if m.kind == "learned"]
    weighted_runs = sum("weighted" in m.pipelines for m in learned)
    saved = {
        "fast path": len(learned) * n_pairs * (ref - fast_only),
        "NMS": len(learned) * n_pairs * (fast_only - now),
        "blocked matching": weighted_runs * n_pairs * (w_ref - w_now),
    }
    print(
        f"  predicted for the evaluate stages ({len(learned)} learned methods x {n_pairs} pairs, "
        f"{weighted_runs} with the weighted pipeline):"
    )
    for name, ms in saved.items():
        row(f"    saved by {name}", f"{ms / 1000:.1f} s", "")
    row("    saved in all", f"{sum(saved.values()) / 1000:.1f} s", "")


# --- 6. classical matching and the feature metrics ------------------------------------------------


def matching(repeats: int, peak_gflops: float) -> None:
    from xspec.evaluation.feature_metrics import _nearest_distance
    from xspec.registration.classical import _opencv_mutual, mutual_nearest_neighbours

    print(f"\n6. mutual nearest neighbours and nearest keypoints, median of {repeats}")
    row("descriptors (N = K), D", "ours ms", "before ms", "identical; floor ms")
    rng = np.random.default_rng(0)
    for n, d in ((4096, 64), (1200, 64), (580, 128)):
        desc_s = rng.standard_normal((n, d)).astype(np.float32)
        desc_t = desc_s[rng.permutation(n)] + 0.5 * rng.standard_normal((n, d))
        desc_t = desc_t.astype(np.float32)
        ours = mutual_nearest_neighbours(desc_s, desc_t)
        theirs = _opencv_mutual(desc_s, desc_t, False)
        same = np.array_equal(ours[0], theirs[0]) and np.array_equal(ours[1], theirs[1])
        floor = 2 * 2 * n * n * (d + 1) / (peak_gflops * 1e9) * 1000
        ours_ms = median_ms(lambda s=desc_s, t=desc_t: mutual_nearest_neighbours(s, t), repeats)
        cv_ms = median_ms(lambda s=desc_s, t=desc_t: _opencv_mutual(s, t, False), repeats)
        row(f"matching, {n} x {n}, {d}-D", f"{ours_ms:.1f}", f"{cv_ms:.1f}", f"{same}; {floor:.1f}")
    for n in (4096, 580):
        a, b = rng.uniform(0, 640, (n, 2)), rng.uniform(0, 640, (n, 2))

        def before(a=a, b=b) -> np.ndarray:
            ta, tb = torch.from_numpy(a), torch.from_numpy(b)
            mode = "donot_use_mm_for_euclid_dist"
            parts = [torch.cdist(c, tb, compute_mode=mode).min(1).values for c in ta.split(2048)]
            return torch.cat(parts).numpy()

        same = np.array_equal(_nearest_distance(a, b), before())
        row(
            f"nearest keypoint, {n} x {n}",
            f"{median_ms(lambda a=a, b=b: _nearest_distance(a, b), repeats):.1f}",
            f"{median_ms(before, repeats):.1f}",
            f"{same}",
        )


def _cdist_correspondence(homography, shape, threshold):
    """Positives as found before the grid search (ba84681 and earlier): a dense cdist."""
    from xspec.geometry import apply_homography, from_homogeneous
    from xspec.model.network import cell_centers

    centres = cell_centers(*shape).to(homography).expand(len(homography), -1, -1)
    mapped = apply_homography(homography, centres)
    in_front = mapped[..., 2:] > 1e-8
    return (torch.cdist(from_homogeneous(mapped, 1e-8), centres) <= threshold) & in_front


def descriptor_losses(repeats: int) -> None:
    from xspec.training.losses import _sparse_logsumexp, descriptor_loss, dual_softmax_loss

    def before_common(source, target, homography, vs, vt, temperature, threshold):
        """What both former dual softmaxes began with: cdist positives of valid cells, S / tau."""
        vs, vt = vs.flatten(1), vt.flatten(1)
        positive = _cdist_correspondence(homography, source.shape[-2:], threshold)
        positive = positive & vs[:, :, None] & vt[:, None, :]
        sim = source.flatten(2).transpose(1, 2) @ target.flatten(2) / temperature
        return vs, vt, positive, sim, torch.finfo(sim.dtype).min

    def sparse_autograd(source, target, homography, vs, vt, temperature=0.1, threshold=4.0):
        """The dual softmax of ba84681: cdist positives, autograd's masked normalisers."""
        vs, vt, positive, sim, floor = before_common(
            source, target, homography, vs, vt, temperature, threshold
        )
        b, i, j = positive.nonzero(as_tuple=True)
        picked, total = sim[b, i, j], 0.0
        for dim, rows, valid in ((2, i, vt[:, None, :]), (1, j, vs[:, :, None])):
            norm = sim.masked_fill(~valid, floor).logsumexp(dim=dim)
            matched, has = _sparse_logsumexp(picked, b * norm.shape[1] + rows, norm.numel())
            matched = matched.view_as(norm) - norm
            total = total - torch.where(has.view_as(norm), matched, 0.0).sum() / has.sum()
        return total

    def dense(source, target, homography, vs, vt, temperature=0.1, threshold=4.0):
        """The dual softmax before the sparse positives (3b4a988 and earlier)."""
        vs, vt, positive, sim, floor = before_common(
            source, target, homography, vs, vt, temperature, threshold
        )
        rows = sim.masked_fill(~vt[:, None, :], floor).log_softmax(dim=2)
        cols = sim.masked_fill(~vs[:, :, None], floor).log_softmax(dim=1)
        total = 0.0
        for log_p, dim in ((rows, 2), (cols, 1)):
            matched = log_p.masked_fill(~positive, floor).logsumexp(dim=dim)
            has = positive.any(dim=dim)
            total = total - (matched * has).sum() / has.sum().clamp(min=1)
        return total

    def hinge_dense(source, target, homography, vs, vt):
        """The hinge loss of ba84681 and earlier: every pair's term, a dense mask."""
        s = _cdist_correspondence(homography, source.shape[-2:], 4.0).float()
        dot = source.flatten(2).transpose(1, 2) @ target.flatten(2)
        loss = 250.0 * s * torch.relu(1.0 - dot) + (1 - s) * torch.relu(dot - 0.2)
        mask = (vs.flatten(1)[:, :, None] & vt.flatten(1)[:, None, :]).float()
        return (loss * mask).sum() / mask.sum()

    print(f"\n7. descriptor losses, batch 8, 30 x 40 cells, forward + backward, {repeats} runs")
    row("", "now ms", "before ms", "max |difference|: loss, gradient (of max |gradient|)")
    g = torch.Generator().manual_seed(0)
    b, d, hc, wc = 8, 64, 30, 40
    feats = [torch.randn(b, d, hc, wc, generator=g) for _ in range(2)]
    source, target = (torch.nn.functional.normalize(f, dim=1).requires_grad_() for f in feats)
    homography = torch.eye(3).repeat(b, 1, 1)
    homography[:, 0, 0], homography[:, 0, 2], homography[:, 1, 2] = 1.05, 4.0, -2.0
    valid = torch.ones(b, hc, wc, dtype=torch.bool)
    valid[:, :3] = False  # a warped crop's border

    def step(loss_fn):
        loss = loss_fn(source, target, homography, valid, valid)
        return loss.detach(), torch.autograd.grad(loss, (source, target))

    cases = (
        ("dual softmax vs ba84681", dual_softmax_loss, sparse_autograd),
        ("dual softmax vs dense", dual_softmax_loss, dense),
        ("hinge vs ba84681", descriptor_loss, hinge_dense),
    )
    for name, now_fn, old_fn in cases:
        (now, g_now), (old, g_old) = step(now_fn), step(old_fn)
        diff = max(float((a - o).abs().max()) for a, o in zip(g_now, g_old, strict=True))
        scale = max(float(o.abs().max()) for o in g_old)
        row(
            name,
            f"{median_ms(lambda f=now_fn: step(f), repeats):.0f}",
            f"{median_ms(lambda f=old_fn: step(f), repeats):.0f}",
            f"{float((now - old).abs()):.1e}, {diff:.1e} (of {scale:.1e})",
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--agreement-pairs", type=int, default=16, help="0 skips section 2")
    parser.add_argument("--checkpoint", default="models/finetune/transfer.pt")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    parser.add_argument("--eval-pairs", type=int, default=4, help="test pairs of section 5")
    sections = ["1", "2", "3", "4", "5", "6", "7"]
    parser.add_argument("--only", nargs="*", default=sections, help="sections")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    from xspec.params import load_params

    width = load_params(args.params).model.width
    print(f"cpu      {cpu_model()}, {os.cpu_count()} cores")
    print(
        f"torch    {torch.__version__}, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}, {torch.get_num_threads()} threads"
    )
    print(f"bf16     {'native' if native_bf16() else 'not native (emulated): bf16 rows skipped'}")
    peak = matmul_gflops()
    print(f"matmul   {peak:.1f} GFLOP/s fp32 (2048 x 2048, measured)")
    if "1" in args.only:
        inference(sorted({1.0, width}, reverse=True), args.repeats, native_bf16(), peak)
    if "2" in args.only and args.agreement_pairs:
        agreement(args.params, args.checkpoint, args.agreement_pairs)
    if "3" in args.only:
        for w in sorted({1.0, width}):
            # width 1 steps take ~10x longer: fewer repeats
            finetune_step(args.params, args.repeats if w < 1 else min(args.repeats, 2), w)
    if "4" in args.only:
        ransac(args.repeats)
    if "5" in args.only:
        evaluation_pair(args.params, args.checkpoint, args.eval_pairs, args.repeats)
    if "6" in args.only:
        matching(args.repeats, peak)
    if "7" in args.only:
        descriptor_losses(args.repeats)


if __name__ == "__main__":
    main()
