"""`controlmat eval`: run a method on real materials and report the paper's metrics.

For each material folder: read it (convention from its meta.json when it has one, else
measured), resize to ``size``, make the input photo (rendered under an environment held out
from training, unless ``photos`` gives real ones named after the folders), run the method,
and compare: RMSE per map, normal cosine distance, re-render RMSE under four lights that
training never saw (mean and 95% CI), SSIM of basecolor and renders. Writes metrics.json,
report.md (Table 1 and 2 layout, one row per material and the means) and one figure sheet
per material (input | basecolor | normal | height | roughness | metallic | clay | 3 renders).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from controlmat.errors import InputError
from controlmat.eval.metrics import (
    correlation,
    flip,
    height_correlation_needed,
    map_rmse,
    mean_ci95,
    rerender_rmse,
    ssim,
)
from controlmat.material.maps import MaterialMaps
from controlmat.render.lights import FlashLight, load_environment, procedural_sky
from controlmat.render.shading import Camera, render
from controlmat.render.tonemap import to_display

SHARED_ENVMAPS = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "envmaps"
EVAL_ENVMAPS = ("kiara_1_dawn_1k.hdr", "studio_small_03_1k.hdr")
MAPS = ("basecolor", "normal", "height", "roughness", "metallic")
PAPER_TABLE1 = {"renderings": 0.097, "basecolor": 0.067, "normal": 0.280, "height": 0.216,
                "roughness": 0.304, "metallic": 0.076}


def eval_lights(envmap_dir: Path | None = None) -> tuple[list, list[list], list[str]]:
    """(input light setup, four re-render setups, their names), none seen in training."""
    folder = envmap_dir or SHARED_ENVMAPS
    if envmap_dir is not None:  # the user's: the first two maps of the folder
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".hdr", ".exr"))[:2]
        if not files:
            raise InputError(f"{folder}: no .hdr or .exr environment maps")
    else:
        files = [folder / n for n in EVAL_ENVMAPS if (folder / n).is_file()]
    envs = [load_environment(f) for f in files]
    names = [e.name for e in envs]
    while len(envs) < 2:
        envs.append(procedural_sky(128, sun_elevation=25 + 30 * len(envs), sun_azimuth=80))
        names.append(f"sky-{len(envs)}")
    sky = procedural_sky(128, sun_elevation=55, sun_azimuth=300, overcast=0.3)
    setups = [[envs[0]], [envs[1].rotated(120)], [sky], [FlashLight()]]
    return [envs[0].rotated(45)], setups, [f"{names[0]}", f"{names[1]} (rot 120)", "sky", "flash"]


def input_photo(target: MaterialMaps, input_light: list, *, self_occlusion: bool = True,
                fov: float | None = None) -> torch.Tensor:
    """The evaluation's photo of ``target`` (3, H, W), sRGB: rendered under the input light
    with the relief shadowing itself (render/occlusion.py), as in a photograph and in the
    training photos. Without it, shading alone cannot tell a raised relief from a sunk one
    (render/occlusion.py); ``self_occlusion=False`` gives photos without them (the evaluation's before 2026-12-20).

    ``fov``: None, the orthographic camera straight down (the evaluation's default), or a
    perspective camera of that horizontal field of view (degrees) whose image the sample
    fills, as a phone's photo. Orthographically a flat material's roughness only recolours
    the photo uniformly, so no method can read it (bench/studies/roughness_signal.py); in
    perspective the environment's reflection moves across the image and shows it."""
    with torch.no_grad():
        return to_display(render(target, input_light, input_camera(fov), self_occlusion=self_occlusion))


def input_camera(fov: float | None) -> Camera:
    """The input photos' camera: orthographic (None) or perspective of ``fov`` degrees."""
    if fov is not None and not 0 < fov < 180:
        raise InputError(f"the input photos' field of view (--input-fov) must be between 0 and 180 degrees, "
                         f"got {fov}")
    return Camera(fov=None if fov is None else float(fov))


def only_listed(folders: list[Path], only: str | Path) -> list[Path]:
    """The ``folders`` named in the list file ``only`` (a name a line; a bare file name is
    looked for beside the folders too, as ``--only-file val.txt``); a name with no folder
    is refused."""
    from controlmat.data.real import read_list

    path = Path(only)
    if not path.is_file() and folders and (folders[0].parent / path).is_file():
        path = folders[0].parent / path
    names = read_list(path)
    if not names:
        raise InputError(f"{path}: names no materials")
    by_name = {f.name: f for f in folders}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise InputError(f"{path} names {len(missing)} material(s) not under {folders[0].parent}: "
                         f"{', '.join(missing[:5])}")
    return [by_name[n] for n in sorted(set(names))]


def validation_folders(materials: str | Path, limit: int | None = None) -> list[Path]:
    """The material folders that ``materials``/val.txt names (the first ``limit``): where
    the studies make their choices. InputError when there is no val.txt."""
    materials = Path(materials)
    if not (materials / "val.txt").is_file():
        raise InputError(f"{materials}: no val.txt (the validation list of ../shared/data/train_materials)")
    return only_listed(sorted(p for p in materials.iterdir() if p.is_dir()), "val.txt")[:limit]


def load_target(folder: Path, size: int) -> MaterialMaps:
    from controlmat.data.real import read_training_material

    m = read_training_material(folder)
    h, w = m.shape
    s = min(h, w)
    m = m.crop((h - s) // 2, (w - s) // 2, s, s, wrap=False)
    m = m.resize(size) if s != size else m
    return m


_CAPTURES: dict[tuple, MaterialMaps] = {}  # (model, steps, seed, guidance, photo digest) -> capture, colour off


def method_fn(method: str, steps: int | None, seed: int, guidance: float | None = None) -> Callable[[torch.Tensor], MaterialMaps]:
    """``trivial``, ``heuristic``, ``default`` (the shipped model), a model folder, each
    model optionally with ``@off``, ``@mean`` or ``@local``: the capture colour anchoring
    (material.colour; default: the model's recommended). The variants of one model share
    its captures: the anchoring is applied to one capture per photo; or ``estimator:MODEL``,
    the model's direct estimate alone (:func:`estimator_fn`)."""
    from controlmat.baselines import heuristic, trivial

    if method == "trivial":
        return trivial
    if method == "heuristic":
        return heuristic
    if method.startswith("estimator:"):
        return estimator_fn(method.partition(":")[2])
    from dataclasses import replace

    from controlmat.material.colour import COLOUR_MODES, match_photo_colour
    from controlmat.models.bundle import load_bundle
    from controlmat.models.shipped import default_model_dir
    from controlmat.pipeline import SamplingOptions, capture, model_defaults

    model, _, colour = method.partition("@")
    if colour and colour not in COLOUR_MODES:
        raise InputError(f"{method}: the colour mode after @ must be one of {', '.join(COLOUR_MODES)}")
    bundle = load_bundle(default_model_dir() if model == "default" else Path(model)).channels_last()
    colour = colour or model_defaults(SamplingOptions(), bundle).colour

    def run(photo: torch.Tensor) -> MaterialMaps:
        import hashlib

        s = photo.shape[-1]
        key = (str(Path(model).resolve()) if model != "default" else model, steps, seed, guidance,
               hashlib.sha256(photo.float().numpy().tobytes()).hexdigest())
        if key not in _CAPTURES:
            opts = SamplingOptions(size=(s, s), steps=steps, seed=seed, guidance=guidance, colour="off")
            while len(_CAPTURES) >= 64:  # the oldest go first (a capture at 512 px is 15 MB)
                del _CAPTURES[next(iter(_CAPTURES))]
            _CAPTURES[key] = capture(photo, bundle, opts)[0].maps
        maps = _CAPTURES[key]
        return replace(maps, basecolor=match_photo_colour(maps.basecolor, photo, colour))

    return run


def estimator_fn(model: str) -> Callable[[torch.Tensor], MaterialMaps]:
    """``estimator:MODEL_DIR`` (or ``estimator:default``): the maps that the model's direct
    estimator reads from the photo, with no diffusion (models.estimator)."""
    from controlmat.models.bundle import load_bundle
    from controlmat.models.estimator import estimate_maps
    from controlmat.models.shipped import default_model_dir

    bundle = load_bundle(default_model_dir() if model == "default" else Path(model))
    if bundle.estimator is None:
        raise InputError(f"estimator:{model}: the model has no map estimator (estimator/)")
    return lambda photo: estimate_maps(bundle.estimator, photo)


def _tile(t: torch.Tensor) -> np.ndarray:
    t = t.detach().float().clamp(0, 1)
    if t.shape[0] == 1:
        t = t.expand(3, -1, -1)
    return t.numpy().transpose(1, 2, 0)


@lru_cache(maxsize=1)
def _clay_sky():
    """The clay render's sky, prefiltered once (seconds each time otherwise)."""
    return procedural_sky(64, sun_elevation=35, sun_azimuth=200)


def figure_row(photo: torch.Tensor, m: MaterialMaps, renders: list[torch.Tensor]) -> np.ndarray:
    from controlmat.render.previews import clay

    clay_img = to_display(render(clay(m), [_clay_sky()]))
    tiles = [photo, m.basecolor, m.unit_normal() * 0.5 + 0.5, m.normalized_height().height, m.roughness,
             m.metallic, clay_img, *renders[:3]]
    return np.concatenate([_tile(t) for t in tiles], axis=1)


def evaluate(materials: str | Path, method: str, out: str | Path, *, size: int = 512, photos: str | Path | None = None,
             steps: int | None = None, seed: int = 0, seeds: int = 1, overwrite: bool = False, progress=None,
             lpips: str | None = None, envmaps: str | Path | None = None, guidance: float | None = None,
             self_occlusion: bool = True, input_fov: float | None = None, only: str | Path | None = None) -> dict:
    """Evaluate ``method`` on every material folder under ``materials`` (those named in the
    list file ``only``, one a line, when given: ``val.txt``); see the module.
    ``lpips``: LPIPS weights (safetensors) to add LPIPS of the renderings (Table 2).
    ``self_occlusion``: the rendered input photos' relief shadows itself; ``input_fov``:
    their camera, orthographic (None) or perspective (:func:`input_photo`). ``seeds``: a
    model captures each photo at seeds ``seed .. seed + seeds - 1`` and each material is
    scored by the mean over them (``per_seed`` keeps each draw's; the figures show the
    first); one seed for all twelve shares one draw of the noise, whose overall levels the
    bootstrap over materials does not see (docs/benchmarks.md, "Quality")."""
    from controlmat.material.images import write_image
    from controlmat.material.io import atomic_folder, load_photo

    materials = Path(materials)
    folders = sorted(p for p in materials.iterdir() if p.is_dir()) if materials.is_dir() else []
    if not folders:
        raise InputError(f"{materials}: no material folders")
    if only is not None:
        folders = only_listed(folders, only)
    if envmaps is not None and not Path(envmaps).is_dir():
        raise InputError(f"{envmaps}: no such folder of environment maps")
    input_camera(input_fov)  # a bad field of view is refused before the method loads
    input_light, setups, light_names = eval_lights(Path(envmaps) if envmaps else None)
    if seeds < 1:
        raise InputError(f"--seeds must be at least 1, got {seeds}")
    seeded = is_seeded(method)
    seed_list = [seed + k for k in range(seeds)] if seeded else [seed]
    runs = [method_fn(method, steps, s, guidance) for s in seed_list]
    lp = None
    if lpips:
        from controlmat.eval.lpips import LPIPS

        lp = LPIPS.from_file(lpips)
    results: dict = {"method": method, "size": size, "lights": light_names, "materials": {}, "lpips": bool(lp),
                     "self_occlusion": None if photos is not None else bool(self_occlusion),
                     "input_fov": None if photos is not None or input_fov is None else float(input_fov),
                     "seeds": seed_list if seeded else None}
    with atomic_folder(out, overwrite=overwrite) as tmp:
        (tmp / "figures").mkdir()
        for folder in folders:
            target = load_target(folder, size)
            if photos is not None:
                candidates = [p for p in Path(photos).glob(f"{folder.name}.*")]
                if not candidates:
                    raise InputError(f"{photos}: no photo named {folder.name}.*")
                photo = torch.nn.functional.interpolate(load_photo(candidates[0])[None], size=(size, size),
                                                        mode="bilinear", antialias=True)[0]
            else:
                photo = input_photo(target, input_light, self_occlusion=self_occlusion, fov=input_fov)
            draws = []
            for run in runs:
                with torch.no_grad():
                    pred = run(photo)
                draws.append((pred, *_scores(pred, target, setups, lp)))
            pred, _, renders_p, renders_t = draws[0]
            scores = _mean_scores([d[1] for d in draws])
            if len(draws) > 1:
                scores["per_seed"] = [{k: d[1][k] for k in RATIO_KEYS} for d in draws]
            results["materials"][folder.name] = scores
            if target.meta.get("eval_notes"):
                results.setdefault("notes", {})[folder.name] = target.meta["eval_notes"]
            sheet = np.concatenate([figure_row(photo, target, renders_t), figure_row(photo, pred, renders_p)], axis=0)
            write_image(tmp / "figures" / f"{folder.name}.png", sheet)
            if progress:
                progress(folder.name, scores)
        keys = ["renderings", "basecolor", "normal", "height", "roughness", "metallic", "ssim_basecolor",
                "ssim_renderings", "flip_renderings"] + (["lpips_renderings"] if lp is not None else [])
        per = results["materials"]
        results["mean"] = {k: sum(v[k] for v in per.values()) / len(per) for k in keys}
        m_r, ci = mean_ci95([v["renderings"] for v in per.values()])
        results["mean"]["renderings_ci95_over_materials"] = ci
        if len(runs) > 1:  # the means over the materials at each seed: how far one draw moves them
            results["mean_per_seed"] = [{k: sum(v["per_seed"][i][k] for v in per.values()) / len(per)
                                         for k in RATIO_KEYS} for i in range(len(runs))]
        (tmp / "metrics.json").write_text(json.dumps(results, indent=2) + "\n")
        (tmp / "report.md").write_text(report_markdown(results))
    return results


def is_seeded(method: str) -> bool:
    """Whether ``method``'s estimate depends on the seed (a model's capture does; the
    baselines and a direct estimate do not)."""
    return method not in ("trivial", "heuristic") and not method.startswith("estimator:")


def _scores(pred: MaterialMaps, target: MaterialMaps, setups, lp) -> tuple[dict, list, list]:
    """One estimate's scores against the truth, and both sets of renderings."""
    scores = map_rmse(pred, target)
    needed = height_correlation_needed(pred.height, target.height)
    scores["height_corr"] = correlation(pred.height, target.height)
    scores["height_corr_needed"] = needed if math.isfinite(needed) else None
    rr = rerender_rmse(pred, target, setups)
    with torch.no_grad():
        renders_p = [to_display(render(pred, s)) for s in setups]
        renders_t = [to_display(render(target, s)) for s in setups]
    scores["renderings"], scores["renderings_ci95"] = rr["mean"], rr["ci95"]
    scores["ssim_basecolor"] = ssim(pred.basecolor, target.basecolor)
    pairs = list(zip(renders_p, renders_t, strict=True))
    scores["ssim_renderings"] = sum(ssim(a, b) for a, b in pairs) / len(setups)
    scores["flip_renderings"] = sum(flip(a, b) for a, b in pairs) / len(setups)
    if lp is not None:
        with torch.no_grad():
            scores["lpips_renderings"] = float(lp(torch.stack(renders_p), torch.stack(renders_t)).mean())
    return scores, renders_p, renders_t


def _mean_scores(draws: list[dict]) -> dict:
    """Each score's mean over the draws (None where any draw has none)."""
    return {k: (None if any(d[k] is None for d in draws) else sum(d[k] for d in draws) / len(draws))
            for k in draws[0]}


def _seed_line(results: dict) -> list[str]:
    seeds = results.get("seeds")
    if not seeds:
        return []
    if len(seeds) == 1:
        return [f"Captures: one draw per photo, seed {seeds[0]}, the same for every material (`--seeds N` "
                "scores each material by the mean of N draws and gives the spread).", ""]
    return [f"Captures: {len(seeds)} draws per photo, seeds {seeds[0]}-{seeds[-1]}; each material's scores are "
            f"the means over them (each draw's in metrics.json, `per_seed`). The means over the materials at "
            f"each seed, lowest to highest: {seed_spread(results)}.", ""]


def seed_spread(results: dict) -> str:
    """The lowest and highest mean over the materials at each seed, per map."""
    per = results["mean_per_seed"]
    digits = {"normal": 4}  # cosine distances are hundredths
    return "; ".join(f"{k} {min(p[k] for p in per):.{digits.get(k, 3)}f}-{max(p[k] for p in per):.{digits.get(k, 3)}f}"
                     for k in RATIO_KEYS)


def report_markdown(results: dict) -> str:
    per = results["materials"]
    lines = [f"# Evaluation: method `{results['method']}` at {results['size']} px", "",
             f"Re-render lights (never used in training): {', '.join(results['lights'])}. "
             + ("" if results.get("lpips") else "LPIPS: not computed (no LPIPS weights given: `--lpips FILE`)."), "",
             *_photo_line(results), *_seed_line(results),
             "## Table 1: RMSE (normal: cosine distance), lower is better", "",
             "| material | renderings | basecolor | normal | height | roughness | metallic |",
             "|---|---|---|---|---|---|---|"]
    for name, v in per.items():
        lines.append(f"| {name} | {v['renderings']:.3f} ± {v['renderings_ci95']:.3f} | {v['basecolor']:.3f} | "
                     f"{v['normal']:.3f} | {v['height']:.3f} | {v['roughness']:.3f} | {v['metallic']:.3f} |")
    m = results["mean"]
    lines.append(f"| **mean** | **{m['renderings']:.3f}** | **{m['basecolor']:.3f}** | **{m['normal']:.3f}** | "
                 f"**{m['height']:.3f}** | **{m['roughness']:.3f}** | **{m['metallic']:.3f}** |")
    p = PAPER_TABLE1
    lines.append(f"| paper (ControlMat, synthetic test set, for scale) | {p['renderings']:.3f} | {p['basecolor']:.3f} | "
                 f"{p['normal']:.3f} | {p['height']:.3f} | {p['roughness']:.3f} | {p['metallic']:.3f} |")
    has_lp = "lpips_renderings" in m
    lines += ["", "## Table 2: SSIM (higher is better), FLIP and LPIPS of renderings (lower is better)", "",
              "| material | SSIM basecolor | SSIM renderings | FLIP renderings |" + (" LPIPS renderings |" if has_lp else ""),
              "|---|---|---|---|" + ("---|" if has_lp else "")]
    for name, v in list(per.items()) + [("**mean**", m)]:
        lines.append(f"| {name} | {v['ssim_basecolor']:.3f} | {v['ssim_renderings']:.3f} | {v.get('flip_renderings', float('nan')):.3f} |"
                     + (f" {v['lpips_renderings']:.3f} |" if has_lp else ""))
    lines += ["", *_height_line(per)]
    lines += ["", "Figures: `figures/<material>.png`, rows ground truth then estimate; columns input | basecolor | "
              "normal | height | roughness | metallic | clay | 3 renders."]
    notes = [n for ns in results.get("notes", {}).values() for n in ns]
    if notes:
        lines += ["", "## Notes on the ground truth", "", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"


def _height_line(per: dict) -> list[str]:
    """On how many materials a height's correlation with the truth is above the one it needs
    to beat the constant 0.5 (metrics.height_correlation_needed): the metric stretches both
    heights to [0, 1], so a height wins by its layout or its histogram, never by being faint."""
    needed = {n: v.get("height_corr_needed") for n, v in per.items() if "height_corr" in v}
    if not needed or all(x is None for x in needed.values()):
        return ["Height: constant on every material (the constant 0.5's error)."] if needed else []
    above = [n for n, x in needed.items() if x is not None and per[n]["height_corr"] > x]
    mean_r = sum(per[n]["height_corr"] for n in needed) / len(needed)
    return [f"Height: correlated with the truth above the correlation it needs to beat the constant 0.5 on "
            f"{len(above)} of {len(needed)} materials (mean correlation {mean_r:+.2f}; per material in "
            "metrics.json, `height_corr` and `height_corr_needed`). Both heights are stretched to [0, 1], "
            "so a faint relief is scored as a full-range one."]


def _photo_line(results: dict) -> list[str]:
    occluded = results.get("self_occlusion")
    if occluded is None:
        return []
    how = ("the relief shadowing itself" if occluded
           else "without the relief's own shadows (`--no-self-occlusion`, the evaluation's photos before 2026-12-20)")
    fov = results.get("input_fov")
    camera = ("seen straight down by an orthographic camera" if fov is None
              else f"seen by a perspective camera of {fov:g} degrees (`--input-fov`)")
    return [f"Input photos: each target rendered under {results['lights'][0]} (rotated 45 degrees), {how}, "
            f"{camera}.", ""]


TABLE_KEYS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic", "ssim_renderings",
              "flip_renderings")


def method_label(method: str) -> str:
    """A folder-safe short name for a method (a model folder gives its own name)."""
    if method.startswith("estimator:"):
        return "estimator-" + method_label(method.partition(":")[2])
    name = Path(method).name if ("/" in method or Path(method).is_dir()) else method
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "method"


#: The maps whose errors are compared with the baselines' (the issue's required list and metallic).
RATIO_KEYS = ("renderings", "basecolor", "normal", "height", "roughness", "metallic")
BASELINES = ("trivial", "heuristic")


def baseline_ratios(results: dict[str, dict]) -> dict[str, dict[str, dict[str, dict | None]]]:
    """For each method of a comparison that is not a baseline, and each baseline in it
    (trivial, heuristic): per map, its mean error over the baseline's with a paired
    bootstrap interval over the materials and its wins (metrics.ratio_ci95).
    {method: {baseline: {map: ratio or None}}}; empty without a baseline."""
    from controlmat.eval.metrics import ratio_ci95

    out: dict = {}
    for label, r in results.items():
        if label in BASELINES:
            continue
        names = list(r["materials"])
        for base in BASELINES:
            if base not in results:
                continue
            b = results[base]["materials"]
            out.setdefault(label, {})[base] = {
                k: ratio_ci95([r["materials"][n][k] for n in names], [b[n][k] for n in names]) for k in RATIO_KEYS}
    return out


def ratio_cell(r: dict | None) -> str:
    """One ratio_ci95 result as a table cell: ratio [interval], wins/n."""
    if r is None:
        return "-"
    return f"{r['ratio']:.3f} [{r['lo']:.3f}, {r['hi']:.3f}], {r['wins']}/{r['n']}"


def ratio_lines(ratios: dict, n: int) -> list[str]:
    """The markdown section of comparison.md that :func:`baseline_ratios` fills."""
    from controlmat.eval.metrics import BOOTSTRAP_DRAWS, BOOTSTRAP_SEED, ratio_verdict

    lines = ["", "## Against the baselines", "",
             f"Each method's mean error over the baseline's (lower is better), with its 95% paired bootstrap "
             f"interval over the {n} materials ({BOOTSTRAP_DRAWS:,} draws, seed {BOOTSTRAP_SEED}), and on how many materials its error is "
             "the lower. An interval that holds 1 says the method is no different from the baseline on "
             "this set, not that it is worse or better.", "",
             "| method | against | " + " | ".join(RATIO_KEYS) + " |", "|---" * (len(RATIO_KEYS) + 2) + "|"]
    for label, per_base in ratios.items():
        for base, cells in per_base.items():
            lines.append(f"| {label} | {base} | " + " | ".join(ratio_cell(cells[k]) for k in RATIO_KEYS) + " |")
    lines.append("")
    for label, per_base in ratios.items():
        for base, cells in per_base.items():
            words = {k: ratio_verdict(cells[k]) for k in RATIO_KEYS}
            lines.append(f"- `{label}` against {base}: " + ", ".join(
                f"{v} on {', '.join(k for k in RATIO_KEYS if words[k] == v)}"
                for v in ("better", "no different", "worse", "no ratio") if v in words.values()) + ".")
    return lines


def compare(materials: str | Path, methods: list[str], out: str | Path, *, overwrite: bool = False,
            progress=None, **kw) -> dict:
    """Evaluate several methods on the same photos: one report folder per method, then
    comparison.md (the mean of every metric per method) and side-by-side sheets (rows:
    ground truth, then each method's estimate)."""
    from controlmat.material.images import read_image, write_image
    from controlmat.material.io import atomic_folder

    labels = [method_label(m) for m in methods]
    if len(set(labels)) != len(labels):
        raise InputError(f"two methods have the same name: {', '.join(labels)}")
    all_results = {}
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for method, label in zip(methods, labels, strict=True):
            all_results[label] = evaluate(materials, method, tmp / label, progress=progress, **kw)
        (tmp / "side_by_side").mkdir()
        first = all_results[labels[0]]
        for name in first["materials"]:
            sheets = [read_image(tmp / label / "figures" / f"{name}.png").pixels for label in labels]
            h = sheets[0].shape[0] // 2
            rows = [sheets[0][:h]] + [s[h:] for s in sheets]
            write_image(tmp / "side_by_side" / f"{name}.png", np.concatenate(rows, axis=0))
        lines = [f"# Comparison at {first['size']} px", "", "Rows of `side_by_side/<material>.png`: ground truth, then "
                 + ", ".join(f"`{lab}`" for lab in labels) + ".", "",
                 "| method | " + " | ".join(TABLE_KEYS) + " |", "|---" * (len(TABLE_KEYS) + 1) + "|"]
        for label, r in all_results.items():
            lines.append(f"| {label} | " + " | ".join(f"{r['mean'][k]:.3f}" for k in TABLE_KEYS) + " |")
        p = PAPER_TABLE1
        lines.append("| paper (for scale) | " + " | ".join(f"{p[k]:.3f}" if k in p else "" for k in TABLE_KEYS) + " |")
        ratios = baseline_ratios(all_results)
        if ratios:
            lines += ratio_lines(ratios, len(first["materials"]))
            (tmp / "ratios.json").write_text(json.dumps(ratios, indent=2) + "\n")
        seeded = {label: r for label, r in all_results.items() if r.get("mean_per_seed")}
        if seeded:
            lines += ["", "## Over the seeds", "", "A seeded method's scores above are, per material, the means over "
                      "its seeds. The means over the materials at each seed, lowest to highest:", ""]
            lines += [f"- `{label}`, seeds {r['seeds'][0]}-{r['seeds'][-1]}: {seed_spread(r)}."
                      for label, r in seeded.items()]
        (tmp / "comparison.md").write_text("\n".join(lines) + "\n")
        (tmp / "comparison.json").write_text(json.dumps({k: v["mean"] for k, v in all_results.items()}, indent=2) + "\n")
    return all_results


__all__ = ["compare", "evaluate", "report_markdown"]
