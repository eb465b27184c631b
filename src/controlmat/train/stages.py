"""The training stages of ControlMat (Sec. 4, 6.2) and controlmat's levels head, each an ``nn.Module`` whose
forward returns the loss, so that the same code runs on one CPU process and under DDP.

- ``vae``: L2 + perceptual (LPIPS when its weights are given, else a rendering loss through
  our renderer, as in single-image SVBRDF capture) + KL, and a per-map patch GAN switched
  on after ``gan_start`` steps; optionally (not in the paper) against the decoder's 8-px
  block steps: an L1 on the maps' neighbour differences (``gradient_weight``), and noise on
  the latents the decoder reads (``latent_noise``), as a diffusion model's samples carry.
- ``matgen``: the VAE frozen; epsilon MSE, the global condition (the photo's embedding)
  dropped 10% of the time for classifier-free guidance.
- ``controlnet``: MatGen frozen; the ControlNet initialised from MatGen's encoder; the photo
  randomly downsampled and JPEG-compressed, random inpainting masks over 0-40% of it, the
  global condition from the whole photo. Optionally (not in the paper) a loss on the maps
  decoded from the x_0 estimate (``map_weight``), and samples noised from the estimator's
  maps as captures start (``estimate_start``, :func:`estimate_noised`).
- ``prior``: text embedding -> image embedding (MSE + cosine), the image encoder frozen.
- ``levels`` (not in the paper): photo -> its material's latent channel means (MSE), the
  VAE and the image encoder frozen; the photo degraded as for the ControlNet.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from controlmat.errors import InputError
from controlmat.material.maps import CHANNELS, MAP_NAMES, MaterialMaps, unit_normal_from_xy
from controlmat.models.presets import Preset
from controlmat.train.config import TRAINS, TrainConfig  # noqa: F401 (TRAINS re-exported)
from controlmat.train.noising import (
    Noised,
    diffusion_inputs,
    estimate_noised,
    rand,
    randn_like,
    stage_schedule,
    swap_levels,
)

#: The map groups of the per-map discriminators (opacity is left out: it is 1 almost everywhere).
GAN_MAPS = ("basecolor", "normal", "height", "roughness", "metallic")


def _slices() -> dict[str, slice]:
    out, c = {}, 0
    for name in MAP_NAMES:
        out[name] = slice(c, c + CHANNELS[name])
        c += CHANNELS[name]
    return out


MAP_SLICES = _slices()


# --------------------------------------------------------------------------- losses
class PatchDiscriminator(nn.Module):
    """A PatchGAN discriminator (pix2pix): strided convolutions to a map of real/fake logits."""

    def __init__(self, in_channels: int, width: int = 32, layers: int = 3):
        super().__init__()
        mods: list[nn.Module] = [nn.Conv2d(in_channels, width, 4, 2, 1), nn.LeakyReLU(0.2)]
        c = width
        for _ in range(1, layers):
            mods += [nn.Conv2d(c, c * 2, 4, 2, 1), nn.GroupNorm(8, c * 2), nn.LeakyReLU(0.2)]
            c *= 2
        mods += [nn.Conv2d(c, 1, 3, 1, 1)]
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def random_lights(g: torch.Generator, n: int = 2) -> list[list]:
    """Light setups of the rendering loss: a flash at a random height and a point light at
    a random position above the sample (Deschaintre et al. 2018 use the same idea)."""
    from controlmat.render.lights import FlashLight, PointLight

    setups = []
    for i in range(n):
        if i == 0:
            setups.append(([FlashLight(intensity=(1.5,) * 3)], 0.8 + 1.2 * float(rand(g, 1))))
        else:
            phi = 2 * math.pi * float(rand(g, 1))
            r, h = 1.2 * float(rand(g, 1)), 0.6 + 1.4 * float(rand(g, 1))
            setups.append(([PointLight(position=(r * math.cos(phi), r * math.sin(phi), h),
                                       intensity=(1.5 * h * h,) * 3)], 1.0))
    return setups


def rendering_loss(pred: torch.Tensor, target: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """Mean L1 between log renderings of predicted and target materials (B, 9, H, W)."""
    from controlmat.render.shading import Camera, render

    mp, mt = MaterialMaps.from_tensor(pred.float()), MaterialMaps.from_tensor(target.float())
    loss = pred.new_zeros(())
    setups = random_lights(g)
    for lights, dist in setups:
        cam = Camera(fov=45.0, distance=dist)
        loss = loss + (torch.log1p(render(mp, lights, cam)) - torch.log1p(render(mt, lights, cam))).abs().mean()
    return loss / len(setups)


def gradient_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 between the horizontal and vertical neighbour differences of (B, C, H, W)
    predicted and target maps. An upsampling decoder draws a small step at every block
    boundary (8 px for f = 8) that L2 barely charges for; in differences it is the whole error."""
    dx = lambda t: t[..., :, 1:] - t[..., :, :-1]  # noqa: E731
    dy = lambda t: t[..., 1:, :] - t[..., :-1, :]  # noqa: E731
    return ((dx(pred) - dx(target)).abs().mean() + (dy(pred) - dy(target)).abs().mean()) / 2


def noisy_latents(z: torch.Tensor, g: torch.Generator, level: float) -> torch.Tensor:
    """``z`` plus Gaussian noise of ``level`` x U(0, 1) (one draw per sample) times each
    channel's standard deviation over the batch: the per-pixel errors a diffusion model's
    samples carry, which an upsampling decoder draws as 8-px blocks (bench/vae_recon.py)."""
    sd = z.detach().std(dim=(0, 2, 3), keepdim=True)
    u = rand(g, z.shape[0], 1, 1, 1, device=z.device)
    return z + level * u * sd * randn_like(z, g)


class LPIPSLoss(nn.Module):
    """LPIPS on basecolor and normals (3-channel maps) with the user's weights."""

    def __init__(self, weights: str):
        super().__init__()
        from controlmat.eval.lpips import LPIPS

        self.net = LPIPS.from_file(weights).eval().requires_grad_(False)

    def forward(self, pred: torch.Tensor, target: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        s = MAP_SLICES
        bc = self.net(pred[:, s["basecolor"]], target[:, s["basecolor"]])
        nz = lambda x: torch.cat([x[:, s["normal"]], torch.ones_like(x[:, :1])], 1)  # noqa: E731
        return (bc + self.net(nz(pred), nz(target))).mean() / 2


# --------------------------------------------------------------------------- stages
class VAEStage(nn.Module):
    name = "vae"

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.models.vae import build_vae

        self.cfg = cfg
        self.vae = parent["vae"] if "vae" in parent else build_vae(preset)
        if not cfg.train_encoder:  # decoder fine-tuning: the latent space stays as it is
            self.vae.encoder.requires_grad_(False).eval()
            self.vae.quant_conv.requires_grad_(False).eval()
        self.perceptual = (LPIPSLoss(cfg.lpips) if cfg.perceptual_kind == "lpips" else None)
        self.disc = nn.ModuleDict({k: PatchDiscriminator(CHANNELS[k]) for k in GAN_MAPS}) if cfg.gan_weight > 0 else None
        self._fake: torch.Tensor | None = None

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        groups = {"main": [p for p in self.vae.parameters() if p.requires_grad]}
        if self.disc is not None:
            groups["disc"] = list(self.disc.parameters())
        return groups

    def components(self) -> dict[str, nn.Module]:
        return {"vae": self.vae}

    def gan_on(self, step: int) -> bool:
        return self.disc is not None and step >= self.cfg.gan_start

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        x = batch["material"]
        if phase == "disc":
            fake, loss = self._fake, x.new_zeros(())
            for k in GAN_MAPS:
                s = MAP_SLICES[k]
                loss = loss + F.relu(1 - self.disc[k](x[:, s])).mean() + F.relu(1 + self.disc[k](fake[:, s])).mean()
            return loss, {"d_loss": float(loss.detach())}
        with torch.set_grad_enabled(self.cfg.train_encoder and torch.is_grad_enabled()):
            post = self.vae.encode(x).latent_dist
        z = post.mean + post.std * randn_like(post.mean, g)
        if self.cfg.latent_noise > 0:
            z = noisy_latents(z, g, self.cfg.latent_noise)
        y = self.vae.decode(z).sample
        l2 = F.mse_loss(y, x)
        # KL summed over the latent, per material element (LDM's weighting with a mean L2)
        kl = post.kl().mean() / x[0].numel()
        loss = l2 + self.cfg.kl_weight * kl
        logs = {"l2": float(l2.detach()), "kl": float(kl.detach())}
        if self.cfg.perceptual_kind == "render":
            p = rendering_loss(y, x, g)
            loss = loss + self.cfg.perceptual_weight * p
            logs["render"] = float(p.detach())
        elif self.cfg.perceptual_kind == "lpips":
            p = self.perceptual(y, x, g)
            loss = loss + self.cfg.perceptual_weight * p
            logs["lpips"] = float(p.detach())
        if self.cfg.gradient_weight > 0:
            grad = gradient_loss(y, x)
            loss = loss + self.cfg.gradient_weight * grad
            logs["grad"] = float(grad.detach())
        if self.gan_on(step):
            adv = sum(-self.disc[k](y[:, MAP_SLICES[k]]).mean() for k in GAN_MAPS)
            loss = loss + self.cfg.gan_weight * adv
            logs["g_adv"] = float(adv.detach())
        elif self.disc is not None:  # keep DDP's graph static: the discriminators take part
            loss = loss + 0.0 * sum(p.sum() for p in self.disc.parameters())
        self._fake = y.detach()
        return loss, logs


#: The map loss's weights, so that for a plausible guess every weighted term is 0.05-0.2
#: and no map drowns the others: basecolor and roughness L1 ~0.1-0.15, normal 5 x a cosine
#: distance of 0.02-0.1, height 0.2 x (1 - a correlation near 0).
MAP_LOSS_WEIGHTS = {"basecolor": 1.0, "roughness": 1.0, "metallic": 1.0, "normal": 5.0, "height": 0.2}
#: The map loss takes the samples at t <= this share of T: the ones whose x_0 estimate
#: sampling uses (captures start at 0.6 T). Near T the estimate divides the network's
#: error by sqrt(a_T) ~ 0.07 and would only be noise.
MAP_LOSS_T_MAX = 0.75


def map_loss(pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """A loss on (B, 9, H, W) network-space maps in the terms the evaluation uses: L1 of the
    basecolor, roughness and metallic in [0, 1]; the normals' cosine distance (z from x, y,
    as MaterialMaps.from_tensor); 1 - the Pearson correlation of the heights (the metric
    stretches each height to [0, 1], so their offset and scale are free)."""
    s = MAP_SLICES
    p, t = pred.float().clamp(-1, 1), target.float()
    terms = {k: ((p[:, s[k]] - t[:, s[k]]).abs().mean() / 2) for k in ("basecolor", "roughness", "metallic")}
    unit = unit_normal_from_xy
    terms["normal"] = (1 - (unit(p[:, s["normal"]]) * unit(t[:, s["normal"]])).sum(1)).mean()
    hp, ht = (h[:, 0].flatten(1) for h in (p[:, s["height"]], t[:, s["height"]]))
    hp, ht = hp - hp.mean(1, keepdim=True), ht - ht.mean(1, keepdim=True)
    corr = (hp * ht).sum(1) / ((hp * hp).sum(1) * (ht * ht).sum(1) + 1e-8).sqrt()
    terms["height"] = (1 - corr).mean()
    loss = sum(MAP_LOSS_WEIGHTS[k] * v for k, v in terms.items())
    return loss, {f"map_{k}": float(v.detach()) for k, v in terms.items()}


def dropped_tokens(encoder, photo: torch.Tensor, g: torch.Generator, drop: float) -> torch.Tensor:
    """Global-condition tokens of the photos, each replaced by the empty condition with
    probability ``drop`` (classifier-free guidance training)."""
    emb = encoder.embed(photo)
    keep = rand(g, photo.shape[0], device=photo.device) >= drop
    return encoder.tokens(encoder.drop(emb, keep))


class MatGenStage(nn.Module):
    name = "matgen"

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.models.encoders import GlobalCondition
        from controlmat.models.unet import build_unet

        self.cfg = cfg
        self.vae = parent["vae"].requires_grad_(False).eval()
        self.unet = build_unet(preset)
        self.encoder = GlobalCondition(preset.encoder, preset.unet.cross_attention_dim)
        self.schedule = stage_schedule(cfg)

    def param_groups(self):
        return {"main": list(self.unet.parameters()) + list(self.encoder.parameters())}

    def components(self):
        return {"unet": self.unet, "encoder": self.encoder}

    def tokens(self, photo: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        return dropped_tokens(self.encoder, photo, g, self.cfg.cond_drop)

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        zt, t, noise, z0 = diffusion_inputs(self.vae, batch["material"], g, self.schedule, self.cfg.noise_offset)
        out = self.unet(zt, t, encoder_hidden_states=self.tokens(batch["photo"], g)).sample
        return F.mse_loss(out.float(), self.schedule.target(z0, noise, t).float()), {}


def random_masks(b: int, h: int, w: int, g: torch.Generator, p_mask: float, mask_max: float, *,
                 p_border: float = 0.4, border_max: float | None = None, border_roll: bool = False) -> torch.Tensor:
    """(B, 1, H, W) inpainting masks: none, a border band (the tileable mode of Sec. 5.2), or
    random rectangles, covering up to ``mask_max`` of the photo. A band is ``p_border`` of the
    masks, 1/64 of each side up to ``border_max`` (unset: the band that covers ``mask_max``),
    rolled by a random offset if ``border_roll``."""
    from controlmat.diffusion.decode import border_mask

    masks = torch.zeros(b, 1, h, w)
    for i in range(b):
        if float(rand(g, 1)) >= p_mask:
            continue
        target = mask_max * float(rand(g, 1))
        if float(rand(g, 1)) < p_border:
            if border_max is None:
                frac = max(1 / 64, (1 - math.sqrt(1 - target)) / 2)
            else:
                frac = 1 / 64 + (border_max - 1 / 64) * float(rand(g, 1))
            masks[i, 0] = border_mask(h, w, frac)
            if border_roll:
                masks[i] = masks[i].roll((int(rand(g, 1) * h), int(rand(g, 1) * w)), dims=(-2, -1))
            continue
        while masks[i].mean() < target:
            mh, mw = (max(1, int(s * (0.1 + 0.4 * float(rand(g, 1))))) for s in (h, w))
            top, left = int(rand(g, 1) * (h - mh + 1)), int(rand(g, 1) * (w - mw + 1))
            masks[i, 0, top : top + mh, left : left + mw] = 1.0
    return masks


def degrade(photo: torch.Tensor, g: torch.Generator, p: float) -> torch.Tensor:
    """Random downsampling (x1-4) and JPEG (quality 30-95) of photos (B, 3, H, W)."""
    from controlmat.data.photos import jpeg

    out = []
    for x in photo:
        if float(rand(g, 1)) < p:
            f = 1 + 3 * float(rand(g, 1))
            h, w = x.shape[-2:]
            small = F.interpolate(x[None], size=(max(4, int(h / f)), max(4, int(w / f))), mode="bilinear",
                                  antialias=True, align_corners=False)
            x = F.interpolate(small, size=(h, w), mode="bilinear", align_corners=False)[0].clamp(0, 1)
        if float(rand(g, 1)) < p:
            x = jpeg(x.cpu().float(), int(30 + 65 * float(rand(g, 1)))).to(photo)
        out.append(x)
    return torch.stack(out)


class ControlNetStage(nn.Module):
    name = "controlnet"

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.models.controlnet import build_controlnet

        self.cfg = cfg
        self.vae = parent["vae"].requires_grad_(False).eval()
        self.unet = parent["unet"].requires_grad_(False).eval()
        self.encoder = parent["encoder"].requires_grad_(False).eval()
        self.controlnet = build_controlnet(self.unet, preset)
        self.schedule = stage_schedule(cfg)
        self.estimator = parent.get("estimator")
        if cfg.estimate_start > 0 and self.estimator is None:
            raise InputError(f"estimate_start needs an estimator, and --init {cfg.init} has none: start from a "
                             "model exported with one (a bundle with estimator.safetensors)")
        if self.estimator is not None:
            self.estimator.requires_grad_(False).eval()

    #: The parts that carry the photo in: E_c and the zero convolutions. They start at zero,
    #: so the photo's signal grows as a product of small factors (ControlNet's "sudden
    #: convergence"); ``control_lr_scale`` speeds them up on a short CPU budget.
    CONTROL_PATH = ("controlnet_cond_embedding.", "controlnet_down_blocks.", "controlnet_mid_block.")

    def param_groups(self):
        if self.cfg.control_lr_scale == 1.0:  # one group in module order (as states saved before the factor)
            return {"main": list(self.controlnet.parameters())}
        path, trunk = [], []
        for name, p in self.controlnet.named_parameters():
            (path if name.startswith(self.CONTROL_PATH) else trunk).append(p)
        return {"main": [{"params": trunk},
                         {"params": path, "lr": self.cfg.learning_rate * self.cfg.control_lr_scale}]}

    def components(self):
        return {"controlnet": self.controlnet}

    def condition(self, photo: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        b, _, h, w = photo.shape
        cfg = self.cfg
        mask = random_masks(b, h, w, g, cfg.p_mask, cfg.mask_max, p_border=cfg.p_border, border_max=cfg.border_max,
                            border_roll=cfg.border_roll).to(photo)
        rgb = degrade(photo, g, self.cfg.p_degrade) * 2 - 1
        return torch.cat([rgb * (1 - mask), mask], dim=1)

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        from controlmat.models.controlnet import predict_noise

        photo = batch["photo"]
        zt, t, noise, z0 = diffusion_inputs(self.vae, batch["material"], g, self.schedule, self.cfg.noise_offset)
        if self.cfg.level_swap > 0:  # x_t moves, the target x_0 stays z0 (so does v's, from the new noise)
            t_from = round((1 - self.cfg.level_swap) * (self.schedule.num_train_timesteps - 1))
            zt, noise = swap_levels(zt, t, noise, z0, self.schedule, torch.tensor(self.latent_mean), t_from)
        with torch.no_grad():
            tokens = dropped_tokens(self.encoder, photo, g, self.cfg.cond_drop)
        weight = None
        if self.cfg.estimate_start > 0:
            zt, t, noise, weight = estimate_noised(self.estimator, self.vae, photo, Noised(zt, t, noise, z0), g,
                                                   self.schedule, self.cfg.estimate_start, self.cfg.estimate_t_max)
        out = predict_noise(self.unet, self.controlnet, zt, t, tokens, self.condition(photo, g))
        err = (out.float() - self.schedule.target(z0, noise, t).float()) ** 2
        loss = err.mean() if weight is None else (err.mean(dim=(1, 2, 3)) * weight).mean()
        if self.cfg.map_weight <= 0:
            return loss, {}
        logs = {"eps": float(loss.detach())}
        near = t <= round(MAP_LOSS_T_MAX * (self.schedule.num_train_timesteps - 1))
        if near.any():  # the frozen decoder passes the gradient on to the ControlNet
            x0 = self.schedule.predict_x0(zt[near], out[near], t[near])
            maps = self.vae.decode(x0 / self.vae.config.scaling_factor).sample
            m, terms = map_loss(maps, batch["material"][near])
            loss = loss + self.cfg.map_weight * m * near.float().mean()
            logs.update(terms)
        return loss, logs


class PriorStage(nn.Module):
    name = "prior"

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.models.encoders import MiniLMTextEncoder, TextPrior

        self.cfg = cfg
        self.encoder = parent["encoder"].requires_grad_(False).eval()
        self.prior = TextPrior(preset.prior, preset.encoder.embed_dim)
        self._text = [MiniLMTextEncoder(cfg.text_encoder)]  # a list: not a submodule (not trained, not synced)
        self._cache: dict[str, torch.Tensor] = {}

    def param_groups(self):
        return {"main": list(self.prior.parameters())}

    def components(self):
        return {"prior": self.prior}

    def text_embeddings(self, captions: list[str], device) -> torch.Tensor:
        missing = [c for c in dict.fromkeys(captions) if c not in self._cache]
        if missing:
            with torch.no_grad():
                for c, e in zip(missing, self._text[0](missing), strict=True):
                    self._cache[c] = e.float().cpu()
        return torch.stack([self._cache[c] for c in captions]).to(device)

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        photo = batch["photo"]
        with torch.no_grad():
            target = self.encoder.embed(photo)
        pred = self.prior(self.text_embeddings(list(batch["caption"]), photo.device))
        mse = F.mse_loss(pred, target)
        cos = 1 - F.cosine_similarity(pred, target, dim=-1).mean()
        return mse + cos, {"mse": float(mse.detach()), "cos_dist": float(cos.detach())}


def latent_levels(vae, x: torch.Tensor) -> torch.Tensor:
    """(B, 9, H, W) materials -> (B, 14): the channel means of their scaled latents (the
    posterior means), what the levels head predicts."""
    from controlmat.models.vae import encode

    return encode(vae, x, sample=False).mean(dim=(-2, -1))


class LevelsStage(nn.Module):
    name = "levels"

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.train.runs import build_component

        self.cfg = cfg
        self.vae = parent["vae"].requires_grad_(False).eval()
        self.encoder = parent["encoder"].requires_grad_(False).eval()
        self.levels = build_component("levels", preset, parent)

    @property
    def latent_mean(self) -> list[float] | None:
        return [float(v) for v in self.levels.base]

    @latent_mean.setter
    def latent_mean(self, mean: list[float] | None) -> None:  # the loop sets it: the head's starting point
        if mean:
            self.levels.set_base(mean)

    def param_groups(self):
        return {"main": list(self.levels.parameters())}

    def components(self):
        return {"levels": self.levels}

    def predict(self, photo: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            emb = self.encoder.embed(photo)
        return self.levels(emb, photo)

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        with torch.no_grad():
            target = latent_levels(self.vae, batch["material"])
        pred = self.predict(degrade(batch["photo"], g, self.cfg.p_degrade))
        base = F.mse_loss(self.levels.base.expand_as(target), target)
        loss = F.mse_loss(pred.float(), target.float())
        return loss, {"mse_of_mean": float(base)}


class EstimatorStage(nn.Module):
    """The direct map estimator (models.estimator; controlmat's, not the paper's): photo to
    maps with a direct loss, on the photos the ControlNet trains on (degraded the same way).
    It needs no parent networks; a model's own (``--init MODEL``) are ignored."""

    name = "estimator"
    latent_mean = None  # the loop sets it; the estimator has no latent

    def __init__(self, cfg: TrainConfig, preset: Preset, parent: dict):
        super().__init__()
        from controlmat.train.runs import build_component

        self.cfg = cfg
        self.estimator = build_component("estimator", preset, parent, {"estimator_blocks": cfg.estimator_blocks})

    def param_groups(self):
        return {"main": list(self.estimator.parameters())}

    def components(self):
        return {"estimator": self.estimator}

    def forward(self, batch: dict, g: torch.Generator, step: int = 0, phase: str = "main"):
        from controlmat.models.estimator import estimator_loss

        pred = self.estimator(degrade(batch["photo"], g, self.cfg.p_degrade))
        return estimator_loss(pred, batch["material"], self.cfg.height_loss)


STAGE_CLASSES = {"vae": VAEStage, "matgen": MatGenStage, "controlnet": ControlNetStage, "prior": PriorStage,
                 "levels": LevelsStage, "estimator": EstimatorStage}
