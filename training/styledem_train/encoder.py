"""pSp encoder (Richardson et al. 2021) for heightfields: a convolutional
feature pyramid with coarse, medium and fine maps and one map-to-style head per
W+ layer, predicting offsets from the generator's w_avg.

Built only from ops the candle side has (3×3 and stride-2 convolutions, leaky
ReLU 0.2, nearest 2× upsampling, linear layers). Tensor names mirror the module
tree, exported effective (no runtime gains):

    input.weight [C0, 1, 3, 3], input.bias
    body{i}.conv0.*, body{i}.conv1.* (stride 2), body{i}.skip.weight (1×1, stride 2)
    lat1.*, lat2.* (1×1 lateral convolutions)
    style{k}.conv{j}.* (stride-2 3×3 convs down to 1×1), style{k}.linear.*
"""
import copy
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from .ops import laplacian


def lrelu(x):
    return F.leaky_relu(x, 0.2)


class EConv(nn.Module):
    def __init__(self, cin, cout, k=3, stride=1, bias=True):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(cout, cin, k, k) * math.sqrt(2.0 / (cin * k * k)))
        self.bias = nn.Parameter(torch.zeros(cout)) if bias else None
        self.stride, self.pad = stride, k // 2

    def forward(self, x):
        return F.conv2d(x, self.weight, self.bias, stride=self.stride, padding=self.pad)

    def export(self, prefix, out):
        out[prefix + "weight"] = self.weight
        if self.bias is not None:
            out[prefix + "bias"] = self.bias


class Block(nn.Module):
    """Residual block that halves the resolution."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv0 = EConv(cin, cout)
        self.conv1 = EConv(cout, cout, stride=2)
        self.skip = EConv(cin, cout, k=1, stride=2, bias=False)

    def forward(self, x):
        return (self.skip(x) + self.conv1(lrelu(self.conv0(x)))) * math.sqrt(0.5)


class StyleHead(nn.Module):
    """Stride-2 convolutions from an s×s map down to 1×1, then a linear layer."""

    def __init__(self, c, size, w_dim):
        super().__init__()
        n = int(math.log2(size))
        self.convs = nn.ModuleList(EConv(c, c, stride=2) for _ in range(n))
        self.linear = nn.Linear(c, w_dim)

    def forward(self, x):
        for c in self.convs:
            x = lrelu(c(x))
        return self.linear(x.flatten(1))


class FeatureHead(nn.Module):
    """The feature-style encoder's spatial path (Yao et al. 2022): from the
    pyramid map at resolution R and the input box-averaged to R², a
    correction of the generator's features (C channels) and of its skip image
    at R, which the synthesis adds after its block at R. A residual head
    (`residual`) also reads what the W+ path alone gets wrong: the input
    minus the generator's normalised output for the predicted W+ (const
    noise), box-averaged to R², as HFGI's distortion map (Wang et al.
    2022). That residual, in the generator's raw units, is also added to
    the skip-image correction as it is: the skip path is linear, so this
    alone puts the input's shape at scales of res/R cells and more into the
    output (the analytic projection), and the head, whose output
    convolutions start at zero, learns what to change in it (for sketches
    and low-resolution inputs, whose own shape is not the target's). The
    W+ heads place
    large-scale relief only through per-channel modulation, which leaves the
    encoder's reconstructions of real patches wrong mostly at scales of 16
    cells and more; this path places it directly. Its last convolutions
    start at zero, so a head added to a trained encoder starts as no
    correction."""

    def __init__(self, cin, cout, hidden=128, residual=False):
        super().__init__()
        self.residual = residual
        self.conv0 = EConv(cin + 1 + int(residual), hidden)
        self.conv1 = EConv(hidden, hidden)
        self.to_x = EConv(hidden, cout, k=1)
        self.to_img = EConv(hidden, 1, k=1)
        for m in (self.to_x, self.to_img):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, x, src, raw=None):
        """`raw`: for a residual head, the generator's raw output for the
        predicted W+ (const noise)."""
        k = x.shape[-1] // src.shape[-1]
        parts = [src, F.avg_pool2d(x, k)]
        if self.residual:
            lo = raw.amin(dim=[1, 2, 3], keepdim=True)
            span = (raw.amax(dim=[1, 2, 3], keepdim=True) - lo).clamp_min(1e-6)
            e = F.avg_pool2d(x - ((raw - lo) / span * 2 - 1), k)
            parts.append(e)
        f = lrelu(self.conv0(torch.cat(parts, 1)))
        f = lrelu(self.conv1(f))
        dimg = self.to_img(f)
        if self.residual:
            dimg = dimg + e * span / 2
        return self.to_x(f), dimg


class Encoder(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        res = cfg["resolution"]
        self.num_ws = 2 * int(math.log2(res)) - 2
        self.w_dim = cfg["w_dim"]
        ch = cfg.get("encoder_channels", [32, 64, 128, 128, 128])
        self.input = EConv(1, ch[0])
        # Stages halve the resolution down to res/16 (coarse map), keeping
        # res/4 (fine) and res/8 (medium).
        self.bodies = nn.ModuleList()
        cin = ch[0]
        for i in range(4):
            self.bodies.append(Block(cin, ch[i + 1]))
            cin = ch[i + 1]
        c1, c2, c3 = ch[2], ch[3], ch[4]
        self.lat1 = EConv(c1, c3, k=1)
        self.lat2 = EConv(c2, c3, k=1)
        self.coarse_end, self.medium_end = 3, 7
        sizes = []
        for k in range(self.num_ws):
            sizes.append(res // 16 if k < self.coarse_end else res // 8 if k < self.medium_end else res // 4)
        self.styles = nn.ModuleList(StyleHead(c3, s, self.w_dim) for s in sizes)
        self.register_buffer("w_avg", torch.zeros(self.w_dim))
        # The optional feature head, at res/4, res/8 or res/16 (0: none).
        self.feature_res = int(cfg.get("encoder_feature_res") or 0)
        self.feature = None
        if self.feature_res:
            if self.feature_res not in (res // 4, res // 8, res // 16):
                raise SystemExit(f"--feature-res {self.feature_res}: must be {res // 4}, {res // 8} or {res // 16} "
                                 f"for a {res}² model")
            channels = {int(k): v for k, v in cfg["channels"].items()}
            self.feature = FeatureHead(c3, channels[self.feature_res], int(cfg.get("encoder_feature_hidden") or 128),
                                       bool(cfg.get("encoder_feature_residual")))

    @property
    def residual(self):
        """Whether the feature head reads the W+ path's residual (its
        `forward_full` then needs `synthesize`)."""
        return self.feature is not None and self.feature.residual

    def forward(self, x):
        return self.forward_full(x, head=False)[0]

    def forward_full(self, x, synthesize=None, head=True, through_residual=False):
        """W+ and, with a feature head, the synthesis' feature correction
        (see `FeatureHead`; None without one). A residual head needs
        `synthesize`, W+ → the generator's raw output (const noise). It runs
        without gradients unless `through_residual`: then the gradient that
        reaches W+ also flows through the residual, so that the W+ path is
        not pushed to change what the projection places anyway (the scales
        of res/R cells and more, which the residual cancels) but learns the
        finer relief that the projection leaves to it, and a depression
        penalty on the output moves the generator's own valleys."""
        inp, x = x, lrelu(self.input(x))
        feats = []
        for b in self.bodies:
            x = lrelu(b(x))
            feats.append(x)
        f1, f2, f3 = feats[1], feats[2], feats[3]  # res/4, res/8, res/16
        p3 = f3
        p2 = F.interpolate(p3, scale_factor=2, mode="nearest") + self.lat2(f2)
        p1 = F.interpolate(p2, scale_factor=2, mode="nearest") + self.lat1(f1)
        ws = []
        for k, style in enumerate(self.styles):
            src = p3 if k < self.coarse_end else p2 if k < self.medium_end else p1
            ws.append(style(src))
        ws = torch.stack(ws, 1) + self.w_avg[None, None]
        if self.feature is None or not head:
            return ws, None
        src = {p1.shape[-1]: p1, p2.shape[-1]: p2, p3.shape[-1]: p3}[self.feature_res]
        raw = None
        if self.feature.residual:
            if synthesize is None:
                raise ValueError("a residual feature head needs the generator (synthesize)")
            if through_residual:
                raw = synthesize(ws)
            else:
                with torch.no_grad():
                    raw = synthesize(ws.detach())
        return ws, self.feature(inp, src, raw)

    @torch.no_grad()
    def export(self):
        out = {}
        self.input.export("input.", out)
        for i, b in enumerate(self.bodies):
            b.conv0.export(f"body{i}.conv0.", out)
            b.conv1.export(f"body{i}.conv1.", out)
            b.skip.export(f"body{i}.skip.", out)
        self.lat1.export("lat1.", out)
        self.lat2.export("lat2.", out)
        for k, s in enumerate(self.styles):
            for j, c in enumerate(s.convs):
                c.export(f"style{k}.conv{j}.", out)
            out[f"style{k}.linear.weight"] = s.linear.weight
            out[f"style{k}.linear.bias"] = s.linear.bias
        if self.feature is not None:
            for part in ("conv0", "conv1", "to_x", "to_img"):
                getattr(self.feature, part).export(f"feature.{part}.", out)
        out["w_avg"] = self.w_avg
        return {k: v.detach().float().contiguous().clone() for k, v in out.items()}


def exported_state(path):
    """An `Encoder` state dict from an exported encoder.safetensors (the
    export's names mapped back onto the module tree; it stores the weights
    as they are, in float16, so nothing is rescaled)."""
    from safetensors.torch import load_file

    t = load_file(path)
    state = {}
    for k, v in t.items():
        parts = k.split(".")
        if parts[0].startswith("body"):
            parts = ["bodies", parts[0][4:]] + parts[1:]
        elif parts[0].startswith("style"):
            rest = parts[1:]
            if rest[0].startswith("conv"):
                rest = ["convs", rest[0][4:]] + rest[1:]
            parts = ["styles", parts[0][5:]] + rest
        state[".".join(parts)] = v.float()
    return state


def encoder_state(path):
    """The weights of an encoder given as `path` (an encoder run, whose
    moving average it takes where the run keeps one; a model directory's
    encoder.safetensors; or one exported encoder file, a model's
    encoder-wplus.safetensors say), the images (thousands) it was trained
    on, and a word on where they came from."""
    import os

    one_file = os.path.isfile(path) and path.endswith(".safetensors")
    run_ckpt = os.path.join(path, "checkpoint.pt")
    if not one_file and os.path.exists(run_ckpt):
        ck = torch.load(run_ckpt, map_location="cpu", weights_only=False)
        return dict(ck.get("E_ema", ck["E"])), ck.get("kimg_before", 0.0) + ck["kimg"], f"{ck['kimg']:.1f} kimg"
    exported = path if one_file else os.path.join(path, "encoder.safetensors")
    if not os.path.exists(exported):
        raise SystemExit(f"{path}: neither an encoder run (checkpoint.pt) nor a model (encoder.safetensors)")
    key = ("wplus_encoder_images_shown" if os.path.basename(exported) == "encoder-wplus.safetensors"
           else "encoder_images_shown")
    card = os.path.join((os.path.dirname(path) or ".") if one_file else path, "card.ron")
    return exported_state(exported), card_encoder_kimg(card, key), "exported"


def card_encoder_kimg(path, key="encoder_images_shown"):
    """The encoder images (thousands) a model card records under `key`, 0
    if none."""
    import re

    try:
        text = open(path).read()
    except OSError:
        return 0.0
    m = re.search(r'"' + key + r'":\s*(\d+)', text)
    return int(m.group(1)) / 1000 if m else 0.0


def normalise(x):
    """Each patch mapped to [-1, 1] by its own range, as at inference."""
    lo = x.amin(dim=[1, 2, 3], keepdim=True)
    hi = x.amax(dim=[1, 2, 3], keepdim=True)
    return (x - lo) / (hi - lo).clamp_min(1e-6) * 2 - 1


def degrade(x, gen):
    """Inputs the encoder must handle: clean patches, blurred ones, 2–8×
    downsampled and re-enlarged ones (low-resolution DEMs), quantised level-set
    sketches, and noisy ones. One kind per sample, chosen at random (by the
    CPU generator `gen`, whatever `x`'s device)."""
    n, _, h, w = x.shape
    kinds = torch.randint(0, 5, (n,), generator=gen)
    out = x.clone()
    for i in range(n):
        k = int(kinds[i])
        xi = x[i : i + 1]
        if k == 1:
            out[i : i + 1] = F.avg_pool2d(F.pad(xi, [2, 2, 2, 2], mode="replicate"), 5, stride=1)
        elif k == 2:
            f = int(2 ** int(torch.randint(1, 4, (), generator=gen)))
            small = F.avg_pool2d(xi, f)
            out[i : i + 1] = F.interpolate(small, size=(h, w), mode="bicubic", align_corners=False)
        elif k == 3:
            levels = int(torch.randint(4, 12, (), generator=gen))
            q = torch.round((xi + 1) / 2 * levels) / levels * 2 - 1
            out[i : i + 1] = F.avg_pool2d(F.pad(q, [1, 1, 1, 1], mode="replicate"), 3, stride=1)
        elif k == 4:
            out[i : i + 1] = xi + torch.randn(xi.shape, generator=gen).to(xi.device) * 0.05
    return normalise(out)


def gradient_loss(a, b):
    ax, ay = a[..., :, 1:] - a[..., :, :-1], a[..., 1:, :] - a[..., :-1, :]
    bx, by = b[..., :, 1:] - b[..., :, :-1], b[..., 1:, :] - b[..., :-1, :]
    return F.mse_loss(ax, bx) + F.mse_loss(ay, by)


def slope_distribution_loss(a, b):
    """Wasserstein-1 distance between the per-cell gradient magnitudes of
    each reconstruction and its target (sorted and compared, patch by patch),
    averaged over the batch. Unlike the L2 terms it is not lowered by
    predicting the mean of the plausible fine relief, only by reproducing how
    steep the patch is, cell for cell in distribution: the slope EMD that
    `styledem eval` and `eval-sr` measure, in normalised units."""

    def magnitudes(x):
        gx = (x[..., 1:-1, 2:] - x[..., 1:-1, :-2]) / 2
        gy = (x[..., 2:, 1:-1] - x[..., :-2, 1:-1]) / 2
        return (gx * gx + gy * gy + 1e-12).sqrt().flatten(1)

    ma, _ = magnitudes(a).sort(dim=1)
    mb, _ = magnitudes(b).sort(dim=1)
    return (ma - mb).abs().mean()


def curvature_match_loss(a, b):
    """Wasserstein-1 distance between the curvatures (Laplacians) of each
    reconstruction and its target, sorted and compared patch by patch, over
    the targets' mean curvature magnitude. The slope term alone is lowered by
    steep one-cell creases as well as by real relief; this one is not: a
    reconstruction sharper or smoother than its target, in distribution,
    raises it. `styledem eval` measures the same distribution (curv EMD)."""
    la, _ = laplacian(a).flatten(1).sort(dim=1)
    lb, _ = laplacian(b).flatten(1).sort(dim=1)
    return (la - lb).abs().mean() / (lb.abs().mean() + 1e-8)


def train_encoder(args):
    """Trains the encoder against a frozen EMA generator: first on pairs the
    generator makes (loss on W+ and on the regenerated heights, L2 plus a
    gradient term, with degraded inputs), then, from `--real-from-kimg` on,
    half of every batch is real patches (reconstruction through the frozen
    generator), so real terrain inverts well. Resumable like the generator."""
    import json
    import os
    import signal
    import time

    import numpy as np

    from .data import PatchDataset
    from .nets import Generator
    from .ops import depression_depth
    from .train import DEPRESSION_EVERY, fmt_time, save_atomic

    torch.set_num_threads(args.threads)
    device = torch.device(getattr(args, "device", "cpu"))
    gck = torch.load(os.path.join(args.generator_run, "checkpoint.pt"), map_location="cpu", weights_only=False)
    cfg = dict(gck["cfg"])
    G = Generator(cfg)
    G.load_state_dict(gck["G_ema"])
    G.to(device)
    G.eval().requires_grad_(False)
    data = PatchDataset(args.data)
    os.makedirs(args.run, exist_ok=True)
    ckpt_path = os.path.join(args.run, "checkpoint.pt")
    # The feature head's resolution: a resumed run's own, else --feature-res.
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False) if os.path.exists(ckpt_path) else None
    if ck is not None:
        cfg["encoder_feature_res"] = int(ck["cfg"].get("encoder_feature_res") or 0)
        cfg["encoder_feature_residual"] = bool(ck["cfg"].get("encoder_feature_residual"))
        cfg["encoder_feature_hidden"] = ck["cfg"].get("encoder_feature_hidden")
        cfg["encoder_fixed_projection"] = bool(ck["cfg"].get("encoder_fixed_projection"))
    else:
        cfg["encoder_feature_hidden"] = getattr(args, "feature_hidden", None)
        cfg["encoder_fixed_projection"] = bool(getattr(args, "fixed_projection", False))
        cfg["encoder_feature_res"] = int(getattr(args, "feature_res", 0) or 0)
        cfg["encoder_feature_residual"] = bool(getattr(args, "feature_residual", False))
        if cfg["encoder_feature_residual"] and not cfg["encoder_feature_res"]:
            raise SystemExit("--feature-residual needs a feature head (--feature-res)")
    E = Encoder(cfg).to(device)
    E.w_avg.copy_(G.mapping.w_avg)
    feature_params = list(E.feature.parameters()) if E.feature is not None else []
    if cfg["encoder_fixed_projection"]:
        # A residual head whose skip-image correction stays the analytic
        # projection: its to_img is not trained (it stays at zero), so only
        # the feature correction learns, re-rendering the generator's detail.
        # A resumed run keeps its own choice.
        if not E.residual:
            raise SystemExit("--fixed-projection needs a residual feature head (--feature-residual)")
        for p in E.feature.to_img.parameters():
            p.requires_grad_(False)
        fixed = {id(p) for p in E.feature.to_img.parameters()}
        feature_params = [p for p in feature_params if id(p) not in fixed]
    feature_ids = {id(p) for p in E.feature.parameters()} if E.feature is not None else set()
    lr = args.lr if args.lr is not None else 2e-4
    feature_lr = getattr(args, "feature_lr", None) or lr
    # Each group's rate, where this command gives one (a resumed run keeps
    # its own otherwise).
    groups = [{"params": [p for p in E.parameters() if id(p) not in feature_ids], "lr": lr}]
    given = [args.lr is not None]
    if getattr(args, "feature_only", False):
        # Only the feature head trains: the W+ path stays as it was (and
        # runs without gradients, about three times faster).
        if not feature_params:
            raise SystemExit("--feature-only needs a feature head (--feature-res)")
        for p in groups[0]["params"]:
            p.requires_grad_(False)
        groups, given = [], []
    if feature_params:
        groups.append({"params": feature_params, "lr": feature_lr})
        given.append(getattr(args, "feature_lr", None) is not None or args.lr is not None)
    joint = E.residual and not getattr(args, "feature_only", False)
    opt = torch.optim.Adam(groups, betas=(0.9, 0.999))
    gen = torch.Generator().manual_seed(args.seed)
    # Images the encoder saw before this run (in the runs it was started
    # from with --init), so that a model card counts them all.
    kimg, step, kimg_before = 0.0, 0, 0.0
    if ck is not None:
        E.load_state_dict(ck["E"])
        # The moments carry over; a learning rate this command gives
        # (--lr, --feature-lr) replaces the run's, so a run can be slowed down.
        wanted = [g["lr"] for g in opt.param_groups]
        if len(ck["opt"]["param_groups"]) != len(wanted):
            raise SystemExit(f"{args.run}: the run was trained "
                             f"{'without' if len(wanted) == 1 else 'with'} --feature-only; resume it the same way")
        opt.load_state_dict(ck["opt"])
        for g, rate, replace in zip(opt.param_groups, wanted, given):
            if replace and g["lr"] != rate:
                print(f"learning rate {g['lr']:g} -> {rate:g}", flush=True)
                g["lr"] = rate
        kimg, step = ck["kimg"], ck["step"]
        kimg_before = ck.get("kimg_before", 0.0)
        gen.set_state(ck["gen"])
        print(f"resuming {args.run} at {kimg:.2f} kimg", flush=True)
    elif getattr(args, "init", None):
        # Another encoder run's weights (e.g. one trained against an earlier
        # snapshot of this generator), or a model directory's exported
        # encoder: its features carry over; the optimiser starts fresh, and
        # w_avg is this generator's.
        # One exported encoder file of a model directory (its
        # encoder-wplus.safetensors, say) also does.
        state, kimg_before, what = encoder_state(args.init)
        state["w_avg"] = G.mapping.w_avg.clone()
        # An encoder without a feature head starts this one's head at zero
        # (no correction), as does one whose head is of another kind (its
        # resolution or inputs); one with a head needs this run to have one.
        own = E.state_dict()
        if any(k.startswith("feature.") and k in own and own[k].shape != v.shape for k, v in state.items()):
            state = {k: v for k, v in state.items() if not k.startswith("feature.")}
        missing, unexpected = E.load_state_dict(state, strict=False)
        if unexpected or any(not k.startswith("feature.") for k in missing):
            raise SystemExit(f"{args.init}: the encoder does not fit this run's "
                             f"(missing {missing}, unexpected {unexpected}; --feature-res?)")
        if missing:
            what += ", a new feature head"
        print(f"starting {args.run} from the encoder in {args.init} ({what}, fresh optimiser state)",
              flush=True)

    # An exponential moving average of the weights (--ema-kimg: its
    # half-life in thousands of images; kept in the run's cfg), which the
    # export and --init take, so that what ships is not one step's weights
    # (measured on 2 k-image runs: within 0.2 points of RMSE of the last).
    if ck is None:
        cfg["encoder_ema_kimg"] = float(getattr(args, "ema_kimg", 0.0) or 0.0)
    ema_kimg = float(cfg.get("encoder_ema_kimg") or 0.0)
    E_ema = None
    if ema_kimg > 0:
        E_ema = copy.deepcopy(E).requires_grad_(False)
        if ck is not None and "E_ema" in ck:
            E_ema.load_state_dict(ck["E_ema"])

    def checkpoint():
        save_atomic(
            {"cfg": cfg, "E": E.state_dict(), "opt": opt.state_dict(), "kimg": kimg, "step": step,
             "gen": gen.get_state(), "generator_kimg": gck["kimg"], "kimg_before": kimg_before,
             **({"E_ema": E_ema.state_dict()} if E_ema is not None else {})},
            ckpt_path,
        )

    snapshot_kimg = getattr(args, "snapshot_kimg", 0.0) or 0.0

    def snapshot():
        """The weights alone (no optimiser state) at this point, as a run
        directory of their own (RUN/snapshots/kimg-NNNNN/checkpoint.pt) that
        `export --encoder-run` and `--init` read like the run itself."""
        d = os.path.join(args.run, "snapshots", f"kimg-{round(kimg * 1000):07d}")
        os.makedirs(d, exist_ok=True)
        save_atomic(
            {"cfg": cfg, "E": E.state_dict(), "kimg": kimg, "step": step,
             "generator_kimg": gck["kimg"], "kimg_before": kimg_before,
             **({"E_ema": E_ema.state_dict()} if E_ema is not None else {})},
            os.path.join(d, "checkpoint.pt"),
        )

    # The generator's output for W+ alone, as the residual head last saw it
    # (with gradients in a joint run).
    plain = {}

    def synthesize(w):
        plain["raw"] = G.synthesis(w, noise_mode="const")
        return plain["raw"]

    plain_weight = getattr(args, "plain_weight", 0.0) or 0.0
    if plain_weight > 0 and not joint:
        raise SystemExit("--plain-weight needs a residual feature head and the W+ path training "
                         "(--feature-residual, without --feature-only)")

    def reconstruction_loss(rec, target, step, logs=False):
        """L2 and gradient terms, then the distribution and (lazy) depression
        terms the command asks for; `logs`: the terms go to the log."""
        loss = F.mse_loss(rec, target) + args.grad_weight * gradient_loss(rec, target)
        for weight, term_of, log in ((getattr(args, "slope_weight", 0.0), slope_distribution_loss, slope_terms),
                                     (getattr(args, "curvature_weight", 0.0), curvature_match_loss, curv_terms)):
            if weight > 0:
                term = term_of(rec, target)
                loss = loss + weight * term
                if logs:
                    log.append(float(term.detach()))
        dep_weight = getattr(args, "depression_weight", 0.0)
        if dep_weight > 0 and step % DEPRESSION_EVERY == 0:
            # Lazy, as in the generator's training: every few steps, on half
            # the batch, scaled up. Only closed depressions beyond the
            # target's own are penalised (real patches have some).
            k = max(1, n // 2)
            excess = (depression_depth(rec[:k]).mean(dim=[1, 2, 3])
                      - depression_depth(target[:k]).mean(dim=[1, 2, 3])).clamp_min(0).mean()
            loss = loss + excess * (dep_weight * DEPRESSION_EVERY)
            if logs:
                dep_terms.append(float(excess.detach()))
        return loss

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    n, num_ws = args.batch, G.num_ws
    t0, kimg0, t_print, t_ckpt = time.time(), kimg, time.time(), time.time()
    losses, slope_terms, dep_terms, curv_terms = [], [], [], []
    while kimg < args.kimg and not stop["now"]:
        with torch.no_grad():
            # Latents, reliefs and patches are drawn by the CPU generator
            # `gen` (kept in the checkpoint), whatever the device.
            z = torch.randn(n, cfg["z_dim"], generator=gen).to(device)
            # A generator conditioned on relief makes pairs at the reliefs of
            # real patches (drawn as its training drew them).
            rc = cfg.get("relief_cond")
            c = ((data.sample_log_relief(n, gen) - rc["mean"]) / rc["std"]).to(device) if rc else None
            ws = G.mapping(z, c)[:, None].repeat(1, num_ws, 1)
            if torch.rand([], generator=gen) < 0.5:
                cut = int(torch.randint(1, num_ws, (), generator=gen))
                ws[:, cut:] = G.mapping(torch.randn(n, cfg["z_dim"], generator=gen).to(device), c)[:, None]
            target = normalise(G.synthesis(ws, noise_mode="random"))
            synthetic = torch.ones(n, dtype=torch.bool, device=device)
            if kimg >= args.real_from_kimg:
                half = n // 2
                target[:half] = data.sample(half, gen).to(device)
                synthetic[:half] = False
            x = degrade(target, gen)
        # With the W+ path training, a residual head's residual is
        # differentiated through (see `Encoder.forward_full`).
        pred, feature = E.forward_full(x, synthesize, through_residual=joint)
        rec = normalise(G.synthesis(pred, noise_mode="const", feature=feature))
        loss = reconstruction_loss(rec, target, step, logs=True)
        if plain_weight > 0:
            # W+ alone (without the head's correction) stays an encoder in
            # its own right: SuperResolve, StyleMix and Lerp use it so.
            loss = loss + plain_weight * reconstruction_loss(normalise(plain["raw"]), target, step)
        if synthetic.any():
            loss = loss + args.w_weight * F.mse_loss(pred[synthetic], ws[synthetic])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if E_ema is not None:
            with torch.no_grad():
                keep = 0.5 ** (n / (ema_kimg * 1000))
                for pe, p in zip(E_ema.parameters(), E.parameters()):
                    pe.lerp_(p, 1 - keep)
                for be, b in zip(E_ema.buffers(), E.buffers()):
                    be.copy_(b)
        step += 1
        before = kimg
        kimg += n / 1000
        if snapshot_kimg > 0 and int(kimg / snapshot_kimg) > int(before / snapshot_kimg):
            snapshot()
        losses.append(float(loss.detach()))
        now = time.time()
        if now - t_print >= args.print_seconds:
            rate = (kimg - kimg0) * 1000 / (now - t0)
            # Reconstruction RMSE as a share of relief (targets span 2).
            rmse = float(((rec - target) ** 2).mean().sqrt().detach()) / 2
            slope_note = f"  slope W1 {np.mean(slope_terms):.5f}" if slope_terms else ""
            if dep_terms:
                slope_note += f"  excess depth {np.mean(dep_terms):.5f}"
            if curv_terms:
                slope_note += f"  curvature W1 {np.mean(curv_terms):.4f}"
            if joint:
                plain_rmse = float(((normalise(plain["raw"]) - target) ** 2).mean().sqrt().detach()) / 2
                slope_note += f"  W+ alone {100 * plain_rmse:.2f} %"
            print(f"kimg {kimg:8.2f}/{args.kimg:g}  {rate:6.1f} img/s  ETA {fmt_time((args.kimg - kimg) * 1000 / max(rate, 1e-9))}  "
                  f"loss {np.mean(losses):.4f}  rec RMSE {100 * rmse:.2f} % of relief{slope_note}", flush=True)
            line = {"kimg": round(kimg, 3), "loss": float(np.mean(losses)), "rmse_of_relief": rmse}
            if slope_terms:
                line["slope_w1"] = float(np.mean(slope_terms))
            if dep_terms:
                line["excess_depression_depth"] = float(np.mean(dep_terms))
            if curv_terms:
                line["curvature_w1"] = float(np.mean(curv_terms))
            with open(os.path.join(args.run, "metrics.jsonl"), "a") as f:
                f.write(json.dumps(line) + "\n")
            losses, slope_terms, dep_terms, curv_terms, t_print = [], [], [], [], now
        if now - t_ckpt >= args.ckpt_minutes * 60:
            checkpoint()
            t_ckpt = now
    checkpoint()
    print(f"checkpoint written at {kimg:.2f} kimg ({ckpt_path})", flush=True)
