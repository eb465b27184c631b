"""bench/studies/sampling.py, the place where the sampling defaults are chosen: without its held-out
shards it says which folder is missing and the command that makes it, and exits 2 before it
loads a model (so `make bench` leaves the table in docs/benchmarks.md as it was)."""

import importlib.util
import sys
from pathlib import Path

spec = importlib.util.spec_from_file_location("sampling_bench", Path(__file__).parents[2] / "bench" / "studies" / "sampling.py")
sampling_bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sampling_bench)


def test_a_missing_held_out_set_is_named_with_the_command_that_makes_it(tmp_path, monkeypatch, capsys):
    empty = tmp_path / "val"
    empty.mkdir()
    monkeypatch.setattr(sys, "argv", ["sampling.py", "--val", str(empty)])
    assert sampling_bench.main() == 2
    out = capsys.readouterr()
    assert str(empty) in out.err and "controlmat dataset synth" in out.err and "--seed 1" in out.err
    assert out.out == ""


def test_the_default_set_is_the_one_configs_readme_makes():
    readme = (Path(__file__).parents[2] / "configs" / "README.md").read_text()
    assert sampling_bench.DEFAULT_VAL.name == "val256-s1-m4o" and "val256-s1-m4o --count 64" in readme
