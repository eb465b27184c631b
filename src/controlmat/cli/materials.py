"""``controlmat info``, ``convert`` and ``render``: material folders in and out."""

from __future__ import annotations

import argparse
from pathlib import Path

from controlmat.choices import TONEMAPS
from controlmat.cli.common import EXIT_OK
from controlmat.errors import InputError


def cmd_info(args: argparse.Namespace) -> int:
    from controlmat.material.info import describe

    print(describe(Path(args.folder), preset=args.preset, normal=args.normal,
                   resize=args.resize, as_json=args.json))
    return EXIT_OK



def cmd_convert(args: argparse.Namespace) -> int:
    from controlmat.material.export import parse_exports, write_exports
    from controlmat.material.io import read_material, write_material

    formats = parse_exports(args.export)
    maps = read_material(args.src, preset=args.from_preset, normal=args.normal, resize=args.resize)
    dst = Path(args.dst)
    name = args.name or dst.name
    out_normal = args.out_normal

    def hook(tmp: Path, files: dict[str, str]) -> None:
        write_exports(maps, tmp, files, formats, name=name, normal=out_normal)

    write_material(maps, dst, preset=args.preset, bits=args.bits, normal=out_normal,
                   height_exr=args.height_exr, overwrite=args.overwrite, name=name, hook=hook)
    if not args.quiet:
        written = sorted(p.name for p in dst.iterdir())
        print(f"wrote {dst} ({args.preset} preset): {', '.join(written)}")
    return EXIT_OK



def cmd_render(args: argparse.Namespace) -> int:
    import os

    from controlmat.material.images import write_image
    from controlmat.material.io import read_material
    from controlmat.render.previews import preview
    from controlmat.render.shading import Camera
    from controlmat.render.tonemap import to_display

    out = Path(args.output)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg", ".exr"):
        raise InputError(f"{out}: the output must be .png, .jpg or .exr (linear HDR)")
    if args.size is not None and not 16 <= args.size <= 8192:
        raise InputError(f"--size must be between 16 and 8192, got {args.size}")
    if args.tile < 1 or args.tile > 16:
        raise InputError(f"--tile must be between 1 and 16, got {args.tile}")
    maps = read_material(args.folder, normal=args.normal, resize=args.resize)
    camera = Camera(fov=args.fov) if args.fov else None
    rgb = preview(maps, args.light, rotate=args.rotate, size=args.size, clay_render=args.clay,
                  tile=args.tile, sphere=args.sphere, camera=camera, self_occlusion=args.shadows)
    if out.suffix.lower() == ".exr":
        pixels = rgb.float().numpy().transpose(1, 2, 0)
    else:
        pixels = to_display(rgb, ev=args.ev, method=args.tonemap).float().numpy().transpose(1, 2, 0)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    try:
        write_image(tmp, pixels, bits=8)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    if not args.quiet:
        print(f"wrote {out} ({rgb.shape[-1]}x{rgb.shape[-2]}, light {args.light})")
    return EXIT_OK



def register(sub) -> None:
    from controlmat.material.presets import PRESETS, WRITE_PRESETS

    def common_read(p: argparse.ArgumentParser, flag: str = "--preset") -> None:
        p.add_argument(flag, dest="from_preset" if flag != "--preset" else "preset",
                       choices=list(PRESETS), default=None,
                       help="naming preset of the source folder (default: detected)")
        p.add_argument("--normal", choices=["gl", "dx", "auto"], default=None,
                       help="normal convention of the source maps where detection is wrong; "
                       "auto: measured from the map's curl")
        p.add_argument("--resize", action="store_true",
                       help="resample maps whose size differs from the basecolor's")

    p = sub.add_parser("info", help="describe a material folder: maps, preset, sizes, "
                       "conventions, warnings")
    p.add_argument("folder", help="folder of maps")
    common_read(p)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("convert", help="rewrite a material folder in another naming preset, "
                       "bit depth or normal convention, with exports")
    p.add_argument("src", help="source folder of maps")
    p.add_argument("dst", help="destination folder (must not exist unless --overwrite)")
    p.add_argument("--preset", choices=list(WRITE_PRESETS), default="controlmat",
                   help="naming preset to write (default: controlmat)")
    common_read(p, "--from-preset")
    p.add_argument("--out-normal", choices=["gl", "dx"], default="gl",
                   help="normal convention to write (default: gl)")
    p.add_argument("--bits", type=int, choices=[8, 16], default=None,
                   help="bits per channel of every map (default: 8, height 16)")
    p.add_argument("--height-exr", action="store_true", help="write height as 32-bit float EXR")
    p.add_argument("--export", default=None, metavar="FORMATS",
                   help="also write exports: comma-separated glb,mtlx,usda,zip")
    p.add_argument("--name", default=None, help="material name in file names (default: DST's name)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing destination")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=cmd_convert)


    p = sub.add_parser("render", help="render a material folder: named light rigs or an HDR, "
                       "clay, tiling, sphere")
    p.add_argument("folder", help="folder of maps")
    p.add_argument("-o", "--output", required=True, help="output image: .png/.jpg (sRGB) or "
                   ".exr (linear HDR)")
    p.add_argument("--light", default="studio",
                   help="flash, sun, overcast, studio, or an environment map (.hdr/.exr)")
    p.add_argument("--rotate", type=float, default=0.0, help="rotate the environment (degrees)")
    p.add_argument("--size", type=int, default=None, help="longer side of the output (pixels)")
    p.add_argument("--clay", action="store_true", help="grey clay: the geometry only")
    p.add_argument("--tile", type=int, default=1, help="show an N x N tiling (seams show)")
    p.add_argument("--sphere", action="store_true", help="render on a sphere")
    p.add_argument("--shadows", action="store_true",
                   help="the relief shadows itself (ambient occlusion and sun shadows from the height, scaled "
                        "to match the normals), as in the training and evaluation photos; plane only")
    p.add_argument("--fov", type=float, default=None,
                   help="perspective camera field of view in degrees (default: orthographic)")
    p.add_argument("--ev", type=float, default=None, help="fixed exposure (default: automatic)")
    p.add_argument("--tonemap", choices=list(TONEMAPS), default="aces")
    p.add_argument("--normal", choices=["gl", "dx", "auto"], default=None,
                   help="normal convention of the maps where detection is wrong")
    p.add_argument("--resize", action="store_true", help="resample maps of other sizes")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_render)
