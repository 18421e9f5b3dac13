"""Label recall of two reference detectors on validation crops, beside which to read the
pretrained networks' recall (dvclive/pretrain/*/plots/metrics/val/label_recall.tsv).

    python scripts/label_recall_reference.py [--params params.yaml] [--pairs 24]

Builds validation training pairs as pretraining's validation does (seed = pretrain.train.seed + 1)
and scores, with the same metric (top-N NMS peaks within 3 px of the N labels), a uniformly
random heatmap and OpenCV's Shi-Tomasi corner response (cornerMinEigenVal) at three blurs.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import torch

from xspec.data.split import read_split
from xspec.evaluation.metrics import label_recall
from xspec.params import load_params
from xspec.training.pretrain import training_pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--split", default="data/split.json")
    parser.add_argument("--pairs", type=int, default=24)
    args = parser.parse_args()
    params = load_params(args.params)
    pairs = training_pairs(
        read_split(args.split).val, params.augment, params.pretrain.train.seed + 1
    )
    items = [pairs[i] for i in range(min(args.pairs, len(pairs)))]
    images = torch.stack([it["source"][0] for it in items])  # (B, H, W)
    labels = torch.stack([it["source_labels"] for it in items])
    per_image = float((labels != 64).sum(dim=(1, 2)).float().mean())
    print(f"{len(items)} validation crops, {per_image:.1f} labels per crop")
    generator = torch.Generator().manual_seed(0)
    noise = torch.rand(images.shape, generator=generator)
    print(f"random heatmap        {label_recall(noise, labels):.3f}")
    for blur in (0.8, 1.2, 2.0):
        blurred = [cv2.GaussianBlur(im, (0, 0), blur) for im in images.numpy()]
        response = np.stack([cv2.cornerMinEigenVal(im, 7, 3) for im in blurred])
        print(f"Shi-Tomasi, blur {blur}  {label_recall(torch.from_numpy(response), labels):.3f}")


if __name__ == "__main__":
    main()
