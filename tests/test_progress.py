"""The capture's progress line: the pipeline says which scale and step it is at, then the
decoding, and the bar redraws at most twice a second."""

from __future__ import annotations

import torch

from controlmat.models.bundle import build_bundle
from controlmat.pipeline import SamplingOptions, capture, scales, total_units
from controlmat.progress import ProgressBar, stepping


class Recorder:
    def __init__(self):
        self.units, self.where = 0, []

    def __call__(self, n: int) -> None:
        self.units += n

    def describe(self, where: str) -> None:
        self.where.append(where)


def test_the_pipeline_names_each_scale_and_step_then_the_decoding():
    b = build_bundle("tiny", seed=0).eval()
    opts = SamplingOptions(size=(128, 128), steps=3, refine_steps=2, strength=1.0, seed=0, guidance=1.0, base=64,
                           start=1.0, init="noise")
    rec = Recorder()
    capture(torch.rand(3, 128, 128), b, opts, progress=rec)
    assert rec.where[:3] == ["scale 1/2 64x64 step 1/3", "scale 1/2 64x64 step 2/3", "scale 1/2 64x64 step 3/3"]
    assert rec.where[3:5] == ["scale 2/2 128x128 step 1/2", "scale 2/2 128x128 step 2/2"]
    assert rec.where[-1] == "decoding"
    assert rec.units == total_units(b, scales(b, (128, 128), opts), opts)


def test_a_plain_callable_still_counts_and_the_bar_is_throttled():
    calls = []
    fn = stepping(lambda x: x + 1, calls.append, "scale 1/1", 2)
    assert fn(1) == 2 and calls == []  # a plain callable has no describe(): the step is not told
    bar = ProgressBar(10, "photo.png")
    bar.describe("scale 1/1 64x64 step 1/3")
    assert bar.bar.desc == "photo.png scale 1/1 64x64 step 1/3" and bar.bar.mininterval == 0.5
    bar.close()
    quiet = ProgressBar(10, "photo.png", quiet=True)
    quiet.describe("x")  # nothing to show, no error
    quiet(1)
