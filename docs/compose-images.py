#!/usr/bin/env python3
"""Rebuild the README's images in docs/images/ from the example graphs.

    python3 docs/compose-images.py            # every image
    python3 docs/compose-images.py NAME ...   # only these (names as in IMAGES below)
    python3 docs/compose-images.py --list

Run it from the repository root after a change to a shipped model or to a graph
whose outputs the README shows. Each image is built by its graph (through
`cargo run --release -- build`, so from the cache where nothing changed) and
then drawn from the graph's previews, which `styledem preview` renders: side by
side at one height with 6 px white gaps, and an optional caption strip.
Previews are enlarged nearest-neighbour (one cell stays one block, as every
preview draws it) and shrunk with Lanczos. Needs Pillow (`pip install pillow`);
the captions use DejaVu Sans where it is installed.
"""

import os
import subprocess
import sys

from PIL import Image, ImageDraw, ImageFont

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "graphs", "out")
IMAGES_DIR = os.path.join(ROOT, "docs", "images")
GAP = 6
CAPTION = 22

# name -> (graph to build, a list of them, or None; how to draw it)
# (SOURCE paths are from the repository root, PNG paths from graphs/out)
#   ("preview", SOURCE, MAX_SIZE): `styledem preview SOURCE --max-size MAX_SIZE`
#   ("copy", PNG): a preview as the graph wrote it
#   ("row", HEIGHT, [(PNG, caption or None), ...]): side by side at HEIGHT px
#   ("split", HEIGHT, PNG, N, SIZE): PNG cut into N × N tiles of SIZE px that share
#       their edge pixels (as engine tiles share their edge samples), drawn apart at HEIGHT px
#   ("cascade", HEIGHT, SMALL, LARGE): SMALL at half HEIGHT beside LARGE, top-aligned
IMAGES = {
    "graph-sketch": (
        "sketch",
        ("row", 160, [("sketch/sketch.png", None), ("sketch/drained.png", None)]),
    ),
    "graph-style-brush": ("style-brush", ("preview", "graphs/out/style-brush.tif", 256)),
    "graph-tile-retarget-stitch": (
        "tile-retarget-stitch",
        ("preview", "graphs/out/tile-retarget-stitch.tif", 256),
    ),
    "graph-world-tiles": ("world-tiles", ("split", 231, "world/preview.png", 2, 253)),
    "graph-super-resolve-90m": (
        "super-resolve-90m",
        (
            "row",
            300,
            [
                ("sr90/low-540m.png", "input, 540 m"),
                ("sr90/bicubic-90m.png", "bicubic"),
                ("sr90/undrained-90m.png", "without the drainage stage"),
                ("sr90/sr-90m.png", "SuperResolve"),
                ("sr90/real-90m.png", "real 90 m"),
            ],
        ),
    ),
    "graph-cascade-90m": (
        "cascade-90m",
        (
            "row",
            300,
            [
                ("cascade90/low-3240m.png", "input, 3240 m"),
                ("cascade90/undrained-90m.png", "without the drainage stage"),
                ("cascade90/cascade-90m.png", "Cascade"),
                ("cascade90/real-90m.png", "real 90 m"),
            ],
        ),
    ),
    "graph-brush-super-resolve-90m": (
        "brush-super-resolve-90m",
        ("row", 320, [("brush-sr90/edited-540m.png", None), ("brush-sr90/sr-90m.png", None)]),
    ),
    "graph-latents-540m": (
        "latents-540m",
        (
            "row",
            192,
            [
                ("latents/real.png", None),
                ("latents/encoded.png", None),
                ("latents/sampled.png", None),
                ("latents/mixed.png", None),
                ("latents/between.png", None),
            ],
        ),
    ),
    "graph-style-mix-sweep": (
        "style-mix-sweep",
        (
            "row",
            160,
            [
                ("style-mix/structure.png", "structure (encoded)"),
                ("style-mix/level8.png", "level 8"),
                ("style-mix/level6.png", "level 6"),
                ("style-mix/level4.png", "level 4"),
                ("style-mix/level2.png", "level 2"),
                ("style-mix/style.png", "style (sampled)"),
            ],
        ),
    ),
    "graph-interpolation": (
        "interpolation",
        (
            "row",
            160,
            [
                ("interpolation/a0.png", "alpha 0 (encoded)"),
                ("interpolation/a25.png", "alpha 0.25"),
                ("interpolation/a50.png", "alpha 0.5"),
                ("interpolation/a75.png", "alpha 0.75"),
                ("interpolation/a100.png", "alpha 1 (sampled)"),
            ],
        ),
    ),
    "graph-copy-paste": (
        "copy-paste",
        (
            "row",
            160,
            [
                ("copy-paste/target.png", "target"),
                ("copy-paste/source.png", "source (retargeted)"),
                ("copy-paste/pasted.png", "pasted"),
                ("copy-paste/coherent.png", "encoded, regenerated"),
            ],
        ),
    ),
    "graph-style-brush-540m": (
        "style-brush-540m",
        (
            "row",
            222,
            [
                ("style-brush-540m/original.png", None),
                ("style-brush-540m/restyled.png", None),
                ("style-brush-540m/brushed.png", None),
            ],
        ),
    ),
    "graph-cascade-sketch": (
        "cascade-sketch",
        ("cascade", 744, "cascade/sketch-3240m.png", "cascade/world-90m.png"),
    ),
    "graph-erode": (
        ["erode-super-resolve-90m", "erode-cascade-sketch"],
        (
            "row",
            240,
            [
                ("erode90/sr-90m.png", "SuperResolve: breaching 7,283 m³/km²"),
                ("erode90/eroded-90m.png", "Erode, 50,000 years: 1,922"),
                ("cascade-erode/world-90m.png", "Cascade of a sketch: 1,386"),
                ("cascade-erode/aged-90m.png", "Erode, 60,000 years: 1"),
            ],
        ),
    ),
}


def resized(im, width, height):
    """Nearest-neighbour when enlarging (one cell stays one block), Lanczos when shrinking."""
    return im.resize((width, height), Image.NEAREST if height >= im.height else Image.LANCZOS)


def scaled(path, height, width=None):
    """A preview at `height` px (and `width`, or keeping its aspect)."""
    im = Image.open(os.path.join(OUT, path)).convert("RGB")
    return resized(im, width if width is not None else round(im.width * height / im.height), height)


def font():
    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(name, 10)
        except OSError:
            pass
    return ImageFont.load_default()


def row(height, tiles):
    ims = [(scaled(p, height), cap) for p, cap in tiles]
    strip = CAPTION if any(cap for _, cap in ims) else 0
    width = sum(im.width for im, _ in ims) + GAP * (len(ims) - 1)
    sheet = Image.new("RGB", (width, height + strip), "white")
    draw, f = ImageDraw.Draw(sheet), font()
    x = 0
    for im, cap in ims:
        sheet.paste(im, (x, 0))
        if cap:
            tw = draw.textlength(cap, font=f)
            draw.text((x + (im.width - tw) / 2, height + 5), cap, fill="black", font=f)
        x += im.width + GAP
    return sheet


def split(height, path, n, size):
    im = Image.open(os.path.join(OUT, path)).convert("RGB")
    if im.width != im.height or im.width != n * (size - 1) + 1:
        raise ValueError(f"{path}: {im.width}×{im.height} px is not {n} × {n} tiles of {size}")
    step = size - 1
    side = n * height + (n - 1) * GAP
    sheet = Image.new("RGB", (side, side), "white")
    for i in range(n):
        for j in range(n):
            tile = im.crop((j * step, i * step, j * step + size, i * step + size))
            sheet.paste(resized(tile, height, height), (j * (height + GAP), i * (height + GAP)))
    return sheet


def cascade(height, small, large):
    a = scaled(small, height // 2, height // 2)
    b = scaled(large, height)
    sheet = Image.new("RGB", (a.width + GAP + b.width, height), "white")
    sheet.paste(a, (0, 0))
    sheet.paste(b, (a.width + GAP, 0))
    return sheet


def styledem(*args):
    """Runs the CLI; its report goes to stdout only when it fails."""
    run = subprocess.run(
        ["cargo", "run", "--release", "--quiet", "--", *args], cwd=ROOT, capture_output=True, text=True
    )
    if run.returncode != 0:
        sys.stderr.write(run.stdout + run.stderr)
        raise SystemExit(f"styledem {' '.join(args)} failed")


def make(name):
    graph, how = IMAGES[name]
    for g in [graph] if isinstance(graph, str) else graph or []:
        styledem("build", f"graphs/{g}.ron")
    dest = os.path.join(IMAGES_DIR, f"{name}.png")
    kind = how[0]
    if kind == "preview":
        styledem("preview", how[1], os.path.relpath(dest, ROOT), "--max-size", str(how[2]))
        return
    if kind == "copy":
        sheet = Image.open(os.path.join(OUT, how[1])).convert("RGB")
    elif kind == "row":
        sheet = row(how[1], how[2])
    elif kind == "split":
        sheet = split(*how[1:])
    elif kind == "cascade":
        sheet = cascade(*how[1:])
    else:
        raise ValueError(f"{name}: unknown layout {kind}")
    tmp = dest + ".tmp.png"
    sheet.save(tmp, optimize=True)
    os.replace(tmp, dest)


def main(argv):
    if argv == ["--list"]:
        print("\n".join(IMAGES))
        return 0
    unknown = [a for a in argv if a not in IMAGES]
    if unknown:
        print(f"unknown image(s): {' '.join(unknown)} (--list names them)", file=sys.stderr)
        return 2
    for name in argv or list(IMAGES):
        make(name)
        print(f"docs/images/{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
