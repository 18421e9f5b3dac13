"""Learning curves of the XFeat-backbone recipe runs (scripts/xfeat_recipe.py): one figure and
one markdown table from ``runs/recipe/*/summary.json``.

    python scripts/recipe_curves.py --out reports/figures/xfeat_recipe.png

The table prints validation successes (of the run's validation pairs: the split's first 32
validation keys, or the 60 held-out keys of scripts/more_data_experiment.py; thermal source,
test protocol, rotation search as the run had it) at 10 px per evaluated step.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load_runs(root: Path) -> dict[str, dict]:
    """Run name -> summary, for every finished run with more than one evaluation."""
    runs = {}
    for path in sorted(root.glob("*/summary.json")):
        summary = json.loads(path.read_text())
        if len(summary["history"]) > 1:
            runs[path.parent.name] = summary
    return runs


def pairs(summary: dict) -> int:
    """How many validation pairs the run evaluated (``--val-pairs``; every kept run had at least
    that many validation keys)."""
    return int(summary["args"]["val_pairs"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="runs/recipe")
    ap.add_argument("--out", default="reports/figures/xfeat_recipe.png")
    args = ap.parse_args()
    runs = load_runs(Path(args.runs))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, pipeline in zip(axes, ("weighted", "classical"), strict=True):
        for name, summary in runs.items():
            steps = [h["step"] for h in summary["history"]]
            ax.plot(steps, [h[f"{pipeline}/success10"] for h in summary["history"]], "o-",
                    label=f"{name} ({pairs(summary)} pairs)")  # fmt: skip
        ax.set_title(f"{pipeline} pipeline, validation T→V success@10")
        ax.set_xlabel("training step (batch 8)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success@10")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    print("| run | validation pairs | lr | BatchNorm | steps: weighted successes "
          "| classical successes | classical keypoints |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name, summary in runs.items():
        a, h, n = summary["args"], summary["history"], pairs(summary)
        bn = "frozen" if a["freeze_bn"] else "updating"
        cells = [" ".join(f"{r['step']}:{round(r[f'{p}/success10'] * n)}" for r in h)
                 for p in ("weighted", "classical")]  # fmt: skip
        # Runs older than the --nms-radius and --reliability flags had the defaults 4 and off.
        kept = f"top {a['top_k']}, NMS radius {a.get('nms_radius', 4)}"
        kept += ", x reliability" if a.get("reliability", False) else ""
        print(f"| `{name}` | {n} | {a['lr']:g} | {bn} | {cells[0]} | {cells[1]} | {kept} |")


if __name__ == "__main__":
    main()
