"""Ratios of one saved `controlmat eval` run to another's (a baseline), per map, with the
same 95% paired bootstrap over the materials as `controlmat eval` (eval.metrics.ratio_ci95),
for runs made apart (for example a model scored beside a training job, and the trivial
baseline scored once): both must hold the same materials under the same photos and lights.
Run: .venv/bin/python bench/ratios.py BASELINE_DIR RUN_DIR [RUN_DIR...]  (each with a metrics.json)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from controlmat.eval.metrics import ratio_ci95

MAPS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic")


def load(folder: str) -> dict:
    doc = json.loads((Path(folder) / "metrics.json").read_text())
    return {"method": doc.get("method", folder), "materials": doc["materials"], "protocol":
            (doc.get("size"), doc.get("lights"), doc.get("self_occlusion"), doc.get("input_fov"),
             doc.get("input_light", "eval"))}


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    base_dir, runs = argv[0], argv[1:]
    base = load(base_dir)
    print(f"| run | {' | '.join(MAPS)} |")
    print("|---" * (len(MAPS) + 1) + "|")
    for folder in runs:
        run = load(folder)
        if run["protocol"] != base["protocol"]:
            print(f"{folder}: another protocol than {base_dir} ({run['protocol']} against {base['protocol']})",
                  file=sys.stderr)
            return 2
        names = sorted(set(run["materials"]) & set(base["materials"]))
        cells = []
        for m in MAPS:
            r = ratio_ci95([run["materials"][n][m] for n in names], [base["materials"][n][m] for n in names])
            mean = sum(run["materials"][n][m] for n in names) / len(names)
            cells.append(f"{mean:.4f}, {r['ratio']:.3f} [{r['lo']:.3f}, {r['hi']:.3f}] {r['wins']}/{r['n']}" if r
                         else f"{mean:.4f}")
        print(f"| {run['method']} | {' | '.join(cells)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
