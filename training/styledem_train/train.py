"""StyleGAN2 training loop: non-saturating logistic loss, lazy R1, EMA
generator, style-mixing regularisation, Adam (β1 = 0, β2 = 0.99), DiffAugment
(translation + cutout) for a small dataset, relief-balanced sampling with
dihedral augmentation. Resumable; checkpoints atomically; writes a progress
line, sample sheets and a metrics log as it goes."""
import copy
import json
import math
import os
import signal
import time

import numpy as np
import torch
import torch.nn.functional as F

from . import sheets
from .data import PatchDataset
from .nets import Discriminator, Generator, parameter_count, widen_fromrgb
from .ops import curvature_distribution_loss, depression_depth, laplacian

# Model presets, sized to the CPU budget (see training/README.md).
PRESETS = {
    "coarse": {
        "resolution": 64,
        "z_dim": 256,
        "w_dim": 256,
        "mapping_depth": 4,
        "channels": {"4": 128, "8": 128, "16": 64, "32": 32, "64": 16},
    },
    "fine": {
        "resolution": 128,
        "z_dim": 256,
        "w_dim": 256,
        "mapping_depth": 4,
        "channels": {"4": 128, "8": 128, "16": 64, "32": 32, "64": 16, "128": 8},
    },
    # A tiny configuration for smoke tests of the code path.
    "tiny": {
        "resolution": 16,
        "z_dim": 32,
        "w_dim": 32,
        "mapping_depth": 2,
        "channels": {"4": 16, "8": 16, "16": 8},
        "encoder_channels": [8, 16, 16, 16, 16],
    },
}


# The fixed inputs of every sample sheet: 32 latents and 32 real patches,
# whose reliefs the samples take (the same for every sheet of a dataset).
SHEET_Z_SEED, SHEET_REAL_SEED, SHEET_N = 1234, 99, 32


def sheet_inputs(data, cfg):
    """The sheet's latents, real patches, their log reliefs, and the half
    relief in metres that draws every patch (the dataset's median)."""
    z = torch.randn(SHEET_N, cfg["z_dim"], generator=torch.Generator().manual_seed(SHEET_Z_SEED))
    reals, log_relief = data.sample(SHEET_N, torch.Generator().manual_seed(SHEET_REAL_SEED), with_log_relief=True)
    half_relief = float(np.median(data.range_m[:, 1] - data.range_m[:, 0]) / 2)
    return z, reals, log_relief, half_relief


def standardise(log_relief, cfg):
    """The conditioning input c, or None for an unconditioned model."""
    cond = cfg.get("relief_cond")
    return (log_relief - cond["mean"]) / cond["std"] if cond else None


@torch.no_grad()
def sheet_samples(G_ema, z, log_relief, cfg, device):
    """The sheet's samples ([N, 1, S, S], numpy): each takes the relief of
    the real patch beside it."""
    return G_ema(z.to(device), standardise(log_relief.to(device), cfg), noise_mode="const").cpu().numpy()


# The depression penalty is applied every this many generator steps (on half
# the batch, scaled up by the same factor), as R1 is applied lazily.
DEPRESSION_EVERY = 4


def diff_augment(x, gen):
    """DiffAugment's translation (±1/8, reflect-padded) and cutout (1/2 size),
    differentiable and applied alike to real and generated batches. The
    offsets come from the CPU generator `gen`; the result stays on `x`'s
    device."""
    n, _, h, w = x.shape
    s = max(1, h // 8)
    xp = F.pad(x, [s, s, s, s], mode="reflect")
    dx = torch.randint(0, 2 * s + 1, (n,), generator=gen)
    dy = torch.randint(0, 2 * s + 1, (n,), generator=gen)
    x = torch.stack([xp[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(n)])
    ch, cw = h // 2, w // 2
    cy = torch.randint(0, h - ch + 1, (n,), generator=gen)
    cx = torch.randint(0, w - cw + 1, (n,), generator=gen)
    mask = torch.ones(n, 1, h, w, device=x.device)
    for i in range(n):
        mask[i, :, cy[i] : cy[i] + ch, cx[i] : cx[i] + cw] = 0
    return x * mask


def save_atomic(obj, path):
    tmp = f"{path}.tmp.{os.getpid()}"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def fmt_time(s):
    s = int(s)
    return f"{s // 3600}h{(s % 3600) // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def train(args):
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    os.makedirs(args.run, exist_ok=True)
    ckpt_path = os.path.join(args.run, "checkpoint.pt")
    log_path = os.path.join(args.run, "metrics.jsonl")
    data = PatchDataset(args.data)

    if os.path.exists(ckpt_path):
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        cfg = ck["cfg"]
        print(f"resuming {args.run} at {ck['kimg']:.1f} kimg", flush=True)
    elif args.init:
        # A compact checkpoint (committed weights, no optimiser moments).
        ck = torch.load(args.init, map_location="cpu", weights_only=False)
        for k in ("G", "D", "G_ema"):
            ck[k] = {n: t.float() for n, t in ck[k].items()}
        cfg = ck["cfg"]
        print(f"starting {args.run} from {args.init} at {ck['kimg']:.1f} kimg (fresh optimiser state)", flush=True)
    else:
        ck = None
        cfg = dict(PRESETS[args.preset])
        cfg["batch"] = args.batch
        cfg["r1_gamma"] = args.r1_gamma if args.r1_gamma is not None else 0.0002 * cfg["resolution"] ** 2 / args.batch
        cfg["lr"] = args.lr if args.lr is not None else 0.0025
        cfg["seed"] = args.seed
        cfg["noise"] = not getattr(args, "no_noise", False)
        cfg["d_gradients"] = getattr(args, "d_gradients", None) or 0.0
        cfg["dataset"] = os.path.basename(args.data)
        cfg["dataset_meta"] = {k: data.meta[k] for k in ("cell_size_m", "size", "stride", "excluded", "counts") if k in data.meta}
    if getattr(args, "no_noise", False) and cfg.get("noise", True):
        # One way: a run trained without noise cannot take it back.
        cfg = dict(cfg)
        cfg["noise"] = False
        print("noise inputs off from here on (strengths held at zero)", flush=True)
    cond_new = False
    if getattr(args, "relief_conditioning", False) and not cfg.get("relief_cond"):
        # One way, like --no-noise; the statistics are this dataset's.
        cfg = dict(cfg)
        cfg["relief_cond"] = {"mean": data.log_relief_mean, "std": data.log_relief_std}
        cond_new = ck is not None
        print(f"relief conditioning from here on (ln relief mean {data.log_relief_mean:.3f}, "
              f"std {data.log_relief_std:.3f})", flush=True)
    widen_d = False
    d_gradients = getattr(args, "d_gradients", None)
    if d_gradients is not None and float(cfg.get("d_gradients", 0.0)) != d_gradients:
        if cfg.get("d_gradients", 0.0) and ck is not None:
            raise SystemExit("the discriminator already sees gradients at another gain; start a new run")
        cfg = dict(cfg)
        cfg["d_gradients"] = d_gradients
        widen_d = ck is not None
        print(f"discriminator sees height gradients (gain {d_gradients:g}) from here on", flush=True)
    def kept_option(name, default, kind, message):
        # A loss option kept in the run's cfg: a value given on the command
        # line replaces the stored one (said once), else the stored one holds.
        nonlocal cfg
        given = getattr(args, name, None)
        if given is not None and kind(cfg.get(name, default)) != given:
            cfg = dict(cfg)
            cfg[name] = given
            print(message.format(given), flush=True)
        return kind(cfg.get(name, default))

    dep_weight = kept_option("depression_weight", 0.0, float,
                             "generator penalised for closed depressions (weight {:g}) from here on")
    dep_spread = kept_option("depression_spread", 1, int,
                             "the depression penalty carves outlets {} cells wide from here on")
    curv_weight = kept_option("curvature_weight", 0.0, float,
                              "generator's curvature distribution pulled to the real one (weight {:g}) from here on")
    lr = kept_option("lr", 0.0025, float, "learning rate {:g} from here on")
    if data.size != cfg["resolution"]:
        raise SystemExit(f"{args.data}: patches are {data.size}², the model is {cfg['resolution']}²")

    torch.manual_seed(cfg["seed"])
    G = Generator(cfg).to(device)
    D = Discriminator(cfg).to(device, memory_format=torch.channels_last)
    G_ema = copy.deepcopy(G).eval()
    c = 16 / 17  # lazy regularisation every 16 minibatches
    optG = torch.optim.Adam(G.parameters(), lr=lr, betas=(0.0, 0.99), eps=1e-8)
    optD = torch.optim.Adam(D.parameters(), lr=lr * c, betas=(0.0, 0.99**c), eps=1e-8)
    gen = torch.Generator().manual_seed(cfg["seed"] + 1)
    step, kimg, elapsed_base = 0, 0.0, 0.0
    if ck is not None:
        # Conditioning switched on: its new weights keep their zero start.
        strict = not cond_new
        for module, key in ((G, "G"), (D, "D"), (G_ema, "G_ema")):
            state = widen_fromrgb(ck["D"], D) if key == "D" and widen_d else ck[key]
            missing, unexpected = module.load_state_dict(state, strict=strict)
            if set(missing) - {"mapping.cond_weight", "cond_proj"} or unexpected:
                raise SystemExit(f"checkpoint does not fit the {key} network: {missing} {unexpected}")
        if not cfg.get("noise", True):
            G.disable_noise()
            G_ema.disable_noise()
        step, kimg, elapsed_base = ck["step"], ck["kimg"], ck.get("elapsed_s", 0.0)
        if "optG" in ck:
            if not cond_new:  # new parameters: both start with fresh moments
                optG.load_state_dict(ck["optG"])
            if not (widen_d or cond_new):  # a widened D starts with fresh moments
                optD.load_state_dict(ck["optD"])
            gen.set_state(ck["gen"])
            torch.set_rng_state(ck["torch_rng"])
        else:
            gen.manual_seed(cfg["seed"] + 1 + step)
        # Optimiser states carry their own learning rate: the run's holds.
        for opt, scale in ((optG, 1.0), (optD, c)):
            for group in opt.param_groups:
                group["lr"] = lr * scale
    print(
        f"G {parameter_count(G):,} params, D {parameter_count(D):,} params, {len(data)} patches, "
        f"batch {cfg['batch']}, R1 γ {cfg['r1_gamma']:.4g}, device {device}, {args.threads} threads",
        flush=True,
    )

    def checkpoint():
        save_atomic(
            {
                "cfg": cfg,
                "G": G.state_dict(),
                "D": D.state_dict(),
                "G_ema": G_ema.state_dict(),
                "optG": optG.state_dict(),
                "optD": optD.state_dict(),
                "step": step,
                "kimg": kimg,
                "elapsed_s": elapsed_base + time.time() - train_start,
                "gen": gen.get_state(),
                "torch_rng": torch.get_rng_state(),
            },
            ckpt_path,
        )

    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    batch = cfg["batch"]
    num_ws = G.num_ws
    z_fixed, sheet_reals, sheet_log_relief, half_relief = sheet_inputs(data, cfg)
    ema_nimg = 10_000 * batch / 32
    train_start = t_last_ckpt = t_last_print = time.time()
    t0, kimg0 = time.time(), kimg
    next_sheet = (math.floor(kimg / args.sheet_kimg) + 1) * args.sheet_kimg
    losses = {"G": [], "D": [], "R1": [], "dep": [], "curv": []}
    # Real terrain's mean depression depth (normalised heights), for the log.
    with torch.no_grad():
        dep_real = float(depression_depth(data.sample(32, torch.Generator().manual_seed(98))).mean())
    cond = cfg.get("relief_cond")
    median_relief = float(np.median(np.exp(data.log_relief.numpy())))
    with torch.no_grad():
        # The sheet's real patches' mean depression depth in metres: the
        # samples beside them take their reliefs (conditioned or not).
        sheet_half_relief = torch.exp(sheet_log_relief) / 2
        dep_m_real = float((depression_depth(sheet_reals).mean(dim=[1, 2, 3]) * sheet_half_relief).mean())

    while kimg < args.kimg and not stop["now"]:
        real, real_log_relief = data.sample(batch, gen, with_log_relief=True)
        real, c_real = real.to(device), standardise(real_log_relief.to(device), cfg)

        # Generator step, with style-mixing regularisation (both latents of a
        # mixed sample take the same relief).
        fake_log_relief = data.sample_log_relief(batch, gen).to(device) if cond else None
        c_fake = standardise(fake_log_relief, cfg)
        z = torch.randn(batch, cfg["z_dim"], generator=gen).to(device)
        w = G.mapping(z, c_fake, update_avg=True)
        ws = w[:, None].repeat(1, num_ws, 1)
        if torch.rand([], generator=gen) < 0.9:
            cut = int(torch.randint(1, num_ws, (), generator=gen))
            z2 = torch.randn(batch, cfg["z_dim"], generator=gen).to(device)
            ws[:, cut:] = G.mapping(z2, c_fake)[:, None]
        fake = G.synthesis(ws)
        loss_g = F.softplus(-D(diff_augment(fake, gen), c_fake)).mean()
        if dep_weight > 0 and step % DEPRESSION_EVERY == 0:
            # Lazy, like R1: every few steps, on part of the batch, scaled up.
            half = max(1, batch // 2)
            dep = depression_depth(fake[:half], spread=dep_spread).mean(dim=[1, 2, 3])
            if cond:
                # Conditioned, each sample's depth counts in metres (over the
                # median relief): a sample of low relief may keep the shallow
                # pits real terrain of low relief has.
                dep = dep * torch.exp(fake_log_relief[:half]) / median_relief
            dep = dep.mean()
            loss_g = loss_g + dep * (dep_weight * DEPRESSION_EVERY)
            losses["dep"].append(float(dep.detach()))
        if curv_weight > 0:
            curv = curvature_distribution_loss(fake, real)
            loss_g = loss_g + curv * curv_weight
            losses["curv"].append(float(curv.detach()))
        optG.zero_grad(set_to_none=True)
        loss_g.backward()
        optG.step()

        # Discriminator step, with lazy R1 on reals.
        with torch.no_grad():
            c_fake = standardise(data.sample_log_relief(batch, gen).to(device), cfg) if cond else None
            z = torch.randn(batch, cfg["z_dim"], generator=gen).to(device)
            fake = G(z, c_fake)
        do_r1 = step % 16 == 0
        real_in = real.detach().requires_grad_(do_r1)
        logits_real = D(diff_augment(real_in, gen), c_real)
        loss_d = F.softplus(D(diff_augment(fake, gen), c_fake)).mean() + F.softplus(-logits_real).mean()
        if do_r1:
            (grad,) = torch.autograd.grad(logits_real.sum(), real_in, create_graph=True)
            r1 = grad.square().sum(dim=[1, 2, 3]).mean()
            loss_d = loss_d + r1 * (cfg["r1_gamma"] / 2) * 16
            losses["R1"].append(float(r1.detach()))
        optD.zero_grad(set_to_none=True)
        loss_d.backward()
        optD.step()

        # EMA of the generator (ramped up over the first kimg).
        with torch.no_grad():
            nimg = kimg * 1000
            beta = 0.5 ** (batch / max(min(ema_nimg, nimg * 0.05 + 1), 1e-8))
            for pe, p in zip(G_ema.parameters(), G.parameters()):
                pe.copy_(p.lerp(pe, beta))
            for be, b in zip(G_ema.buffers(), G.buffers()):
                be.copy_(b)

        step += 1
        kimg += batch / 1000
        losses["G"].append(loss_g.item())
        losses["D"].append(loss_d.item())
        now = time.time()
        if now - t_last_print >= args.print_seconds:
            rate = (kimg - kimg0) * 1000 / (now - t0)
            eta = (args.kimg - kimg) * 1000 / max(rate, 1e-9)
            print(
                f"kimg {kimg:8.2f}/{args.kimg:g}  {rate:6.1f} img/s  {rate * 3600 / 1000:6.0f} kimg/h  "
                f"ETA {fmt_time(eta)}  G {np.mean(losses['G']):.3f}  D {np.mean(losses['D']):.3f}  "
                f"R1 {np.mean(losses['R1']) if losses['R1'] else 0:.4f}"
                + (f"  depth {np.mean(losses['dep']):.5f}" if losses["dep"] else "")
                + (f"  curvature {np.mean(losses['curv']):.4f}" if losses["curv"] else ""),
                flush=True,
            )
            t_last_print = now
        if kimg >= next_sheet:
            samples = sheet_samples(G_ema, z_fixed, sheet_log_relief, cfg, device)
            reals = sheet_reals.numpy()
            sheets.write_png_rgb(
                os.path.join(args.run, f"samples-{int(round(kimg)):06d}kimg.png"),
                sheets.sheet(samples, data.cell_size_m, half_relief),
            )
            g_mean, g95 = sheets.gradient_stats(samples)
            sample_depths = depression_depth(torch.from_numpy(samples)).mean(dim=[1, 2, 3])
            r_mean, r95 = sheets.gradient_stats(reals)
            line = {
                "kimg": round(kimg, 2),
                "step": step,
                "hours": round((elapsed_base + now - train_start) / 3600, 3),
                "loss_G": float(np.mean(losses["G"])),
                "loss_D": float(np.mean(losses["D"])),
                "r1": float(np.mean(losses["R1"])) if losses["R1"] else None,
                "spectrum_slope_fake": sheets.spectrum_slope(samples),
                "spectrum_slope_real": sheets.spectrum_slope(reals),
                "grad_mean_fake": g_mean,
                "grad_mean_real": r_mean,
                "grad_p95_fake": g95,
                "grad_p95_real": r95,
                "depression_depth_fake": float(sample_depths.mean()),
                "depression_depth_real": dep_real,
                "depression_m_fake": float((sample_depths * sheet_half_relief).mean()),
                "depression_m_real": dep_m_real,
                "curvature_p99_fake": float(laplacian(torch.from_numpy(samples)).abs().quantile(0.99)),
                "curvature_p99_real": float(laplacian(torch.from_numpy(reals)).abs().quantile(0.99)),
                "fake_min": float(samples.min()),
                "fake_max": float(samples.max()),
            }
            with open(log_path, "a") as f:
                f.write(json.dumps(line) + "\n")
            print("metrics " + json.dumps(line), flush=True)
            losses = {"G": [], "D": [], "R1": [], "dep": [], "curv": []}
            next_sheet += args.sheet_kimg
        if now - t_last_ckpt >= args.ckpt_minutes * 60:
            checkpoint()
            t_last_ckpt = now
    checkpoint()
    print(f"checkpoint written at {kimg:.2f} kimg ({ckpt_path})", flush=True)


def write_sheet(run, data_path, out, half=False):
    """Writes the sample sheet of a run's checkpoint (its EMA generator; a
    compact checkpoint's file also does): the sheet training would write at
    that point, from the same latents and reliefs; `half` shrinks it 2× (a
    2×2 box mean) for the READMEs."""
    path = run if os.path.isfile(run) else os.path.join(run, "checkpoint.pt")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    cfg = ck["cfg"]
    data = PatchDataset(data_path)
    if data.size != cfg["resolution"]:
        raise SystemExit(f"{data_path}: patches are {data.size}², the model is {cfg['resolution']}²")
    G = Generator(cfg)
    G.load_state_dict({n: t.float() for n, t in ck["G_ema"].items()})
    G.eval()
    if not cfg.get("noise", True):
        G.disable_noise()
    z, _, log_relief, half_relief = sheet_inputs(data, cfg)
    rgb = sheets.sheet(sheet_samples(G, z, log_relief, cfg, torch.device("cpu")), data.cell_size_m, half_relief)
    if half:
        h, w = rgb.shape[0] // 2 * 2, rgb.shape[1] // 2 * 2
        box = rgb[:h, :w].astype(np.float64).reshape(h // 2, 2, w // 2, 2, 3).mean(axis=(1, 3))
        rgb = np.round(box).astype(np.uint8)
    sheets.write_png_rgb(out, rgb)
    print(f"sample sheet at {ck['kimg']:.1f} kimg: {out} ({rgb.shape[1]}×{rgb.shape[0]})")


def compact(run, out):
    """Writes the weights of a run's checkpoint (G, D, EMA G in float16, no
    optimiser moments) to `out`: small enough to commit once per session, and
    a starting point for `train --init`."""
    ck = torch.load(os.path.join(run, "checkpoint.pt"), map_location="cpu", weights_only=False)
    small = {k: ck[k] for k in ("cfg", "step", "kimg", "elapsed_s")}
    for k in ("G", "D", "G_ema"):
        small[k] = {n: (t.half() if t.is_floating_point() else t) for n, t in ck[k].items()}
    save_atomic(small, out)
    print(f"compact checkpoint at {ck['kimg']:.1f} kimg: {out} ({os.path.getsize(out) / 1e6:.1f} MB)")
