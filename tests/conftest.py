"""Shared fixtures: seeded random materials and the optional ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from controlmat.material.maps import MaterialMaps

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CONTROLMAT_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture
def shared_data() -> Path:
    """../shared/data, or a skip that says it is missing."""
    if not (SHARED_DATA / "materials").is_dir():
        pytest.skip(f"{SHARED_DATA} is absent: the tests on real materials are skipped")
    return SHARED_DATA


def random_material(size=(32, 48), seed: int = 0, opacity: bool = True) -> MaterialMaps:
    """A material with random smooth-ish maps and unit normals, every map non-constant."""
    g = torch.Generator().manual_seed(seed)
    h, w = size
    base = torch.rand(3, h, w, generator=g)
    height = torch.rand(1, h, w, generator=g)
    maps = MaterialMaps.from_maps(
        basecolor=base,
        height=height,
        roughness=torch.rand(1, h, w, generator=g),
        metallic=(torch.rand(1, h, w, generator=g) > 0.7).float(),
        opacity=torch.rand(1, h, w, generator=g) if opacity else None,
        depth=0.01,
    )
    return maps


@pytest.fixture
def material() -> MaterialMaps:
    return random_material()


@pytest.fixture(autouse=True)
def _one_data_rank():
    """Every test must leave the process reading the whole data set, as one rank of one:
    a test that pretends to be rank 1 of 2 and does not undo it made later tests' streams
    read half the shards."""
    yield
    from controlmat.data.datasets import _rank

    assert _rank() == (0, 1), "a test left the data split at another rank (use monkeypatch)"
