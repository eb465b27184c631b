"""Bad input fails fast: every input of `capture` and `generate` is checked from headers and
flags before torch is imported and the model loads (each case runs in a fresh process that
reports whether torch was imported), and sizes say what they became."""

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from controlmat.cli import main
from tests.test_pipeline import model_dir, tiny, write_photo  # noqa: F401 (fixtures)

PROBE = ("import sys; from controlmat.cli import main; rc = main(sys.argv[1:]); "
         "print(f'rc={rc} torch={\"torch\" in sys.modules}')")


def run_fresh(*args):
    r = subprocess.run([sys.executable, "-c", PROBE, *map(str, args)], capture_output=True, text=True, timeout=120)
    return r.stdout.strip().splitlines()[-1], r.stderr


@pytest.fixture
def photos(tmp_path):
    good = write_photo(tmp_path / "good.png")
    text = tmp_path / "notes.jpg"
    text.write_text("not a photo")
    tiny_photo = tmp_path / "dot.png"
    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(tiny_photo)
    a_file = tmp_path / "taken"
    a_file.write_text("")
    return good, text, tiny_photo, a_file


def test_bad_inputs_are_refused_before_torch_loads(tmp_path, photos):
    good, text, tiny_photo, a_file = photos
    model = tmp_path / "no-model"  # never reached: the inputs are refused first
    cases = [
        (["capture", tmp_path / "missing.jpg", "-o", tmp_path / "o"], "missing.jpg"),
        (["capture", text, "-o", tmp_path / "o"], "notes.jpg: not an image"),
        (["capture", good, "-o", a_file], "taken: exists and is not a folder"),
        (["capture", good, "-o", a_file / "sub"], "is a file"),
        (["capture", good, "-o", tmp_path / "o", "--size", "0"], "--size"),
        (["capture", tiny_photo, "-o", tmp_path / "o"], "dot.png: 1x1 is too small"),
        (["capture", good, "-o", tmp_path / "o", "--export", "fbx"], "unknown export format fbx"),
        (["generate", "-o", a_file], "exists and is not a folder"),
        (["generate", "-o", tmp_path / "g", "--image", text], "not an image"),
        (["generate", "-o", tmp_path / "g", "--size", "20x9000"], "--size"),
    ]
    for args, message in cases:
        last, err = run_fresh(*args, "--model", model)
        assert last == "rc=2 torch=False", (args, last, err)
        assert message in err, (args, err)
    assert not (tmp_path / "o").exists() and not (tmp_path / "g").exists()


def test_a_batch_reports_bad_photos_up_front_and_captures_the_rest(tmp_path, photos, model_dir, capsys):  # noqa: F811
    good, text, _, _ = photos
    rc = main(["capture", str(text), str(good), "-o", str(tmp_path / "o"), "--model", str(model_dir), "--steps", "1",
               "--size", "64", "--quiet", "--no-preview"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "notes.jpg" in err and "1 of 2 photos failed" in err
    assert (tmp_path / "o" / "good" / "basecolor.png").exists()


def test_size_keeps_the_aspect_and_says_when_it_rounds(tmp_path, model_dir, capsys):  # noqa: F811
    wide = write_photo(tmp_path / "wide.png", h=150, w=200)

    def size_of(*flags, name="wide"):
        out = tmp_path / f"o{len(list(tmp_path.iterdir()))}"
        assert main(["capture", str(wide), "-o", str(out), "--model", str(model_dir), "--steps", "1",
                     "--no-preview", *flags]) == 0
        return json.loads((out / name / "material.json").read_text())["resolution"]

    assert size_of("--size", "256", "--quiet") == [256, 192]  # N is the longer side
    capsys.readouterr()
    assert size_of("--size", "333") == [320, 256]  # 333 x 249.75, rounded
    assert "size 333x250 rounded to 320x256 (sides are multiples of 64 px)" in capsys.readouterr().err
    assert size_of("--size", "256", "--square", "--quiet") == [256, 256]
    assert size_of("--size", "128x192", "--quiet") == [128, 192]  # WxH is exact


def test_large_photos_decode_at_a_reduced_size(tmp_path):
    """Memory is bounded by the output size: a large JPEG decodes through its DCT scaling, a
    PNG by an integer reduction, each keeping the shorter side at least the output's."""
    from controlmat.material.io import load_photo

    rng = np.random.default_rng(0)
    arr = (rng.random((1536, 2048, 3)) * 255).astype(np.uint8)
    Image.fromarray(arr).save(tmp_path / "big.jpg", quality=90)
    Image.fromarray(arr).save(tmp_path / "big.png")
    assert tuple(load_photo(tmp_path / "big.jpg").shape) == (3, 1536, 2048)
    for name in ("big.jpg", "big.png"):
        small = load_photo(tmp_path / name, reduce_to=256)
        assert 256 <= small.shape[1] < 512 and abs(small.shape[2] * 3 - small.shape[1] * 4) <= 4, (name, small.shape)
    # the reduced decode is the image, not another one: close to a plain downscale
    full = load_photo(tmp_path / "big.png")
    small = load_photo(tmp_path / "big.png", reduce_to=256)
    f = full.shape[1] // small.shape[1]
    rows, cols = full.shape[1] // f, full.shape[2] // f  # the whole f x f cells
    plain = full[:, : rows * f, : cols * f].reshape(3, rows, f, cols, f).mean(dim=(2, 4))
    assert float((plain - small[:, :rows, :cols]).abs().mean()) < 2 / 255


def test_sigterm_exits_143_with_one_line(tmp_path, model_dir):  # noqa: F811
    """SIGTERM during a capture ends it with one line and exit code 143, leaving no output."""
    import signal
    import time

    good = write_photo(tmp_path / "p.png")
    code = ("import sys, time; import controlmat.pipeline as p; real = p.capture\n"
            "def slow(*a, **k):\n    print('started', flush=True); time.sleep(60)\n"
            "p.capture = slow\nfrom controlmat.cli import main\nsys.exit(main(sys.argv[1:]))")
    proc = subprocess.Popen([sys.executable, "-c", code, "capture", str(good), "-o", str(tmp_path / "o"),
                             "--model", str(model_dir), "--size", "64", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143
    assert err.strip() == "controlmat: terminated"
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
