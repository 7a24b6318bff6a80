"""Sample sheets (hillshaded grids of terrains, PNG) and cheap realism metrics
computed while training. No image library needed: PNGs are written by hand."""
import math
import os
import struct
import zlib

import numpy as np


def write_png_rgb(path, rgb):
    """Writes an [H, W, 3] uint8 array as a PNG, atomically."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(tag, data):
        c = struct.pack(">I", len(data)) + tag + data
        return c + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(png)
    os.replace(tmp, path)


RAMP = np.array(
    [
        (0.00, 52, 110, 70),
        (0.20, 110, 150, 80),
        (0.40, 200, 190, 120),
        (0.60, 170, 125, 80),
        (0.80, 135, 110, 95),
        (1.00, 245, 245, 245),
    ],
    dtype=np.float64,
)


def hillshade_rgb(h_m, cell_m):
    """Hillshade (NW light, 45° altitude) over a hypsometric tint of one patch in metres."""
    gy, gx = np.gradient(h_m, cell_m)
    slope = np.arctan(np.hypot(gx, gy))
    aspect = np.arctan2(-gx, gy)
    az, alt = math.radians(315.0), math.radians(45.0)
    shade = np.cos(math.pi / 2 - alt) * np.cos(slope) + np.sin(math.pi / 2 - alt) * np.sin(slope) * np.cos(az - aspect)
    shade = np.clip(shade, 0, 1)
    t = (h_m - h_m.min()) / max(float(h_m.max() - h_m.min()), 1e-6)
    rgb = np.stack([np.interp(t, RAMP[:, 0], RAMP[:, k]) for k in (1, 2, 3)], -1)
    rgb = rgb * (0.25 + 0.85 * shade[..., None])
    return np.clip(rgb, 0, 255).astype(np.uint8)


def sheet(patches, cell_m, half_relief_m, cols=8, pad=2):
    """A grid of hillshaded patches ([N, 1, S, S] in [-1, 1]) as an RGB array."""
    n, _, s, _ = patches.shape
    rows = math.ceil(n / cols)
    out = np.full((rows * (s + pad) + pad, cols * (s + pad) + pad, 3), 255, np.uint8)
    for i in range(n):
        r, c = divmod(i, cols)
        rgb = hillshade_rgb(patches[i, 0].astype(np.float64) * half_relief_m, cell_m)
        out[pad + r * (s + pad) : pad + r * (s + pad) + s, pad + c * (s + pad) : pad + c * (s + pad) + s] = rgb
    return out


def spectrum_slope(patches):
    """Log-log slope of the radially averaged power spectrum, averaged over patches."""
    n, _, s, _ = patches.shape
    win = np.outer(np.hanning(s), np.hanning(s))
    fy = np.fft.fftfreq(s)[:, None]
    fx = np.fft.fftfreq(s)[None, :]
    r = np.sqrt(fx**2 + fy**2)
    bins = np.arange(1, s // 2) / s
    idx = np.digitize(r, bins)
    slopes = []
    for i in range(n):
        p = patches[i, 0].astype(np.float64)
        p = (p - p.mean()) * win
        ps = np.abs(np.fft.fft2(p)) ** 2
        radial = np.array([ps[idx == k].mean() for k in range(1, len(bins))])
        f = bins[:-1] + 0.5 / s
        ok = radial > 0
        slopes.append(np.polyfit(np.log(f[ok]), np.log(radial[ok]), 1)[0])
    return float(np.mean(slopes))


def gradient_stats(patches):
    """Mean and 95th percentile of |∇h| in normalised units per cell."""
    gy, gx = np.gradient(patches[:, 0].astype(np.float64), axis=(1, 2))
    g = np.hypot(gx, gy)
    return float(g.mean()), float(np.percentile(g, 95))
