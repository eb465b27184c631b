"""Plots for docs/benchmarks.md (matplotlib): capture time and peak memory against
resolution (read from the pipeline table of docs/benchmarks.md), and the training curves
of the shipped model's runs (read from their logs/train.csv, when the runs are on this
machine). Writes docs/img/*.png and prints the markdown that shows them.
Run: .venv/bin/python bench/plots.py
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
IMG = ROOT / "docs" / "img"
RUNS = Path.home() / ".cache" / "controlmat" / "runs"
STAGES = ("small-vae", "small-matgen", "small-controlnet", "small-prior")


def pipeline_rows() -> list[dict]:
    text = DOC.read_text()
    m = re.search(r"<!-- bench:pipeline -->(.*?)<!-- /bench:pipeline -->", text, re.S)
    rows = []
    for line in (m.group(1) if m else "").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 7 and cells[0].isdigit():
            try:
                rows.append({"size": int(cells[0]), "decode": cells[1], "time": float(cells[5]), "peak": float(cells[6])})
            except ValueError:
                continue
    return rows


def main() -> None:
    IMG.mkdir(parents=True, exist_ok=True)
    out = []
    rows = pipeline_rows()
    if rows:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
        for mode in sorted({r["decode"] for r in rows}):
            rs = sorted((r for r in rows if r["decode"] == mode), key=lambda r: r["size"])
            axes[0].plot([r["size"] for r in rs], [r["time"] for r in rs], "o-", label=f"decode {mode}")
            axes[1].plot([r["size"] for r in rs], [r["peak"] for r in rs], "o-", label=f"decode {mode}")
        for ax, label in zip(axes, ("time (s, few DDIM steps)", "peak RSS (GB)"), strict=True):
            ax.set_xscale("log", base=2)
            ax.set_xlabel("output size (px)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.suptitle("capture on 2 CPU cores (bench/pipeline.py)", fontsize=10)
        fig.tight_layout()
        fig.savefig(IMG / "capture_scaling.png", dpi=110)
        plt.close(fig)
        out.append("![capture time and memory against resolution](img/capture_scaling.png)")
    runs = [(name, RUNS / name / "logs" / "train.csv") for name in STAGES if (RUNS / name / "logs" / "train.csv").is_file()]
    if runs:
        fig, axes = plt.subplots(1, len(runs), figsize=(3.2 * len(runs), 3.0), squeeze=False)
        for ax, (name, path) in zip(axes[0], runs, strict=True):
            with open(path, newline="") as f:
                pts = [(int(r["step"]), float(r["loss"])) for r in csv.DictReader(f) if r.get("loss")]
            ax.plot([s for s, _ in pts], [v for _, v in pts], lw=0.8)
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("step")
            ax.set_yscale("log")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("training loss")
        fig.tight_layout()
        fig.savefig(IMG / "training_curves.png", dpi=110)
        plt.close(fig)
        out.append("![training losses of the shipped model's runs](img/training_curves.png)")
    elif (IMG / "training_curves.png").is_file():
        out.append("![training losses of the shipped model's runs](img/training_curves.png) (from an earlier run)")
    print("\n\n".join(out) if out else "(nothing to plot yet)")


if __name__ == "__main__":
    main()
