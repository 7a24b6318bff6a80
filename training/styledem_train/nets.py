"""StyleGAN2 generator and discriminator for single-channel heightfields.

Equalised learning rate: parameters are stored at unit scale and multiplied by
their gain at run time. `Generator.export()` bakes the gains in, giving the
effective tensors the candle networks load, named after the module tree:

    mapping.fc{i}.weight [out, in], mapping.fc{i}.bias [out], mapping.w_avg [w_dim]
    synthesis.b4.const [C, 4, 4]
    synthesis.b{r}.conv0.*   (r > 4: 2× FIR upsampling, then 3×3 modulated conv)
    synthesis.b{r}.conv1.*   (3×3 modulated conv)
        affine.weight [C_in, w_dim], affine.bias [C_in], weight [C_out, C_in, 3, 3],
        bias [C_out], noise_strength [1], noise_const [r, r]
    synthesis.b{r}.torgb.*   (1×1 modulated conv, no demodulation, 1 output channel)
        affine.weight, affine.bias, weight [1, C_in, 1, 1], bias [1]

W+ layer order: b4.conv1, b4.torgb = b8.conv0, b8.conv1, b8.torgb = b16.conv0, …
(the toRGB of a block shares its w with the next block's conv0), so a 2^k
model has 2k − 2 W+ layers.
"""
import math

import numpy as np
import torch
import torch.nn as nn

from .ops import downsample2x, fir_filter, lrelu, modulated_conv2d, upsample2x


class FC(nn.Module):
    def __init__(self, cin, cout, bias_init=0.0, lr_mul=1.0, act=False):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(cout, cin) / lr_mul)
        self.bias = nn.Parameter(torch.full([cout], float(bias_init)))
        self.gain = lr_mul / math.sqrt(cin)
        self.lr_mul = lr_mul
        self.act = act

    def effective(self):
        return self.weight * self.gain, self.bias * self.lr_mul

    def forward(self, x):
        w, b = self.effective()
        x = torch.addmm(b[None], x, w.t())
        return lrelu(x) if self.act else x


# Learning-rate multiplier of the relief conditioning's weights (the
# mapping's own layers use 0.01; the conditioning starts at zero and must be
# learnt by a model trained on without it).
COND_LR_MUL = 1.0


class Mapping(nn.Module):
    """z → w. With relief conditioning, the first layer's pre-activation
    also gets c·v, where c is the patch's standardised log relief
    ((ln(max − min in metres) − mean) / std, the dataset's statistics, kept
    in the cfg and the card) and v a learnt vector (zero at the start, so a
    model trained on with conditioning starts out as it was)."""

    def __init__(self, z_dim, w_dim, depth, lr_mul=0.01, cond=False):
        super().__init__()
        dims = [z_dim] + [w_dim] * depth
        self.fcs = nn.ModuleList(
            FC(dims[i], dims[i + 1], lr_mul=lr_mul, act=True) for i in range(depth)
        )
        self.register_buffer("w_avg", torch.zeros(w_dim))
        self.cond_weight = nn.Parameter(torch.zeros(w_dim)) if cond else None

    def cond_effective(self):
        return self.cond_weight * COND_LR_MUL

    def forward(self, z, c=None, update_avg=False, beta=0.995):
        x = z * torch.rsqrt(z.square().mean(dim=1, keepdim=True) + 1e-8)
        for i, fc in enumerate(self.fcs):
            if i == 0 and self.cond_weight is not None:
                w, b = fc.effective()
                x = torch.addmm(b[None], x, w.t())
                if c is not None:
                    x = x + c.reshape(-1, 1).to(x.dtype) * self.cond_effective()[None]
                x = lrelu(x)
            else:
                x = fc(x)
        if update_avg:
            self.w_avg.copy_(x.detach().mean(0).lerp(self.w_avg, beta))
        return x


class ModConv(nn.Module):
    def __init__(self, cin, cout, w_dim, res, kernel=3, up=False, demod=True, act=True, noise=True):
        super().__init__()
        self.affine = FC(w_dim, cin, bias_init=1.0)
        self.weight = nn.Parameter(torch.randn(cout, cin, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(cout))
        self.wgain = 1.0 / math.sqrt(cin * kernel * kernel)
        self.up, self.demod, self.act, self.kernel = up, demod, act, kernel
        self.use_noise = noise
        if noise:
            self.noise_strength = nn.Parameter(torch.zeros([1]))
            self.register_buffer("noise_const", torch.randn(res, res))
        self.register_buffer("fir", fir_filter())

    def forward(self, x, w, noise_mode="random"):
        if self.up:
            x = upsample2x(x, self.fir)
        styles = self.affine(w)
        x = modulated_conv2d(
            x, self.weight * self.wgain, styles, demodulate=self.demod, padding=self.kernel // 2
        )
        if self.use_noise and noise_mode != "none":
            if noise_mode == "const":
                noise = self.noise_const[None, None]
            else:
                noise = torch.randn(x.shape[0], 1, x.shape[2], x.shape[3], device=x.device)
            x = x + noise * self.noise_strength
        x = x + self.bias[None, :, None, None]
        return lrelu(x) if self.act else x

    def export(self, prefix, out):
        aw, ab = self.affine.effective()
        out[prefix + "affine.weight"] = aw
        out[prefix + "affine.bias"] = ab
        out[prefix + "weight"] = self.weight * self.wgain
        out[prefix + "bias"] = self.bias
        if self.use_noise:
            out[prefix + "noise_strength"] = self.noise_strength
            out[prefix + "noise_const"] = self.noise_const


class SynthesisBlock(nn.Module):
    def __init__(self, cin, cout, w_dim, res):
        super().__init__()
        self.res = res
        if res == 4:
            self.const = nn.Parameter(torch.randn(cout, 4, 4))
        else:
            self.conv0 = ModConv(cin, cout, w_dim, res, up=True)
        self.conv1 = ModConv(cout, cout, w_dim, res)
        self.torgb = ModConv(cout, 1, w_dim, res, kernel=1, demod=False, act=False, noise=False)
        self.register_buffer("fir", fir_filter())
        self.num_conv = 1 if res == 4 else 2

    def forward(self, x, img, ws, noise_mode):
        # ws: [N, num_conv + 1, w_dim]
        if self.res == 4:
            x = self.const[None].repeat(ws.shape[0], 1, 1, 1)
            x = self.conv1(x, ws[:, 0], noise_mode)
        else:
            x = self.conv0(x, ws[:, 0], noise_mode)
            x = self.conv1(x, ws[:, 1], noise_mode)
        y = self.torgb(x, ws[:, self.num_conv], noise_mode)
        img = y if img is None else upsample2x(img, self.fir) + y
        return x, img


class Generator(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.res = cfg["resolution"]
        self.z_dim, self.w_dim = cfg["z_dim"], cfg["w_dim"]
        self.mapping = Mapping(self.z_dim, self.w_dim, cfg["mapping_depth"], cond=bool(cfg.get("relief_cond")))
        ch = {int(k): v for k, v in cfg["channels"].items()}
        self.blocks = nn.ModuleList()
        r, cin = 4, ch[4]
        while r <= self.res:
            self.blocks.append(SynthesisBlock(cin, ch[r], self.w_dim, r))
            cin = ch[r]
            r *= 2
        self.num_ws = 2 * int(math.log2(self.res)) - 2
        if not cfg.get("noise", True):
            self.disable_noise()

    def disable_noise(self):
        """Holds every noise strength at zero and out of training: the
        synthesis becomes a function of W+ alone. Call it again after loading
        weights trained with noise. The tensors stay (exported as zeros), so
        the candle networks load the model unchanged."""
        with torch.no_grad():
            for m in self.modules():
                if isinstance(m, ModConv) and m.use_noise:
                    m.noise_strength.zero_()
                    m.noise_strength.requires_grad_(False)

    def block_ws(self, ws):
        """Slices W+ per block: block b gets its convs' ws and its toRGB's w."""
        out, i = [], 0
        for blk in self.blocks:
            out.append(ws[:, i : i + blk.num_conv + 1])
            i += blk.num_conv
        return out

    def synthesis(self, ws, noise_mode="random", feature=None):
        """W+ → heights. `feature`, from an encoder with a feature head: a
        pair (dx [N, C, R, R], dimg [N, 1, R, R]) added to the features and to
        the skip image of the block at resolution R, after it runs."""
        x = img = None
        for blk, bws in zip(self.blocks, self.block_ws(ws)):
            x, img = blk(x, img, bws, noise_mode)
            if feature is not None and blk.res == feature[0].shape[-1]:
                x, img = x + feature[0], img + feature[1]
        return img

    def forward(self, z, c=None, psi=1.0, noise_mode="random", update_avg=False):
        w = self.mapping(z, c, update_avg=update_avg)
        if psi != 1.0:
            w = self.mapping.w_avg.lerp(w, psi)
        ws = w[:, None].repeat(1, self.num_ws, 1)
        return self.synthesis(ws, noise_mode)

    @torch.no_grad()
    def export(self):
        out = {}
        for i, fc in enumerate(self.mapping.fcs):
            w, b = fc.effective()
            out[f"mapping.fc{i}.weight"] = w
            out[f"mapping.fc{i}.bias"] = b
        out["mapping.w_avg"] = self.mapping.w_avg
        if self.mapping.cond_weight is not None:
            out["mapping.cond.weight"] = self.mapping.cond_effective()
        for blk in self.blocks:
            p = f"synthesis.b{blk.res}."
            if blk.res == 4:
                out[p + "const"] = blk.const
            else:
                blk.conv0.export(p + "conv0.", out)
            blk.conv1.export(p + "conv1.", out)
            blk.torgb.export(p + "torgb.", out)
        return {k: v.detach().float().contiguous().clone() for k, v in out.items()}


class Conv(nn.Module):
    """Equalised-lr convolution for the discriminator, optional 2× FIR downsampling."""

    def __init__(self, cin, cout, kernel, bias=True, act=True, down=False):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(cout, cin, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(cout)) if bias else None
        self.gain = 1.0 / math.sqrt(cin * kernel * kernel)
        self.act, self.down, self.pad = act, down, kernel // 2
        self.register_buffer("fir", fir_filter())

    def forward(self, x):
        x = torch.nn.functional.conv2d(x, self.weight * self.gain, self.bias, padding=self.pad)
        if self.down:
            x = downsample2x(x, self.fir)
        return lrelu(x) if self.act else x


class DBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv0 = Conv(cin, cin, 3)
        self.conv1 = Conv(cin, cout, 3, down=True)
        self.skip = Conv(cin, cout, 1, bias=False, act=False)
        self.register_buffer("fir", fir_filter())

    def forward(self, x):
        y = self.skip(downsample2x(x, self.fir))
        x = self.conv1(self.conv0(x))
        return (x + y) * math.sqrt(0.5)


class Discriminator(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        res = cfg["resolution"]
        ch = {int(k): v for k, v in cfg["channels"].items()}
        # With a gain g > 0 the discriminator also sees the height's
        # gradients, g·∂h/∂x and g·∂h/∂y: the small-scale relief (the pits and
        # ripples that breaching measures) is a few hundredths of the
        # normalised range, and at 8 channels the first layers barely see it.
        self.gradient_gain = float(cfg.get("d_gradients", 0.0))
        self.fromrgb = Conv(3 if self.gradient_gain else 1, ch[res], 1)
        blocks, r = [], res
        while r > 4:
            blocks.append(DBlock(ch[r], ch[r // 2]))
            r //= 2
        self.blocks = nn.ModuleList(blocks)
        c = ch[4]
        self.mbstd_group = 4
        self.conv = Conv(c + 1, c, 3)
        self.fc = FC(c * 16, c, act=True)
        self.out = FC(c, 1)
        # Relief conditioning (projection discriminator): the logit also gets
        # c·(features · u)/√C, u learnt from zero.
        self.cond_proj = nn.Parameter(torch.zeros(c)) if cfg.get("relief_cond") else None

    def forward(self, img, cond=None):
        if self.gradient_gain:
            img = torch.cat([img, height_gradients(img) * self.gradient_gain], 1)
        # Channels-last is ~10 % faster on CPU for the narrow full-resolution
        # layers (the trainer stores the weights so too); the values are the same.
        x = self.fromrgb(img.contiguous(memory_format=torch.channels_last))
        for b in self.blocks:
            x = b(x)
        n, c, h, w = x.shape
        g = min(self.mbstd_group, n)
        while n % g:
            g -= 1
        y = x.reshape(g, -1, c, h, w)
        y = (y - y.mean(0)).square().mean(0).add(1e-8).sqrt().mean(dim=[1, 2, 3])
        y = y.reshape(-1, 1, 1, 1).repeat(g, 1, h, w)
        x = torch.cat([x, y], 1)
        x = self.conv(x)
        x = self.fc(x.flatten(1))
        out = self.out(x)
        if self.cond_proj is not None and cond is not None:
            proj = (x * self.cond_proj[None]).sum(1, keepdim=True) / math.sqrt(x.shape[1])
            out = out + cond.reshape(-1, 1).to(x.dtype) * proj
        return out


def height_gradients(x):
    """Central differences of a [N, 1, H, W] batch along x and y (edges
    replicated), in normalised units per cell: [N, 2, H, W]."""
    p = torch.nn.functional.pad(x, [1, 1, 1, 1], mode="replicate")
    dx = (p[..., 1:-1, 2:] - p[..., 1:-1, :-2]) * 0.5
    dy = (p[..., 2:, 1:-1] - p[..., :-2, 1:-1]) * 0.5
    return torch.cat([dx, dy], 1)


def widen_fromrgb(state, d):
    """A discriminator state trained on heights alone, made loadable by `d`
    that also sees gradients: the new input channels start at zero weight, so
    the discriminator starts out as it was."""
    state = dict(state)
    w = state["fromrgb.weight"]
    want = d.fromrgb.weight.shape
    if w.shape != want:
        wide = torch.zeros(want, dtype=w.dtype)
        wide[:, : w.shape[1]] = w
        state["fromrgb.weight"] = wide
    return state


def parameter_count(m):
    return int(sum(np.prod(p.shape) for p in m.parameters()))
