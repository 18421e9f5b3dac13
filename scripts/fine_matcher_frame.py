"""In which frame do XFeat*'s fine-matcher offsets lie? Measured on visible images against
themselves, shifted or rotated, where the truth is known exactly.

    python scripts/fine_matcher_frame.py [models/xfeat_packaged.pt] [--pairs 4]

Each validation pair's visible image (the split's validation keys under the test protocol) is
the source; the target is the same image shifted by (3, 2) px or rotated by 20, -25 or 35 deg
about its centre (OpenCV, bilinear). Every source cell is matched to the target cell of the
highest cosine of XFeat's raw 1/8 features (``scripts/consensus_variants.py``'s ``grid``), and
the target point moved by the fine matcher's expected offset (``FineMatcher.offsets``, offset 0
at index 3 of each axis). Printed per frame: the median distance to the truth of the points
whose cell match lies within 8 px, before and after the fine offset, for three frames of the
points and offsets: the cell's corner 8 (column, row) with offset 0 at index 4 (as
``XFeat.refine_matches`` reads them), the corner with index 3, and the cell's centre (+3.5 px)
with index 3 (the one ``consensus_variants.py`` uses).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from consensus_variants import FineMatcher, _cells  # noqa: E402

from xspec.data.split import read_split  # noqa: E402
from xspec.evaluation.protocol import protocol_pairs  # noqa: E402
from xspec.methods.learned import Learned  # noqa: E402
from xspec.params import load_params  # noqa: E402

# name -> (shift of the points from the cell centres, shift of the offsets from index 3)
FRAMES = {
    "corner, index 4": (-3.5, -1.0),
    "corner, index 3": (-3.5, 0.0),
    "centre, index 3": (0.0, 0.0),
}
BORDER = 24  # px: truths nearer the border are left out


def transforms(size: tuple[int, int]) -> dict[str, np.ndarray]:
    """name -> (2, 3) affine map of the source image onto the target."""
    h, w = size
    out = {"shift (3, 2) px": np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 2.0]])}
    for angle in (20, -25, 35):
        centre = ((w - 1) / 2, (h - 1) / 2)
        out[f"rotation {angle} deg"] = cv2.getRotationMatrix2D(centre, angle, 1.0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="?", default="models/xfeat_packaged.pt")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--split", default="data/split.json")
    ap.add_argument("--pairs", type=int, default=4)
    args = ap.parse_args()
    torch.set_grad_enabled(False)
    method = Learned(args.weights)
    fine = FineMatcher(method)
    params = load_params(args.params)
    protocol = params.evaluate.model_copy(update={"max_pairs": args.pairs})
    pairs = protocol_pairs(read_split(args.split).val, protocol)
    errors: dict[str, dict[str, list[torch.Tensor]]] = {}
    for pair in pairs:
        image = pair.target
        h, w = image.shape
        for name, affine in transforms((h, w)).items():
            moved_image = cv2.warpAffine(image, affine, (w, h), flags=cv2.INTER_LINEAR)
            method(image)
            src = fine.raw
            method(np.ascontiguousarray(moved_image))
            tgt = fine.raw
            d, hc, wc = src.shape
            src_f, tgt_f = src.reshape(d, -1).T, tgt.reshape(d, -1).T
            best = (F.normalize(src_f, dim=-1) @ F.normalize(tgt_f, dim=-1).T).argmax(dim=-1)
            offsets = fine.offsets(tgt_f[best], src_f)
            a = torch.from_numpy(affine).float()
            for frame, (shift, index) in FRAMES.items():
                points = _cells(hc, wc) + shift
                target = _cells(hc, wc)[best] + shift
                truth = points @ a[:, :2].T + a[:, 2]
                inside = ((truth > BORDER) & (truth < torch.tensor([w, h]) - BORDER)).all(dim=-1)
                before = (target - truth).norm(dim=-1)
                after = (target + offsets + index - truth).norm(dim=-1)
                near = inside & (before < 8)
                cell = errors.setdefault(name, {}).setdefault(frame, [[], []])
                cell[0].append(before[near])
                cell[1].append(after[near])
    print(f"{args.pairs} visible images; median px to the truth of the cell matches within 8 px, "
          "before -> after the fine offset:")  # fmt: skip
    for name, frames in errors.items():
        cells = []
        for frame, (before, after) in frames.items():
            b, f = torch.cat(before), torch.cat(after)
            cells.append(f"{frame}: {b.median():.2f} -> {f.median():.2f} (n {len(b)})")
        print(f"{name:18s} " + "; ".join(cells))


if __name__ == "__main__":
    main()
