import tarfile

import pytest
import torch

from controlmat.cli import main
from controlmat.data.augment import flip_horizontal, rot90
from controlmat.data.datasets import ShardDataset, augment_pair
from controlmat.data.photos import HELD_OUT_ENVMAPS, jpeg, synthesize, training_envmaps
from controlmat.data.shards import decode_sample, encode_sample, iter_shard, make_sample, synth
from controlmat.errors import InputError
from controlmat.material.maps import normal_from_height
from controlmat.render.lights import DirectionalLight
from controlmat.render.shading import render
from tests.conftest import random_material


def test_sample_k_depends_only_on_seed_and_k():
    a = make_sample(5, 17, 32)
    b = make_sample(5, 17, 32)
    c = make_sample(5, 18, 32)
    assert torch.equal(a[0].basecolor, b[0].basecolor) and torch.equal(a[1], b[1]) and a[2] == b[2]
    assert not torch.equal(a[1], c[1])


def test_photo_synthesis_ranges_and_metadata():
    m = random_material(size=(32, 32))
    photo, meta = synthesize(m, torch.Generator().manual_seed(0))
    assert photo.shape == (3, 32, 32) and 0 <= float(photo.min()) and float(photo.max()) <= 1
    assert "camera" in meta and "ev" in meta
    q = jpeg(photo, 30)
    assert q.shape == photo.shape and not torch.equal(q, photo)


def test_held_out_envmaps_never_train(shared_data):
    names = {e.name for e in training_envmaps(str(shared_data / "envmaps"))}
    assert names and not (names & set(HELD_OUT_ENVMAPS))


def test_encode_decode_roundtrip():
    m, photo, meta = make_sample(0, 3, 32)
    back, photo2, meta2 = decode_sample(encode_sample(m, photo, meta))
    assert meta2 == meta
    assert torch.allclose(back.basecolor, m.basecolor, atol=0.5 / 255 + 1e-6)
    assert torch.allclose(back.normal, m.normal, atol=1 / 65535 + 1e-6)  # 16-bit normals
    assert torch.allclose(back.height, m.height, atol=0.5 / 65535 + 1e-6)
    assert torch.allclose(photo2, photo, atol=0.5 / 255 + 1e-6)


def test_sharding_is_deterministic_and_resumable(tmp_path):
    synth(tmp_path / "a", count=6, size=32, seed=1, per_shard=2)
    synth(tmp_path / "b", count=6, size=32, seed=1, per_shard=2, shard=(1, 2))  # shard 1 only
    synth(tmp_path / "b", count=6, size=32, seed=1, per_shard=2, shard=(0, 2))  # then 0 and 2
    for j in range(3):
        name = f"shard-{j:06d}.tar"
        sa = list(iter_shard(tmp_path / "a" / name))
        sb = list(iter_shard(tmp_path / "b" / name))
        assert [s["json"] for s in sa] == [s["json"] for s in sb]
        assert [s["photo.png"] for s in sa] == [s["photo.png"] for s in sb]
    before = (tmp_path / "a" / "shard-000000.tar").stat().st_mtime_ns
    assert synth(tmp_path / "a", count=6, size=32, seed=1, per_shard=2) == []  # nothing to redo
    assert (tmp_path / "a" / "shard-000000.tar").stat().st_mtime_ns == before
    with pytest.raises(InputError, match="seed"):
        synth(tmp_path / "a", count=6, size=32, seed=2, per_shard=2)


def test_parallel_jobs_write_the_same_shards_as_one(tmp_path):
    """--jobs N writes the shards in N one-thread worker processes: every shard one process
    writes, each reported once, with the same materials and metadata byte for byte and the
    same photos but for float rounding (a thread count orders the renderer's sums)."""
    seen = []
    one = synth(tmp_path / "one", count=5, size=32, seed=3, per_shard=1)
    many = synth(tmp_path / "many", count=5, size=32, seed=3, per_shard=1, jobs=3,
                 progress=lambda j, seconds: seen.append(j))
    assert [p.name for p in many] == [p.name for p in one] and sorted(seen) == [0, 1, 2, 3, 4]
    for a, b in zip(one, many, strict=True):
        (sa,), (sb,) = list(iter_shard(a)), list(iter_shard(b))
        assert sorted(sa) == sorted(sb)
        assert all(sa[k] == sb[k] for k in sa if not k.startswith("photo"))
        pa, pb = decode_sample(sa)[1], decode_sample(sb)[1]
        assert float((pa - pb).abs().max()) <= 2 / 255 + 1e-6
    with pytest.raises(InputError, match="--jobs"):
        synth(tmp_path / "none", count=2, size=32, jobs=0)


def test_parallel_jobs_end_quietly_under_the_cli(tmp_path, capfd):
    """The CLI turns SIGTERM into an exception, and forked workers inherit that handler; a
    finished pool must let its workers end on their own, not end them by SIGTERM (which
    printed a traceback from every idle worker after each dataset)."""
    assert main(["dataset", "synth", "--out", str(tmp_path / "d"), "--count", "2", "--per-shard", "1",
                 "--size", "32", "--jobs", "2"]) == 0
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Terminated" not in err, err
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["dataset.json", "shard-000000.tar",
                                                                  "shard-000001.tar"]


def test_interrupted_shard_leaves_no_file(tmp_path, monkeypatch):
    import controlmat.data.shards as shards

    calls = {"n": 0}
    real = shards.make_sample

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(shards, "make_sample", flaky)
    with pytest.raises(KeyboardInterrupt):
        synth(tmp_path / "d", count=4, size=32, per_shard=4)
    assert [p.name for p in (tmp_path / "d").iterdir()] == ["dataset.json"]


def test_shard_dataset_splits_and_augments(tmp_path, monkeypatch):
    synth(tmp_path / "s", count=8, size=32, seed=0, per_shard=2)
    ds = ShardDataset(tmp_path / "s", size=24, shuffle_buffer=4, seed=0)
    items = list(ds)
    assert len(items) == 8 and {i["material"].shape for i in items} == {(9, 24, 24)}
    assert len({i["key"] for i in items}) == 8
    # two ranks see disjoint shards that cover the set
    import controlmat.data.datasets as D

    seen = []
    for rank in (0, 1):  # monkeypatch: later tests in this process read one rank of one again
        monkeypatch.setattr(D, "_rank", lambda r=rank: (r, 2))
        seen.append({i["key"] for i in ShardDataset(tmp_path / "s", size=None, seed=0, augment=False)})
    assert not (seen[0] & seen[1]) and len(seen[0] | seen[1]) == 8
    with pytest.raises(InputError, match="no shard"):
        ShardDataset(tmp_path / "nothing")


def test_augmentation_keeps_normals_consistent_with_the_render():
    """Rotating or flipping a material and its photo together must equal rendering the
    rotated/flipped material under the rotated/flipped light."""
    z = torch.rand(1, 16, 16, generator=torch.Generator().manual_seed(0))
    m = random_material(size=(16, 16))
    m.normal = normal_from_height(torch.nn.functional.avg_pool2d(z[None], 3, 1, 1, count_include_pad=False)[0], 0.05)
    light = DirectionalLight((1.0, 0.3, 0.8))
    img = render(m, [light])
    torch.testing.assert_close(torch.rot90(img, 1, dims=(-2, -1)),
                               render(rot90(m, 1), [DirectionalLight((-0.3, 1.0, 0.8))]), atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.flip(img, dims=(-1,)),
                               render(flip_horizontal(m), [DirectionalLight((-1.0, 0.3, 0.8))]), atol=1e-5, rtol=0)
    a, p = augment_pair(m, img, torch.Generator().manual_seed(2), 8)
    assert a.shape == (8, 8) and p.shape == (3, 8, 8)


def test_dataset_cli(tmp_path):
    assert main(["dataset", "synth", "--out", str(tmp_path / "d"), "--count", "2", "--size", "32",
                 "--per-shard", "2", "--quiet"]) == 0
    with tarfile.open(tmp_path / "d" / "shard-000000.tar") as t:
        names = t.getnames()
    assert {f"{0:09d}.basecolor.png", f"{0:09d}.json", f"{0:09d}.photo.png"} <= set(names)
    assert main(["dataset", "preview", str(tmp_path / "d"), "-o", str(tmp_path / "sheet.png"), "--quiet"]) == 0
    assert (tmp_path / "sheet.png").stat().st_size > 0
    assert main(["dataset", "synth", "--out", str(tmp_path / "e"), "--count", "2", "--shard", "3/2"]) == 2


def test_mix_1_draws_its_category_as_before_mixes_existed():
    """Mix 1 (every dataset made before mixes) takes one randint for the category and
    nothing else: the generator ends in the same state, so its samples are unchanged."""
    from controlmat.data.procedural.mixes import draw_category
    from controlmat.data.procedural.recipes import CATEGORIES
    from controlmat.data.shards import sample_generator

    for k in range(20):
        a, b = sample_generator(0, k), sample_generator(0, k)
        assert draw_category(CATEGORIES, a, 1) == CATEGORIES[int(torch.randint(0, len(CATEGORIES), (), generator=b))]
        assert torch.equal(a.get_state(), b.get_state())
    m1, p1, meta1 = make_sample(2, 4, 32, mix=1)
    m0, p0, meta0 = make_sample(2, 4, 32)
    assert torch.equal(p1, p0) and meta1 == meta0 and "levels" not in meta1["params"]


def test_mix_2_levels_are_drawn_and_consistent():
    """Mix 2's redraw: the roughness mean is the drawn one, the luminance moves by the
    recorded gain (draws rounded to 4 places), and the relief scale equals a recipe depth scaled by it."""
    from controlmat.data.procedural.mixes import redraw_levels
    from controlmat.material.maps import MaterialMaps
    from controlmat.render.tonemap import luminance

    g = torch.Generator().manual_seed(3)
    height = torch.rand(1, 1, 32, 32, generator=g).squeeze(0) * 0.1 + 0.45
    rough = 0.4 + 0.05 * torch.rand(1, 32, 32, generator=g)
    base = 0.2 + 0.1 * torch.rand(3, 32, 32, generator=g)
    m = MaterialMaps.from_maps(basecolor=base, height=height, roughness=rough, depth=0.02)
    out, draws = redraw_levels(m, torch.Generator().manual_seed(7))
    assert float(out.roughness.mean()) == pytest.approx(draws["roughness_mean"], abs=1e-4)
    assert torch.allclose(out.roughness - out.roughness.mean(), draws["roughness_spread"] * (rough - rough.mean()), atol=1e-4)
    assert torch.allclose(out.normal, normal_from_height(height, 0.02 * draws["relief"]), atol=1e-4)
    assert torch.allclose(out.normal.norm(dim=0), torch.ones(32, 32), atol=1e-5)
    if draws["chroma"] * draws["albedo_gain"] * float(base.max()) < 1:  # no clamping: luminance scales exactly
        assert torch.allclose(luminance(out.basecolor), draws["albedo_gain"] * luminance(base), atol=1e-4)
    assert torch.equal(out.height, m.height) and torch.equal(out.metallic, m.metallic)


def test_mix_2_levels_no_longer_come_with_the_category():
    """Across mix 2's samples the mean albedo and roughness spread over their ranges
    whatever the category, and metal is drawn more often than in mix 1."""
    from controlmat.data.procedural.mixes import draw_category
    from controlmat.data.procedural.recipes import CATEGORIES
    from controlmat.data.shards import make_material, sample_generator
    from controlmat.render.tonemap import luminance

    cats = {mix: [draw_category(CATEGORIES, sample_generator(1, k), mix) for k in range(400)] for mix in (1, 2)}
    assert cats[2].count("metal") > 2 * cats[1].count("metal")
    fabric = [make_material(9, k, 32, ("fabric",), mix) for k in range(12) for mix in (1, 2)]
    rough = {mix: [float(f[2].roughness.mean()) for f in fabric[mix - 1::2]] for mix in (1, 2)}
    assert min(rough[1]) > 0.6  # fabric's own roughness is 0.6-1.0
    assert min(rough[2]) < 0.4 and max(rough[2]) > 0.6
    lum = [float(luminance(f[2].basecolor).mean()) for f in fabric[1::2]]
    assert min(lum) < 0.3 and max(lum) > 0.6


def test_mix_3_is_mix_1_with_the_relief_scaled_by_its_recorded_draw():
    """Mix 3 keeps mix 1's category, layout and levels and scales the normals' slopes by
    the drawn factor, which spans RELIEF_WIDE log-uniformly: as steep as the height's
    normals at that many times the recipe's depth."""
    from controlmat.data.procedural.mixes import RELIEF_WIDE, widen_relief
    from controlmat.data.shards import make_material
    from controlmat.material.maps import MaterialMaps

    factors = []
    for k in range(40):
        _, c1, m1, cap1, _ = make_material(5, k, 32, mix=1)
        _, c3, m3, cap3, p3 = make_material(5, k, 32, mix=3)
        assert (c1, cap1) == (c3, cap3)
        for name in ("basecolor", "height", "roughness", "metallic"):
            assert torch.equal(getattr(m1, name), getattr(m3, name))
        f = p3["levels"]["relief"]
        slopes1 = m1.normal[:2] / m1.normal[2:]
        slopes3 = m3.normal[:2] / m3.normal[2:]
        assert torch.allclose(slopes3, f * slopes1, rtol=1e-3, atol=1e-3 * f)
        factors.append(f)
    lo, hi = RELIEF_WIDE
    assert lo <= min(factors) and max(factors) <= hi
    assert min(factors) < 1 < 2 < max(factors)  # both ways: flatter and (much) steeper than the recipes

    height = 0.5 + 0.1 * torch.rand(1, 32, 32, generator=torch.Generator().manual_seed(1))
    m = MaterialMaps.from_maps(basecolor=torch.full((3, 32, 32), 0.5), height=height, depth=0.02)
    out, draws = widen_relief(m, torch.Generator().manual_seed(2))
    assert torch.allclose(out.normal, normal_from_height(height, 0.02 * draws["relief"]), atol=1e-4)


def test_mix_4_adds_the_rock_and_widens_the_relief(tmp_path):
    """Mix 4 draws from the 13 recipes and the rock, uniformly, and widens every sample's
    relief as mix 3 does; mixes 1-3 never draw the rock, and a mix-4 dataset records its
    14 categories."""
    import json

    from controlmat.data.procedural.mixes import RELIEF_WIDE, draw_category, mix_categories
    from controlmat.data.procedural.recipes import ALL_CATEGORIES, CATEGORIES, make
    from controlmat.data.shards import make_material, sample_generator

    assert "rock" not in CATEGORIES and ALL_CATEGORIES == CATEGORIES + ("rock",)
    assert mix_categories(1) == mix_categories(2) == mix_categories(3) == CATEGORIES
    assert mix_categories(4) == ALL_CATEGORIES
    drawn = {mix: [draw_category(mix_categories(mix), sample_generator(3, k), mix) for k in range(700)]
             for mix in (1, 3, 4)}
    assert "rock" not in drawn[1] + drawn[3]
    assert 25 < drawn[4].count("rock") < 75  # 1 in 14 of 700: 50
    k = drawn[4].index("rock")
    g, c, m4, cap, p4 = make_material(3, k, 32, mix=4)
    assert c == "rock" and "rock face" in cap
    lo, hi = RELIEF_WIDE
    assert lo <= p4["levels"]["relief"] <= hi
    g = sample_generator(3, k)
    draw_category(ALL_CATEGORIES, g, 4)
    own, _, _ = make("rock", 32, g)
    f = p4["levels"]["relief"]
    assert torch.equal(own.height, m4.height)
    assert torch.allclose(m4.normal[:2] / m4.normal[2:], f * own.normal[:2] / own.normal[2:], rtol=1e-3, atol=1e-3 * f)
    synth(tmp_path / "d", count=2, size=32, seed=1, per_shard=2, mix=4)
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["categories"] == list(ALL_CATEGORIES)


def test_a_dataset_records_its_mix_and_refuses_another(tmp_path):
    import json

    synth(tmp_path / "d", count=2, size=32, seed=1, per_shard=2, mix=2)
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["mix"] == 2
    (sample,) = [decode_sample(f) for f in iter_shard(tmp_path / "d" / "shard-000000.tar")][:1]
    assert "levels" in sample[2]["params"]
    with pytest.raises(InputError, match="mix"):
        synth(tmp_path / "d", count=2, size=32, seed=1, per_shard=2, mix=1)
    with pytest.raises(InputError, match="mix"):
        synth(tmp_path / "e", count=2, size=32, seed=1, per_shard=2, mix=5)
    old = tmp_path / "old"  # a dataset made before mixes existed is mix 1
    synth(old, count=2, size=32, seed=1, per_shard=2)
    doc = json.loads((old / "dataset.json").read_text())
    del doc["mix"]
    (old / "dataset.json").write_text(json.dumps(doc))
    assert synth(old, count=2, size=32, seed=1, per_shard=2) == []


def test_a_dataset_records_whether_its_relief_shadows_itself(tmp_path):
    import json

    synth(tmp_path / "d", count=2, size=32, seed=1, per_shard=2)
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["self_occlusion"] is True
    occluded = [decode_sample(f) for f in iter_shard(tmp_path / "d" / "shard-000000.tar")]
    synth(tmp_path / "e", count=2, size=32, seed=1, per_shard=2, self_occlusion=False)
    plain = [decode_sample(f) for f in iter_shard(tmp_path / "e" / "shard-000000.tar")]
    assert json.loads((tmp_path / "e" / "dataset.json").read_text())["self_occlusion"] is False
    for (m_a, _, meta_a), (m_b, _, meta_b) in zip(occluded, plain, strict=True):
        torch.testing.assert_close(m_a.to_tensor(), m_b.to_tensor(), atol=0, rtol=0)  # the same materials
        assert meta_a["photo"]["self_occlusion"] is True and meta_b["photo"]["self_occlusion"] is False
    assert any(not torch.equal(a[1], b[1]) for a, b in zip(occluded, plain, strict=True))  # other photos
    with pytest.raises(InputError, match="self_occlusion"):  # resuming with the other photos is refused
        synth(tmp_path / "e", count=2, size=32, seed=1, per_shard=2)
    old = tmp_path / "e" / "dataset.json"  # made before it was recorded: no self-occlusion
    doc = json.loads(old.read_text())
    del doc["self_occlusion"]
    old.write_text(json.dumps(doc))
    assert synth(tmp_path / "e", count=2, size=32, seed=1, per_shard=2, self_occlusion=False) == []


def test_zoom_augmentation_halves_material_and_photo_together():
    """zoom 1 shows the whole 16-px material at 8 px: every map and the photo are the
    antialiased halving of the rotated/flipped original, still aligned; zoom 0 draws
    nothing more from the generator, so streams made before it existed are unchanged."""
    m = random_material(size=(16, 16))
    img = render(m, [DirectionalLight((0.4, 0.2, 0.9))])
    for seed in range(4):
        a, p = augment_pair(m, img, torch.Generator().manual_seed(seed), 8, zoom=1.0)
        b, q = augment_pair(m, img, torch.Generator().manual_seed(seed), 16)  # same turn and flip, no crop
        assert a.shape == (8, 8) and p.shape == (3, 8, 8)
        torch.testing.assert_close(a.basecolor, b.resize(8, 8).basecolor)
        half = torch.nn.functional.interpolate(q[None], size=(8, 8), mode="bilinear", antialias=True)[0]
        torch.testing.assert_close(p, half)
    g0, g1 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    augment_pair(m, img, g0, 8)
    augment_pair(m, img, g1, 8, zoom=0.0)
    assert torch.equal(g0.get_state(), g1.get_state())
    a, _ = augment_pair(m, img, torch.Generator().manual_seed(0), 12, zoom=1.0)  # 16 < 2 x 12: not halved
    assert a.shape == (12, 12)


def test_an_augmentation_share_outside_0_1_names_the_setting():
    from controlmat.train.config import make_config

    assert make_config("vae", "d", "o", None, zoom_aug=0.5).zoom_aug == 0.5
    for name in ("hue_aug", "zoom_aug"):
        with pytest.raises(InputError, match=f"{name} must be in \\[0, 1\\]"):
            make_config("vae", "d", "o", None, **{name: 1.5})
