"""How much a capture's overall levels matter, and how well the levels head predicts them.

The base scale starts at t = start x T around a latent's channel means (pipeline:
``--init mean``: the training data's; ``--init levels``: what the model's levels head
predicts from the photo). Four tables:

1. Levels error: RMSE of the latent channel means against the truth's (the VAE's posterior
   mean of each material, averaged over the latent) for the training means and, where the
   model has one, the levels head; on held-out procedural samples and on the real materials
   of ../shared/data/materials (photos rendered as bench/quality.py does).
2. Captures of the real materials at --size, colour anchoring off, started around the
   training means, the head's prediction, and the truth's own channel means (an oracle:
   what a perfect head would give), beside the trivial baseline. The oracle row is the
   ceiling of the whole approach.
3. Can a photo tell the roughness level at all? Per real material, the RMSE between its
   evaluation photo rendered with a uniform roughness of 0.2 and of 0.8 (the other maps
   kept). The photos are noiseless renders, so this is the most such a photo can say.
4. The levels the captures of table 2 come out with, per real material: mean roughness,
   metallic and basecolor (sRGB) of the truth and of each capture but the oracle's. It
   shows whether a start reads a material's levels from the photo or returns its own.

Run: .venv/bin/python bench/studies/levels.py [--model DIR] [--size 256] [--steps 50] [--count 64]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MATERIALS = ROOT.parent / "shared" / "data" / "materials"
KEYS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic")


def main() -> int:
    import torch
    from torch import nn

    from controlmat.baselines import trivial
    from controlmat.eval.metrics import map_rmse, rerender_rmse
    from controlmat.eval.report import eval_lights, load_target
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import SamplingOptions, _encode, capture, predicted_levels, recommended
    from controlmat.render.shading import render
    from controlmat.render.tonemap import to_display
    from controlmat.train.batches import val_batch
    from controlmat.train.runs import normalizes_height

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--val", default=str(Path.home() / ".cache" / "controlmat" / "data" / "val256-s1"))
    ap.add_argument("--count", type=int, default=64)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--steps", type=int, default=50)
    a = ap.parse_args()
    bundle = load_bundle(a.model or default_model_dir()).channels_last()
    mean = torch.tensor(recommended(bundle)["latent_mean"]).view(1, -1)
    head = bundle.levels

    class Fixed(nn.Module):  # a "head" that returns given levels: the oracle
        def __init__(self, mu: torch.Tensor):
            super().__init__()
            self.mu = mu

        def forward(self, embedding, photo):
            return self.mu.view(1, -1)

    stretch = normalizes_height(a.model or default_model_dir())  # the VAE's height convention

    def truth_levels(m) -> torch.Tensor:
        m = m.normalized_height() if stretch else m
        with torch.no_grad():
            return _encode(bundle, m.to_tensor()[None], SamplingOptions()).mean(dim=(2, 3))

    sets: dict[str, list] = {}
    if Path(a.val).is_dir():
        from controlmat.material.maps import MaterialMaps

        batch = val_batch(a.val, 256, a.count)
        sets[f"held-out procedural ({Path(a.val).name}, {len(batch['photo'])})"] = [
            (MaterialMaps.from_tensor(x), p) for x, p in zip(batch["material"], batch["photo"], strict=True)]
    inp, setups, _ = eval_lights(None)
    real = []
    if MATERIALS.is_dir():
        for folder in sorted(p for p in MATERIALS.iterdir() if p.is_dir()):
            t = load_target(folder, a.size)
            with torch.no_grad():
                real.append((folder.name, t, to_display(render(t, inp)).clamp(0, 1)))
        sets[f"real ({len(real)})"] = [(t, p) for _, t, p in real]
    else:
        print(f"{MATERIALS} is absent: no real-material rows")
    print("| latent channel means | " + " | ".join(sets) + " |")
    print("|---" * (len(sets) + 1) + "|")
    truths = {name: torch.cat([truth_levels(m) for m, _ in pairs]) for name, pairs in sets.items()}
    rows = {"training means (--init mean)": {n: mean.expand_as(z) for n, z in truths.items()}}
    if head is not None:
        rows["levels head (--init levels)"] = {n: torch.cat([predicted_levels(bundle, bundle.encoder.embed(p[None]), p).flatten(1) for _, p in pairs]) for n, pairs in sets.items()}
    for label, preds in rows.items():
        print(f"| {label} | " + " | ".join(f"{float(((preds[n] - truths[n]) ** 2).mean().sqrt()):.3f}"
                                          for n in sets) + " |")
    if not real:
        return 0
    print("\nPhoto change when a material's roughness goes from 0.2 to 0.8 (RMSE, display values):\n")
    print("| material | metallic fraction | photo RMSE |")
    print("|---|---|---|")
    changes = []
    for name, t, _ in real:
        with torch.no_grad():
            lo, hi = (to_display(render(replace(t, roughness=torch.full_like(t.roughness, r)), inp)).clamp(0, 1)
                      for r in (0.2, 0.8))
        changes.append(float(((lo - hi) ** 2).mean().sqrt()))
        print(f"| {name} | {float((t.metallic > 0.5).float().mean()):.2f} | {changes[-1]:.3f} |")
    print(f"| median | | {sorted(changes)[len(changes) // 2]:.3f} |")
    print(f"\nCaptures of the real materials at {a.size} px, {a.steps} DDIM steps, seed 0, colour off:\n")
    print("| start around | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 1) + "|")
    starts = {"training means": "mean", **({"levels head": "levels"} if head is not None else {}),
              "the truth's means (oracle)": "oracle"}
    levels: dict[str, list[tuple[float, float, float]]] = {"truth": [level_means(t) for _, t, _ in real]}
    for label, init in [*starts.items(), ("trivial baseline", None)]:
        acc = dict.fromkeys(KEYS, 0.0)
        for _, t, photo in real:
            if init is None:
                pred = trivial(photo)
            else:
                bundle.levels = Fixed(truth_levels(t)) if init == "oracle" else head
                options = SamplingOptions(size=(a.size, a.size), steps=a.steps, seed=0, colour="off",
                                          init="levels" if init == "oracle" else init)
                with torch.no_grad():
                    pred = capture(photo, bundle, options)[0].maps
                if init != "oracle":
                    levels.setdefault(label, []).append(level_means(pred))
            s = map_rmse(pred, t)
            s["renderings"] = rerender_rmse(pred, t, setups)["mean"]
            for k in KEYS:
                acc[k] += s[k] / len(real)
        print(f"| {label} | " + " | ".join(f"{acc[k]:.3f}" for k in KEYS) + " |", flush=True)
    bundle.levels = head
    print("\nMean roughness / metallic / basecolor (sRGB) of the truth and of those captures:\n")
    print("| material | " + " | ".join(levels) + " |")
    print("|---" * (len(levels) + 1) + "|")
    for i, (name, _, _) in enumerate(real):
        print(f"| {name} | " + " | ".join(" / ".join(f"{v:.2f}" for v in col[i]) for col in levels.values()) + " |")
    return 0


def level_means(m) -> tuple[float, float, float]:
    """A material's mean roughness, metallic and basecolor (sRGB, over the three channels)."""
    return float(m.roughness.mean()), float(m.metallic.mean()), float(m.basecolor.mean())


if __name__ == "__main__":
    sys.exit(main())
