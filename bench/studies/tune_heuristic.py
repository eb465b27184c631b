"""Tune the heuristic baseline's parameters on procedural data only (never on the real
materials it is evaluated on): a small grid search minimising the sum of the basecolor,
height and roughness RMSE and the normal cosine distance over procedural samples and their
synthetic photos. Prints the table and the best parameters.
Run: .venv/bin/python bench/studies/tune_heuristic.py
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import torch

from controlmat.baselines import HeuristicParams, heuristic
from controlmat.data.shards import make_sample
from controlmat.eval.metrics import map_rmse


def main() -> None:
    torch.set_grad_enabled(False)
    samples = [make_sample(123, k, 128) for k in range(32)]
    grid = {
        "depth": (0.002, 0.005, 0.01),
        "roughness_base": (0.5, 0.65, 0.8),
        "roughness_contrast": (0.0, 1.5),
        "delight_sigma": (0.04, 0.08, 0.16),
    }
    results = []
    for values in itertools.product(*grid.values()):
        params = replace(HeuristicParams(), **dict(zip(grid, values, strict=True)))
        total = {"basecolor": 0.0, "normal": 0.0, "height": 0.0, "roughness": 0.0}
        for maps, photo, _ in samples:
            r = map_rmse(heuristic(photo, params), maps)
            for k in total:
                total[k] += r[k] / len(samples)
        results.append((sum(total.values()), values, total))
    results.sort(key=lambda r: r[0])
    print("| " + " | ".join(grid) + " | basecolor | normal | height | roughness | sum |")
    print("|" + "---|" * (len(grid) + 5))
    for score, values, t in results[:8]:
        print("| " + " | ".join(str(v) for v in values) + " | " +
              " | ".join(f"{t[k]:.3f}" for k in ("basecolor", "normal", "height", "roughness")) + f" | {score:.3f} |")
    print("best:", dict(zip(grid, results[0][1], strict=True)))


if __name__ == "__main__":
    main()
