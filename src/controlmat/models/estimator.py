"""A direct estimator of the maps from the photo (controlmat's, not the paper's).

The diffusion model draws a sample of the material the photo may show; where the photo
leaves the relief or the roughness uncertain, a sample puts down one guess at full
strength, and on a metric of squared error a sample scores about twice the error of the
posterior mean. :class:`MapEstimator` is trained on the same photos with a direct loss on
the maps (cosine distance on the normal, squared error on the rest), so it learns the
posterior mean, which should draw the relief where the photo shows it and stay flat where
it does not (whether it does on real photos is measured in docs/benchmarks.md, "Quality",
2026-12-21). The sampler can start from its estimate (``--init estimator``), as it starts
from the trivial or heuristic guesses, and the ControlNet adds the detail. An untrained
estimator gives the trivial baseline exactly (see MapEstimator).

The network is a small convolutional U-Net over the photo, with the mean of its deepest
features added back everywhere (the material's overall character, which decides the levels
of roughness and metalness, is a property of the whole photo, not of a pixel).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from controlmat.models.presets import MATERIAL_CHANNELS


@dataclass(frozen=True)
class EstimatorConfig:
    """Widths of the estimator's levels (each after the first halves the size) and the
    residual blocks per level. Not part of a preset: the estimator is an optional component
    with its own config.json."""

    widths: tuple[int, ...] = (24, 48, 96, 160, 224)
    blocks: int = 1

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def for_preset(cls, preset) -> EstimatorConfig:
        """The default size for a preset: a few thousand parameters for ``tiny`` (tests)."""
        return cls(widths=(8, 16, 32)) if preset.name == "tiny" else cls()

    @classmethod
    def from_dict(cls, d: dict) -> EstimatorConfig:
        return cls(widths=tuple(d["widths"]), blocks=int(d["blocks"]))


#: The output bias of an untrained estimator, in the network tensor's layout: the trivial
#: baseline's maps (a flat normal, height and roughness 0.5, metallic 0, opacity 1) less the
#: photo, which is added to the basecolor.
TRIVIAL = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0)


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(c, 8), c)


class _Block(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1),
                                  _norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class MapEstimator(nn.Module):
    """Photo (B, 3, H, W) sRGB in [0, 1] -> the material tensor (B, 9, H, W) in [-1, 1]
    (MaterialMaps.to_tensor's layout; the height is the [0, 1]-normalised relief). H and W
    need not be multiples of anything: the photo is padded to the network's stride and the
    output cropped back."""

    def __init__(self, config: EstimatorConfig | None = None):
        super().__init__()
        self.config = config = config or EstimatorConfig()
        w = config.widths
        self.inp = nn.Conv2d(3, w[0], 3, padding=1)
        self.down = nn.ModuleList(nn.Sequential(*[_Block(c) for _ in range(config.blocks)]) for c in w)
        self.pool = nn.ModuleList(nn.Conv2d(a, b, 3, stride=2, padding=1) for a, b in zip(w[:-1], w[1:], strict=True))
        self.context = nn.Linear(w[-1], w[-1])
        self.up = nn.ModuleList(nn.Conv2d(b, a, 3, padding=1) for a, b in zip(w[:-1], w[1:], strict=True))
        self.merge = nn.ModuleList(nn.Sequential(nn.Conv2d(2 * a, a, 1), _Block(a)) for a in w[:-1])
        self.out = nn.Sequential(_norm(w[0]), nn.SiLU(), nn.Conv2d(w[0], MATERIAL_CHANNELS, 3, padding=1))
        # The last layer starts at zero and the photo is added to the basecolor, so that an
        # untrained estimator gives the trivial baseline (baselines.trivial) and training
        # learns the corrections to it: fresh, a network that must also learn to copy the
        # photo collapsed to constant maps within 40 steps on varied batches.
        nn.init.zeros_(self.out[2].weight)
        with torch.no_grad():
            self.out[2].bias.copy_(torch.tensor(TRIVIAL))

    def grown_state(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """``state``, an estimator's weights with as many or fewer residual blocks per level
        than this one has (the same widths), completed to this one's: each block it lacks
        starts as an identity (its last convolution zero, so that x + body(x) = x), so the
        deeper estimator gives the same maps as the one it grew from and training goes on
        from there (function-preserving growth, as Net2Net deepens a network)."""
        prefix = re.compile(r"down\.(\d+)\.(\d+)\.")
        own = self.state_dict()
        have = {(m.group(1), m.group(2)) for k in state if (m := prefix.match(k))}
        out = dict(state)
        for key, value in own.items():
            m = prefix.match(key)
            if key in state or m is None or (m.group(1), m.group(2)) in have:
                continue
            last = key.endswith(("body.5.weight", "body.5.bias"))
            out[key] = torch.zeros_like(value) if last else value.clone()
        return out

    @property
    def stride(self) -> int:
        return 2 ** (len(self.config.widths) - 1)

    def forward(self, photo: torch.Tensor) -> torch.Tensor:
        h, w = photo.shape[-2:]
        s = self.stride
        ph, pw = -h % s, -w % s
        x = photo * 2 - 1
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        x = self.inp(x)
        skips = []
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.pool):
                skips.append(x)
                x = self.pool[i](x)
        x = x + self.context(x.mean(dim=(-2, -1)))[..., None, None]
        for i in reversed(range(len(self.up))):
            x = F.interpolate(x, size=skips[i].shape[-2:], mode="nearest")
            x = self.merge[i](torch.cat([self.up[i](x), skips[i]], dim=1))
        out = self.out(x)[..., :h, :w]
        return torch.cat([out[:, :3] + photo * 2 - 1, out[:, 3:]], dim=1)


def estimate_maps(estimator: MapEstimator, photo: torch.Tensor):
    """(3, H, W) sRGB photo -> MaterialMaps: the estimator's maps at the photo's size."""
    from controlmat.material.maps import MaterialMaps

    dtype = next(estimator.parameters()).dtype
    with torch.no_grad():
        x = estimator(photo[None].to(dtype)).float()[0]
    return MaterialMaps.from_tensor(x.cpu(), meta={"method": "estimator"})


def _stretch(h: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) heights each stretched to [0, 1] (a flat one to 0.5), as the metrics do."""
    lo, hi = h.amin(dim=(-2, -1), keepdim=True), h.amax(dim=(-2, -1), keepdim=True)
    return torch.where(hi - lo > 1e-6, (h - lo) / (hi - lo).clamp_min(1e-6), torch.full_like(h, 0.5))


def _decorrelation(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of 2 var(target) (1 - r), r the Pearson correlation of each
    (1, H, W) ``pred`` with its ``target`` (r taken as 0 where the output is flat; a flat
    truth costs nothing)."""
    p = pred - pred.mean(dim=(-3, -2, -1), keepdim=True)
    t = target - target.mean(dim=(-3, -2, -1), keepdim=True)
    var_t = t.square().mean(dim=(-3, -2, -1))
    cov = (p * t).mean(dim=(-3, -2, -1))
    r = cov / (p.square().mean(dim=(-3, -2, -1)) * var_t).clamp_min(1e-12).sqrt()
    return (2 * var_t * (1 - r)).mean()


#: The absolute term's share in the stretched height loss: enough to keep the output's
#: offset and scale (which stretching cancels) from drifting.
STRETCHED_ANCHOR = 0.1


def estimator_loss(pred: torch.Tensor, target: torch.Tensor, height_loss: str = "absolute",
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    """Direct loss of an estimate (B, 9, H, W) on the truth (both MaterialMaps.to_tensor's
    layout): cosine distance of the unit normals (x 4, so that a typical relief weighs about
    as much as the colour), squared error of each of the other maps in [0, 1] (the height
    against the truth's stretched to [0, 1] per sample).

    ``height_loss``: ``absolute`` compares the height as output, which rewards a faint,
    hedging map that the evaluation then stretches to [0, 1] like any other; ``stretched``
    stretches the output too, as the evaluation compares them (map_rmse), plus
    :data:`STRETCHED_ANCHOR` times the absolute term; ``correlation`` scores the layout
    alone, by the per-sample Pearson correlation r of the output with the truth,
    2 var(truth) (1 - r) (the squared error of the output's best affine fit to the truth,
    to first order near r = 1, so it weighs as the absolute term did), plus the same anchor.
    Under ``absolute`` a height the photo barely tells is drawn faint, and a faint output's
    gradient towards the truth's layout is as faint; the correlation's is not, and unlike
    the stretch it gains nothing from a few steep pixels."""
    from controlmat.material.maps import CHANNELS, unit_normal_from_xy

    names = list(CHANNELS)
    p = dict(zip(names, torch.split(pred.float(), list(CHANNELS.values()), dim=1), strict=True))
    t = dict(zip(names, torch.split(target.float(), list(CHANNELS.values()), dim=1), strict=True))
    terms = {}
    n_p, n_t = unit_normal_from_xy(p["normal"]), unit_normal_from_xy(t["normal"])
    terms["normal"] = 4 * (1 - (n_p * n_t).sum(dim=1)).mean()
    h01, hp = _stretch(t["height"]), (p["height"] + 1) / 2
    absolute = F.mse_loss(hp, h01)
    if height_loss == "stretched":
        terms["height"] = F.mse_loss(_stretch(hp), h01) + STRETCHED_ANCHOR * absolute
    elif height_loss == "correlation":
        terms["height"] = _decorrelation(hp, h01) + STRETCHED_ANCHOR * absolute
    elif height_loss == "absolute":
        terms["height"] = absolute
    else:
        raise ValueError(f"unknown height loss {height_loss!r}")
    for name in ("basecolor", "roughness", "metallic", "opacity"):
        terms[name] = F.mse_loss((p[name] + 1) / 2, (t[name] + 1) / 2)
    loss = sum(terms.values())
    return loss, {k: float(v.detach()) for k, v in terms.items()}
