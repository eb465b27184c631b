"""How much the networks use the photo: epsilon-prediction error on held-out procedural
samples with the sample's own photo against another sample's photo, per timestep.

A capture model must predict the noise better when it sees the right photo. For each
timestep t the table gives the mean epsilon MSE of
- MatGen with the empty condition, with the tokens of the sample's own photo, and with
  the tokens of another sample's photo (the batch shifted by one);
- MatGen + ControlNet with the sample's own photo (tokens and spatial condition), and with
  another sample's photo;
and the gain of the right photo: 1 - MSE(own) / MSE(other); with the model's latent_mean,
the error of the channel means alone (x0 predicted as the latents' mean, no network). A gain near 0 means the
network ignores its condition (the capture then returns the same material for any photo).
Same noise and samples for every row; crops at the model's training size.
A second table asks the same of `generate --image`: the mean absolute basecolor difference
between generations from different reference photos at one seed, against that between
seeds from one reference (256 px, 10 steps, the model's recommended sampling, and guidance
1, 3 and 7). Near 0 against the seeds' spread means the reference is ignored.
A third table asks whether the networks take a material's overall levels (its latent
channel means: overall colour, roughness, metalness) from the photo: x_t is drawn around
the latents' channel means (where the recommended sampling starts; the same noise for
every sample), and the x0 predicted from it is compared with the truth's channel means
across samples (correlation per channel, averaged; RMSE against that of the channel means
alone). A correlation near 0 means each capture's overall levels come from the start, not
from the photo.
A fourth table asks where the networks take what they know at t = T: x_T = sqrt(a_T) s +
sqrt(1 - a_T) noise with s the truth's latent, only its channel means, its 4 x 4 block
means, the training means or zero (a_T = 0.0047 on this schedule: the truth is 7% of x_T),
and the error per map of the one-step x0 estimate decoded against the truth. Rows alike for
the truth and its channel means, and far better than the training means, say that the
networks read the overall levels from that 7% (what training teaches them on a schedule
whose last step is not pure noise), and not from the photo; sampling then has no truth to
read them from.
Under the zero_snr schedule (docs/training.md) a_T = 0 and the rows of the fourth table are
alike by construction: all a network knows at t = T comes from the photo and the tokens.
Run: .venv/bin/python bench/studies/conditioning.py [--model DIR] [--val DIR] [--count 32]
     [--tables errors,reference,levels,leak]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

TIMESTEPS = (100, 300, 500, 700, 900)
TABLES = ("errors", "reference", "levels", "leak")


def main() -> int:
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.train.batches import val_batch

    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--val", default=str(Path.home() / ".cache" / "controlmat" / "data" / "val256-s1"))
    ap.add_argument("--count", type=int, default=32)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--tables", default="errors,reference,levels,leak",
                    help="which tables, comma-separated: errors, reference, levels, leak")
    a = ap.parse_args()
    tables = set(a.tables.split(","))
    if tables - set(TABLES):
        print(f"--tables: unknown {', '.join(sorted(tables - set(TABLES)))}; choose from {', '.join(TABLES)}",
              file=sys.stderr)
        return 2
    bundle = load_bundle(a.model or default_model_dir())
    batch = val_batch(a.val, bundle.preset.unet.sample_size * 8, a.count)
    mats, photos = batch["material"], batch["photo"]
    latent_mean = (bundle.info.get("sampling") or {}).get("latent_mean")
    if "errors" in tables:
        errors_table(bundle, mats, photos, latent_mean, a)
    if "reference" in tables:
        reference_table(bundle)
    if "levels" in tables:
        levels_table(bundle, mats, photos, latent_mean)
    if "leak" in tables:
        leak_table(bundle, mats, photos, latent_mean)
    return 0


def errors_table(bundle, mats, photos, latent_mean, a) -> None:
    from controlmat.pipeline import schedule_of
    from controlmat.train.validate import condition_errors, condition_gain

    rows: dict[str, dict[int, float]] = {}
    n = len(mats)
    for i in range(0, n, a.batch):
        part = condition_errors(bundle.unet, bundle.controlnet, bundle.encoder, bundle.vae, mats[i : i + a.batch],
                                photos[i : i + a.batch], TIMESTEPS, seed=i,
                                latent_mean=latent_mean, schedule=schedule_of(bundle))
        w = len(mats[i : i + a.batch]) / n
        for name, r in part.items():
            for t, v in r.items():
                rows.setdefault(name, {}).setdefault(t, 0.0)
                rows[name][t] += v * w
    print(f"{n} held-out samples ({Path(a.val).name}), {mats.shape[-1]}-px crops; epsilon MSE per timestep "
          "(lower is better)\n")
    print("| condition | " + " | ".join(f"t={t}" for t in TIMESTEPS) + " |")
    print("|---" * (len(TIMESTEPS) + 1) + "|")
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(f"{r[t]:.4f}" for t in TIMESTEPS) + " |")
    kinds = [("tokens", "tokens (MatGen)")] + ([("photo", "photo (MatGen + ControlNet)")] if "own photo" in rows else [])
    for kind, label in kinds:
        gain = condition_gain(rows, kind)
        print(f"| gain of the right {label} | " + " | ".join(f"{gain[t]:+.1%}" for t in TIMESTEPS) + " |")


def leak_table(bundle, mats, photos, latent_mean, t: int = 999) -> None:
    import torch
    import torch.nn.functional as F

    from controlmat.models.controlnet import predict_noise
    from controlmat.models.vae import decode, encode
    from controlmat.pipeline import mean_latent, schedule_of
    from controlmat.train.validate import batch_rmse, unmasked_condition

    if bundle.controlnet is None or not latent_mean:
        print("\n(no ControlNet or latent_mean in this model: no table of what x_T gives away)")
        return
    keys = ("basecolor", "height", "roughness", "metallic")

    def errors(latents: torch.Tensor) -> list[float]:
        rmse = batch_rmse(decode(bundle.vae, latents), mats)
        return [rmse[k] for k in keys]

    schedule = schedule_of(bundle)
    a = schedule.alpha_bar(t)
    with torch.no_grad():
        z0 = encode(bundle.vae, mats, sample=False)
        noise = torch.randn(z0.shape, generator=torch.Generator().manual_seed(0)).to(z0)
        tokens = bundle.encoder.tokens(bundle.encoder.embed(photos))
        spatial = unmasked_condition(photos)
        blocks = F.interpolate(F.avg_pool2d(z0, 4), scale_factor=4, mode="nearest")
        signals = [("the truth's latent", z0), ("its channel means", z0.mean((2, 3), keepdim=True).expand_as(z0)),
                   ("its 4 x 4 block means", blocks), ("the training means", mean_latent(latent_mean, z0).expand_as(z0)),
                   ("zero", torch.zeros_like(z0))]
        print(f"\nWhat x_T gives away: the one-step x0 estimate at t = {t} from sqrt(a_T) s + sqrt(1 - a_T) noise "
              f"(a_T = {a:.4f}), MatGen + ControlNet with the sample's photo; RMSE per map against the truth "
              f"({len(mats)} samples)\n")
        print("| s | " + " | ".join(keys) + " |")
        print("|---" * (len(keys) + 1) + "|")
        for name, sig in signals:
            xt = schedule.add_noise(sig, noise, t)
            eps = predict_noise(bundle.unet, bundle.controlnet, xt, torch.full((len(z0),), t, dtype=torch.long),
                                tokens, spatial)
            x0 = schedule.predict_x0(xt, eps, t)
            print(f"| {name} | " + " | ".join(f"{v:.3f}" for v in errors(x0)) + " |", flush=True)
        print("| (the VAE's reconstruction of the truth) | " + " | ".join(f"{v:.3f}" for v in errors(z0)) + " |")


def levels_table(bundle, mats, photos, latent_mean, timesteps=(400, 600, 800)) -> None:
    import torch

    from controlmat.models.controlnet import predict_noise
    from controlmat.models.vae import encode
    from controlmat.pipeline import mean_latent, schedule_of
    from controlmat.train.validate import unmasked_condition

    if not latent_mean:
        print("\n(no latent_mean in this model: no overall-levels table)")
        return
    schedule = schedule_of(bundle)
    with torch.no_grad():
        z0 = encode(bundle.vae, mats, sample=False)
        truth = z0.mean(dim=(2, 3))
        mu = mean_latent(latent_mean, z0)
        noise = torch.randn(z0.shape, generator=torch.Generator().manual_seed(0)).to(z0)
        tokens = bundle.encoder.tokens(bundle.encoder.embed(photos))
        spatial = unmasked_condition(photos)
        base = float((mu.flatten(1) - truth).pow(2).mean().sqrt())
        print(f"\nOverall levels from the photo: x_t around the channel means, x0's channel means against the "
              f"truth's ({len(mats)} samples; the channel means alone: RMSE {base:.3f})\n")
        print("| network | " + " | ".join(f"t={t}: correlation, RMSE" for t in timesteps) + " |")
        print("|---" * (len(timesteps) + 1) + "|")
        nets = [("MatGen, own tokens", None, 1.0)]
        if bundle.controlnet is not None:
            nets += [("MatGen + ControlNet", bundle.controlnet, 1.0), ("MatGen + ControlNet x3", bundle.controlnet, 3.0)]
        for name, cn, scale in nets:
            cells = []
            for t in timesteps:
                xt = schedule.add_noise(mu.expand_as(z0), noise, t)
                tt = torch.full((len(z0),), t, dtype=torch.long)
                eps = predict_noise(bundle.unet, cn, xt, tt, tokens, spatial if cn is not None else None,
                                    control_scale=scale)
                pred = schedule.predict_x0(xt, eps, t).mean(dim=(2, 3))
                corr = [float(torch.corrcoef(torch.stack([pred[:, k], truth[:, k]]))[0, 1])
                        for k in range(truth.shape[1])]
                cells.append(f"{sum(corr) / len(corr):+.2f}, {float((pred - truth).pow(2).mean().sqrt()):.3f}")
            print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


def reference_table(bundle, size: int = 256, steps: int = 10) -> None:
    import itertools
    import statistics

    import torch

    from controlmat.pipeline import SamplingOptions, generate

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tileability import nontileable_photo

    cats = ("brick", "metal", "fabric", "marble")
    refs = [nontileable_photo(c, size, 40 + k) for k, c in enumerate(cats)]

    def diff(a, b) -> float:
        return float((a.basecolor - b.basecolor).abs().mean())

    print(f"\n`generate --image`: mean |basecolor difference|, {len(cats)} reference photos ({', '.join(cats)}), "
          f"{size} px, {steps} steps\n")
    print("| guidance | between references (same seed) | between seeds (same reference) |")
    print("|---|---|---|")
    with torch.no_grad():
        for guidance in (1.0, 3.0, 7.0):
            gen = {(r, s): generate(bundle, SamplingOptions(size=(size, size), steps=steps, seed=s, guidance=guidance),
                                    image=refs[r])[0].maps for r in range(len(refs)) for s in (0, 1)}
            across = statistics.mean(diff(gen[(a, 0)], gen[(b, 0)]) for a, b in itertools.combinations(range(len(refs)), 2))
            seeds = statistics.mean(diff(gen[(r, 0)], gen[(r, 1)]) for r in range(len(refs)))
            print(f"| {guidance:g} | {across:.4f} | {seeds:.4f} |", flush=True)


if __name__ == "__main__":
    sys.exit(main())
