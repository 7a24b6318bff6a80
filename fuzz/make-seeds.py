#!/usr/bin/env python3
"""Seeds for the build_graph target (fuzz/corpus/build_graph): every example
graph with its Load paths pointed at the fuzz input, each paired with a small
crop of a real tile in the five formats (made with the styledem binary,
`target/debug/styledem` or $STYLEDEM)."""
import os, re, struct, subprocess, sys, tempfile, pathlib

root = pathlib.Path(__file__).resolve().parent.parent
exe = os.environ.get("STYLEDEM", str(root / "target/debug/styledem"))
names = ["in.tif", "N28E083.hgt", "in.asc", "in.png", "in.raw"]
out = root / "fuzz/corpus/build_graph"
out.mkdir(parents=True, exist_ok=True)

with tempfile.TemporaryDirectory() as d:
    d = pathlib.Path(d)
    (d / "crop.ron").write_text(f'''Graph(format: 1, nodes: {{
  "a": Load(path: "{root}/graphs/data/N36W114-crop.tif"),
  "f": FillVoids(input: "a"),
  "c": Crop(input: "f", x: 10, y: 10, width: 48, height: 40),
  "t": Export(input: "c", path: "in.tif"),
  "s": Export(input: "c", path: "in.asc"),
  "p": Export(input: "c", path: "in.png"),
  "r": Export(input: "c", path: "in.raw"),
}})''')
    subprocess.run([exe, "build", str(d / "crop.ron"), "--out", str(d)], check=True,
                   stdout=subprocess.DEVNULL)
    files = {n: (d / n).read_bytes() for n in ["in.tif", "in.asc", "in.png", "in.raw"]}
    sidecars = {n: (d / (n + ".json")).read_bytes() for n in ["in.png", "in.raw"]}
    # A 1201² SRTM tile is 2.9 MB: the seed gets a truncated one (an error
    # case); the fuzzer finds the rest from the other formats.
    files["N28E083.hgt"] = b"\x00\x10" * 1000

    n = 0
    for g in sorted((root / "graphs").glob("*.ron")):
        text = g.read_text()
        for i, name in enumerate(names):
            t = re.sub(r'Load\(path: "[^"]*"', f'Load(path: "{name}"', text).encode()
            body = files[name]
            if name in sidecars:
                body = sidecars[name].ljust(256, b" ") + body
            (out / f"{g.stem}-{i}").write_bytes(bytes([i]) + struct.pack("<H", len(t)) + t + body)
            n += 1
    print(f"{n} seeds in {out}")
