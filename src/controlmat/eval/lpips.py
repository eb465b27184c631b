"""LPIPS (Zhang et al. 2018), the perceptual distance of the paper's Table 2, with the
AlexNet backbone, loaded from a local safetensors file (nothing is downloaded or unpickled).

The file holds the AlexNet feature layers under ``features.{0,3,6,8,10}.{weight,bias}``
(torchvision's layout) and the linear heads under ``lin{0..4}.weight`` (or the ``lpips``
package's ``lin{k}.model.1.weight``); converting the published weights to that layout is
one ``safetensors.torch.save_file`` call on the user's side.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from controlmat.errors import InputError

#: AlexNet conv layers: (in, out, kernel, stride, padding), and a max-pool before layers 2, 3.
ALEXNET = ((3, 64, 11, 4, 2), (64, 192, 5, 1, 2), (192, 384, 3, 1, 1), (384, 256, 3, 1, 1), (256, 256, 3, 1, 1))
TORCHVISION_INDEX = (0, 3, 6, 8, 10)
#: The input normalisation of LPIPS (its "ScalingLayer").
SHIFT = (-0.030, -0.088, -0.188)
SCALE = (0.458, 0.448, 0.450)


class LPIPS(nn.Module):
    """LPIPS distance of images (B, 3, H, W) in [0, 1]; returns (B,)."""

    def __init__(self):
        super().__init__()
        self.convs = nn.ModuleList(nn.Conv2d(i, o, k, s, p) for i, o, k, s, p in ALEXNET)
        self.lins = nn.ModuleList(nn.Conv2d(o, 1, 1, bias=False) for _, o, *_ in ALEXNET)
        self.register_buffer("shift", torch.tensor(SHIFT).view(1, 3, 1, 1))
        self.register_buffer("scale", torch.tensor(SCALE).view(1, 3, 1, 1))

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        h = ((x * 2 - 1) - self.shift) / self.scale
        out = []
        for i, conv in enumerate(self.convs):
            if i in (1, 2):
                h = F.max_pool2d(h, 3, 2)
            h = F.relu(conv(h))
            out.append(h)
        return out

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        d = a.new_zeros(a.shape[0])
        for fa, fb, lin in zip(self.features(a), self.features(b), self.lins, strict=True):
            na = fa / (fa.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            nb = fb / (fb.pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
            d = d + lin((na - nb) ** 2).mean(dim=(1, 2, 3))
        return d

    @classmethod
    def from_file(cls, path: str | Path) -> LPIPS:
        from controlmat.models.encoders import load_safetensors

        state = load_safetensors(path)
        net = cls()
        mapped = {}
        for j, idx in enumerate(TORCHVISION_INDEX):
            for p in ("weight", "bias"):
                for key in (f"features.{idx}.{p}", f"net.slice{j + 1}.{idx}.{p}", f"convs.{j}.{p}"):
                    if key in state:
                        mapped[f"convs.{j}.{p}"] = state[key]
            for key in (f"lin{j}.weight", f"lin{j}.model.1.weight", f"lins.{j}.weight"):
                if key in state:
                    mapped[f"lins.{j}.weight"] = state[key]
        missing = [k for k in net.state_dict() if k not in mapped and k not in ("shift", "scale")]
        if missing:
            raise InputError(f"{path}: not LPIPS (AlexNet) weights; missing {', '.join(missing[:4])}")
        try:
            net.load_state_dict(mapped, strict=False)
        except RuntimeError as e:
            raise InputError(f"{path}: LPIPS weights of the wrong shape ({str(e).splitlines()[0]})") from None
        return net.float().eval()
