"""Size presets of every network, in one registry (they double as CLI choices).

- ``tiny``: tests; under 1M parameters in all, a denoising step in milliseconds on a CPU.
- ``small``: the shipped CPU model (its size is settled by measurement in the training
  issue; these are the current choice, see docs/benchmarks.md).
- ``paper``: the paper's scale (Sec. 4): the Stable Diffusion 1.x U-Net (320 base channels,
  channel multipliers 1, 2, 4, 4, 2 layers per block, cross-attention width 768 for CLIP
  ViT-L/14) over a 14-channel latent; the VAE of LDM's f = 8 autoencoder.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

#: Latent channels and downsampling of the material VAE (Sec. 4.2).
LATENT_CHANNELS = 14
DOWNSAMPLE = 8
#: Material channels (basecolor 3, normal 2, height, roughness, metallic, opacity).
MATERIAL_CHANNELS = 9
#: ControlNet spatial condition: photo RGB + inpainting mask (Sec. 4.3.2).
CONDITION_CHANNELS = 4


@dataclass(frozen=True)
class VAEConfig:
    block_out_channels: tuple[int, ...]
    layers_per_block: int
    norm_num_groups: int

    def diffusers_kwargs(self) -> dict:
        n = len(self.block_out_channels)
        return dict(
            in_channels=MATERIAL_CHANNELS,
            out_channels=MATERIAL_CHANNELS,
            latent_channels=LATENT_CHANNELS,
            down_block_types=("DownEncoderBlock2D",) * n,
            up_block_types=("UpDecoderBlock2D",) * n,
            block_out_channels=self.block_out_channels,
            layers_per_block=self.layers_per_block,
            norm_num_groups=self.norm_num_groups,
        )


@dataclass(frozen=True)
class UNetConfig:
    block_out_channels: tuple[int, ...]
    layers_per_block: int
    cross_attention_dim: int
    attention_head_dim: int
    norm_num_groups: int
    #: Which blocks (from the top) have cross-attention; the deepest is a plain block in SD.
    attention: tuple[bool, ...]
    sample_size: int  # latent size at training (patch size p of Sec. 5)

    def diffusers_kwargs(self) -> dict:
        down = tuple("CrossAttnDownBlock2D" if a else "DownBlock2D" for a in self.attention)
        up = tuple("CrossAttnUpBlock2D" if a else "UpBlock2D" for a in reversed(self.attention))
        return dict(
            sample_size=self.sample_size,
            in_channels=LATENT_CHANNELS,
            out_channels=LATENT_CHANNELS,
            down_block_types=down,
            up_block_types=up,
            block_out_channels=self.block_out_channels,
            layers_per_block=self.layers_per_block,
            cross_attention_dim=self.cross_attention_dim,
            attention_head_dim=self.attention_head_dim,
            norm_num_groups=self.norm_num_groups,
        )


@dataclass(frozen=True)
class ControlNetConfig:
    #: Channels of the conditioning encoder E_c (each step after the first halves the size).
    conditioning_channels: tuple[int, ...]


@dataclass(frozen=True)
class EncoderConfig:
    """The global condition tau (Sec. 4.3.1): an image embedding of ``embed_dim`` turned into
    ``num_tokens`` cross-attention tokens."""

    kind: str  # "small" (trained with the model) or "openclip" (a local checkpoint)
    embed_dim: int
    num_tokens: int
    widths: tuple[int, ...] = (16, 32, 64)  # the small CNN's stages
    image_size: int = 128  # the photo is resized to this before encoding
    openclip_arch: str | None = None


@dataclass(frozen=True)
class PriorConfig:
    """Text embedding -> image embedding (DALL-E 2's prior, here a residual MLP regressor)."""

    text_dim: int
    hidden: int
    layers: int


@dataclass(frozen=True)
class LevelsConfig:
    """Photo -> its material's latent channel means (controlmat's, not the paper's): a
    residual MLP over the global condition's image embedding and the photo's statistics.
    Not part of a preset: the head is an optional component with its own config.json."""

    hidden: int = 256
    layers: int = 2


@dataclass(frozen=True)
class Preset:
    name: str
    vae: VAEConfig
    unet: UNetConfig
    controlnet: ControlNetConfig
    encoder: EncoderConfig
    prior: PriorConfig
    notes: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def patch_pixels(self) -> int:
        """The training resolution in pixels (latent sample size x 8)."""
        return self.unet.sample_size * DOWNSAMPLE

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Preset:
        """The inverse of :meth:`to_dict` (JSON lists back to tuples)."""
        def make(kind, sub: dict):
            return kind(**{k: tuple(v) if isinstance(v, list) else v for k, v in sub.items()})

        return cls(name=d["name"], vae=make(VAEConfig, d["vae"]), unet=make(UNetConfig, d["unet"]),
                   controlnet=make(ControlNetConfig, d["controlnet"]), encoder=make(EncoderConfig, d["encoder"]),
                   prior=make(PriorConfig, d["prior"]), notes=d.get("notes", ""), extra=dict(d.get("extra", {})))


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        vae=VAEConfig(block_out_channels=(8, 8, 16, 16), layers_per_block=1, norm_num_groups=4),
        unet=UNetConfig(block_out_channels=(16, 32), layers_per_block=1, cross_attention_dim=16,
                        attention_head_dim=8, norm_num_groups=4, attention=(True, False),
                        sample_size=8),
        controlnet=ControlNetConfig(conditioning_channels=(8, 8, 16, 16)),
        encoder=EncoderConfig(kind="small", embed_dim=16, num_tokens=2, widths=(8, 16), image_size=32),
        prior=PriorConfig(text_dim=384, hidden=32, layers=1),
        notes="for tests",
    ),
    "small": Preset(
        name="small",
        # Measured (docs/benchmarks.md, "Training cost"): a VAE step at 128 px costs 2.4 s with
        # 32 full-resolution channels and 0.95 s with 16; the U-Net and ControlNet cost less
        # per pixel at 128 px than at 256, so the CPU model trains on 128-px crops (p = 16).
        # Two normalisation groups (8 in the first VAE): with 16 channels at full
        # resolution, 8 groups are pairs of channels, which GroupNorm reduces to one sign per
        # group on a flat feature map. Fresh VAEs trained 250 steps on flat colours
        # (bench/studies/vae_norm.py): mean colour error 0.56 with 8 groups (no colour at all), 0.43
        # with 2, 0.30 with 1; the first VAE, with 8, turned flat reds and blues grey. (From the
        # first VAE's weights, which found ways round it, 2 and 8 learnt alike: 0.31, 0.32.)
        # The shipped bundle carries its own configs, so this changes only new training.
        vae=VAEConfig(block_out_channels=(16, 32, 64, 128), layers_per_block=1, norm_num_groups=2),
        unet=UNetConfig(block_out_channels=(48, 96, 192), layers_per_block=1, cross_attention_dim=192,
                        attention_head_dim=32, norm_num_groups=16, attention=(False, True, True),
                        sample_size=16),
        controlnet=ControlNetConfig(conditioning_channels=(16, 32, 64, 96)),
        encoder=EncoderConfig(kind="small", embed_dim=192, num_tokens=4, widths=(32, 64, 128, 192),
                              image_size=128),
        prior=PriorConfig(text_dim=384, hidden=256, layers=3),
        notes="the shipped CPU model, trained on 2 CPU cores on 128-px crops",
    ),
    "paper": Preset(
        name="paper",
        vae=VAEConfig(block_out_channels=(128, 256, 512, 512), layers_per_block=2, norm_num_groups=32),
        unet=UNetConfig(block_out_channels=(320, 640, 1280, 1280), layers_per_block=2,
                        cross_attention_dim=768, attention_head_dim=8, norm_num_groups=32,
                        attention=(True, True, True, False), sample_size=64),
        controlnet=ControlNetConfig(conditioning_channels=(16, 32, 96, 256)),
        encoder=EncoderConfig(kind="openclip", embed_dim=768, num_tokens=1, image_size=224,
                              openclip_arch="ViT-L-14"),
        prior=PriorConfig(text_dim=768, hidden=2048, layers=6),
        notes="the paper's scale; needs GPUs to train",
    ),
}


def get_preset(name: str) -> Preset:
    from controlmat.errors import InputError

    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
