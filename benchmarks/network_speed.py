"""Speed of the width-1 MultiPoint network on this machine's CPU.

    python benchmarks/network_speed.py [--repeats N] [--train-steps N] [--threads N]

Inference: one 512x640 image, eval mode, torch.inference_mode, median over the repeats after a
warm-up, for fp32 NCHW, fp32 channels-last and bf16 autocast channels-last. Training: 8 pairs
(16 images) of 240x320 per step, forward + backward of a sum-of-outputs loss + Adam step, in
pairs/s for fp32 and bf16 autocast. Measures and prints; asserts nothing.

bf16 rows run by default only where the CPU has native bf16 (avx512_bf16 or amx_bf16 in
/proc/cpuinfo): elsewhere oneDNN emulates it, ~5x slower at inference and far slower at training
(minutes per step). ``--bf16 always`` runs them anyway.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import time
from collections.abc import Callable

import torch

from xspec.model import MultiPoint, to_channels_last


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def native_bf16() -> bool:
    """Whether this CPU computes bf16 natively (the evaluation's own test)."""
    from xspec.model.precision import native_bf16 as native

    return native("cpu")


def median_seconds(step: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    """The measured fp32 matrix-multiply rate of this machine, GFLOP/s (all torch threads)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return 2 * size**3 / median_seconds(lambda: a @ b, repeats) / 1e9


def autocast(bf16: bool) -> contextlib.AbstractContextManager:
    if bf16:
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def inference_seconds(channels_last: bool, bf16: bool, repeats: int) -> float:
    torch.manual_seed(0)
    model = MultiPoint().eval()
    image = torch.rand(1, 1, 512, 640)
    if channels_last:
        model = to_channels_last(model)
        image = image.contiguous(memory_format=torch.channels_last)

    def step() -> None:
        with torch.inference_mode(), autocast(bf16):
            model(image)

    return median_seconds(step, repeats)


def training_pairs_per_second(bf16: bool, steps: int, pairs: int = 8) -> float:
    torch.manual_seed(0)
    model = MultiPoint().train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    images = torch.rand(2 * pairs, 1, 240, 320)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        with autocast(bf16):
            out = model(images)
            loss = out["logits"].float().sum() + out["descriptors"].float().sum()
        loss.backward()
        optimizer.step()

    return pairs / median_seconds(step, steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed inference runs per row")
    parser.add_argument("--train-steps", type=int, default=3, help="timed training steps per row")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    parser.add_argument(
        "--bf16",
        choices=["auto", "always", "never"],
        default="auto",
        help="bf16 rows: auto = only with native CPU bf16 (default)",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    print(f"cpu      {cpu_model()}")
    print(f"cores    {os.cpu_count()}")
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"torch    {torch.__version__} (CPU capability {capability})")
    print(f"threads  {torch.get_num_threads()}")
    print(f"bf16     {'native' if native_bf16() else 'not native (emulated)'}")
    run_bf16 = args.bf16 == "always" or (args.bf16 == "auto" and native_bf16())
    skipped = f"{'skipped':>10}  (no native bf16; --bf16 always runs it)"
    print()
    print(f"inference, width 1, 1x1x512x640, median of {args.repeats}")
    print(f"{'variant':<32} {'ms/image':>10}")
    for name, channels_last, bf16 in [
        ("fp32 NCHW", False, False),
        ("fp32 channels-last", True, False),
        ("bf16 autocast channels-last", True, True),
    ]:
        if bf16 and not run_bf16:
            print(f"{name:<32} {skipped}")
            continue
        ms = 1000 * inference_seconds(channels_last, bf16, args.repeats)
        print(f"{name:<32} {ms:>10.1f}", flush=True)
    print()
    print(f"training, width 1, 8 pairs (16x1x240x320) + Adam, median of {args.train_steps} steps")
    print(f"{'variant':<32} {'pairs/s':>10}")
    for name, bf16 in [("fp32", False), ("bf16 autocast", True)]:
        if bf16 and not run_bf16:
            print(f"{name:<32} {skipped}")
            continue
        rate = training_pairs_per_second(bf16, args.train_steps)
        print(f"{name:<32} {rate:>10.2f}", flush=True)


if __name__ == "__main__":
    main()
