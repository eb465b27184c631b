import math

import pytest
import torch

from controlmat.render import brdf


@pytest.mark.parametrize("roughness", [0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0])
def test_ggx_distribution_integrates_to_one(roughness):
    # integral over the hemisphere of D(h) (n.h) d omega = 2 pi * integral_0^1 D(mu) mu d mu,
    # on a grid in s = 1 - mu that is logarithmic near mu = 1, where D peaks.
    alpha = brdf.roughness_to_alpha(torch.tensor(roughness, dtype=torch.float64))
    s = torch.logspace(-14, 0, 200001, dtype=torch.float64)
    mu = 1 - s
    f = brdf.ggx_d(mu, alpha) * mu * s  # d mu = s d(ln s)
    integral = 2 * math.pi * torch.trapezoid(f, torch.log(s))
    assert float(integral) == pytest.approx(1.0, rel=0.005)


def test_schlick_limits():
    f0 = torch.tensor([0.04, 0.5, 1.0]).view(3, 1, 1)
    assert torch.allclose(brdf.schlick_fresnel(f0, torch.ones(1, 1, 1)), f0)
    assert torch.allclose(brdf.schlick_fresnel(f0, torch.zeros(1, 1, 1)), torch.ones(3, 1, 1))


def test_metallic_workflow():
    base = torch.tensor([0.8, 0.2, 0.1]).view(3, 1, 1)
    assert torch.allclose(brdf.specular_f0(base, torch.zeros(1, 1, 1)), torch.full((3, 1, 1), 0.04))
    assert torch.allclose(brdf.specular_f0(base, torch.ones(1, 1, 1)), base)
    assert torch.allclose(brdf.diffuse_albedo(base, torch.ones(1, 1, 1)), torch.zeros(3, 1, 1))


def test_visibility_matches_separable_limit_and_reciprocity():
    a = torch.tensor(0.3, dtype=torch.float64)
    nv, nl = torch.tensor(0.7, dtype=torch.float64), torch.tensor(0.4, dtype=torch.float64)
    assert float(brdf.smith_ggx_visibility(nv, nl, a)) == pytest.approx(
        float(brdf.smith_ggx_visibility(nl, nv, a)))
    # At normal incidence both ways, G2 = 1, so V = 1 / (4 n.l n.v) = 1/4.
    one = torch.tensor(1.0, dtype=torch.float64)
    assert float(brdf.smith_ggx_visibility(one, one, a)) == pytest.approx(0.25)


def test_cook_torrance_matches_a_naive_float64_reference():
    g = torch.Generator().manual_seed(0)

    def unit(*shape):
        v = torch.randn(*shape, generator=g, dtype=torch.float64)
        v[2] = v[2].abs() + 0.2
        return v / v.norm(dim=0, keepdim=True)

    n, v, l = unit(3, 4, 5), unit(3, 4, 5), unit(3, 4, 5)  # noqa: E741
    base = torch.rand(3, 4, 5, generator=g, dtype=torch.float64)
    rough = torch.rand(1, 4, 5, generator=g, dtype=torch.float64) * 0.9 + 0.1
    metal = torch.rand(1, 4, 5, generator=g, dtype=torch.float64)
    out = brdf.metallic_roughness(n, v, l, base, rough, metal)
    for i in range(4):
        for j in range(5):
            nn, vv, ll = n[:, i, j], v[:, i, j], l[:, i, j]
            a = float(rough[0, i, j]) ** 2
            m = float(metal[0, i, j])
            hh = (vv + ll) / (vv + ll).norm()
            nh, nl, nv, vh = float(nn @ hh), float(nn @ ll), float(nn @ vv), float(vv @ hh)
            d = a * a / (math.pi * (nh * nh * (a * a - 1) + 1) ** 2)
            lam_v = nl * math.sqrt(nv * nv * (1 - a * a) + a * a)
            lam_l = nv * math.sqrt(nl * nl * (1 - a * a) + a * a)
            vis = 0.5 / (lam_v + lam_l)
            for c in range(3):
                b = float(base[c, i, j])
                f0 = 0.04 * (1 - m) + b * m
                fr = f0 + (1 - f0) * (1 - vh) ** 5
                expected = (d * vis * fr + b * (1 - m) / math.pi) * nl if (nl > 0 and nv > 0) else 0.0
                assert float(out[c, i, j]) == pytest.approx(expected, rel=1e-9, abs=1e-12)
