"""The CUDA path, checked and timed in one short run: inference, an AMP fine-tuning step, DDP.

    python benchmarks/cuda_check.py [--params params.yaml] [--width 1] [--repeats 10]
    python benchmarks/cuda_check.py --device cpu --width 0.125 --size 64 80 --repeats 1

Needs no dataset: the training batch is rendered in memory by the synthetic generator and made
into training pairs by the dataset's own ``make_pair``, so the script runs on a bare GPU machine
with only the repository. On CUDA it runs, for the params' width or ``--width`` (default 1, the
paper's network):

1. Inference per image at 512x640 (batch 1 and 8): fp32 NCHW (the reference), the fast path
   (BatchNorms folded, channels-last), the fast path under fp16 and bf16 autocast, and each
   one's largest logit difference from the reference.
2. A fine-tuning step (transfer loss, the differentiable pipeline) at the params' crop, batch 8:
   fp32, fp16 autocast with a GradScaler, bf16 autocast; each must give a finite loss.
3. DDP with one process (nccl on CUDA, gloo on CPU), wrapped by the loop's own
   ``xspec.training.distributed.wrap_ddp`` (SyncBatchNorm on CUDA, DistributedDataParallel): a
   few fp16 steps must change the weights and keep the loss finite.

``--device cpu`` runs the same code without autocast rows (CPU fp16 autocast is not a training
path here, and bf16 is emulated on CPUs without it): a smoke test, not a benchmark. Exits 1 if a
check fails; prints the timings otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from network_speed import median_seconds  # noqa: E402

from xspec.data.dataset import make_pair  # noqa: E402
from xspec.data.synthetic import FlightConditions, render_pair  # noqa: E402
from xspec.model.fold import fold_batchnorm  # noqa: E402
from xspec.model.network import MultiPoint, to_channels_last  # noqa: E402
from xspec.params import Params, load_params  # noqa: E402
from xspec.training.distributed import wrap_ddp  # noqa: E402
from xspec.training.finetune import FinetuneLoss  # noqa: E402


def timed_ms(step: Callable[[], object], device: torch.device, repeats: int) -> float:
    """Median wall time of ``step`` in ms after one warm-up, waiting for CUDA to finish it."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    return 1000 * median_seconds(lambda: (step(), sync()), repeats)


def autocast(device: torch.device, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    return torch.autocast(device.type, dtype=dtype) if dtype else contextlib.nullcontext()


def row(name: str, value: str, note: str = "") -> None:
    print(f"  {name:<48} {value:>12}  {note}", flush=True)


def training_batch(params: Params, size: int, device: torch.device) -> dict[str, torch.Tensor]:
    """``size`` real training pairs from pairs rendered in memory (no dataset files)."""
    crop = tuple(params.augment.crop)
    flight = FlightConditions(name="check", hour=12.0, split="train", pairs=size)
    items = []
    for index in range(size):
        pair = render_pair(index, flight, crop[0] + 32, crop[1] + 32)
        streams = np.random.SeedSequence([0, index]).spawn(6)
        rngs = tuple(np.random.default_rng(s) for s in streams)
        keypoints = pair.keypoints[:, ::-1].astype(np.float64)  # (row, col) -> (x, y)
        items.append(make_pair(pair.optical, pair.thermal, keypoints, params.augment, rngs))
    batch = torch.utils.data.default_collate(items)
    return {k: v.to(device) for k, v in batch.items()}


def inference(width: float, size: tuple[int, int], device: torch.device, repeats: int) -> bool:
    dtypes = [None] + ([torch.float16, torch.bfloat16] if device.type == "cuda" else [])
    ok = True
    for batch in (1, 8):
        print(
            f"\n1. inference, width {width:g}, {batch}x1x{size[0]}x{size[1]}, median of {repeats}"
        )
        row("variant", "ms/image", "max |logit - fp32 NCHW|")
        torch.manual_seed(0)
        plain = MultiPoint(width).eval().to(device)
        fast = to_channels_last(fold_batchnorm(plain))
        image = torch.rand(batch, 1, *size, device=device)
        image_cl = image.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            reference = plain(image)["logits"].float()
            variants = [("fp32 NCHW", plain, image, None)] + [
                (f"fast path, {'fp32' if d is None else str(d).split('.')[1]}", fast, image_cl, d)
                for d in dtypes
            ]
            for name, model, x, dtype in variants:
                with autocast(device, dtype):
                    ms = timed_ms(lambda m=model, x=x: m(x), device, repeats) / batch
                    logits = model(x)["logits"].float()
                diff = float((logits - reference).abs().max())
                finite = bool(logits.isfinite().all())
                ok &= finite
                row(name, f"{ms:.2f}", f"{diff:.1e}" + ("" if finite else "  NOT FINITE"))
    return ok


def training_step(
    model: nn.Module,
    loss_fn: FinetuneLoss,
    batch: dict,
    device: torch.device,
    dtype: torch.dtype | None,
) -> tuple[Callable[[], None], list[float]]:
    """One Adam step as ``xspec.training.loop.fit`` takes it (autocast, GradScaler for
    fp16), and the list each call appends its loss to."""
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    scaler = torch.amp.GradScaler(device.type, enabled=dtype == torch.float16)
    losses: list[float] = []

    def step() -> None:
        with autocast(device, dtype):
            total = loss_fn(model, batch)["total"]
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(total).backward()
        scaler.step(optimizer)
        scaler.update()
        losses.append(float(total.detach()))

    return step, losses


def finetune_steps(
    params: Params, width: float, batch: dict, device: torch.device, repeats: int
) -> bool:
    crop = tuple(batch["source"].shape[-2:])
    n = batch["source"].shape[0]
    print(
        f"\n2. fine-tuning step, width {width:g}, {n} pairs of {crop[0]}x{crop[1]}, transfer loss"
    )
    row("variant", "ms/step", "loss")
    loss_fn = FinetuneLoss(params, "transfer")
    modes = [("fp32", None)]
    if device.type == "cuda":
        modes += [("fp16 autocast + GradScaler", torch.float16), ("bf16 autocast", torch.bfloat16)]
    ok = True
    for name, dtype in modes:
        torch.manual_seed(0)
        model = to_channels_last(MultiPoint(width, params.model.descriptor_dim).to(device)).train()
        step, losses = training_step(model, loss_fn, batch, device, dtype)
        ms = timed_ms(step, device, repeats)
        finite = all(np.isfinite(losses))
        ok &= finite
        row(name, f"{ms:.1f}", f"{losses[-1]:.4f}" + ("" if finite else "  NOT FINITE"))
    return ok


def ddp_one_process(
    params: Params, width: float, batch: dict, device: torch.device, steps: int = 3
) -> bool:
    backend = "nccl" if device.type == "cuda" else "gloo"
    print(f"\n3. DDP, one process, {backend}, {steps} steps")
    os.environ.setdefault("MASTER_ADDR", "127.0.0.1")
    os.environ.setdefault("MASTER_PORT", "29517")
    dist.init_process_group(backend, rank=0, world_size=1)
    try:
        torch.manual_seed(0)
        model = to_channels_last(MultiPoint(width, params.model.descriptor_dim).to(device)).train()
        wrapped = wrap_ddp(model, device)  # as xspec.training.loop.fit wraps it
        before = [p.detach().clone() for p in wrapped.parameters()]
        dtype = torch.float16 if device.type == "cuda" else None
        loss_fn = FinetuneLoss(params, "transfer")
        step, losses = training_step(wrapped, loss_fn, batch, device, dtype)
        ms = timed_ms(step, device, steps - 1)
        moved = any(
            not torch.equal(a, b.detach())
            for a, b in zip(before, wrapped.parameters(), strict=True)
        )
        finite = all(np.isfinite(losses))
        row(
            f"step ({'fp16 autocast' if dtype else 'fp32'})",
            f"{ms:.1f} ms",
            f"loss {losses[-1]:.4f}",
        )
        row("weights changed, losses finite", f"{moved and finite}")
        return moved and finite
    finally:
        dist.destroy_process_group()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--width", type=float, default=1.0)
    parser.add_argument("--size", type=int, nargs=2, default=[512, 640], help="inference H W")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print("cuda_check: torch sees no CUDA device (use --device cpu for a smoke test)")
        return 2
    device = torch.device(args.device)
    params = load_params(args.params)
    print(f"torch    {torch.__version__}")
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        print(
            f"device   {props.name}, {props.total_memory / 2**30:.0f} GiB, "
            f"CUDA {torch.version.cuda}"
        )
    else:
        print(f"device   CPU, {torch.get_num_threads()} threads (smoke test: no autocast rows)")
    batch = training_batch(params, 8, device)
    ok = inference(args.width, tuple(args.size), device, args.repeats)
    ok &= finetune_steps(params, args.width, batch, device, max(1, args.repeats // 2))
    ok &= ddp_one_process(params, args.width, batch, device)
    print(f"\ncuda_check: {'all checks passed' if ok else 'a CHECK FAILED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
