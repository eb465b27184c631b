import json
import os
import stat

import numpy as np
import pytest
import torch
from PIL import Image

from controlmat.errors import InputError
from controlmat.material.images import read_image, write_image
from controlmat.material.io import (
    load_photo,
    pack_arm,
    read_material,
    unpack_arm,
    write_material,
)
from controlmat.material.maps import MAP_NAMES, MaterialMaps
from controlmat.material.presets import WRITE_PRESETS
from tests.conftest import random_material


def quantized(m: MaterialMaps, bits: int | None = None) -> MaterialMaps:
    """The material as its files hold it (what a first read gives): ``bits`` for every
    map, or by default 8 bits and 16 for height."""
    q = 2 ** (bits or 8) - 1

    def f(t, q=q):
        return torch.round(t * q) / q

    out = m.apply(f, normal_fn=lambda n: torch.round((n * 0.5 + 0.5) * q) / q * 2 - 1)
    if bits is None:
        out.height = f(m.height, 65535)
    return out


def assert_same(a: MaterialMaps, b: MaterialMaps, atol: float = 0.0):
    for name in MAP_NAMES:
        x, y = getattr(a, name), getattr(b, name)
        if atol == 0.0:
            assert torch.equal(x, y), f"{name} differs by {float((x - y).abs().max())}"
        else:
            torch.testing.assert_close(x, y, atol=atol, rtol=0, msg=name)


@pytest.mark.parametrize("preset", WRITE_PRESETS)
def test_every_preset_roundtrips_8bit(tmp_path, preset):
    m = random_material()
    write_material(m, tmp_path / "a", preset=preset, bits=8)
    first = read_material(tmp_path / "a")
    assert first.meta["source"]["preset"] == preset
    write_material(first, tmp_path / "b", preset=preset, bits=8)
    second = read_material(tmp_path / "b")
    assert_same(first, second)
    # File name detection alone (no material.json) finds the same maps.
    (tmp_path / "b" / "material.json").unlink()
    third = read_material(tmp_path / "b")
    assert third.meta["source"]["preset"] in (preset, "controlmat")
    for name in ("basecolor", "normal", "roughness", "metallic", "opacity", "height"):
        assert torch.equal(getattr(third, name), getattr(second, name)), name


@pytest.mark.parametrize("preset", WRITE_PRESETS)
def test_every_preset_roundtrips_16bit(tmp_path, preset):
    m = random_material()
    write_material(m, tmp_path / "a", preset=preset, bits=16)
    first = read_material(tmp_path / "a")
    assert_same(first, quantized(m, 16), atol=0.5 / 65535 + 1e-6)
    write_material(first, tmp_path / "b", preset=preset, bits=16)
    assert_same(first, read_material(tmp_path / "b"), atol=1 / 65535)


def test_8bit_file_values_are_kept_bit_for_bit(tmp_path):
    m = random_material()
    write_material(m, tmp_path / "a", bits=8)
    write_material(read_material(tmp_path / "a"), tmp_path / "b", bits=8)
    for name in ("basecolor", "normal", "roughness", "metallic", "opacity"):
        a = np.asarray(Image.open(tmp_path / "a" / f"{name}.png"))
        b = np.asarray(Image.open(tmp_path / "b" / f"{name}.png"))
        assert np.array_equal(a, b), name


def test_dx_output_and_override(tmp_path):
    m = random_material()
    write_material(m, tmp_path / "dx", preset="ambientcg", normal="dx")
    names = sorted(p.name for p in (tmp_path / "dx").iterdir())
    assert "dx_NormalDX.png" in names
    back = read_material(tmp_path / "dx")
    assert_same(back, read_material_gl(tmp_path, m), atol=1e-6)
    # A DX map under a GL name: --normal dx fixes it.
    write_material(m, tmp_path / "c", normal="dx")
    (tmp_path / "c" / "material.json").unlink()
    wrong = read_material(tmp_path / "c")
    right = read_material(tmp_path / "c", normal="dx")
    assert torch.allclose(right.normal, quantized(m).normal, atol=1e-6)
    assert not torch.allclose(wrong.normal, right.normal)


def read_material_gl(tmp_path, m):
    write_material(m, tmp_path / "gl", preset="ambientcg")
    return read_material(tmp_path / "gl")


def test_arm_pack_unpack_identity():
    ao, r, mt = (torch.rand(1, 5, 7) for _ in range(3))
    packed = pack_arm(ao, r, mt)
    assert packed.shape == (3, 5, 7)
    a2, r2, m2 = unpack_arm(packed)
    assert torch.equal(a2, ao) and torch.equal(r2, r) and torch.equal(m2, mt)
    assert torch.equal(pack_arm(*unpack_arm(packed)), packed)


def test_exr_height(tmp_path):
    m = random_material()
    write_material(m, tmp_path / "e", height_exr=True)
    assert (tmp_path / "e" / "height.exr").exists()
    back = read_material(tmp_path / "e")
    torch.testing.assert_close(back.height, m.height, atol=1e-7, rtol=0)


def test_exr_height_in_metres_is_normalised(tmp_path):
    d = tmp_path / "m"
    d.mkdir()
    write_image(d / "basecolor.png", np.full((8, 8, 3), 0.5, np.float32))
    h = np.linspace(-0.01, 0.03, 64, dtype=np.float32).reshape(8, 8, 1)
    write_image(d / "height.exr", h)
    m = read_material(d)
    assert float(m.height.min()) == 0 and float(m.height.max()) == 1
    assert m.height_range == pytest.approx((-0.01, 0.03))
    write_material(m, tmp_path / "out")
    doc = json.loads((tmp_path / "out" / "material.json").read_text())
    assert doc["height"]["range"] == pytest.approx([-0.01, 0.03])
    assert read_material(tmp_path / "out").height_range == pytest.approx((-0.01, 0.03))


def make_folder(path, names, size=(16, 16), mode="RGB"):
    path.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for name in names:
        s = size if not isinstance(name, tuple) else name[1]
        n = name if not isinstance(name, tuple) else name[0]
        arr = (rng.random((s[1], s[0], 3)) * 255).astype(np.uint8)
        Image.fromarray(arr).convert(mode if "normal" not in n.lower() else "RGB").save(path / n)
    return path


@pytest.mark.parametrize(
    ("names", "preset", "convention"),
    [
        (["Bricks076_1K-JPG_Color.jpg", "Bricks076_1K-JPG_NormalGL.jpg", "Bricks076_1K-JPG_NormalDX.jpg",
          "Bricks076_1K-JPG_Roughness.jpg", "Bricks076_1K-JPG_Displacement.jpg",
          "Bricks076_1K-JPG_AmbientOcclusion.jpg"], "ambientcg", "gl"),
        (["red_bricks_04_diff_1k.jpg", "red_bricks_04_nor_dx_1k.png", "red_bricks_04_arm_1k.png",
          "red_bricks_04_disp_1k.png"], "polyhaven", "dx"),
        (["Helmet_baseColor.png", "Helmet_normal.png", "Helmet_occlusionRoughnessMetallic.png"],
         "gltf", "gl"),
        (["wood_albedo.png", "wood_normal_dx.png", "wood_gloss.png", "wood_metalness.png",
          "wood_bump.png", "wood_alpha.png"], "loose", "dx"),
        (["Rock Albedo.png", "Rock Nrm.png", "Rock Smoothness.png"], "loose", "gl"),
    ],
)
def test_preset_detection(tmp_path, names, preset, convention):
    folder = make_folder(tmp_path / "m", names)
    m = read_material(folder)
    src = m.meta["source"]
    assert src["preset"] == preset
    assert src["normal_convention"] == convention
    assert "basecolor" in src["files"]


def test_gloss_becomes_roughness(tmp_path):
    folder = make_folder(tmp_path / "g", ["x_albedo.png", "x_gloss.png"], mode="L")
    m = read_material(folder)
    g = np.asarray(Image.open(folder / "x_gloss.png").convert("L"), np.float32) / 255
    torch.testing.assert_close(m.roughness[0], torch.from_numpy(1 - g))


def test_matsynth_layout(tmp_path):
    folder = make_folder(tmp_path / "ms", ["basecolor.png", "normal.png", "displacement.png",
                                          "roughness.png", "metallic.png", "specular.png",
                                          "diffuse.png"])
    (folder / "metadata.json").write_text("{}")
    m = read_material(folder)
    assert m.meta["source"]["preset"] == "matsynth"
    assert "height" in m.meta["source"]["files"]
    assert any("specular" in n for n in m.meta["source"]["notes"])


def test_missing_basecolor_lists_names_tried(tmp_path):
    folder = make_folder(tmp_path / "x", ["foo_normal.png", "foo_rough.png"])
    with pytest.raises(InputError) as e:
        read_material(folder)
    assert "albedo" in str(e.value) and "basecolor" in str(e.value) and "foo_normal.png" in str(e.value)


def test_mismatched_sizes_error_or_resize(tmp_path):
    folder = make_folder(tmp_path / "s", [("basecolor.png", (16, 16)), ("roughness.png", (8, 8))])
    with pytest.raises(InputError, match="--resize"):
        read_material(folder)
    m = read_material(folder, resize=True)
    assert m.shape == (16, 16)


def test_odd_and_non_square_sizes(tmp_path):
    m = random_material(size=(17, 31))
    write_material(m, tmp_path / "odd")
    back = read_material(tmp_path / "odd")
    assert back.shape == (17, 31)
    assert_same(back, quantized(m), atol=1 / 65535 + 1e-6)


def test_non_image_truncated_and_empty_files(tmp_path):
    folder = make_folder(tmp_path / "bad", ["basecolor.png", "roughness.png"])
    (folder / "roughness.png").write_bytes(b"this is not an image")
    with pytest.raises(InputError, match="roughness.png: not an image"):
        read_material(folder)
    data = (folder / "basecolor.png").read_bytes()
    (folder / "roughness.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="roughness.png: the image is corrupt or truncated"):
        read_material(folder)
    (folder / "roughness.png").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_material(folder)


def test_pixel_limit(tmp_path):
    folder = make_folder(tmp_path / "big", ["basecolor.png"], size=(64, 64))
    with pytest.raises(InputError, match="decompression bombs"):
        read_material(folder, max_pixels=1000)
    with pytest.raises(InputError, match="decompression bombs"):
        load_photo(folder / "basecolor.png", max_pixels=1000)


def test_paths_with_spaces_and_non_ascii(tmp_path):
    m = random_material()
    dst = tmp_path / "dossier matière 材料" / "brique rouge"
    write_material(m, dst)
    assert_same(read_material(dst), quantized(m), atol=1 / 65535 + 1e-6)


def test_existing_destination_refused_unless_overwrite(tmp_path):
    m = random_material()
    write_material(m, tmp_path / "a")
    before = sorted(p.name for p in (tmp_path / "a").iterdir())
    with pytest.raises(InputError, match="--overwrite"):
        write_material(m, tmp_path / "a")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == before
    write_material(random_material(seed=3), tmp_path / "a", overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["a"]  # no temporary leftovers


@pytest.mark.skipif(os.geteuid() == 0 if hasattr(os, "geteuid") else False,
                    reason="root ignores directory permissions")
def test_read_only_destination_as_user(tmp_path):  # pragma: no cover - CI runs as root
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        with pytest.raises(InputError, match="cannot write"):
            write_material(random_material(), ro / "m")
    finally:
        ro.chmod(stat.S_IRWXU)


def test_read_only_destination(tmp_path, monkeypatch):
    """Writing where the OS refuses (read-only parent) is a clear InputError."""
    from pathlib import Path

    real_mkdir = Path.mkdir

    def refuse(self, *args, **kwargs):
        if ".tmp-" in self.name:
            raise PermissionError(13, "Permission denied", str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", refuse)
    with pytest.raises(InputError, match="cannot write there"):
        write_material(random_material(), tmp_path / "m")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_nothing(tmp_path):
    m = random_material()

    def boom(tmp, files):
        assert (tmp / files["basecolor"]).exists()
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_material(m, tmp_path / "m", hook=boom)
    assert list(tmp_path.iterdir()) == []
    write_material(m, tmp_path / "m")
    with pytest.raises(RuntimeError):
        write_material(random_material(seed=5), tmp_path / "m", overwrite=True,
                       hook=lambda tmp, files: (_ for _ in ()).throw(RuntimeError("disk full")))
    assert [p.name for p in tmp_path.iterdir()] == ["m"]
    assert_same(read_material(tmp_path / "m"), quantized(m), atol=1 / 65535 + 1e-6)


def test_material_json_contents(tmp_path):
    m = random_material()
    m.meta.update(seed=7, tileable=True)
    write_material(m, tmp_path / "m", extra={"options": {"steps": 50}})
    doc = json.loads((tmp_path / "m" / "material.json").read_text())
    assert doc["normal_convention"] == "gl"
    assert doc["maps"]["basecolor"] == {"file": "basecolor.png", "colorspace": "srgb", "bits": 8}
    assert doc["maps"]["height"]["bits"] == 16
    assert doc["maps"]["roughness"]["colorspace"] == "linear"
    assert doc["resolution"] == [48, 32]
    assert doc["seed"] == 7 and doc["tileable"] is True
    assert doc["options"] == {"steps": 50}
    assert "model" in doc and "height" in doc


# ----------------------------------------------------------------------------- photos
def test_photo_exif_orientation(tmp_path):
    arr = np.zeros((10, 20, 3), np.uint8)
    arr[:, :5] = 255  # left strip white
    im = Image.fromarray(arr)
    exif = im.getexif()
    exif[0x0112] = 6  # rotate 90 CW to display
    im.save(tmp_path / "p.jpg", exif=exif, quality=100)
    t = load_photo(tmp_path / "p.jpg")
    assert t.shape == (3, 20, 10)  # displayed upright: portrait
    assert t[:, :5, :].mean() > 0.9  # the white strip is now on top


@pytest.mark.parametrize("mode", ["L", "LA", "RGBA", "P", "CMYK", "I;16", "1"])
def test_photo_modes(tmp_path, mode):
    rng = np.random.default_rng(1)
    rgb = Image.fromarray((rng.random((12, 14, 3)) * 255).astype(np.uint8))
    if mode == "I;16":
        im = Image.fromarray((rng.random((12, 14)) * 65535).astype(np.uint16))
    elif mode == "P":
        im = rgb.convert("P", palette=Image.Palette.ADAPTIVE)
    else:
        im = rgb.convert(mode)
    path = tmp_path / ("p.jpg" if mode == "CMYK" else "p.png")
    im.save(path)
    t = load_photo(path)
    assert t.shape == (3, 12, 14) and t.dtype == torch.float32
    assert 0 <= float(t.min()) and float(t.max()) <= 1


def test_photo_16bit_rgb(tmp_path):
    rng = np.random.default_rng(2)
    arr = rng.random((9, 11, 3)).astype(np.float32)
    write_image(tmp_path / "p16.png", arr, bits=16)
    img = read_image(tmp_path / "p16.png")
    assert img.bits == 16
    np.testing.assert_allclose(img.pixels, np.rint(arr * 65535) / 65535, atol=1e-7)
    t = load_photo(tmp_path / "p16.png")
    assert t.shape == (3, 9, 11)


def test_photo_errors_name_the_file(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="notes.txt: not an image"):
        load_photo(tmp_path / "notes.txt")
    with pytest.raises(InputError, match="no such file"):
        load_photo(tmp_path / "missing.png")


def test_normal_auto_detects_a_dx_map(tmp_path):
    from controlmat.material.maps import normal_from_height
    from tests.material.test_maps import smooth_height

    z = smooth_height(64, 64, seed=3).float()
    m = MaterialMaps.from_maps(torch.rand(3, 64, 64), normal=normal_from_height(z, 0.05), height=z)
    write_material(m, tmp_path / "m", normal="dx")
    (tmp_path / "m" / "material.json").unlink()  # now named like a GL map
    auto = read_material(tmp_path / "m", normal="auto")
    assert auto.meta["source"]["normal_convention"] == "dx"
    assert auto.meta["source"]["normal_convention_from"] == "measured (--normal auto)"
    torch.testing.assert_close(auto.normal, quantized(m).normal, atol=1e-6, rtol=0)


def test_tiff_8_and_16_bit(tmp_path):
    import cv2

    rng = np.random.default_rng(3)
    rgb8 = (rng.random((6, 7, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb8).save(tmp_path / "a.tif")
    img = read_image(tmp_path / "a.tif")
    assert img.bits == 8 and np.array_equal(np.rint(img.pixels * 255).astype(np.uint8), rgb8)
    gray16 = (rng.random((6, 7)) * 65535).astype(np.uint16)
    Image.fromarray(gray16).save(tmp_path / "b.tif")
    img = read_image(tmp_path / "b.tif")
    assert img.bits == 16 and np.array_equal(np.rint(img.pixels[..., 0] * 65535).astype(np.uint16), gray16)
    rgb16 = (rng.random((6, 7, 3)) * 65535).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "c.tif"), rgb16[..., ::-1])
    img = read_image(tmp_path / "c.tif")
    assert img.bits == 16 and np.array_equal(np.rint(img.pixels * 65535).astype(np.uint16), rgb16)
