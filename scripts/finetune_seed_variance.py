"""How much of a Table IV difference is the training's own noise? Fine-tune variants again with
other seeds and measure every run on the held-out validation set.

    python scripts/more_data_experiment.py --root /tmp/more_data          # the held-out set
    python scripts/finetune_seed_variance.py --study . --val-root /tmp/more_data \\
        --variants xfeat_base xfeat_transfer --seeds 1 2

``--study`` is a project after ``dvc repro`` (its ``params.yaml``, ``data/split.json``, the
pretrained ``init`` of each variant and the committed fine-tuned ``models/finetune/<v>.pt``,
which is seed 0). Each other seed's run is the ``finetune@<variant>`` stage's own script
(``stages/finetune.py``) with ``finetune.train.seed`` set, written under ``--out``. Every run,
seed 0 included, is then evaluated by ``scripts/xfeat_recipe.py --steps 0 --init`` on the 60
validation keys of ``--val-root`` that no run trained on (``splitA.json``: its training keys are
the default split's), under the test protocol with rotation search and the study's classical
extraction. The runs land in ``VAL_ROOT/runs/recipe/seed<s>_<variant>/``; the script prints one
line per run. Never reads the test set.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import yaml
from more_data_experiment import EVALUATION  # scripts/ is on sys.path

from xspec.params import load_params

SCRIPTS = Path(__file__).resolve().parent
STEP_ZERO = f"--steps 0 --split splitA.json {EVALUATION}"  # splitA: see more_data_experiment


def finetune(study: Path, variant: str, seed: int, out: Path) -> Path:
    """``finetune@<variant>`` with ``finetune.train.seed = seed``; returns the weights' path."""
    raw = yaml.safe_load((study / "params.yaml").read_text())
    raw["finetune"]["train"]["seed"] = seed
    run = out / f"seed{seed}" / variant
    run.mkdir(parents=True, exist_ok=True)
    (run / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    init = load_params(run / "params.yaml").finetune.variants[variant].init
    weights = run / "model.pt"
    cmd = [
        sys.executable, str(study / "stages/finetune.py"), "--params", str(run / "params.yaml"),
        "--variant", variant, "--init", f"models/pretrain/{init}.pt",
        "--split", "data/split.json", "--checkpoint", str(run / "model.ckpt"),
        "--out", str(weights), "--live", str(run / "live"), "--metrics", str(run / "metrics.json"),
    ]  # fmt: skip
    subprocess.run(cmd, cwd=study, check=True, stdout=subprocess.DEVNULL)
    return weights


def evaluate(val_root: Path, name: str, weights: Path, val_pairs: int) -> dict:
    """The recipe script's step-0 evaluation of ``weights``; returns its record."""
    cmd = [
        sys.executable, str(SCRIPTS / "xfeat_recipe.py"), "--name", name,
        "--init", str(weights.resolve()), "--val-pairs", str(val_pairs), *STEP_ZERO.split(),
    ]  # fmt: skip
    subprocess.run(cmd, cwd=val_root, check=True, stdout=subprocess.DEVNULL)
    summary = json.loads((val_root / "runs/recipe" / name / "summary.json").read_text())
    return summary["history"][0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", type=Path, default=Path("."))
    ap.add_argument("--val-root", type=Path, required=True)
    ap.add_argument("--variants", nargs="+", default=["xfeat_base", "xfeat_transfer"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--out", type=Path, default=Path("runs/seed_variance"))
    ap.add_argument("--val-pairs", type=int, default=60)
    args = ap.parse_args()
    study, val_root, out = args.study.resolve(), args.val_root.resolve(), args.out.resolve()
    for variant in args.variants:
        runs = {0: study / "models/finetune" / f"{variant}.pt"}
        runs |= {seed: finetune(study, variant, seed, out) for seed in args.seeds}
        for seed, weights in runs.items():
            record = evaluate(val_root, f"seed{seed}_{variant}", weights, args.val_pairs)
            n = args.val_pairs
            print(
                f"{variant} seed {seed}: weighted {round(record['weighted/success10'] * n)}/{n}, "
                f"classical {round(record['classical/success10'] * n)}/{n} at 10 px",
                flush=True,
            )


if __name__ == "__main__":
    main()
