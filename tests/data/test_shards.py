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


def test_shard_dataset_splits_and_augments(tmp_path):
    synth(tmp_path / "s", count=8, size=32, seed=0, per_shard=2)
    ds = ShardDataset(tmp_path / "s", size=24, shuffle_buffer=4, seed=0)
    items = list(ds)
    assert len(items) == 8 and {i["material"].shape for i in items} == {(9, 24, 24)}
    assert len({i["key"] for i in items}) == 8
    # two ranks see disjoint shards that cover the set
    import controlmat.data.datasets as D

    seen = []
    for rank in (0, 1):
        D._rank = lambda r=rank: (r, 2)  # noqa: B023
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
