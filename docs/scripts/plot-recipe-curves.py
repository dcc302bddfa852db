"""docs/img/recipe-curves.png: validation obstacle IoU against training minutes of the
equal-budget runs (docs/scripts/ablation-and-recipes.sh), from their metrics.csv
(usage: python docs/scripts/plot-recipe-curves.py)."""

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = {
    "recipes, 15 min each (stage 2 from ImageNet, one thread)": {
        "rec-ref": "compact config", "rec-ramp": "augment.ramp=0.5",
        "rec-obstcrop": "augment.obstacle_crop_p=0.5", "rec-lr": "train.lr_stage2=0.001",
        "rec-trueroi": "train.predicted_roi_p=0"},
    "ablation, 30 min each (lr 1e-3)": {
        "abl-ref": "HHA, blur", "abl-noblur": "HHA, no blur", "abl-depth": "raw depth, blur"},
}


def main() -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=100)
    for ax, (title, runs) in zip(axes, PANELS.items(), strict=True):
        for run, label in runs.items():
            path = Path("runs") / run / "metrics.csv"
            if not path.is_file():
                continue
            rows = [r for r in csv.DictReader(open(path)) if r["val_obstacle_iou"]]
            ax.plot([float(r["elapsed_s"]) / 60 for r in rows],
                    [float(r["val_obstacle_iou"]) for r in rows], marker="o", label=label)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("training minutes")
        ax.set_ylabel("validation obstacle IoU")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig("docs/img/recipe-curves.png")


if __name__ == "__main__":
    main()
