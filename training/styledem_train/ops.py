"""Low-level ops shared by the networks: FIR resampling, modulated convolution.

These define the architecture that the candle networks reimplement, so they
are written plainly: every op here has an exact counterpart in Rust.
"""
import math

import torch
import torch.nn.functional as F

# StyleGAN2's low-pass filter [1, 3, 3, 1], separable, normalised to sum 1.
FIR = [1.0, 3.0, 3.0, 1.0]


def fir_filter(device=None):
    f = torch.tensor(FIR, dtype=torch.float32, device=device)
    f = torch.outer(f, f)
    return f / f.sum()


def upfirdn2d(x, f, up=1, down=1, pad=(0, 0), gain=1.0):
    """Zero-insertion upsampling by `up`, padding, FIR filtering, then keeping
    every `down`-th sample (as in StyleGAN2)."""
    n, c, h, w = x.shape
    if up > 1:
        x = x.reshape(n, c, h, 1, w, 1)
        x = F.pad(x, [0, up - 1, 0, 0, 0, up - 1])
        x = x.reshape(n, c, h * up, w * up)
    x = F.pad(x, [pad[0], pad[1], pad[0], pad[1]])
    k = (f * gain).to(x.dtype)
    k = torch.flip(k, [0, 1])[None, None].repeat(c, 1, 1, 1)
    x = F.conv2d(x, k, groups=c)
    if down > 1:
        x = x[:, :, ::down, ::down]
    return x


def upsample2x(x, f):
    """2× upsampling: zero insertion, pad (2, 1), FIR with gain 4; computed as a
    stride-2 transposed depthwise convolution (equal for the symmetric filter)."""
    c = x.shape[1]
    k = (f * 4.0).to(x.dtype)[None, None].repeat(c, 1, 1, 1)
    return F.conv_transpose2d(x, k, stride=2, padding=1, groups=c)


def downsample2x(x, f):
    """2× downsampling: pad (1, 1), FIR, keep every second sample; computed as
    a stride-2 depthwise convolution."""
    c = x.shape[1]
    k = f.to(x.dtype)[None, None].repeat(c, 1, 1, 1)
    return F.conv2d(x, k, stride=2, padding=1, groups=c)


def modulated_conv2d(x, weight, styles, demodulate=True, padding=0):
    """StyleGAN2 modulated convolution: the weight scaled per sample and input
    channel by `styles`, then (optionally) demodulated per output channel.
    For wide layers this is computed as scale inputs → shared convolution →
    scale outputs; for narrow ones as one grouped convolution with per-sample
    weights, whichever is faster on CPU. Both are exactly the same operation."""
    o, i, kh, kw = weight.shape
    if i <= 64:
        return modulated_conv2d_reference(x, weight, styles, demodulate, padding)
    x = x * styles[:, :, None, None]
    x = F.conv2d(x, weight, padding=padding)
    if demodulate:
        d = torch.rsqrt((weight[None] * styles[:, None, :, None, None]).square().sum(dim=[2, 3, 4]) + 1e-8)
        x = x * d[:, :, None, None]
    return x


def modulated_conv2d_reference(x, weight, styles, demodulate=True, padding=0):
    """The same as one grouped convolution with per-sample weights (reference)."""
    n, _, h, w = x.shape
    o, i, kh, kw = weight.shape
    wt = weight[None] * styles[:, None, :, None, None]
    if demodulate:
        wt = wt * torch.rsqrt(wt.square().sum(dim=[2, 3, 4], keepdim=True) + 1e-8)
    x = x.reshape(1, n * i, h, w)
    wt = wt.reshape(n * o, i, kh, kw)
    x = F.conv2d(x, wt, padding=padding, groups=n)
    return x.reshape(n, o, x.shape[2], x.shape[3])


def lrelu(x):
    """Leaky ReLU (0.2) with StyleGAN2's gain √2."""
    return F.leaky_relu(x, 0.2) * math.sqrt(2.0)



def _min3(m, src, dim):
    """The 3-cell minimum of `m` along `dim` (2 or 3) and the index carried
    with it; ties keep the centre, then the lower-index neighbour."""
    big = torch.finfo(m.dtype).max
    pad = [1, 1, 0, 0] if dim == 3 else [0, 0, 1, 1]
    p = F.pad(m, pad, value=big)
    ps = F.pad(src, pad)
    n = m.shape[dim]
    parts = [(p.narrow(dim, k, n), ps.narrow(dim, k, n)) for k in (1, 0, 2)]
    low, low_src = parts[0]
    for v, vs in parts[1:]:
        take = v < low
        low = torch.where(take, v, low)
        low_src = torch.where(take, vs, low_src)
    return low, low_src


def depression_depth(h, spread=1):
    """How deep each cell lies under water when every closed depression of
    the heights `h` (N×1×H×W) is filled to its spill level (8-connected,
    draining over the patch's edge), as `styledem`'s priority-flood filling.

    The filled surface is found by morphological reconstruction by erosion
    (marker = max(h, 3×3 min of marker), from the edges inward, without
    gradient), carrying for every cell the index of the cell that sets its
    level. The result is gathered from `h` at those cells, so it is
    differentiable: a penalty on it raises pit floors and lowers the spill
    cells on their rims (carving an outlet), both of which drain the
    depression.

    With `spread` K > 1 the values are the same, but the gradient is that of
    the depth gathered from the K×K box mean of `h` (straight through): a
    penalty then lowers a K×K block around each spill cell and raises K×K
    blocks of the floor, carving outlets K cells wide instead of one-cell
    notches."""
    n, c, hh, ww = h.shape
    flat = h.detach().reshape(n * c, 1, hh, ww)
    big = torch.finfo(flat.dtype).max
    interior = torch.zeros_like(flat, dtype=torch.bool)
    interior[:, :, 1:-1, 1:-1] = True
    idx = torch.arange(hh * ww, device=h.device).reshape(1, 1, hh, ww).expand_as(flat)
    with torch.no_grad():
        marker = torch.where(interior, torch.full_like(flat, big), flat)
        src = idx.clone()
        for it in range(hh * ww):  # a flood path is at most every cell long
            low, low_src = _min3(*_min3(marker, src, 3), 2)
            drains = (flat >= low) | ~interior
            new = torch.where(drains, flat, low)
            src = torch.where(drains, idx, low_src)
            done = it % 8 == 7 and torch.equal(new, marker)
            marker = new
            if done:
                break
    def gathered_depth(x):
        filled = x.reshape(n * c, -1).gather(1, src.reshape(n * c, -1)).reshape_as(x)
        return filled - x

    depth = gathered_depth(h)
    if spread > 1:
        lo, hi = (spread - 1) // 2, spread // 2
        box = F.avg_pool2d(F.pad(h.reshape(n * c, 1, hh, ww), [lo, hi, lo, hi], mode="replicate"),
                           spread, stride=1).reshape_as(h)
        smooth = gathered_depth(box)
        depth = depth.detach() + (smooth - smooth.detach())
    return depth


def laplacian(h):
    """The five-point Laplacian of the heights `h` (N×1×H×W) at the interior
    cells, in height units per cell²: positive on valley floors, negative on
    ridges. `styledem eval`'s curvature is this over the cell size squared."""
    return (h[..., 1:-1, :-2] + h[..., 1:-1, 2:] + h[..., :-2, 1:-1] + h[..., 2:, 1:-1]
            - 4 * h[..., 1:-1, 1:-1])


def curvature_distribution_loss(fake, real):
    """Wasserstein-1 distance between the curvatures (Laplacians) of a batch
    of generated patches and those of a real batch of the same size, pooled
    over each batch and sorted, over the real batch's mean curvature
    magnitude (so that the term does not depend on how rough the batch is).
    Its gradient pulls the generator's curvature distribution, its texture
    at the finest scale, to the real one wherever it differs: the fine
    generator's samples were measured smoother than real patches at every
    quantile. Placement-free, like the encoder's slope term."""
    f, _ = laplacian(fake).flatten().sort()
    r, _ = laplacian(real).flatten().sort()
    return (f - r).abs().mean() / (r.abs().mean() + 1e-8)
