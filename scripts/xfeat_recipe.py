"""Find a training recipe for the XFeat backbone: train one configuration, measure it on the
validation pairs under the test protocol, log the learning curve with dvclive.

Never reads the test set. Validation here is the evaluation protocol (full-size images, the
seeded ground-truth homographies of ``evaluate``, thermal source) applied to the split's
validation keys, which come from the training flights: the same pipelines the study scores.

    python scripts/xfeat_recipe.py --name dsm_lr1e-4 --steps 600 --desc dual_softmax --lr 1e-4

Prints one line per evaluation and writes ``runs/recipe/<name>/`` (dvclive metrics and plots,
``summary.json``). The README's "XFeat backbone: training recipe" table lists the runs kept.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from dvclive import Live
from xspec.data.dataset import TrainingPairs
from xspec.data.split import read_split
from xspec.evaluation.predict import register_pair
from xspec.evaluation.protocol import protocol_pairs
from xspec.evaluation.score import pair_ace
from xspec.methods.learned import Learned
from xspec.model.io import load_model, save_weights
from xspec.model.network import train_mode
from xspec.model.xfeat import XFeatBackbone
from xspec.params import load_params
from xspec.registration.interface import build_pipelines
from xspec.registration.pipelines import DifferentiablePipeline
from xspec.training.losses import (
    transfer_loss,
)
from xspec.training.pretrain import DirectLosses, forward_pair


def trainable(model: XFeatBackbone, which: str) -> list[torch.nn.Parameter]:
    """Parameters that train: all, or the descriptor path only (backbone + fusion, not the
    keypoint and reliability heads)."""
    net = model.net
    if which == "all":
        return list(net.parameters())
    frozen = {"keypoint_head", "heatmap_head"} if which == "descriptor" else set()
    keep = []
    for name, child in net.named_children():
        for p in child.parameters():
            p.requires_grad_(name not in frozen)
            if name not in frozen:
                keep.append(p)
    return keep


def losses(model, batch, args, direct: DirectLosses, pipeline):
    """The training loss of one batch: the library's detector and descriptor losses (those of
    the pretrain and finetune stages), weighted by --det and --desc-weight, plus --transfer
    times the transfer loss on the differentiable pipeline's estimate."""
    out = forward_pair(model, batch)
    det, desc = direct(out, batch)
    total = args.det * det + args.desc_weight * desc
    parts = {"detector": det, "descriptor": desc}
    if args.transfer > 0:
        size = tuple(batch["source"].shape[-2:])
        gt = batch["homography"].float()
        src = {"logits": out["logits_s"], "descriptors": out["desc_s"]}
        tgt = {"logits": out["logits_t"], "descriptors": out["desc_t"]}
        est = pipeline(src, tgt, size, gt)
        parts["transfer"] = transfer_loss(gt, est.src_points, est.dst_points, size)
        total = total + args.transfer * parts["transfer"]
    return total, parts


def evaluate(model, pairs, pipelines, args) -> dict[str, float]:
    """Success@10 and median ACE of each pipeline on the validation protocol pairs."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "w.pt"
        save_weights(path, model)
        method = Learned(
            path,
            threshold=args.threshold,
            nms_radius=args.nms_radius,
            max_keypoints=args.top_k,
            reliability=args.reliability,
        )
        aces = {name: [] for name in pipelines}
        for pair in pairs:
            reg = register_pair(method, pipelines, pair.source, pair.target, args.rotation_search)
            for name, est in reg.estimates.items():
                aces[name].append(pair_ace(est.homography, pair.homography, pair.size))
    out = {}
    for name, values in aces.items():
        a = np.asarray(values, dtype=float)
        out[f"{name}/success10"] = float(np.mean(a < 10))
        out[f"{name}/success25"] = float(np.mean(a < 25))
        out[f"{name}/ace_median"] = float(np.median(a))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", required=True)
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--split", default="data/split.json")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--freeze-bn", action="store_true")
    ap.add_argument(
        "--train", choices=["all", "descriptor"], default="all",
        help="descriptor: freeze the keypoint and reliability heads. With --det 0 and "
        "--transfer 0 no loss reaches them, so it trains what 'all' trains (the kept runs "
        "that name it are such runs)",
    )  # fmt: skip
    ap.add_argument("--desc", choices=["hinge", "dual_softmax"], default="dual_softmax")
    ap.add_argument("--desc-weight", type=float, default=1.0)
    ap.add_argument("--temperature", type=float, default=0.1)
    ap.add_argument("--det", type=float, default=1.0)
    ap.add_argument("--weighted-detector", action="store_true")
    ap.add_argument("--transfer", type=float, default=0.0)
    ap.add_argument("--rotation", type=float, default=None, help="augment rotation (rad)")
    ap.add_argument("--no-photometric", action="store_true")
    ap.add_argument("--top-k", type=int, default=1024)
    ap.add_argument("--reliability", action="store_true")
    ap.add_argument("--threshold", type=float, default=0.0, help="classical heatmap threshold")
    ap.add_argument("--nms-radius", type=int, default=4)
    ap.add_argument("--ransac-threshold", type=float, default=None, help="weighted, px")
    ap.add_argument("--rotation-search", action="store_true")
    ap.add_argument("--val-pairs", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", default=None, help="start from these weights (default: packaged)")
    ap.add_argument(
        "--skip-first-eval",
        action="store_true",
        help="no evaluation at step 0 (the untrained network's numbers are known)",
    )
    args = ap.parse_args()

    params = load_params(args.params)
    augment = params.augment
    if args.rotation is not None:
        augment = augment.model_copy(
            update={"homography": augment.homography.model_copy(update={"rotation": args.rotation})}
        )
    if args.no_photometric:
        augment = augment.model_copy(
            update={"photometric": augment.photometric.model_copy(update={"enabled": False})}
        )
    split = read_split(args.split)
    train = TrainingPairs(split.train.images, split.train.labels, split.train.keys, augment, 0)
    evaluate_params = params.evaluate.model_copy(update={"max_pairs": args.val_pairs})
    val_pairs = list(protocol_pairs(split.val, evaluate_params))
    settings = params.evaluate
    if args.ransac_threshold is not None:
        weighted = settings.weighted.model_copy(
            update={"ransac": settings.weighted.ransac.model_copy(
                update={"threshold": args.ransac_threshold})}
        )  # fmt: skip
        settings = settings.model_copy(update={"weighted": weighted})
    pipelines = build_pipelines(["classical", "weighted"], settings)
    diff = DifferentiablePipeline.from_params(params.finetune.pipeline)
    descriptor = params.loss.descriptor.model_copy(update={"temperature": args.temperature})
    params = params.model_copy(
        update={"loss": params.loss.model_copy(update={"descriptor": descriptor})}
    )
    direct = DirectLosses(params, args.weighted_detector, args.desc)

    torch.manual_seed(args.seed)
    model = XFeatBackbone() if args.init is None else load_model(args.init)
    optimizer = torch.optim.Adam(trainable(model, args.train), lr=args.lr)
    out_dir = Path("runs/recipe") / args.name
    rng = np.random.default_rng(args.seed)
    history = []
    with Live(str(out_dir), save_dvc_exp=False, dvcyaml=None) as live:
        live.log_params(vars(args))
        order: list[int] = []
        running: list[dict[str, float]] = []
        epoch = 0
        start = time.perf_counter()
        for step in range(args.steps + 1):
            if step % args.eval_every == 0 and (step > 0 or not args.skip_first_eval):
                model.eval()
                record = {"step": step, **evaluate(model, val_pairs, pipelines, args)}
                record["seconds"] = time.perf_counter() - start
                history.append(record)
                for k, v in record.items():
                    if k not in ("step", "seconds"):
                        live.log_metric(f"val/{k}", v)
                live.next_step()
                print(json.dumps(record), flush=True)
            if step == args.steps:
                break
            train_mode(model, args.freeze_bn)
            if len(order) < args.batch:
                train.set_epoch(epoch)
                epoch += 1
                order = list(rng.permutation(len(train)))
            batch = default_collate([train[i] for i in order[: args.batch]])
            order = order[args.batch :]
            total, parts = losses(model, batch, args, direct, diff)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            running.append({k: float(v.detach()) for k, v in {"total": total, **parts}.items()})
            if (step + 1) % 25 == 0:
                mean = {k: round(float(np.mean([r[k] for r in running])), 4) for k in running[0]}
                for k, v in mean.items():
                    live.log_metric(f"train/{k}", v, plot=False)
                print(f"step {step + 1} train {mean}", flush=True)
                running = []
    save_weights(out_dir / "model.pt", model)
    (out_dir / "summary.json").write_text(json.dumps({"args": vars(args), "history": history}))


if __name__ == "__main__":
    main()
