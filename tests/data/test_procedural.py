"""Procedural materials: periodic by construction, consistent maps, captions, parameters."""

import pytest
import torch

from controlmat.data.procedural import noise as N
from controlmat.data.procedural import patterns as P
from controlmat.data.procedural.recipes import ALL_CATEGORIES, make


def shifted_grid(dy: float, dx: float):
    real = N.grid

    def grid(h, w):
        y, x = real(h, w)
        return y + dy, x + dx

    return grid


@pytest.mark.parametrize("category", ALL_CATEGORIES)
def test_every_category_is_periodic(category, monkeypatch):
    """Exact periodicity: evaluating the generator one whole period away (coordinates
    shifted by integers) gives the same material. A seam at the tile border would differ."""
    size = 64
    ref, _, _ = make(category, size, torch.Generator().manual_seed(3))
    monkeypatch.setattr(N, "grid", shifted_grid(1.0, -2.0))
    monkeypatch.setattr(P, "grid", shifted_grid(1.0, -2.0))
    moved, _, _ = make(category, size, torch.Generator().manual_seed(3))
    for name, value in ref.maps().items():
        close = (value - getattr(moved, name)).abs() < 1e-3
        # floor() at a coordinate within rounding of an integer may flip in a few pixels
        assert float(close.float().mean()) > 0.999, (category, name, float(close.float().mean()))


@pytest.mark.parametrize("category", ALL_CATEGORIES)
def test_category_samples_are_complete_and_varied(category):
    a, cap_a, params_a = make(category, 64, torch.Generator().manual_seed(0))
    b, cap_b, params_b = make(category, 64, torch.Generator().manual_seed(1))
    assert len(params_a) >= 8, params_a
    assert isinstance(cap_a, str) and len(cap_a) > 5
    assert a.meta["category"] == category and a.meta["caption"] == cap_a
    x = a.to_tensor()
    assert x.shape == (9, 64, 64) and torch.isfinite(x).all() and x.min() >= -1 and x.max() <= 1
    assert not torch.equal(a.basecolor, b.basecolor)
    assert float(a.height.std()) > 0 and float(a.normal[:2].abs().mean()) > 0
    c, _, params_c = make(category, 64, torch.Generator().manual_seed(0))
    assert torch.equal(a.basecolor, c.basecolor) and params_a == params_c  # seeded


def test_structure_ties_the_maps_together():
    # mortar is rougher and lower than brick; rust is not metallic, bare metal is
    torch.manual_seed(0)
    for seed in range(4):
        m, _, p = make("brick", 128, torch.Generator().manual_seed(seed))
        low = m.height < m.height.median()
        assert float(m.roughness[low].mean()) > float(m.roughness[~low].mean())
    for seed in range(12):
        m, _, p = make("metal", 64, torch.Generator().manual_seed(seed))
        if p["finish"] == "rusty":
            rusty = m.roughness > 0.8
            if rusty.any() and (~rusty).any():
                assert float(m.metallic[rusty].mean()) < float(m.metallic[~rusty].mean())
            break
    else:
        pytest.fail("no rusty metal in 12 seeds")


def test_worley_and_noise_ranges():
    g = torch.Generator().manual_seed(0)
    f1, f2, cid = N.worley(32, 4, g)
    assert (f2 >= f1).all() and cid.min() >= 0 and cid.max() < 16
    n = N.fbm(32, 2, 4, generator=g)
    assert n.min() >= 0 and n.max() <= 1


@pytest.mark.parametrize(("rows", "offset"), [(6, 0.5), (6, 1 / 3), (4, 0.0)])
def test_brick_ids_are_periodic(rows, offset):
    """The same brick keeps its id one period away (else per-brick colours make a seam)."""
    y, x = N.grid(64, 64)
    a = P.bricks(64, 64, rows, 5, offset, coords=(y, x))
    b = P.bricks(64, 64, rows, 5, offset, coords=(y + 1, x - 2))
    assert torch.equal(a["cell"], b["cell"])


@pytest.mark.parametrize("ratio", [2, 3])
def test_herringbone_is_periodic_and_made_of_1_by_ratio_bricks(ratio):
    y, x = N.grid(96, 96)
    a = P.herringbone(96, 96, 2, ratio, coords=(y, x))
    b = P.herringbone(96, 96, 2, ratio, coords=(y - 1, x + 2))
    assert torch.equal(a["cell"], b["cell"]) and torch.allclose(a["edge"], b["edge"], atol=1e-6)
    n = 2 * ratio * 2  # cells per side
    centres = ((torch.arange(n) + 0.5) / n).double()
    cy, cx = torch.meshgrid(centres, centres, indexing="ij")
    lay = P.herringbone(n, n, 2, ratio, coords=(cy, cx))
    ids, counts = lay["cell"].unique(return_counts=True)
    assert torch.all(counts == ratio)  # every brick covers `ratio` cells
    for i in ids:
        rows, cols = torch.nonzero(lay["cell"] == i, as_tuple=True)
        horizontal = bool(lay["horizontal"][rows[0], cols[0]])
        along = cols if horizontal else rows
        assert len(set((rows if horizontal else cols).tolist())) == 1  # one row (or column)
        cells = set(along.tolist())
        assert any(cells == {(s + i) % n for i in range(ratio)} for s in range(n))  # contiguous (wrapping)


@pytest.mark.parametrize(("category", "key"), [("tiles", "shape"), ("wood_planks", "layout")])
def test_herringbone_recipes_are_periodic(category, key, monkeypatch):
    seed = next(s for s in range(64) if make(category, 16, torch.Generator().manual_seed(s))[2][key] == "herringbone")
    ref, _, _ = make(category, 64, torch.Generator().manual_seed(seed))
    monkeypatch.setattr(N, "grid", shifted_grid(1.0, -2.0))
    monkeypatch.setattr(P, "grid", shifted_grid(1.0, -2.0))
    moved, _, _ = make(category, 64, torch.Generator().manual_seed(seed))
    for name, value in ref.maps().items():
        assert float(((value - getattr(moved, name)).abs() < 1e-3).float().mean()) > 0.999, name


def test_the_rock_has_large_irregular_relief():
    """The rock recipe's reason to be: relief at the scale of the texture, not grain. Its
    slopes survive averaging the normals over 8-px cells (as the latent grid does) as the
    fine-grained recipes' do not, are at least as steep there as the masonry's, and do not
    repeat inside the tile (the height half a tile away is unrelated), unlike bricks."""
    import torch.nn.functional as F

    def slope(n: torch.Tensor) -> float:
        return float((n[:2].norm(dim=0) / n[2]).mean())

    def coarse(m) -> float:
        return slope(F.avg_pool2d(m.normal[None], 8)[0])

    def half_shift_corr(h: torch.Tensor) -> float:
        a = h - h.mean()
        b = torch.roll(a, (h.shape[-2] // 2, h.shape[-1] // 2), dims=(-2, -1))
        return float((a * b).sum() / (a * a).sum())

    def mean(xs) -> float:
        xs = list(xs)
        return sum(xs) / len(xs)

    def draws(c: str, n: int) -> list:
        return [make(c, 128, torch.Generator().manual_seed(k))[0] for k in range(n)]

    rocks = draws("rock", 6)
    walls = [m for c in ("brick", "stone_wall", "paving") for m in draws(c, 3)]
    grain = [m for c in ("fabric", "leather", "concrete") for m in draws(c, 3)]
    assert min(coarse(m) for m in rocks) > 0.05
    assert mean(map(coarse, rocks)) >= mean(map(coarse, walls))
    assert mean(coarse(m) / slope(m.normal) for m in rocks) > 2 * mean(coarse(m) / slope(m.normal) for m in grain)
    assert max(abs(half_shift_corr(m.height)) for m in rocks) < 0.5
    assert len({m.meta["caption"] for m in rocks}) > 2
