"""Material recipes: one function per category, each drawing 8 or more parameters from a
generator and producing all maps consistently (normals from the height with wrap;
roughness, metallic and colour tied to the same structure), plus a caption.

``make(category, size, generator)`` -> (MaterialMaps, caption, params). Every map is
periodic by construction, so every sample tiles.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Callable

import torch

from controlmat.data.procedural import noise as N
from controlmat.data.procedural import patterns as P
from controlmat.material.maps import MaterialMaps


class Draw:
    """Parameter draws from a torch.Generator, recorded for the sample's metadata."""

    def __init__(self, generator: torch.Generator):
        self.g = generator
        self.params: dict = {}

    def uniform(self, name: str, lo: float, hi: float) -> float:
        v = lo + (hi - lo) * float(torch.rand((), generator=self.g))
        self.params[name] = round(v, 4)
        return v

    def integer(self, name: str, lo: int, hi: int) -> int:
        v = int(torch.randint(lo, hi + 1, (), generator=self.g))
        self.params[name] = v
        return v

    def choice(self, name: str, options: list):
        v = options[int(torch.randint(0, len(options), (), generator=self.g))]
        self.params[name] = v if isinstance(v, str | int | float) else str(v)
        return v


def hsv(h: float, s: float, v: float) -> torch.Tensor:
    return torch.tensor(colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0), 1), min(max(v, 0), 1)))


def colour(rgb: torch.Tensor, field: torch.Tensor) -> torch.Tensor:
    """(3,) colour times a (H, W) brightness field -> (3, H, W)."""
    return rgb.view(3, 1, 1) * field[None]


def mix(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Blend (3, H, W) or (H, W) tensors with a (H, W) weight."""
    return a * (1 - t) + b * t


def per_cell(cell: torch.Tensor, count: int, g: torch.Generator) -> torch.Tensor:
    """A random value in [0, 1) per cell id (periodic, as ids are)."""
    table = torch.rand(int(cell.max()) + 1 if count is None else count, generator=g)
    return table[cell.clamp(0, table.numel() - 1)]


def finish(base, height, rough, metal=None, *, depth: float, meta: dict) -> MaterialMaps:
    s = base.shape[-1]
    return MaterialMaps.from_maps(
        basecolor=base.clamp(0, 1).float(),
        height=height[None].clamp(0, 1).float() if height.dim() == 2 else height,
        roughness=rough[None].clamp(0.02, 1).float(),
        metallic=(metal if metal is not None else torch.zeros(s, s))[None].clamp(0, 1).float(),
        depth=depth,
        meta=meta,
    )


def _norm(x: torch.Tensor) -> torch.Tensor:
    return (x - x.min()) / (x.max() - x.min()).clamp_min(1e-8)


# --------------------------------------------------------------------------- recipes
def brick(s: int, d: Draw):
    g = d.g
    bond = d.choice("bond", ["running", "stack", "third"])
    offset = {"running": 0.5, "stack": 0.0, "third": 1 / 3}[bond]
    period = {"running": 2, "stack": 1, "third": 3}[bond]  # courses before the bond repeats
    rows = max(period, d.integer("courses", 6, 16) // period * period)
    per_row = max(2, round(rows * d.uniform("brick_aspect", 0.35, 0.6)))
    mortar = d.uniform("mortar_width", 0.06, 0.18) / rows
    hue = d.choice("brick_colour", ["red", "brown", "yellow", "grey", "white"])
    h0, s0, v0 = {"red": (0.02, 0.65, 0.55), "brown": (0.06, 0.55, 0.35), "yellow": (0.11, 0.45, 0.7),
                  "grey": (0.08, 0.08, 0.5), "white": (0.1, 0.08, 0.85)}[hue]
    tone_var = d.uniform("tone_variation", 0.05, 0.35)
    mortar_v = d.uniform("mortar_brightness", 0.35, 0.85)
    wear = d.uniform("weathering", 0.0, 1.0)
    bevel = d.uniform("bevel", 0.2, 0.8) * mortar * 2
    layout = P.bricks(s, s, rows, per_row, offset, coords=N.warp(s, 0.004, 8, g))
    tone = per_cell(layout["cell"], rows * per_row, g)
    grain = N.fbm(s, 16, 4, generator=g)
    dirt = N.fbm(s, 4, 4, generator=g)
    chips = N.remap(N.fbm(s, 8, 5, generator=g), 0.72 - 0.15 * wear, 0.9)
    edge = layout["edge"] - mortar / 2
    body = N.remap(edge, 0, bevel)
    body = body * (1 - 0.6 * chips * N.remap(edge, 0, 4 * bevel).neg().add(1))
    brick_rgb = torch.stack([hsv(h0 + 0.03 * (t - 0.5), s0 * (1 - tone_var * (t - 0.5)), v0 * (1 - tone_var * t))
                             for t in torch.linspace(0, 1, 8)])
    idx = (tone * 7.999).long()
    bc = brick_rgb[idx].permute(2, 0, 1) * (0.85 + 0.3 * grain)[None]
    mortar_rgb = colour(hsv(0.1, 0.08, mortar_v), 0.9 + 0.2 * grain)
    base = mix(mortar_rgb, bc, body) * (1 - 0.35 * wear * N.remap(dirt, 0.5, 1.0))[None]
    height = 0.25 + 0.6 * body + 0.12 * grain * body + 0.05 * grain
    rough = 0.7 + 0.2 * (1 - body) + 0.1 * (grain - 0.5)
    cap = f"{'weathered ' if wear > 0.6 else ''}{hue} {bond}-bond bricks with {'pale' if mortar_v > 0.5 else 'dark'} mortar"
    return height, base, rough, None, 0.015, cap


def stone_wall(s: int, d: Draw):
    g = d.g
    cells = d.integer("stones_per_side", 3, 9)
    gap = d.uniform("joint_width", 0.04, 0.15)
    hue = d.uniform("stone_hue", 0.03, 0.14)
    sat = d.uniform("stone_saturation", 0.05, 0.35)
    val = d.uniform("stone_brightness", 0.3, 0.75)
    var = d.uniform("tone_variation", 0.1, 0.4)
    bulge = d.uniform("bulge", 0.3, 1.0)
    moss = d.uniform("moss", 0.0, 0.8)
    f1, f2, cid = N.worley(s, cells, g, jitter=0.9, coords=N.warp(s, 0.02, 4, g))
    edge = f2 - f1
    body = N.remap(edge, gap, gap + 0.15)
    tone = per_cell(cid, cells * cells, g)
    grain = N.fbm(s, 8, 5, generator=g)
    dome = (1 - f1.clamp(0, 1) ** 2) * bulge
    height = 0.2 + body * (0.4 + 0.35 * dome + 0.2 * grain)
    rgb = torch.stack([hsv(hue + 0.04 * (t - 0.5), sat, val * (1 - var * t)) for t in torch.linspace(0, 1, 8)])
    stone = rgb[(tone * 7.999).long()].permute(2, 0, 1) * (0.8 + 0.4 * grain)[None]
    joint = colour(hsv(0.08, 0.15, 0.25), 0.8 + 0.4 * grain)
    base = mix(joint, stone, body)
    moss_mask = N.remap(N.fbm(s, 4, 4, generator=g) * (1 - body * 0.7), 1 - moss * 0.6, 1.0)
    base = mix(base, colour(hsv(0.22, 0.55, 0.35), 0.7 + 0.5 * grain), moss_mask)
    rough = 0.75 + 0.2 * (1 - body) + 0.1 * moss_mask
    cap = f"irregular {'grey' if sat < 0.15 else 'warm'} stone wall{' with moss' if moss > 0.5 else ''}"
    return height, base, rough, None, 0.03, cap


def paving(s: int, d: Draw):
    g = d.g
    kind = d.choice("kind", ["cobblestone", "setts", "pavers"])
    n = d.integer("stones_per_side", 4, 10)
    gap = d.uniform("gap", 0.05, 0.2)
    val = d.uniform("brightness", 0.3, 0.7)
    hue = d.uniform("hue", 0.02, 0.12)
    sat = d.uniform("saturation", 0.05, 0.3)
    dome_h = d.uniform("dome", 0.3, 1.0)
    dirt = d.uniform("dirt", 0.0, 1.0)
    grain = N.fbm(s, 8, 5, generator=g)
    if kind == "cobblestone":
        f1, f2, cid = N.worley(s, n, g, jitter=0.8)
        body = N.remap(f2 - f1, gap, gap + 0.2)
        dome = (1 - (f1 / 0.7).clamp(0, 1) ** 2) * dome_h
    else:
        rows = max(2, n // 2 * 2)  # running bond repeats every two courses
        lay = P.bricks(s, s, rows, rows if kind == "setts" else max(2, rows // 2), 0.5, coords=N.warp(s, 0.01, 4, g))
        cid = lay["cell"]
        body = N.remap(lay["edge"], gap / (2 * n), gap / n + 0.02)
        dome = body * dome_h * 0.5
    tone = per_cell(cid, None, g)
    height = 0.15 + body * (0.45 + 0.3 * dome + 0.15 * grain)
    darkest = float(tone.min())
    stone = colour(hsv(hue, sat, val * (0.75 + 0.5 * darkest)), 0.8 + 0.4 * grain) * (0.75 + 0.5 * tone)[None]
    joint = colour(hsv(0.09, 0.3, 0.3 + 0.2 * dirt), 0.8 + 0.4 * N.fbm(s, 32, 3, generator=g))
    base = mix(joint, stone, body)
    rough = 0.65 + 0.25 * (1 - body) + 0.1 * grain
    return height, base, rough, None, 0.025, f"{'dirty ' if dirt > 0.6 else ''}{kind} paving"


def tiles(s: int, d: Draw):
    g = d.g
    shape = d.choice("shape", ["square", "hexagonal", "subway", "herringbone"])
    n = d.integer("tiles_per_side", 3, 10)
    grout = d.uniform("grout_width", 0.03, 0.1)
    hue = d.uniform("hue", 0.0, 1.0)
    sat = d.uniform("saturation", 0.0, 0.6)
    val = d.uniform("brightness", 0.2, 0.95)
    gloss = d.uniform("glaze_roughness", 0.04, 0.35)
    var = d.uniform("tile_variation", 0.0, 0.2)
    if shape == "square":
        lay = P.square_tiles(s, s, n)
    elif shape == "hexagonal":
        lay = P.hex_tiles(s, s, n)
    elif shape == "herringbone":
        ratio = d.choice("brick_ratio", [2, 3])
        periods = max(1, n // (2 * ratio))
        lay = P.herringbone(s, s, periods, ratio)
        n = 2 * ratio * periods  # cells (tile widths) per side
    else:
        lay = P.bricks(s, s, 2 * n, n, 0.5)
    body = N.remap(lay["edge"], grout / (2 * n), grout / n)
    tone = per_cell(lay["cell"], None, g)
    ripple = N.fbm(s, 4, 3, generator=g)
    tile_rgb = colour(hsv(hue, sat, val), torch.ones(s, s)) * (1 - var * tone)[None]
    grout_rgb = colour(hsv(0.1, 0.05, d.uniform("grout_brightness", 0.3, 0.9)), 0.9 + 0.2 * N.fbm(s, 32, 3, generator=g))
    base = mix(grout_rgb, tile_rgb, body)
    height = 0.3 + 0.5 * body + 0.03 * ripple * body
    rough = mix(torch.full((s, s), 0.85), gloss + 0.05 * ripple, body)
    return height, base, rough, None, 0.01, f"glossy {shape} ceramic tiles with {'light' if grout_rgb.mean() > 0.5 else 'dark'} grout"


def wood_planks(s: int, d: Draw):
    g = d.g
    rows = d.integer("boards", 3, 8)
    lengths = d.integer("pieces_per_board", 1, 3)
    lengths = max(1, min(lengths, rows // 3))  # pieces at least 3x longer than wide, as planks are
    ring = d.uniform("ring_density", 4.0, 14.0)
    hue = d.uniform("hue", 0.04, 0.11)
    sat = d.uniform("saturation", 0.3, 0.75)
    val = d.uniform("brightness", 0.25, 0.8)
    varnish = d.uniform("varnish_roughness", 0.15, 0.7)
    gap = d.uniform("gap", 0.01, 0.05)
    figure = d.uniform("figure", 0.5, 2.5)  # how far the grain lines wander (cathedral arches)
    layout = d.choice("layout", ["boards", "boards", "herringbone"])
    y, x = N.grid(s, s)
    if layout == "boards":
        stagger = torch.rand(rows, generator=g)
        lay = P.planks(s, s, rows, lengths, stagger)
        board = per_cell(lay["cell"], None, g)
        # flat-sawn grain: lines along the board (x), wandering slowly along it, with long
        # pores; the noise is stretched along x by integer factors, so it still tiles
        wander = N.fbm(s, 2, 4, generator=g, coords=(y * 4 * rows, x)).double() - 0.5
        phase = round(ring) * rows * y + 7 * board.double() + figure * wander
        pores = N.fbm(s, 8, 3, generator=g, coords=(y * 8, x)).float()
    else:  # herringbone parquet: the grain follows each block's long side
        ratio = d.choice("block_ratio", [3, 4])
        lay = P.herringbone(s, s, max(1, rows // 4), ratio)
        board = per_cell(lay["cell"], None, g)
        wander = N.fbm(s, 4, 3, generator=g).double() - 0.5
        phase = max(1, round(ring / 3)) * lay["v"].double() + 7 * board.double() + 0.3 * figure * wander
        pores = N.fbm(s, 32, 2, generator=g).float()
        lay = {**lay, "edge": lay["edge"] * 2 * ratio * max(1, rows // 4) / rows}  # joints as wide as the boards' (in board units)
    rings = torch.sin(2 * math.pi * phase)
    late = N.remap((0.5 + 0.5 * rings).float(), 0.55, 0.95)  # dark latewood lines
    grain = 1 - 0.6 * late - 0.25 * N.remap(pores, 0.6, 0.9)
    body = N.remap(lay["edge"], gap / (2 * rows), gap / rows + 0.004)
    wood = colour(hsv(hue, sat, val), 0.7 + 0.35 * grain) * (0.85 + 0.3 * board)[None]
    base = mix(colour(hsv(hue, sat, val * 0.25), torch.ones(s, s)), wood, body)
    height = 0.2 + 0.7 * body + 0.04 * grain
    rough = varnish + 0.1 * (1 - grain) + 0.3 * (1 - body)
    kind = "wood floor planks" if layout == "boards" else "herringbone parquet"
    return height, base, rough, None, 0.008, f"{'varnished ' if varnish < 0.35 else ''}{kind}"


def bark(s: int, d: Draw):
    g = d.g
    cells = d.integer("plates", 3, 8)
    crack = d.uniform("crack_depth", 0.3, 0.9)
    hue = d.uniform("hue", 0.05, 0.1)
    sat = d.uniform("saturation", 0.1, 0.45)
    val = d.uniform("brightness", 0.15, 0.5)
    stretch = d.integer("vertical_stretch", 2, 4)  # integer: keeps the pattern periodic
    lichen = d.uniform("lichen", 0.0, 0.7)
    fib = d.uniform("fibre", 0.2, 0.8)
    y, x = N.grid(s, s)
    wy, wx = N.warp(s, 0.06, 4, g)
    f1, f2, cid = N.worley(s, cells, g, coords=(wy, wx * stretch))
    plates = N.remap(f2 - f1, 0.05, 0.3)
    fibres = N.fbm((s, s), 2, 5, generator=g, coords=(wy, wx * 6))
    height = 0.2 + (1 - crack) * 0.3 + crack * 0.6 * plates + fib * 0.15 * fibres
    b = colour(hsv(hue, sat, val), 0.6 + 0.6 * height)
    lich = N.remap(N.fbm(s, 4, 4, generator=g) * plates, 0.85 - lichen * 0.5, 1.0)
    base = mix(b, colour(hsv(0.2, 0.25, 0.6), torch.ones(s, s)), lich)
    rough = 0.8 + 0.15 * (1 - plates)
    return height, base, rough, None, 0.04, f"{'grey ' if sat < 0.2 else 'brown '}tree bark{' with lichen' if lichen > 0.4 else ''}"


def metal(s: int, d: Draw):
    g = d.g
    finish_ = d.choice("finish", ["brushed", "polished", "painted", "rusty"])
    hue = d.uniform("hue", 0.0, 0.15)
    tint = d.uniform("tint", 0.0, 0.5)
    val = d.uniform("brightness", 0.55, 0.95)
    rough0 = d.uniform("roughness", 0.08, 0.45)
    streaks = d.integer("streak_periods", 32, 128)
    wear = d.uniform("wear", 0.0, 1.0)
    dents = d.uniform("dents", 0.0, 1.0)
    metal_rgb = colour(hsv(hue, tint, val), torch.ones(s, s))
    y, x = N.grid(s, s)
    # brushed: streaks along y, fine across x (integer coordinate scales keep it periodic)
    brushed = N.fbm((s, s), 2, 4, generator=g, coords=(y, x * 8)) if finish_ == "brushed" else None
    fine = (N.fbm((s, s), 2, 3, generator=g, coords=(y, x * max(1, streaks // 4))) if finish_ == "brushed"
            else N.fbm(s, 16, 4, generator=g))
    bump = N.fbm(s, 2, 4, generator=g) * dents
    height = 0.5 + 0.3 * bump + 0.05 * fine
    rough = rough0 + 0.15 * (fine - 0.5) + (0.1 if finish_ == "brushed" else 0.0)
    metallic = torch.ones(s, s)
    base = metal_rgb * (0.9 + 0.1 * fine)[None]
    if brushed is not None:
        base = base * (0.95 + 0.1 * brushed)[None]
    if finish_ == "polished":
        rough = (rough * 0.3).clamp_min(0.03)
    if finish_ == "painted":
        paint = hsv(d.uniform("paint_hue", 0, 1), d.uniform("paint_saturation", 0.3, 0.9), d.uniform("paint_brightness", 0.2, 0.8))
        chipped = N.remap(N.fbm(s, 8, 5, generator=g), 0.55 + 0.35 * (1 - wear), 0.62 + 0.35 * (1 - wear))
        painted = 1 - chipped
        base = mix(base, colour(paint, 0.9 + 0.1 * fine), painted)
        metallic = 1 - painted
        rough = mix(rough, torch.full_like(rough, 0.45) + 0.1 * fine, painted)
        height = height + 0.08 * painted
    if finish_ == "rusty":
        rust = N.remap(N.fbm(s, 4, 6, generator=g), 0.6 - 0.35 * wear, 0.75 - 0.3 * wear)
        rust_rgb = colour(hsv(0.05, 0.75, 0.35), 0.6 + 0.6 * N.fbm(s, 32, 3, generator=g))
        base = mix(base, rust_rgb, rust)
        metallic = 1 - rust  # rust is an oxide: not metallic
        rough = mix(rough, torch.full_like(rough, 0.9), rust)
        height = height + 0.1 * rust * N.fbm(s, 32, 3, generator=g)
    return height, base, rough, metallic, 0.005, f"{finish_} {'steel' if tint < 0.2 else 'copper' if hue < 0.08 else 'brass'} metal"


def fabric(s: int, d: Draw):
    g = d.g
    threads = d.integer("threads_per_side", 16, 64)
    twill = d.choice("weave", [1, 2])
    hue = d.uniform("warp_hue", 0, 1)
    hue2 = hue + d.uniform("weft_hue_shift", -0.1, 0.1)
    sat = d.uniform("saturation", 0.1, 0.8)
    val = d.uniform("brightness", 0.2, 0.85)
    fuzz = d.uniform("fuzz", 0.0, 0.5)
    sheen = d.uniform("sheen_roughness", 0.6, 0.95)
    threads = threads // 2 * 2
    lay = P.weave(s, s, threads, twill=twill)
    fz = N.fbm(s, 32, 3, generator=g)
    warp_rgb = colour(hsv(hue, sat, val), torch.ones(s, s))
    weft_rgb = colour(hsv(hue2, sat * 0.8, val * 0.85), torch.ones(s, s))
    base = torch.where(lay["warp"][None], warp_rgb, weft_rgb) * (0.7 + 0.3 * lay["height"] + fuzz * 0.2 * (fz - 0.5))[None]
    height = 0.2 + 0.7 * lay["height"] + fuzz * 0.1 * fz
    rough = sheen + 0.05 * fz
    return height, base, rough, None, 0.012, f"{'twill' if twill == 2 else 'plain'}-woven fabric"


def leather(s: int, d: Draw):
    g = d.g
    cells = d.integer("grain_cells", 24, 64)
    depth = d.uniform("grain_depth", 0.3, 1.0)
    hue = d.uniform("hue", 0.0, 0.12)
    sat = d.uniform("saturation", 0.2, 0.8)
    val = d.uniform("brightness", 0.08, 0.6)
    rough0 = d.uniform("roughness", 0.3, 0.7)
    creases = d.uniform("creases", 0.0, 1.0)
    wear = d.uniform("wear", 0.0, 0.6)
    f1, f2, _ = N.worley(s, cells, g, coords=N.warp(s, 0.01, 8, g))
    pebble = N.remap(f2 - f1, 0.0, 0.35)
    crease = N.ridged(N.fbm(s, 4, 4, generator=g)) * creases
    height = 0.3 + 0.5 * pebble * depth - 0.25 * N.remap(crease, 0.7, 1.0)
    worn = N.remap(N.fbm(s, 4, 4, generator=g), 1 - wear, 1.0)
    base = colour(hsv(hue, sat, val), 0.85 + 0.25 * pebble) * (1 + 0.4 * worn)[None]
    rough = rough0 + 0.15 * (1 - pebble) - 0.2 * worn
    return height, base, rough, None, 0.012, f"{'worn ' if wear > 0.4 else ''}pebbled leather"


def ground(s: int, d: Draw):
    g = d.g
    kind = d.choice("kind", ["soil", "gravel", "sand"])
    pebbles = d.integer("pebbles_per_side", 6, 24)
    cover = d.uniform("pebble_cover", 0.0, 1.0) * (kind != "sand")
    hue = d.uniform("hue", 0.05, 0.12)
    sat = d.uniform("saturation", 0.15, 0.5)
    val = d.uniform("brightness", 0.2, 0.7)
    ripples = d.uniform("ripples", 0.0, 1.0) * (kind == "sand")
    wet = d.uniform("wetness", 0.0, 0.6)
    base_n = N.fbm(s, 4, 6, generator=g)
    f1, f2, cid = N.worley(s, pebbles, g)
    pebble = N.remap(1 - f1, 1 - 0.45 * cover - 0.05, 1.0) if cover > 0 else torch.zeros(s, s)
    y, x = N.grid(s, s)
    wy, wx = N.warp(s, 0.05, 4, g)
    rip = (0.5 + 0.5 * torch.sin(2 * math.pi * 12 * wy)).float() * ripples
    height = 0.3 + 0.3 * base_n + 0.35 * pebble + 0.2 * rip
    tone = per_cell(cid, None, g)
    soil = colour(hsv(hue, sat, val * (1 - 0.4 * wet)), 0.7 + 0.5 * base_n)
    stone = colour(hsv(0.08, 0.1, 0.5), torch.ones(s, s)) * (0.6 + 0.6 * tone)[None]
    base = mix(soil, stone, pebble)
    rough = 0.9 - 0.4 * wet * (1 - pebble) - 0.1 * pebble
    tint = "reddish" if hue < 0.07 else "brown" if sat > 0.3 else "grey-brown"
    return height, base, rough, None, 0.02, f"{'wet ' if wet > 0.4 else 'dry '}{tint} {kind} ground"


def concrete(s: int, d: Draw):
    g = d.g
    kind = d.choice("kind", ["concrete", "plaster", "stucco"])
    val = d.uniform("brightness", 0.35, 0.85)
    hue = d.uniform("hue", 0.05, 0.15)
    sat = d.uniform("saturation", 0.0, 0.15)
    pores = d.uniform("pores", 0.0, 1.0)
    pore_cells = d.integer("pore_cells", 16, 64)
    stains = d.uniform("stains", 0.0, 1.0)
    relief = d.uniform("relief", 0.1, 1.0)
    n1 = N.fbm(s, 4, 6, generator=g)
    f1, _, _ = N.worley(s, pore_cells, g)
    pore = N.remap(0.25 - f1, 0.0, 0.1) * pores
    bumps = N.fbm(s, 16, 3, generator=g) if kind == "stucco" else n1
    height = 0.5 + 0.3 * relief * (bumps - 0.5) - 0.3 * pore
    stain = N.remap(N.fbm(s, 2, 4, generator=g), 1 - 0.5 * stains, 1.0)
    base = colour(hsv(hue, sat, val), 0.85 + 0.25 * n1) * (1 - 0.5 * pore - 0.3 * stain)[None]
    rough = 0.8 + 0.15 * n1
    return height, base, rough, None, 0.02, f"{'stained ' if stains > 0.6 else ''}{kind} wall"


def marble(s: int, d: Draw):
    g = d.g
    kind = d.choice("kind", ["marble", "marble", "terrazzo"])
    val = d.uniform("brightness", 0.15, 0.95)
    hue = d.uniform("hue", 0.0, 1.0)
    sat = d.uniform("saturation", 0.0, 0.25)
    vein_density = d.integer("veins", 1, 3)
    vein_contrast = d.uniform("vein_contrast", 0.3, 0.9)
    vein_width = d.uniform("vein_width", 0.02, 0.08)
    turbulence = d.uniform("turbulence", 0.4, 1.6)
    polish = d.uniform("polish_roughness", 0.03, 0.3)
    chip_cells = d.integer("chips_per_side", 10, 28)
    coverage = d.uniform("chip_coverage", 0.45, 0.9)
    if kind == "marble":
        # veins: where a domain-warped fractal noise crosses its middle (random, branching
        # networks rather than parallel bands), thickness varying along them, a soft halo,
        # and a thinner second network; dark veins on light stone, light on dark stone
        wy, wx = N.warp(s, 0.3 * turbulence, 2, g)
        width = vein_width * (0.3 + 1.4 * N.fbm(s, 4, 3, generator=g).double())
        r1 = (N.fbm(s, vein_density + 1, 6, gain=0.55, generator=g, coords=(wy, wx)).double() - 0.5).abs() * 2
        veins = torch.exp(-((r1 / width) ** 2)) + 0.15 * torch.exp(-((r1 / (4 * width)) ** 2))
        r2 = (N.fbm(s, 2 * vein_density + 3, 5, generator=g, coords=(wy, wx)).double() - 0.5).abs() * 2
        veins = (veins + 0.4 * torch.exp(-((r2 / (0.4 * width)) ** 2))).clamp(0, 1).float() * vein_contrast
        cloud = 0.9 + 0.2 * N.fbm(s, 2, 5, generator=g)
        stone = colour(hsv(hue, sat, val), cloud)
        if val < 0.4:
            vein_colour = colour(hsv(hue + 0.05, sat * 0.5, 0.9), torch.ones(s, s))
        else:
            vein_colour = colour(hsv(hue + d.uniform("vein_hue", -0.1, 0.1), sat + 0.15, val * 0.35),
                                 torch.ones(s, s))
        base = mix(stone, vein_colour, veins)
        height = 0.5 - 0.01 * veins
        rough = polish + 0.05 * N.fbm(s, 8, 3, generator=g) + 0.05 * veins
        caption = f"polished {'dark' if val < 0.4 else 'white' if val > 0.75 else ''} veined marble".replace("  ", " ")
    else:
        # terrazzo: angular chips of two sizes scattered in a cement matrix
        matrix = colour(hsv(hue, sat * 0.5, val), 0.95 + 0.1 * N.fbm(s, 16, 3, generator=g))
        # marble and stone chips: mostly near-neutral, around one hue
        palette = torch.stack([hsv(hue + 0.08 * (k - 2), (sat + 0.1) * (k % 3) / 2, 0.15 + 0.8 * ((k * 0.37) % 1))
                               for k in range(5)])
        base, chip_any = matrix, torch.zeros(s, s)
        for cells, gap in ((chip_cells, d.uniform("chip_gap", 0.12, 0.35)), (chip_cells * 3, 0.2)):
            f1, f2, cid = N.worley(s, cells, g, jitter=0.9)
            keep = (per_cell(cid, None, g) < coverage).float()
            chip = N.remap(f2 - f1, gap, gap + 0.04) * keep * (1 - chip_any)
            tone = per_cell(cid, None, g)
            chips = palette[(tone * 4.999).long()].permute(2, 0, 1) * (0.85 + 0.3 * per_cell(cid, None, g))[None]
            base = mix(base, chips, chip)
            chip_any = (chip_any + chip).clamp(0, 1)
        height = 0.5 + 0.01 * chip_any
        rough = polish + 0.05 * N.fbm(s, 8, 3, generator=g) + 0.1 * (1 - chip_any)
        caption = "polished terrazzo"
    return height, base, rough, None, 0.002, caption


def plastic(s: int, d: Draw):
    g = d.g
    hue = d.uniform("hue", 0, 1)
    sat = d.uniform("saturation", 0.0, 0.9)
    val = d.uniform("brightness", 0.1, 0.9)
    rough0 = d.uniform("roughness", 0.1, 0.7)
    texture = d.choice("texture", ["smooth", "grained", "dimpled"])
    scale = d.integer("texture_cells", 16, 64)
    scratches = d.uniform("scratches", 0.0, 1.0)
    depth = d.uniform("texture_depth", 0.2, 1.0)
    if texture == "dimpled":
        f1, _, _ = N.worley(s, scale, g)
        t = 1 - N.remap(f1, 0.0, 0.5)
    elif texture == "grained":
        t = N.fbm(s, scale // 2, 3, generator=g)
    else:
        t = N.fbm(s, 4, 3, generator=g) * 0.2
    y, x = N.grid(s, s)
    scr = N.remap(N.ridged(N.perlin((s, s), 2, g, coords=(y, x * 16))), 0.97, 1.0) * scratches
    height = 0.5 + 0.3 * depth * (t - 0.5) - 0.1 * scr
    base = colour(hsv(hue, sat, val), torch.ones(s, s) - 0.05 * t)
    rough = rough0 + 0.1 * t + 0.2 * scr
    return height, base, rough, None, 0.008, f"{texture} {'glossy' if rough0 < 0.3 else 'matte'} plastic"


def rock(s: int, d: Draw):
    """A natural rock face: large irregular relief (folds, angular facets, layered ledges
    and a few cracks) of several hundredths of the texture's width and more, the scale of
    the real rock walls the other recipes lack (data.procedural.mixes, mix 4)."""
    g = d.g
    kind = d.choice("kind", ["sandstone", "granite", "slate", "limestone", "basalt"])
    h0, s0, v0 = {"sandstone": (0.06, 0.5, 0.7), "granite": (0.05, 0.08, 0.55), "slate": (0.6, 0.08, 0.3),
                  "limestone": (0.12, 0.15, 0.75), "basalt": (0.08, 0.05, 0.22)}[kind]
    scale = d.integer("form_period", 1, 3)  # lattice cells of the largest forms per side
    facets = d.uniform("facets", 0.0, 1.0)  # angular, flaking relief against rounded folds
    layers = d.integer("layers", 3, 10)
    strata = d.uniform("strata", 0.0, 1.0)
    crack = d.uniform("cracks", 0.0, 1.0)
    tone_var = d.uniform("tone_variation", 0.1, 0.4)
    lichen = d.uniform("lichen", 0.0, 0.6)
    rough0 = d.uniform("roughness", 0.45, 0.9)
    depth = d.uniform("depth", 0.04, 0.12)
    wy, wx = N.warp(s, 0.25, 2, g)
    forms = N.fbm(s, scale, 7, gain=0.55, generator=g, coords=(wy, wx))
    flakes = N.ridged(N.fbm(s, 2 * scale, 6, gain=0.6, generator=g, coords=(wy, wx))) ** 2
    # ledges: a sawtooth across warped layers, each a sloping shelf ending in a sharp drop
    saw = torch.frac(layers * wy.float() + 1.5 * forms + 16.0)
    ledge = N.remap(saw, 0.0, 0.9) - N.remap(saw, 0.9, 1.0)
    f1, f2, _ = N.worley(s, d.integer("crack_cells", 2, 5), g, coords=(wy, wx))
    cracks = (1 - N.remap(f2 - f1, 0.0, 0.03)) * N.remap(torch.tensor(crack), 0.5, 1.0)  # none below 0.5
    fine = N.fbm(s, 16, 4, generator=g)
    height = 0.6 * forms + 0.5 * facets * flakes + 0.4 * strata * ledge - 0.3 * cracks + 0.05 * fine
    height = _norm(height) * 0.9 + 0.05
    tone = N.fbm(s, 4, 5, generator=g)
    rgb = hsv(h0 + d.uniform("hue_shift", -0.015, 0.015), s0, v0)
    shade = (1 - tone_var) + tone_var * (0.5 * tone + 0.5 * height) + 0.1 * (fine - 0.5)
    base = colour(rgb, shade) * (1 - 0.4 * cracks)[None]
    lich = N.remap(N.fbm(s, 8, 4, generator=g) * (1 - 0.5 * cracks), 1 - lichen * 0.5, 1.0)
    base = mix(base, colour(hsv(0.2, 0.3, 0.5), 0.8 + 0.4 * fine), lich)
    rough = rough0 + 0.12 * (0.5 - height) + 0.08 * (fine - 0.5) + 0.05 * lich
    shape = "flaking" if facets > 0.5 else "weathered"
    cap = f"{shape} {kind} rock face{' in layers' if strata > 0.5 else ''}{' with cracks' if crack > 0.7 else ''}"
    return height, base, rough, None, depth, cap


RECIPES: dict[str, Callable] = {
    "brick": brick,
    "stone_wall": stone_wall,
    "paving": paving,
    "tiles": tiles,
    "wood_planks": wood_planks,
    "bark": bark,
    "metal": metal,
    "fabric": fabric,
    "leather": leather,
    "ground": ground,
    "concrete": concrete,
    "marble": marble,
    "plastic": plastic,
    "rock": rock,
}
#: What mixes 1-3 draw from (their datasets stay as they were made); mix 4 adds the rock.
CATEGORIES = tuple(c for c in RECIPES if c != "rock")
ALL_CATEGORIES = tuple(RECIPES)


def make(category: str, size: int = 256, generator: torch.Generator | None = None) -> tuple[MaterialMaps, str, dict]:
    """One procedural material of ``category``: (maps, caption, parameters)."""
    from controlmat.errors import InputError

    if category not in RECIPES:
        raise InputError(f"unknown category {category!r}; choose from {', '.join(ALL_CATEGORIES)}")
    d = Draw(generator if generator is not None else torch.Generator().manual_seed(torch.seed()))
    height, base, rough, metallic, depth, caption = RECIPES[category](size, d)
    meta = {"category": category, "caption": caption, "params": d.params, "tileable": True}
    maps = finish(base, _norm(height) * 0.9 + 0.05 if height.max() > 1 or height.min() < 0 else height,
                  rough, metallic, depth=depth, meta=meta)
    # A random circular shift: joints and cells never line up with the texture's border.
    dy, dx = (int(v) for v in torch.randint(0, size, (2,), generator=d.g))
    maps = maps.roll(dy, dx)
    maps.meta.update(meta)
    return maps, caption, d.params
