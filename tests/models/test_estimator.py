"""The direct map estimator (models.estimator): shapes at any size, a loss that is zero for
the truth and blind to the height's offset and scale, gradients everywhere, a bundle round
trip, and the ``--init estimator`` and ``estimator:MODEL`` uses of it."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from controlmat.errors import InputError
from controlmat.material.maps import MaterialMaps
from controlmat.models.bundle import build_bundle, load_bundle, save_bundle
from controlmat.models.estimator import EstimatorConfig, MapEstimator, estimate_maps, estimator_loss
from controlmat.models.presets import MATERIAL_CHANNELS, PRESETS

TINY = EstimatorConfig.for_preset(PRESETS["tiny"])


def _material(seed: int, h: int = 24, w: int = 20) -> torch.Tensor:
    """A (1, 9, h, w) material tensor whose height spans [-1, 1] exactly."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, MATERIAL_CHANNELS, h, w, generator=g) * 2 - 1
    x[:, 3:5] *= 0.5  # normal x, y well inside the unit disc
    hgt = x[:, 5:6]
    x[:, 5:6] = (hgt - hgt.min()) / (hgt.max() - hgt.min()) * 2 - 1
    return x


def test_any_photo_size_gives_maps_of_that_size():
    net = MapEstimator(TINY).eval()
    for h, w in ((32, 32), (37, 21), (5, 9)):
        assert net(torch.rand(2, 3, h, w)).shape == (2, MATERIAL_CHANNELS, h, w)
    maps = estimate_maps(net, torch.rand(3, 30, 26))
    assert isinstance(maps, MaterialMaps) and maps.shape == (30, 26)
    assert maps.meta["method"] == "estimator"


def test_an_untrained_estimator_gives_the_trivial_baseline():
    """Its last layer starts at zero and the photo is added to the basecolor: training
    starts from the trivial baseline's maps and learns corrections to them."""
    from controlmat.baselines import trivial

    photo = torch.rand(3, 40, 36)
    for cfg in (TINY, EstimatorConfig()):
        torch.testing.assert_close(estimate_maps(MapEstimator(cfg), photo).to_tensor(), trivial(photo).to_tensor())


def test_the_loss_is_zero_for_the_truth_and_blind_to_the_heights_offset_and_scale():
    t = _material(0)
    loss, terms = estimator_loss(t, t)
    assert float(loss) < 1e-6, terms
    shifted = t.clone()
    shifted[:, 5:6] = shifted[:, 5:6] * 0.3 + 0.2  # the same relief, lower and raised
    assert float(estimator_loss(t, shifted)[0]) < 1e-6
    other = _material(1)
    _, terms = estimator_loss(other, t)
    assert all(v > 0 for k, v in terms.items() if k != "opacity")
    # a flat truth height is compared with 0.5
    flat = t.clone()
    flat[:, 5:6] = 0.7
    pred = t.clone()
    pred[:, 5:6] = 0.0  # 0.5 in [0, 1]
    assert estimator_loss(pred, flat)[1]["height"] < 1e-12


def test_the_stretched_height_loss_compares_the_output_as_the_metric_does():
    """A faint copy of the truth's relief is only its anchor term away under the stretched
    loss (the metric stretches it to the truth), and a full-range wrong relief is not."""
    from controlmat.models.estimator import STRETCHED_ANCHOR

    t = _material(4)
    faint = t.clone()
    faint[:, 5:6] = t[:, 5:6] * 0.2 - 0.3  # the same layout, a fifth of the range, lowered
    absolute = estimator_loss(faint, t)[1]["height"]
    stretched = estimator_loss(faint, t, "stretched")[1]["height"]
    assert absolute > 1e-3
    assert stretched == pytest.approx(STRETCHED_ANCHOR * absolute, rel=1e-4)
    other = _material(5)
    assert estimator_loss(other, t, "stretched")[1]["height"] > 10 * stretched
    # the other maps' terms do not depend on the height loss
    a, b = estimator_loss(other, t)[1], estimator_loss(other, t, "stretched")[1]
    assert {k: v for k, v in a.items() if k != "height"} == {k: v for k, v in b.items() if k != "height"}
    pred = t.clone().requires_grad_()
    estimator_loss(pred * 0.5, t, "stretched")[0].backward()
    assert torch.isfinite(pred.grad).all()
    with pytest.raises(ValueError, match="height loss"):
        estimator_loss(t, t, "relative")


def test_the_correlation_height_loss_scores_the_layout_alone():
    """Under ``correlation`` any positive affine copy of the truth's relief is its anchor term
    away, an inverted one the most, and a half-correlated one in between; the gradient
    reaches a faint output as strongly as a full one."""
    from controlmat.models.estimator import STRETCHED_ANCHOR

    t = _material(4)
    for scale, shift in ((1.0, 0.0), (0.2, -0.3), (3.0, 0.5)):
        copy = t.clone()
        copy[:, 5:6] = t[:, 5:6] * scale + shift
        absolute = estimator_loss(copy, t)[1]["height"]
        assert estimator_loss(copy, t, "correlation")[1]["height"] == pytest.approx(STRETCHED_ANCHOR * absolute,
                                                                                    rel=1e-3, abs=1e-6)
    inverted, half = t.clone(), t.clone()
    inverted[:, 5:6] = -t[:, 5:6]
    other = _material(5)
    half[:, 5:6] = t[:, 5:6] + other[:, 5:6] * float(t[:, 5:6].std() / other[:, 5:6].std())
    got = {k: estimator_loss(m, t, "correlation")[1]["height"] for k, m in (("inv", inverted), ("half", half), ("t", t))}
    assert got["t"] < got["half"] < got["inv"]
    grads = []
    for s in (1.0, 0.05):
        pred = other.clone()
        pred[:, 5:6] = other[:, 5:6] * s
        pred.requires_grad_()
        estimator_loss(pred, t, "correlation")[0].backward()
        g = pred.grad[:, 5:6] * s  # the gradient with respect to the layout, whatever its scale
        grads.append(float(g.norm()))
    assert grads[1] == pytest.approx(grads[0], rel=0.5)


def test_only_the_estimator_takes_a_height_loss():
    from controlmat.train.config import TrainConfig

    assert TrainConfig(stage="estimator", data="d", out="o", height_loss="stretched").check().height_loss == "stretched"
    with pytest.raises(InputError, match="estimator setting"):
        TrainConfig(stage="vae", data="d", out="o", height_loss="stretched").check()
    with pytest.raises(InputError, match="height_loss must be one of"):
        TrainConfig(stage="estimator", data="d", out="o", height_loss="relative").check()


def test_a_deeper_estimator_grown_from_a_shallower_one_gives_its_maps_and_learns():
    """grown_state: the blocks the shallower one lacks start as identities, so the deeper
    estimator's maps are the shallower one's, and those blocks still take gradients."""
    from controlmat.train.config import TrainConfig

    torch.manual_seed(0)
    shallow = MapEstimator(TINY)
    with torch.no_grad():
        for p in shallow.parameters():
            p.normal_(0, 0.2)  # a trained-looking estimator, its output layer no longer zero
    deep = MapEstimator(replace(TINY, blocks=3))
    deep.load_state_dict(deep.grown_state(shallow.state_dict()), strict=True)
    photo = torch.rand(2, 3, 36, 28)
    torch.testing.assert_close(deep(photo), shallow(photo), atol=1e-6, rtol=0)
    assert any(p.abs().sum() > 0 for p in deep.down[0][2].parameters())  # not a zeroed block: an identity one
    estimator_loss(deep(photo), _material(1, 36, 28).expand(2, -1, -1, -1))[0].backward()
    assert deep.down[1][2].body[5].weight.grad.abs().sum() > 0
    with pytest.raises(RuntimeError, match="Unexpected key"):  # deeper into shallower: refused, not cut
        shallow.load_state_dict(shallow.grown_state(deep.state_dict()), strict=True)
    assert TrainConfig(stage="estimator", data="d", out="o", estimator_blocks=2).check().estimator_blocks == 2
    with pytest.raises(InputError, match="estimator setting"):
        TrainConfig(stage="controlnet", data="d", out="o", init="i", estimator_blocks=2).check()
    with pytest.raises(InputError, match="between 0"):
        TrainConfig(stage="estimator", data="d", out="o", estimator_blocks=-1).check()
    from controlmat.train.loop import _kept_depth

    one = TrainConfig(stage="estimator", data="d", out="o", estimator_blocks=1)
    assert _kept_depth(one, {"config": {"estimator_blocks": 0}}).estimator_blocks == 0  # 1 is the default's depth
    with pytest.raises(InputError, match="has 1 block"):
        _kept_depth(replace(one, estimator_blocks=2), {"config": {}})


def test_the_normal_term_is_the_cosine_distance_and_has_gradients_off_the_unit_disc():
    t = _material(2)
    flat = t.clone()
    flat[:, 3:5] = 0
    n = MaterialMaps.from_tensor(t[0]).normal
    expected = 4 * (1 - n[2]).mean()
    torch.testing.assert_close(torch.tensor(estimator_loss(flat, t)[1]["normal"]), expected, atol=1e-5, rtol=1e-4)
    pred = (torch.rand_like(t) * 4 - 2).requires_grad_()  # x, y outside the unit disc too
    estimator_loss(pred, t)[0].backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


def test_the_estimator_learns_a_photos_maps():
    """Fitted to one photo and its maps (seeded), the loss falls well below the trivial start's."""
    torch.manual_seed(0)
    target = _material(3, 32, 32)
    photo = ((target[:, :3] + 1) / 2 * 0.8).clamp(0, 1)  # a darker copy of the basecolor
    net = MapEstimator(TINY)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    start = float(estimator_loss(net(photo), target)[0])
    for _ in range(40):
        loss = estimator_loss(net(photo), target)[0]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(estimator_loss(net(photo), target)[0]) < 0.7 * start


def test_a_bundle_keeps_its_estimator(tmp_path):
    b = build_bundle("tiny", seed=0, estimator=TINY).eval()
    with torch.no_grad():
        for p in b.estimator.parameters():
            p.add_(0.01 * torch.randn_like(p))
    save_bundle(b, tmp_path / "m")
    loaded = load_bundle(tmp_path / "m")
    assert "estimator" in loaded.info["components"] and loaded.estimator.config == TINY
    photo = torch.rand(3, 24, 24)
    torch.testing.assert_close(estimate_maps(loaded.estimator, photo).to_tensor(),
                               estimate_maps(b.estimator, photo).to_tensor())
    assert load_bundle(tmp_path / "m", dtype=torch.float64).estimator.inp.weight.dtype == torch.float64


def test_init_estimator_starts_from_the_latent_of_the_estimated_maps():
    from controlmat.pipeline import SamplingOptions, _encode, capture, generate, guess_latent

    b = build_bundle("tiny", seed=0, estimator=TINY).eval()
    photo = torch.rand(3, 64, 64)
    opts = SamplingOptions(size=(64, 64), steps=2, seed=0, start=0.5, init="estimator")
    z = guess_latent(b, photo, 64, 64, opts)
    torch.testing.assert_close(z, _encode(b, estimate_maps(b.estimator, photo).to_tensor()[None], opts))
    ours = capture(photo, b, opts)[0]
    assert ours.meta["options"]["init"] == "estimator"
    # a different estimate, a different start and a different capture
    with torch.no_grad():
        b.estimator.out[-1].bias[5].fill_(0.9)
    assert not torch.equal(capture(photo, b, opts)[0].maps.to_tensor(), ours.maps.to_tensor())
    with pytest.raises(InputError, match="map estimator"):
        capture(photo, build_bundle("tiny", seed=0), opts)
    with pytest.raises(InputError, match="capture only"):
        generate(b, replace(opts, init="estimator"))


def test_the_eval_method_estimator_gives_the_estimate_alone(tmp_path):
    from controlmat.eval.report import method_fn, method_label

    b = build_bundle("tiny", seed=0, estimator=TINY).eval()
    save_bundle(b, tmp_path / "m")
    fn = method_fn(f"estimator:{tmp_path / 'm'}", steps=2, seed=0)
    photo = torch.rand(3, 32, 32)
    torch.testing.assert_close(fn(photo).to_tensor(), estimate_maps(b.estimator, photo).to_tensor())
    assert method_label(f"estimator:{tmp_path / 'm'}") == "estimator-m" != method_label(str(tmp_path / "m"))
    save_bundle(build_bundle("tiny", seed=0), tmp_path / "plain")
    with pytest.raises(InputError, match="no map estimator"):
        method_fn(f"estimator:{tmp_path / 'plain'}", steps=2, seed=0)


def test_the_cli_offers_every_init_mode():
    from controlmat.cli.capture import INIT_MODES as CLI_MODES
    from controlmat.pipeline import INIT_MODES

    assert CLI_MODES == INIT_MODES  # spelt out in the CLI so that --help needs no torch
