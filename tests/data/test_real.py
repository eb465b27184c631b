"""Real materials as a training source (data.real, `dataset real`) and weighted mixes of
datasets (data.datasets.MixedDataset, `train --data A@W,B@W`)."""

import json
from collections import Counter

import pytest
import torch

from controlmat.cli import main
from controlmat.data.datasets import MixedDataset, ShardDataset, parse_data_mix
from controlmat.data.real import RealSource, material_folders, read_training_material
from controlmat.data.shards import decode_sample, iter_shard, make_material, real, synth
from controlmat.errors import InputError
from controlmat.material.io import write_material
from controlmat.material.maps import height_normal_agreement

NAMES = {"bricks_a": "bricks", "bricks_b": "bricks", "bricks_c": "bricks", "wood_a": "wood", "tiles_a": "tiles"}


@pytest.fixture(scope="module")
def materials(tmp_path_factory):
    """Five procedural materials with relief, written as a real set is laid out: a folder
    each with a meta.json giving the category, and a val.txt naming one of them."""
    root = tmp_path_factory.mktemp("materials")
    for k, (name, category) in enumerate(NAMES.items()):
        _, _, maps, _, _ = make_material(7, k, 64, categories=("brick",) if category == "bricks" else ("tiles",))
        write_material(maps, root / name)
        (root / name / "meta.json").write_text(json.dumps({"category": category,
                                                           "normal_convention": {"final": "GL"}}))
    (root / "val.txt").write_text("tiles_a\n")
    return root


def test_splits_follow_val_txt(materials, tmp_path):
    train = [p.name for p in material_folders(materials, "train")]
    assert train == ["bricks_a", "bricks_b", "bricks_c", "wood_a"]
    assert [p.name for p in material_folders(materials, "val")] == ["tiles_a"]
    assert len(material_folders(materials, "all")) == 5
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "m").symlink_to(materials / "wood_a")
    assert len(material_folders(bare, "all")) == 1
    with pytest.raises(InputError, match="val.txt"):
        material_folders(bare, "train")
    with pytest.raises(InputError, match="no such folder"):
        material_folders(tmp_path / "nothing", "all")


def test_sample_k_depends_only_on_seed_and_k(materials):
    folders = material_folders(materials, "train")
    a, b = RealSource(folders, 3, 32), RealSource(folders, 3, 32)
    for k in (0, 5):
        ma, pa, meta_a = a(k)
        mb, pb, meta_b = b(k)
        assert torch.equal(ma.to_tensor(), mb.to_tensor()) and torch.equal(pa, pb) and meta_a == meta_b
    assert not torch.equal(a(0)[1], a(1)[1])
    m, photo, meta = a(2)
    assert m.shape == (32, 32) and photo.shape == (3, 32, 32) and meta["real"] and meta["source"] in NAMES


def test_views_keep_the_relief_consistent(materials):
    """Every view (rotated, mirrored, rescaled, cropped) keeps its normals those of its height:
    the normals are turned with the pixels."""
    source = RealSource(material_folders(materials, "all"), 0, 48)
    for k in range(8):
        m, _, _ = source(k)
        assert height_normal_agreement(m.height, m.normal) > 0.5, k


def test_balance_by_category(materials):
    folders = material_folders(materials, "train")  # three bricks, one wood
    plain, balanced = RealSource(folders, 0, 32), RealSource(folders, 0, 32, balance="category")
    from controlmat.data.shards import sample_generator

    def share_of_wood(source):
        picks = Counter(source.categories[source.pick(sample_generator(0, k))] for k in range(400))
        return picks["wood"] / 400

    assert 0.15 < share_of_wood(plain) < 0.35
    assert 0.4 < share_of_wood(balanced) < 0.6
    with pytest.raises(InputError, match="--balance"):
        RealSource(folders, 0, 32, balance="size")


def test_dataset_real_is_sharded_resumable_and_refuses_other_settings(materials, tmp_path):
    real(materials, tmp_path / "a", count=5, size=32, seed=1, per_shard=2)
    real(materials, tmp_path / "b", count=5, size=32, seed=1, per_shard=2, shard=(1, 2))
    real(materials, tmp_path / "b", count=5, size=32, seed=1, per_shard=2, shard=(0, 2))
    for j in range(3):
        name = f"shard-{j:06d}.tar"
        assert [s["json"] for s in iter_shard(tmp_path / "a" / name)] == [s["json"] for s in iter_shard(tmp_path / "b" / name)]
    samples = [decode_sample(s) for j in range(3) for s in iter_shard(tmp_path / "a" / f"shard-{j:06d}.tar")]
    assert len(samples) == 5 and all(meta["source"] != "tiles_a" for _, _, meta in samples)  # train split only
    doc = json.loads((tmp_path / "a" / "dataset.json").read_text())
    assert doc["source"] == "real" and doc["materials"] == ["bricks_a", "bricks_b", "bricks_c", "wood_a"]
    with pytest.raises(InputError, match="split"):
        real(materials, tmp_path / "a", count=5, size=32, seed=1, per_shard=2, split="all")
    synth(tmp_path / "p", count=2, size=32, per_shard=2)
    with pytest.raises(InputError, match="source"):  # a procedural folder is not resumed as a real one
        real(materials, tmp_path / "p", count=2, size=32, per_shard=2)
    ds = ShardDataset(tmp_path / "a", size=32, augment=False)
    assert len(list(ds)) == 5


def test_dataset_real_cli_and_bad_input(materials, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["dataset", "real", "--materials", str(materials), "--out", str(out), "--count", "2", "--size", "32",
                 "--per-shard", "2", "--split", "val", "--quiet"]) == 0
    assert [decode_sample(s)[2]["source"] for s in iter_shard(out / "shard-000000.tar")] == ["tiles_a", "tiles_a"]
    assert main(["dataset", "real", "--materials", str(tmp_path / "none"), "--out", str(tmp_path / "x"),
                 "--count", "2"]) == 2
    assert "no such folder of materials" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing written for a bad input


def test_depth_maps_are_turned_the_right_way_up(materials, tmp_path):
    """A material whose height is a depth map (dark = high) is read with its height inverted,
    as the evaluation reads its targets."""
    import shutil

    from controlmat.material.images import read_image, write_image

    folder = tmp_path / "depth"
    shutil.copytree(materials / "bricks_a", folder)
    h = read_image(folder / "height.png").pixels
    write_image(folder / "height.png", 1.0 - h, bits=16)
    straight, turned = read_training_material(materials / "bricks_a"), read_training_material(folder)
    assert torch.allclose(straight.height, turned.height, atol=1e-3)
    assert turned.meta["eval_notes"]


def test_parse_data_mix():
    assert parse_data_mix("a") == [("a", 1.0)]
    assert parse_data_mix("a@3,b@1") == [("a", 0.75), ("b", 0.25)]
    assert parse_data_mix("x@y/a@1,b") == [("x@y/a", 0.5), ("b", 0.5)]
    for bad in ("a@0", "a@-1", "a@x", "a,,b", "a@nan"):
        with pytest.raises(InputError, match="--data"):
            parse_data_mix(bad)


def test_mixed_dataset_shares_and_exact_resume(tmp_path):
    synth(tmp_path / "a", count=8, size=32, seed=1, per_shard=4)
    synth(tmp_path / "b", count=8, size=32, seed=2, per_shard=4)

    def mixed(start_batches=None):
        parts = [(ShardDataset(tmp_path / "a", size=32, seed=0, loop=True, shuffle_buffer=4), 0.8),
                 (ShardDataset(tmp_path / "b", size=32, seed=0, loop=True, shuffle_buffer=4), 0.2)]
        return MixedDataset(parts, seed=0, start_batches=start_batches)

    whole = list(_keys_and_photos(mixed(), 40))
    assert whole == list(_keys_and_photos(mixed(), 40))  # deterministic
    assert len(set(whole)) > 8  # both sets, and their augmentations, are in the stream
    resumed = list(_keys_and_photos(mixed((6, 2)), 28))  # 6 batches of 2 consumed
    assert resumed == whole[12:]
    picks = Counter(mixed()._pick(0, i) for i in range(1000))
    assert 0.75 < picks[0] / 1000 < 0.85


def _keys_and_photos(ds, n):
    for i, item in enumerate(ds):
        if i == n:
            return
        yield item["key"], float(item["photo"].sum()), float(item["material"].sum())
