"""The ControlNet of Sec. 4.3.2: a trainable copy of MatGen's encoder and middle block, joined
to it by zero-initialised convolutions, whose spatial condition is the photo's RGB plus the
inpainting mask (4 channels) brought to latent size by a small convolutional encoder E_c.

Built with diffusers' typed ``ControlNetModel.from_unet`` (weights copied from the U-Net,
zero convolutions at the outputs), so at initialisation it leaves MatGen's output unchanged.
E_c is diffusers' conditioning embedding: a convolution into the first width, then per
further width a convolution and a stride-2 convolution (three halvings: pixels -> latent),
and a zero-initialised convolution out.
"""

from __future__ import annotations

import torch
from diffusers import ControlNetModel, UNet2DConditionModel

from controlmat.models.presets import CONDITION_CHANNELS, Preset


def build_controlnet(unet: UNet2DConditionModel, preset: Preset) -> ControlNetModel:
    """A ControlNet initialised from ``unet`` (Sec. 4.3.2)."""
    return ControlNetModel.from_unet(
        unet,
        conditioning_embedding_out_channels=preset.controlnet.conditioning_channels,
        load_weights_from_unet=True,
        conditioning_channels=CONDITION_CHANNELS,
    )


def predict_noise(
    unet: UNet2DConditionModel,
    controlnet: ControlNetModel | None,
    latent: torch.Tensor,
    timestep: torch.Tensor,
    tokens: torch.Tensor,
    condition: torch.Tensor | None = None,
    *,
    control_scale: float = 1.0,
) -> torch.Tensor:
    """MatGen's output (the predicted noise, or v for a v-prediction model: bundle.json
    "diffusion"), guided by the ControlNet when ``condition`` is given.

    ``latent`` (B, 14, h, w); ``tokens`` (B, K, D) global condition; ``condition``
    (B, 4, 8h, 8w): photo RGB in [-1, 1] times (1 - mask), and the mask in [0, 1].
    """
    down = mid = None
    if controlnet is not None and condition is not None:
        down, mid = controlnet(latent, timestep, encoder_hidden_states=tokens,
                               controlnet_cond=condition, conditioning_scale=control_scale,
                               return_dict=False)
    return unet(latent, timestep, encoder_hidden_states=tokens,
                down_block_additional_residuals=down, mid_block_additional_residual=mid,
                return_dict=False)[0]
