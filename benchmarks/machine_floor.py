"""This machine's speed on the study's kinds of work, to read a study's stage times against.

    python benchmarks/machine_floor.py [--repeats 5]

The study's time depends on the host as much as on the code: on the 2-core VMs here the same
stages have run 8-18 % apart between runs. Logged before and after a ``dvc repro --force``
(``runs/study/``), these figures say how fast the host was, so that two runs' times can be
compared, or scaled to one host. Three medians of fixed workloads that stand for the stages:

- fp32 matrix multiply, 2048 x 2048 (GFLOP/s; the networks' convolutions run near this rate);
- softmax over 10 blocks of 128 x 4800 similarities (ms; the soft matching of one rotation of
  one test pair, bound by ``exp`` and memory);
- one XFeat training step at 240 x 320, batch 8 (ms; packaged weights, the forward pass of both
  images, the dual-softmax loss, backward; the largest stage's unit of work).

Measures and prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from network_speed import cpu_model, matmul_gflops, median_seconds  # noqa: E402

from xspec.model.xfeat import XFeatBackbone  # noqa: E402
from xspec.training.losses import dual_softmax_loss  # noqa: E402


def softmax_ms(repeats: int) -> float:
    g = torch.Generator().manual_seed(0)
    blocks = [torch.randn(128, 4800, generator=g) * 100 for _ in range(10)]
    return 1000 * median_seconds(lambda: [b.softmax(dim=-1) for b in blocks], repeats)


def training_step_ms(repeats: int) -> float:
    g = torch.Generator().manual_seed(0)
    model = XFeatBackbone().train()
    images = torch.rand(16, 1, 240, 320, generator=g).contiguous(memory_format=torch.channels_last)
    shift = torch.eye(3).repeat(8, 1, 1)
    shift[:, 0, 2] = 8.0
    valid = torch.ones(8, 30, 40, dtype=torch.bool)

    def step() -> None:
        model.zero_grad()
        desc = model(images)["descriptors"]
        dual_softmax_loss(desc[:8], desc[8:], shift, valid, valid).backward()

    return 1000 * median_seconds(step, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{cpu_model()}, {torch.get_num_threads()} torch threads")
    print(f"matmul fp32 2048:            {matmul_gflops(repeats=args.repeats):7.1f} GFLOP/s")
    print(f"softmax 10 x 128 x 4800:     {softmax_ms(args.repeats):7.1f} ms")
    print(f"XFeat training step, 8 x 2:  {training_step_ms(args.repeats):7.1f} ms")


if __name__ == "__main__":
    main()
