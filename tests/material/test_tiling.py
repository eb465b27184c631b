"""The offset fill and the seam mend (material.tiling): the image or material made to tile
keeps its interior to the pixel, wraps without a step, and keeps the band's detail as sharp
as the rest."""

from __future__ import annotations

import pytest
import torch

from controlmat.material.maps import MaterialMaps
from controlmat.material.seams import band_sharpness, seam_score
from controlmat.material.tiling import (
    FEATHER,
    _min_cut,
    mend_seams,
    offset_fill,
    offset_fill_maps,
    quiet_cut,
    quiet_cut_maps,
)


def _gradient_noise(seed: int = 0, h: int = 96, w: int = 128) -> torch.Tensor:
    """Noise on a strong gradient: its own tiling seam is large."""
    g = torch.Generator().manual_seed(seed)
    ramp = torch.linspace(0, 1, w)[None, None, :] * 0.5 + torch.linspace(0, 1, h)[None, :, None] * 0.3
    return (0.1 * torch.rand(3, h, w, generator=g) + ramp).clamp(0, 1)


def test_the_interior_is_the_image_and_the_result_tiles():
    x = _gradient_noise()
    y = offset_fill(x, 1 / 16)
    assert y.shape == x.shape and y.dtype == x.dtype
    by, bx = 6, 8  # 1/16 of 96 and 128
    torch.testing.assert_close(y[:, by:-by, bx:-bx], x[:, by:-by, bx:-bx], atol=1e-6, rtol=0)
    assert seam_score(x) > 3
    assert seam_score(y) < 1.2  # the step across the wrap is an ordinary neighbour step
    assert y.min() >= 0 and y.max() <= 1


def test_the_band_keeps_its_detail():
    # a stationary texture: a plain cross-fade of two would halve the band's variance
    # where they meet; the fill keeps the band as sharp as the inside
    g = torch.Generator().manual_seed(1)
    x = torch.rand(1, 128, 128, generator=g)
    y = offset_fill(x, 1 / 8, lo=None, hi=None)
    assert band_sharpness(y, 1 / 8) == pytest.approx(1.0, abs=0.12)
    plain = x.clone()  # the same fill without the contrast kept, for contrast
    w = (torch.minimum(torch.arange(128), 127 - torch.arange(128)).float() / 16).clamp(0, 1)
    plain = w * plain + (1 - w) * plain.roll(64, -1)
    assert band_sharpness(plain, 1 / 8) < 0.9


def test_an_image_that_tiles_already_stays_itself():
    # rolled by a whole period, a periodic image is itself, and the fill (which keeps the
    # contrast of one texture mixed with itself as it is) changes nothing
    g = torch.Generator().manual_seed(2)
    x = torch.rand(3, 8, 8, generator=g).repeat(1, 8, 8)  # 64 x 64, period 8
    torch.testing.assert_close(offset_fill(x, cut=(32, 24)), x, atol=1e-5, rtol=0)


def test_the_cut_avoids_an_edge_in_the_middle():
    # tiles whose grout lines run through the middle: rolled by half, the wrap would step
    # as hard as a grout line; the cut picks a quiet line beside it
    g = torch.Generator().manual_seed(3)
    x = 0.5 + 0.05 * torch.rand(1, 128, 128, generator=g)
    x[:, :, 64] = 0.0
    x[:, 64, :] = 0.0
    cy, cx = quiet_cut(x)  # a cut at 64 or 65 puts the line's step on the wrap
    assert cy not in (64, 65) and cx not in (64, 65) and abs(cx - 64) < 20
    assert seam_score(offset_fill(x)) < 1.1 < seam_score(offset_fill(x, cut=(64, 64)))


def test_a_material_is_filled_map_by_map_with_unit_normals():
    g = torch.Generator().manual_seed(4)
    maps = MaterialMaps.from_tensor(torch.rand(9, 64, 96, generator=g) * 2 - 1)
    tiled = offset_fill_maps(maps)
    assert tiled.shape == maps.shape
    torch.testing.assert_close(tiled.normal.norm(dim=0), torch.ones(64, 96), atol=1e-5, rtol=0)
    torch.testing.assert_close(tiled.roughness[:, 8:-8, 8:-8], maps.roughness[:, 8:-8, 8:-8])
    for name in ("basecolor", "height", "roughness"):
        t = getattr(tiled, name)
        assert 0 <= float(t.min()) and float(t.max()) <= 1
        assert seam_score(t) < 1.2


def test_too_small_an_image_is_refused():
    with pytest.raises(ValueError, match="too small"):
        offset_fill(torch.rand(3, 8, 8), 1 / 3)


def _reference_fill(x: torch.Tensor, bands: tuple[int, int], cut: tuple[int, int]) -> torch.Tensor:
    """The fill computed over the whole image, as the module describes it."""
    from controlmat.material.tiling import MAX_GAIN, _local_mean

    def fade(x, dim, c):
        n, band = x.shape[dim], bands[dim]
        other = x.roll(n - c, dims=dim)
        i = torch.arange(n)
        w = (torch.minimum(i, n - 1 - i).float() / band).clamp(0, 1)
        w = w.view(-1, 1) if dim == -2 else w.view(1, -1)
        r = max(1, band // 2)

        def local(t):
            return _local_mean(_local_mean(t, r, -1), r, -2)

        mx, mo = local(x), local(other)
        dx, do = x - mx, other - mo
        sx, so = local(dx * dx).clamp_min(0).sqrt(), local(do * do).clamp_min(0).sqrt()
        got = (w**2 * sx**2 + (1 - w) ** 2 * so**2 + 2 * w * (1 - w) * local(dx * do)).clamp_min(0).sqrt()
        gain = ((w * sx + (1 - w) * so) / got.clamp_min(1e-6)).clamp(1.0, MAX_GAIN)
        return w * mx + (1 - w) * mo + (w * dx + (1 - w) * do) * gain

    return fade(fade(x, -1, cut[1]), -2, cut[0])  # bands: (rows, columns), indexed by dim -2, -1


def test_the_strips_give_what_the_whole_image_gives():
    g = torch.Generator().manual_seed(6)
    x = torch.rand(3, 80, 112, generator=g)
    got = offset_fill(x, 1 / 16, lo=None, hi=None, cut=(37, 50))
    torch.testing.assert_close(got, _reference_fill(x, (5, 7), (37, 50)), atol=1e-5, rtol=1e-5)


def _noise_material(seed: int = 7, h: int = 96, w: int = 128) -> MaterialMaps:
    """A stationary noise material on strong gradients: it does not tile."""
    g = torch.Generator().manual_seed(seed)
    ramp = torch.linspace(0, 1, w)[None, None, :] * 0.35 + torch.linspace(0, 1, h)[None, :, None] * 0.25
    x = torch.rand(9, h, w, generator=g) * 0.4 + ramp  # in [0, 1]: nothing clamped
    return MaterialMaps.from_tensor(x * 2 - 1)


def test_the_min_cut_follows_the_cheapest_path():
    # a valley that wanders by one column a row: the path follows it exactly
    h, b = 12, 8
    valley = torch.tensor([3, 4, 5, 5, 4, 3, 2, 2, 3, 4, 5, 6])
    cost = torch.ones(h, b)
    cost[torch.arange(h), valley] = 0.0
    torch.testing.assert_close(_min_cut(cost), valley)
    # a valley that jumps two columns cannot be followed in one row: the path moves by at most 1
    cost = torch.rand(40, 10, generator=torch.Generator().manual_seed(0))
    path = _min_cut(cost)
    assert (path[1:] - path[:-1]).abs().max() <= 1
    # and it is the cheapest such path (brute force over all 3-row paths of a small cost)
    small = torch.rand(3, 4, generator=torch.Generator().manual_seed(1))
    best = min(float(small[0, a] + small[1, b] + small[2, c]) for a in range(4) for b in range(4) for c in range(4)
               if abs(a - b) <= 1 and abs(b - c) <= 1)
    got = _min_cut(small)
    assert float(small[torch.arange(3), got].sum()) == pytest.approx(best)


def test_the_mend_keeps_the_inside_and_makes_the_material_tile():
    m = _noise_material()
    mended = mend_seams(m)
    by, bx = 6, 8  # 1/16 of 96 and 128
    inside = (slice(None), slice(by, -by), slice(bx, -bx))
    for name in ("basecolor", "height", "roughness", "metallic"):
        torch.testing.assert_close(getattr(mended, name)[inside], getattr(m, name)[inside], atol=0, rtol=0)
    torch.testing.assert_close(mended.normal[inside], m.normal[inside], atol=1e-6, rtol=0)
    torch.testing.assert_close(mended.normal.norm(dim=0), torch.ones(96, 128), atol=1e-5, rtol=0)
    for name in ("basecolor", "normal", "height"):
        assert seam_score(getattr(m, name)) > 2
        assert seam_score(getattr(mended, name)) < 1.1
        # every band pixel is one of the material's own, but for the feathered lines: the
        # band holds as much detail as the inside (a cross-fade of two noises would lose some)
        assert band_sharpness(getattr(mended, name)) == pytest.approx(1.0, abs=0.15)
    assert FEATHER <= 2


def _smooth_material(seed: int, h: int = 128, w: int = 160) -> MaterialMaps:
    """Noise smooth over 16 pixels with a little fine grain (a capture upscaled from a
    smaller photo): neighbours differ little and lines far apart a lot, so a band mixed
    differently at the two ends of the other axis steps at the border."""
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 9, h // 16, w // 16, generator=g)
    x = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bicubic", align_corners=False)[0]
    return MaterialMaps.from_tensor((x + 0.02 * torch.rand(9, h, w, generator=g)).clamp(0, 1) * 2 - 1)


def test_the_mends_cuts_meet_themselves_across_the_wrap():
    # each pass's path switches at the same line at both ends of the band (the cut is a
    # closed path on the torus), so the other pass's border sees the same mix on its two
    # sides and steps as the material does; a path that ends elsewhere than it started
    # draws a step at the border of every line of the band between the two
    # (seeds 1-4 stepped 1.19-1.50x an ordinary neighbour at some border when they did not)
    for seed in range(1, 5):
        mended = mend_seams(_smooth_material(seed))
        for name in ("basecolor", "normal", "height"):
            t = getattr(mended, name)
            for dim in (-1, -2):
                border = (t.select(dim, 0) - t.select(dim, -1)).abs().mean()
                inner = (t.narrow(dim, 1, t.shape[dim] - 1) - t.narrow(dim, 0, t.shape[dim] - 1)).abs().mean()
                assert border < 1.1 * inner, (seed, name, dim, float(border / inner))


def test_the_cyclic_min_cut_ends_where_it_starts_and_is_the_cheapest_such_path():
    cost = torch.rand(5, 4, generator=torch.Generator().manual_seed(2))
    got = _min_cut(cost, cyclic=True)
    assert got[0] == got[-1] and (got[1:] - got[:-1]).abs().max() <= 1
    import itertools

    best = min(float(cost[torch.arange(5), torch.tensor(p)].sum()) for p in itertools.product(range(4), repeat=5)
               if p[0] == p[-1] and all(abs(a - b) <= 1 for a, b in itertools.pairwise(p)))
    assert float(cost[torch.arange(5), got].sum()) == pytest.approx(best)
    # columns the cost forbids (inf) are never a start
    cost[:, :2] = float("inf")
    assert (_min_cut(cost, cyclic=True) >= 2).all()


def test_the_mend_takes_the_band_from_the_material_itself():
    # away from the feathered lines each pixel of the band is either the material's own
    # or the one the roll brings there
    m = _noise_material(seed=8)
    cy, cx = quiet_cut_maps(m)
    cols = mend_seams(m, 1 / 16)  # columns first: look at the rows inside the row band
    x, h = m.basecolor, cols.basecolor
    rows = slice(12, 84)  # clear of the row band (6 rows) and of the rows the roll brings
    own = (h[:, rows, :8] - x[:, rows, :8]).abs().amax(0)
    rolled = (h[:, rows, :8] - x.roll(-cx, -1)[:, rows, :8]).abs().amax(0)
    exact = (own < 1e-6) | (rolled < 1e-6)
    assert exact.float().mean() > 0.6  # the rest are the feathered lines either side of the path
    assert (rolled[:, 0] < 1e-6).all()  # the border line is the rolled one: it meets line cx - 1 across the wrap


def test_the_mend_cuts_at_a_line_quiet_in_every_map():
    # the height has a ridge through the middle that the basecolor does not show: a cut
    # chosen on the basecolor alone could put it on the wrap
    import dataclasses

    m = MaterialMaps.from_tensor(torch.rand(9, 128, 128, generator=torch.Generator().manual_seed(9)) * 0.1 - 0.5)
    height = m.height.clone()
    height[:, 62:66, :] = 1.0
    m = dataclasses.replace(m, height=height)
    assert quiet_cut(m.basecolor)[0] in range(60, 69)  # the basecolor alone has no reason to avoid it
    cy, _ = quiet_cut_maps(m)
    assert cy not in range(62, 67)
    assert seam_score(mend_seams(m).height) < 1.1


def _object_on_ground(seed: int, n: int = 128, busy: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """(3, n, n) a ground of fine noise with a saturated square in the middle (a sign on a
    plate: flat inside, or ``busy`` with coarser noise, outlined by a dark edge), and the
    (n, n) bool square with its outline."""
    g = torch.Generator().manual_seed(seed)
    x = 0.4 + 0.1 * torch.rand(3, n, n, generator=g)
    obj = torch.zeros(n, n, dtype=torch.bool)
    obj[44:84, 44:84] = True
    x[:, obj] = torch.tensor([0.05, 0.05, 0.05])[:, None]  # the outline
    x[:, 47:81, 47:81] = torch.tensor([0.9, 0.4, 0.05])[:, None, None]
    if busy:
        x[:, 47:81, 47:81] += 0.1 * torch.rand(3, 34, 34, generator=g) - 0.05
    return x, obj


def test_the_photo_cut_keeps_an_object_in_the_middle_off_the_border():
    # the object's flat inside steps less than the ground, so a quiet line nearest the
    # middle would run through it and the offset fill would bring a strip of it to the
    # border band, repeated at every tile border; the cut's line is one typical of the
    # image's colour, on the ground
    x, obj = _object_on_ground(12)
    band = 8  # 1/16 of 128
    for c in quiet_cut(x):
        assert not 44 - band < c < 84 + band, c  # the lines within a band of it (c - 8 .. c + 7) hold none of the object
    filled = offset_fill(obj[None].float(), cut=quiet_cut(x), lo=None, hi=None)[0]
    ring = torch.ones(128, 128, dtype=torch.bool)
    ring[band:-band, band:-band] = False
    assert float(filled[ring].max()) < 0.01


def test_the_mend_keeps_an_object_in_the_middle_off_the_border():
    # the object's edges and print set the whole's mean detail, and a line of that detail
    # runs along them: the mend's cut is a line of a typical band's detail and colour, on
    # the ground, so the band holds none of the object and is as sharp as the material's own
    x, obj = _object_on_ground(13, busy=True)
    m = MaterialMaps.from_tensor(torch.cat([x, x[:2], x[:1], x[1:], x[:1]]) * 2 - 1)
    cy, cx = quiet_cut_maps(m)
    for c in (cy, cx):
        assert not 44 - 8 < c < 84 + 8, c
    mended = mend_seams(m)
    ring = torch.ones(128, 128, dtype=torch.bool)
    ring[8:-8, 8:-8] = False
    assert float(mended.basecolor[0][ring].max()) < 0.6  # the ground's red; the object's is 0.9 or 0.05
    assert float(mended.basecolor[0][ring].min()) > 0.3
    assert band_sharpness(mended.basecolor) > 0.9  # the ground's detail (the object's edges are not the ground's)


def test_the_mend_in_place_gives_the_same_material():
    m = _noise_material(seed=10)
    want = mend_seams(m)
    copy = m.apply(lambda t: t.clone())
    got = mend_seams(copy, inplace=True)
    assert got.basecolor.data_ptr() == copy.basecolor.data_ptr()
    torch.testing.assert_close(got.to_tensor(), want.to_tensor(), atol=0, rtol=0)


def test_too_small_a_material_is_refused():
    with pytest.raises(ValueError, match="too small"):
        mend_seams(_noise_material(h=8, w=8), 1 / 3)
