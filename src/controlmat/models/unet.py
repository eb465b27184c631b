"""MatGen (Sec. 4.2): a time-conditional U-Net over the 14-channel latent with cross-attention
to the global-condition tokens; diffusers' UNet2DConditionModel configured by a preset."""

from __future__ import annotations

from diffusers import UNet2DConditionModel

from controlmat.models.presets import Preset


def build_unet(preset: Preset) -> UNet2DConditionModel:
    """A randomly initialised MatGen U-Net of the preset's size (eps-prediction)."""
    return UNet2DConditionModel(**preset.unet.diffusers_kwargs())
