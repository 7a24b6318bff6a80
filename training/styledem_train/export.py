"""Export a trained run as a styledem model directory: `generator.safetensors`
(effective EMA weights, float16), `golden.safetensors` (fixed inputs and the
trainer's outputs for them, for parity tests in Rust) and `card.ron`."""
import json
import os
import re

import numpy as np
import torch
from safetensors.torch import save_file

from .nets import Generator


def ron_value(v, indent=1):
    pad = "    " * indent
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(float(v)) if not float(v).is_integer() else f"{v:.1f}"
    if isinstance(v, str):
        return json.dumps(v)
    if v is None:
        return "None"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(ron_value(x, indent) for x in v) + "]"
    if isinstance(v, dict):
        items = [f"{pad}{ron_key(k)}: {ron_value(x, indent + 1)}," for k, x in v.items()]
        return "{\n" + "\n".join(items) + "\n" + "    " * (indent - 1) + "}"
    raise TypeError(type(v))


def ron_key(k):
    return json.dumps(str(k)) if not isinstance(k, int) else str(k)


def load_wplus_encoder(path, cfg):
    """The W+ path of an encoder run (checkpoint.pt), of a model
    directory's encoder.safetensors or of one exported encoder file (a
    model's encoder-wplus.safetensors), as an `Encoder` without a feature
    head, and the images (thousands) it was trained on."""
    from .encoder import Encoder, encoder_state

    state, kimg, _ = encoder_state(path)
    E = Encoder({**cfg, "encoder_feature_res": 0})
    E.load_state_dict({k: v for k, v in state.items() if not k.startswith("feature.")})
    return E, kimg


def load_encoder(path, cfg):
    """The encoder that Encode uses, as an `Encoder` with its feature head,
    and the images (thousands) it was trained on: from an encoder run
    (checkpoint.pt; its weights' moving average where it keeps one), or from
    a model directory's encoder.safetensors or that one file, the head's
    kind then read from the card beside it (so that a model can ship with a
    new generator and the encoder it already had). Its w_avg stays its own
    (unlike `train-encoder --init`, which takes the new generator's), so
    that it gives exactly the latents it was trained and measured to give.
    A run's checkpoint is read twice (its weights, then its cfg); exports
    are rare, and `encoder_state` stays the one reader of encoder weights."""
    from .encoder import Encoder, encoder_state

    state, kimg, _ = encoder_state(path)
    run_ckpt = os.path.join(path, "checkpoint.pt")
    if os.path.isdir(path) and os.path.exists(run_ckpt):
        ecfg = torch.load(run_ckpt, map_location="cpu", weights_only=False)["cfg"]
        head = {k: ecfg.get(k) for k in ("encoder_feature_res", "encoder_feature_residual", "encoder_feature_hidden")}
    else:
        card_path = os.path.join(path if os.path.isdir(path) else os.path.dirname(path) or ".", "card.ron")
        try:
            card = open(card_path).read()
        except OSError as e:
            raise SystemExit(f"{path}: no card.ron beside the encoder to say its feature head ({e})")
        res = re.search(r"encoder_feature_res:\s*(\d+)", card)
        conv0 = state.get("feature.conv0.weight")
        head = {
            "encoder_feature_res": int(res.group(1)) if res and conv0 is not None else 0,
            "encoder_feature_residual": bool(re.search(r"encoder_feature_residual:\s*true", card)),
            "encoder_feature_hidden": int(conv0.shape[0]) if conv0 is not None else None,
        }
    E = Encoder({**cfg, **head})
    E.load_state_dict(state)
    return E, kimg


def load_effective(G, path):
    """Sets G's parameters from an exported generator.safetensors (effective
    tensors, gains baked in): the inverse of `Generator.export`, so that a
    model's shipped generator is exported again to the bit (its float16
    values divided by the gains round back to themselves)."""
    from safetensors.torch import load_file

    from .nets import COND_LR_MUL

    t = {k: v.float() for k, v in load_file(path).items()}
    want = set(G.export())
    if set(t) != want:
        raise SystemExit(f"{path}: not this run's generator (tensors {sorted(set(t) ^ want)[:4]} differ)")
    with torch.no_grad():
        for i, fc in enumerate(G.mapping.fcs):
            fc.weight.copy_(t[f"mapping.fc{i}.weight"] / fc.gain)
            fc.bias.copy_(t[f"mapping.fc{i}.bias"] / fc.lr_mul)
        G.mapping.w_avg.copy_(t["mapping.w_avg"])
        if G.mapping.cond_weight is not None:
            G.mapping.cond_weight.copy_(t["mapping.cond.weight"] / COND_LR_MUL)
        for blk in G.blocks:
            p = f"synthesis.b{blk.res}."
            convs = [("conv1.", blk.conv1), ("torgb.", blk.torgb)]
            if blk.res == 4:
                blk.const.copy_(t[p + "const"])
            else:
                convs.insert(0, ("conv0.", blk.conv0))
            for name, m in convs:
                q = p + name
                m.affine.weight.copy_(t[q + "affine.weight"] / m.affine.gain)
                m.affine.bias.copy_(t[q + "affine.bias"] / m.affine.lr_mul)
                m.weight.copy_(t[q + "weight"] / m.wgain)
                m.bias.copy_(t[q + "bias"])
                if m.use_noise:
                    m.noise_strength.copy_(t[q + "noise_strength"])
                    m.noise_const.copy_(t[q + "noise_const"])


def export(run, out, name, encoder_run=None, wplus_encoder=None, generator=None):
    """`wplus_encoder`: an encoder run, model directory or exported encoder
    file whose W+ path is exported as encoder-wplus.safetensors, the encoder
    of W+ alone (read before anything in `out` is replaced, so it may be in
    `out`). `generator`: a model directory whose generator.safetensors
    replaces the run's weights (it may be `out`), to ship a new encoder
    beside the generator a model has, to the bit."""
    ck = torch.load(os.path.join(run, "checkpoint.pt"), map_location="cpu", weights_only=False)
    cfg = ck["cfg"]
    G = Generator(cfg)
    G.load_state_dict(ck["G_ema"])
    if generator:
        load_effective(G, os.path.join(generator, "generator.safetensors"))
    E, encoder_kimg = None, None
    W, wplus_kimg = None, None
    if wplus_encoder:
        if not encoder_run:
            raise SystemExit("--wplus-encoder needs --encoder-run (the encoder that Encode uses)")
        W, wplus_kimg = load_wplus_encoder(wplus_encoder, cfg)
    if encoder_run:
        E, encoder_kimg = load_encoder(encoder_run, cfg)
    meta = cfg.get("dataset_meta", {})
    hours = ck.get("elapsed_s", 0.0) / 3600
    training = {
        "images_shown": int(round(ck["kimg"] * 1000)),
        "hours": round(hours, 3),
        "images_per_hour": int(ck["kimg"] * 1000 / hours) if hours > 0 else 0,
        "batch": cfg["batch"],
        "r1_gamma": float(cfg["r1_gamma"]),
        "lr": float(cfg["lr"]),
        "dataset": cfg.get("dataset", ""),
        "excluded_tiles": json.loads(meta.get("excluded", "[]")),
    }
    if encoder_kimg is not None:
        training["encoder_images_shown"] = int(round(encoder_kimg * 1000))
    if wplus_kimg is not None:
        training["wplus_encoder_images_shown"] = int(round(wplus_kimg * 1000))
    write_model(G, E, cfg, out, name, float(meta.get("cell_size_m", 0.0)), training, W)
    print(f"exported {name} at {ck['kimg']:.1f} kimg to {out}")


def export_random(preset, out, seed=0, cell_size_m=540.0, name=None, relief_conditioning=False, feature_res=0,
                  feature_residual=False, feature_hidden=None, wplus_encoder=False):
    """A randomly initialised model (generator and encoder) with non-trivial
    biases, noise strengths and w_avg, for parity tests of the Rust networks;
    with `relief_conditioning` its mapping is conditioned on log relief, with
    `feature_res` its encoder has a feature head there (reading the W+
    path's residual with `feature_residual`; `feature_hidden` channels wide,
    128 by default); with `wplus_encoder` it also has a second encoder,
    without a head, for W+ alone (drawn after the rest, so the generator and
    the first encoder are those of the same seed without it)."""
    G, E, cfg = random_modules(preset, seed, relief_conditioning, feature_res, feature_residual, feature_hidden)
    W = None
    if wplus_encoder:
        from .encoder import Encoder

        W = Encoder({**cfg, "encoder_feature_res": 0})
        randomise_encoder(W, G.mapping.w_avg)
        W.eval()
    write_model(G, E, cfg, out, name or f"random-{preset}", cell_size_m, {"images_shown": 0, "random_seed": seed}, W)
    print(f"exported a random {preset} model to {out}")


def random_modules(preset, seed, relief_conditioning=False, feature_res=0, feature_residual=False, feature_hidden=None):
    """The generator and encoder that `export_random` writes (the same seed
    gives the same weights)."""
    from .encoder import Encoder
    from .train import PRESETS

    torch.manual_seed(seed)
    cfg = dict(PRESETS[preset])
    if relief_conditioning:
        cfg["relief_cond"] = {"mean": 5.5, "std": 1.25}
    G, E = Generator(cfg), Encoder({**cfg, "encoder_feature_res": feature_res,
                                    "encoder_feature_residual": feature_residual,
                                    "encoder_feature_hidden": feature_hidden})
    with torch.no_grad():
        if E.feature is not None:
            # Not the trained head's zero start: outputs that test something.
            for m in (E.feature.to_x, E.feature.to_img):
                m.weight.normal_(0.0, 0.05)
        for name, p in G.named_parameters():
            if name.endswith("bias") and "affine" not in name and "mapping" not in name:
                p.normal_(0.0, 0.1)
            if name.endswith("noise_strength"):
                p.normal_(0.0, 0.2)
        G.mapping.w_avg.normal_(0.0, 0.3)
        if G.mapping.cond_weight is not None:
            G.mapping.cond_weight.normal_(0.0, 0.5)
        randomise_encoder(E, G.mapping.w_avg)
    return G.eval(), E.eval(), cfg


@torch.no_grad()
def randomise_encoder(E, w_avg):
    """Non-zero biases and the generator's w_avg, so that parity tests test
    them."""
    for name, p in E.named_parameters():
        if name.endswith("bias"):
            p.normal_(0.0, 0.05)
    E.w_avg.copy_(w_avg)


def bench_inference(preset, seed, batches, iters, threads):
    """Median milliseconds of generator synthesis (W+ → heights, const noise)
    and encoder forward passes, per batch size, as JSON on stdout."""
    import time

    torch.set_num_threads(threads)
    G, E, cfg = random_modules(preset, seed)
    r = cfg["resolution"]
    out = {"preset": preset, "threads": threads, "torch": torch.__version__, "batches": {}}
    with torch.no_grad():
        for n in batches:
            ws = torch.randn(n, G.num_ws, cfg["w_dim"])
            x = torch.tanh(torch.randn(n, 1, r, r))
            res = {}
            for name, fn in (("generator", lambda: G.synthesis(ws, noise_mode="const")), ("encoder", lambda: E(x))):
                for _ in range(2):
                    fn()
                ts = []
                for _ in range(iters):
                    t = time.perf_counter()
                    fn()
                    ts.append((time.perf_counter() - t) * 1000)
                res[name] = sorted(ts)[len(ts) // 2]
            out["batches"][str(n)] = res
    # One step of latent refinement at batch 1 (synthesis, backward to W+,
    # Adam) on the squared error alone, as styledem's bench times its own.
    ws = torch.randn(1, G.num_ws, cfg["w_dim"]).requires_grad_(True)
    x = torch.tanh(torch.randn(1, 1, r, r))
    G.requires_grad_(False)
    opt = torch.optim.Adam([ws], lr=0.03)
    ts = []
    for i in range(iters + 2):
        t = time.perf_counter()
        loss = (G.synthesis(ws, noise_mode="const") - x).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= 2:
            ts.append((time.perf_counter() - t) * 1000)
    out["refine_step"] = sorted(ts)[len(ts) // 2]
    print(json.dumps(out))


def bench_super_resolve(preset, seed, ks, iters, threads):
    """Median milliseconds of the super-resolution pipeline on k×k patches
    ((2k-1)² half-overlapping ones) of a smooth terrain at the model's cell
    size, with the PyTorch networks: per patch (batch 1, as styledem runs
    them), normalise, encode, generate, exact histogram matching in numpy;
    the patches are blended with a Hann window (cheaper than styledem's
    minimum-error cut). JSON on stdout."""
    import time

    import numpy as np

    torch.set_num_threads(threads)
    G, E, cfg = random_modules(preset, seed)
    r = cfg["resolution"]
    h = r // 2
    out = {"preset": preset, "threads": threads, "torch": torch.__version__, "k": {}}
    win = np.outer(np.hanning(r + 2)[1:-1], np.hanning(r + 2)[1:-1])
    for k in ks:
        n = k * r
        y, x = np.mgrid[0:n, 0:n].astype(np.float64)
        terrain = 800 + 500 * np.sin(x / 37) * np.cos(y / 53) + 200 * np.sin((x + y) / 17)

        def run():
            canvas = np.zeros((n, n))
            weight = np.zeros((n, n))
            for j in range(2 * k - 1):
                for i in range(2 * k - 1):
                    p = terrain[j * h : j * h + r, i * h : i * h + r]
                    lo, hi = p.min(), p.max()
                    xin = torch.from_numpy(((p - lo) / max(hi - lo, 1e-6) * 2 - 1).astype(np.float32))
                    with torch.no_grad():
                        g = G.synthesis(E(xin[None, None]), noise_mode="const")[0, 0].numpy()
                    m = np.empty(r * r)
                    m[np.argsort(g, axis=None, kind="stable")] = np.sort(p, axis=None)
                    canvas[j * h : j * h + r, i * h : i * h + r] += m.reshape(r, r) * win
                    weight[j * h : j * h + r, i * h : i * h + r] += win
            return canvas / np.maximum(weight, 1e-9)

        run()
        ts = []
        for _ in range(iters):
            t = time.perf_counter()
            run()
            ts.append((time.perf_counter() - t) * 1000)
        out["k"][str(k)] = {"patches": (2 * k - 1) ** 2, "ms": sorted(ts)[len(ts) // 2]}
    print(json.dumps(out))


def _half(t):
    return t.half().float()


@torch.no_grad()
def round_to_half(G, *encoders):
    """Rounds the networks so that their effective tensors (gains baked in)
    are float16 values: the model ships in float16 at half the size, and the
    golden outputs below are computed with exactly the weights that ship."""
    from .nets import ModConv

    if G.mapping.cond_weight is not None:
        from .nets import COND_LR_MUL

        G.mapping.cond_weight.copy_(_half(G.mapping.cond_effective()) / COND_LR_MUL)
    fcs = list(G.mapping.fcs)
    convs = [m for m in G.modules() if isinstance(m, ModConv)]
    fcs += [m.affine for m in convs]
    for fc in fcs:
        fc.weight.copy_(_half(fc.weight * fc.gain) / fc.gain)
        fc.bias.copy_(_half(fc.bias * fc.lr_mul) / fc.lr_mul)
    for m in convs:
        m.weight.copy_(_half(m.weight * m.wgain) / m.wgain)
        m.bias.copy_(_half(m.bias))
        if m.use_noise:
            m.noise_strength.copy_(_half(m.noise_strength))
            m.noise_const.copy_(_half(m.noise_const))
    for blk in G.blocks:
        if blk.res == 4:
            blk.const.copy_(_half(blk.const))
    G.mapping.w_avg.copy_(_half(G.mapping.w_avg))
    for E in encoders:
        if E is not None:
            for p in list(E.parameters()) + list(E.buffers()):
                p.copy_(_half(p))


def _write(path, tensors=None, text=None):
    """Writes one file of a model directory through a temporary file and a
    rename (never half-written), with the permissions the umask gives."""
    tmp = f"{path}.tmp.{os.getpid()}"
    if tensors is not None:
        save_file(tensors, tmp)
    else:
        with open(tmp, "w") as f:
            f.write(text)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def write_model(G, E, cfg, out, name, cell_size_m, training, W=None):
    """`W`: an encoder without a feature head, written as
    encoder-wplus.safetensors (the card's `wplus_encoder`), which the
    model's encodings to W+ alone (SuperResolve's) use instead of E."""
    G.eval()
    round_to_half(G, E, W)
    os.makedirs(out, exist_ok=True)
    # A directory exported into before keeps nothing of the model it held:
    # its recorded figures (measured on other weights) and, for a model
    # without an encoder, the old encoder (trained against another
    # generator). They go first, so that an export cut short leaves no
    # figures beside weights they were not measured on.
    stale = (["evaluation.json"] + ([] if E is not None else ["encoder.safetensors"])
             + ([] if W is not None else ["encoder-wplus.safetensors"]))
    for f in stale:
        path = os.path.join(out, f)
        if os.path.exists(path):
            os.remove(path)
            print(f"removed {path}: it belonged to the model this export replaces")
    _write(os.path.join(out, "generator.safetensors"), {k: v.half() for k, v in G.export().items()})

    # Golden data: z → w (mapping), a style-mixed W+, and images with const noise.
    g = torch.Generator().manual_seed(2024)
    z = torch.randn(4, cfg["z_dim"], generator=g)
    cond = cfg.get("relief_cond")
    # The conditioning input of each z: standardised log reliefs spread
    # over the dataset's range (none for an unconditioned model).
    c = torch.tensor([-1.5, -0.5, 0.5, 1.5]) if cond else None
    with torch.no_grad():
        w = G.mapping(z, c)
        ws = w[:, None].repeat(1, G.num_ws, 1)
        mixed = ws.clone()
        mixed[:, G.num_ws // 2 :] = ws.roll(1, 0)[:, G.num_ws // 2 :]
        img = G.synthesis(ws, noise_mode="const")
        img_mixed = G.synthesis(mixed, noise_mode="const")
        img_trunc = G(z, c, psi=0.7, noise_mode="const")
        golden = {
            "z": z,
            **({"c": c} if cond else {}),
            "w": w.contiguous(),
            "ws_mixed": mixed.contiguous(),
            "img": img.contiguous(),
            "img_mixed": img_mixed.contiguous(),
            "img_psi0.7": img_trunc.contiguous(),
        }
        if E is not None:
            E.eval()
            _write(os.path.join(out, "encoder.safetensors"), {k: v.half() for k, v in E.export().items()})
            x = torch.tanh(torch.randn(4, 1, cfg["resolution"], cfg["resolution"], generator=g))
            golden["encoder_in"] = x.contiguous()
            ws_e, feature = E.forward_full(x, lambda w: G.synthesis(w, noise_mode="const"))
            golden["encoder_out"] = ws_e.contiguous()
            if feature is not None:
                golden["encoder_feature_x"] = feature[0].contiguous()
                golden["encoder_feature_img"] = feature[1].contiguous()
                golden["encoder_img"] = G.synthesis(ws_e, noise_mode="const", feature=feature).contiguous()
        if W is not None:
            W.eval()
            _write(os.path.join(out, "encoder-wplus.safetensors"), {k: v.half() for k, v in W.export().items()})
            golden["wplus_encoder_out"] = W(golden["encoder_in"]).contiguous()
    _write(os.path.join(out, "golden.safetensors"), golden)
    card = {
        "format": 1,
        "name": name,
        "resolution": cfg["resolution"],
        "num_ws": G.num_ws,
        "z_dim": cfg["z_dim"],
        "w_dim": cfg["w_dim"],
        "mapping_depth": cfg["mapping_depth"],
        "channels": {int(k): v for k, v in cfg["channels"].items()},
        "encoder_channels": list(cfg.get("encoder_channels", [32, 64, 128, 128, 128])) if E is not None else [],
        "encoder_feature_res": E.feature_res if E is not None else 0,
        **({"encoder_feature_residual": True} if E is not None and E.residual else {}),
        **({"wplus_encoder": True} if W is not None else {}),
        "filter": [1.0, 3.0, 3.0, 1.0],
        "cell_size_m": float(cell_size_m),
        "normalisation": "each patch min..max mapped to -1..1",
        "training": training,
    }
    text = "// styledem model card, written by training/styledem_train/export.py\nModelCard(\n"
    for k, v in card.items():
        text += f"    {k}: {ron_value(v, 2)},\n"
    if cond:
        # Optional fields (absent for an unconditioned model).
        text += f"    log_relief_mean: Some({float(cond['mean'])!r}),\n"
        text += f"    log_relief_std: Some({float(cond['std'])!r}),\n"
    text += ")\n"
    _write(os.path.join(out, "card.ron"), text=text)
