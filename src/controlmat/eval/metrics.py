"""Metrics of the paper's evaluation (Sec. 6, Tables 1-2) and of DESIGN.md.

- :func:`map_rmse`: RMSE per map (basecolor in sRGB, height normalised to [0, 1]);
- :func:`normal_cosine`: mean cosine distance 1 - n.n' of the normals;
- :func:`rerender_rmse`: RMSE of renders under several lights, mean and 95% confidence
  interval over the lights (Table 1's "Renderings" row);
- :func:`ssim`: structural similarity (Wang et al. 2004; 11-tap Gaussian window, sigma 1.5);
- :func:`seam_score`, :func:`patch_seam_score`, :func:`band_sharpness`: seams at tile borders
  and at patch borders, and a blurred tile-border band (material.seams);
- :func:`chroma_kept`: how much of the basecolors' colour (away from grey) an estimate keeps;
- :func:`correlation`: Pearson correlation of two maps (does a height follow the colours?);
- :func:`height_correlation_needed`: the correlation with the truth at which a normalised
  height ties the constant 0.5 in RMSE;
- :func:`ratio_ci95`: a method's mean error over a baseline's, with a paired bootstrap
  interval over the materials, and on how many materials it is the lower.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from controlmat.material.maps import MaterialMaps, normalize_range, renormalize
from controlmat.material.seams import band_sharpness, patch_seam_score, seam_score  # noqa: F401 (the metrics' API)


def map_rmse(pred: MaterialMaps, target: MaterialMaps) -> dict[str, float]:
    """RMSE per map; height compared after normalising each to [0, 1] (Sec. 6.3)."""
    out = {}
    for name in ("basecolor", "roughness", "metallic", "opacity"):
        out[name] = float(((getattr(pred, name) - getattr(target, name)) ** 2).mean().sqrt())
    hp, ht = pred.normalized_height().height, target.normalized_height().height
    out["height"] = float(((hp - ht) ** 2).mean().sqrt())
    out["normal"] = normal_cosine(pred, target)
    return out


def chroma_kept(preds: list[torch.Tensor], targets: list[torch.Tensor]) -> float:
    """The least-squares slope of the estimates' mean chroma on the targets': 1 = every
    material's colour kept, 0 = all grey, 0.5 = half as saturated. The chroma of a (3, H, W)
    basecolor is its mean colour less the mean of that colour's three channels. A method
    that ignores the photo's colour scores about 0; one that only desaturates, below 1."""
    def chroma(x: torch.Tensor) -> torch.Tensor:
        c = x.double().mean(dim=(-2, -1))
        return c - c.mean()

    p = torch.stack([chroma(x) for x in preds])
    t = torch.stack([chroma(x) for x in targets])
    den = float((t * t).sum())
    if den < 1e-12:
        raise ValueError("the targets are all grey: no chroma to keep")
    return float((p * t).sum()) / den


def normal_cosine(pred: MaterialMaps, target: MaterialMaps) -> float:
    """Mean cosine distance 1 - n_pred . n_target of unit normals."""
    a, b = renormalize(pred.normal), renormalize(target.normal)
    return float((1 - (a * b).sum(dim=-3)).mean())


def mean_ci95(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95% confidence interval (Student t)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    t = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571, 7: 2.447, 8: 2.365, 9: 2.306, 10: 2.262}.get(n, 1.96)
    return mean, t * sd / math.sqrt(n)


def correlation(a: torch.Tensor, b: torch.Tensor) -> float:
    """Pearson correlation of two maps of the same size (0 where either is constant)."""
    a, b = a.flatten().double(), b.flatten().double()
    a, b = a - a.mean(), b - b.mean()
    den = float(a.norm() * b.norm())
    return float((a * b).sum()) / den if den > 1e-12 else 0.0


def height_correlation_needed(pred: torch.Tensor, target: torch.Tensor, constant: float = 0.5) -> float:
    """The correlation with ``target`` above which the height ``pred`` has the lower RMSE
    than the constant map ``constant``, both heights first stretched to [0, 1] as
    :func:`map_rmse` stretches them. An identity, not an estimate: with means m, population
    standard deviations s and correlation r of the stretched maps,

        RMSE(pred)^2 = (m_p - m_t)^2 + s_p^2 + s_t^2 - 2 r s_p s_t,
        RMSE(c)^2    = (c - m_t)^2 + s_t^2,

    so ``pred`` is the better exactly when r > ((m_p - m_t)^2 + s_p^2 - (c - m_t)^2) / (2 s_p s_t).
    A stretched height spans [0, 1] however faint it was, so it cannot hedge: against a
    truth centred on 0.5, an estimate with the truth's own mean and spread must be correlated
    at 0.5 to tie. The bound can lie below 0 (the estimate's histogram alone is closer to a
    lopsided truth's than the constant) or above 1 (no layout can make up for it). +inf
    where ``pred`` or ``target`` is constant (no correlation can help)."""
    p = normalize_range(pred.double())[0].flatten()
    t = normalize_range(target.double())[0].flatten()
    mp, mt = float(p.mean()), float(t.mean())
    sp, st = float(p.std(unbiased=False)), float(t.std(unbiased=False))
    if sp < 1e-12 or st < 1e-12:
        return math.inf
    return ((mp - mt) ** 2 + sp ** 2 - (constant - mt) ** 2) / (2 * sp * st)


#: ratio_ci95's bootstrap: draws and seed (reports say them)
BOOTSTRAP_DRAWS, BOOTSTRAP_SEED = 10_000, 0


def ratio_ci95(values: list[float], baseline: list[float], *, draws: int = BOOTSTRAP_DRAWS,
               seed: int = BOOTSTRAP_SEED) -> dict | None:
    """A method's mean error over a baseline's on the same materials, with a 95% paired
    bootstrap interval: the materials are drawn with replacement ``draws`` times (seeded,
    so a report is reproducible) and the ratio of the sums taken on each draw; the interval
    holds the middle 95% of them. With a dozen materials a mean can move by a few percent
    on one of them, so a ratio of 1.05 whose interval holds 1 says "no better" and not
    "worse". Also ``wins``: on how many materials the method's error is the lower (ties
    within 1e-9 are not wins), out of ``n``. None when the baseline's mean is 0 (no ratio).
    """
    import numpy as np

    if len(values) != len(baseline) or not values:
        raise ValueError(f"ratio_ci95 needs paired, non-empty lists, not {len(values)} and {len(baseline)} values")
    v, b = np.asarray(values, dtype=np.float64), np.asarray(baseline, dtype=np.float64)
    if b.sum() <= 0:
        return None
    idx = np.random.default_rng(seed).integers(0, len(v), size=(draws, len(v)))
    num, den = v[idx].sum(axis=1), b[idx].sum(axis=1)
    ratios = num[den > 0] / den[den > 0]
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return {"ratio": float(v.sum() / b.sum()), "lo": float(lo), "hi": float(hi),
            "wins": int((v < b - 1e-9).sum()), "n": len(v)}


def ratio_verdict(r: dict | None) -> str:
    """``ratio_ci95``'s result in words: "better" or "worse" when its interval excludes 1,
    "no different" when it holds it."""
    if r is None:
        return "no ratio"
    return "better" if r["hi"] < 1 else "worse" if r["lo"] > 1 else "no different"


def rerender_rmse(pred: MaterialMaps, target: MaterialMaps, lights: list[list], camera=None) -> dict:
    """RMSE between renders of ``pred`` and ``target`` under each light setup, on
    tonemapped sRGB images exposed identically (the target's automatic exposure)."""
    from controlmat.render.shading import render
    from controlmat.render.tonemap import exposure_scale, to_display

    errors = []
    for setup in lights:
        with torch.no_grad():
            a, b = render(pred, setup, camera), render(target, setup, camera)
        ev = math.log2(float(exposure_scale(b)))
        errors.append(float(((to_display(a, ev=ev) - to_display(b, ev=ev)) ** 2).mean().sqrt()))
    mean, ci = mean_ci95(errors)
    return {"mean": mean, "ci95": ci, "per_light": errors}


def _gaussian_window(size: int = 11, sigma: float = 1.5, dtype=torch.float64) -> torch.Tensor:
    x = torch.arange(size, dtype=dtype) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    return g[:, None] * g[None, :]


def ssim(a: torch.Tensor, b: torch.Tensor, data_range: float = 1.0) -> float:
    """Mean SSIM of (C, H, W) images (per channel, then averaged), valid-region windows."""
    x, y = a.to(torch.float64)[:, None], b.to(torch.float64)[:, None]
    w = _gaussian_window()[None, None]
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    mx, my = F.conv2d(x, w), F.conv2d(y, w)
    sxx = F.conv2d(x * x, w) - mx * mx
    syy = F.conv2d(y * y, w) - my * my
    sxy = F.conv2d(x * y, w) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s.mean())


def flip(pred: torch.Tensor, target: torch.Tensor) -> float:
    """Mean FLIP error (NVIDIA's perceptual image difference, LDR) between two displayed
    images (3, H, W) sRGB in [0, 1]; 0 = identical."""
    import flip_evaluator

    a = pred.detach().float().clamp(0, 1).permute(1, 2, 0).contiguous().cpu().numpy()
    b = target.detach().float().clamp(0, 1).permute(1, 2, 0).contiguous().cpu().numpy()
    _, mean, _ = flip_evaluator.evaluate(b, a, "LDR", applyMagma=False)
    return float(mean)


def low_frequency_share(normal: torch.Tensor, fraction: float = 0.25) -> float:
    """Share of the (x, y) normal map's spectral energy at wavelengths longer than
    ``fraction`` of the image (mean removed)."""
    xy = normal[:2].double()
    xy = xy - xy.mean(dim=(-2, -1), keepdim=True)
    spec = torch.fft.fft2(xy).abs() ** 2
    h, w = xy.shape[-2:]
    fy = torch.fft.fftfreq(h).abs()[:, None]
    fx = torch.fft.fftfreq(w).abs()[None, :]
    low = (torch.maximum(fy, fx) <= 1.0 / (fraction * min(h, w))) & ((fy > 0) | (fx > 0))
    return float(spec[:, low].sum() / spec.sum().clamp_min(1e-20))
