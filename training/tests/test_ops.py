"""The fast ops equal their reference definitions; the nets have the shapes
the card promises; a few training steps of the tiny preset run and resume."""
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from styledem_train.nets import Discriminator, Generator  # noqa: E402
from styledem_train.ops import (  # noqa: E402
    curvature_distribution_loss,
    depression_depth,
    downsample2x,
    fir_filter,
    modulated_conv2d,
    modulated_conv2d_reference,
    upfirdn2d,
    upsample2x,
)
from styledem_train.train import PRESETS, diff_augment  # noqa: E402


def test_resampling_matches_upfirdn2d():
    f = fir_filter()
    x = torch.randn(2, 3, 8, 8)
    assert torch.allclose(upsample2x(x, f), upfirdn2d(x, f, up=2, pad=(2, 1), gain=4.0), atol=1e-6)
    assert torch.allclose(downsample2x(x, f), upfirdn2d(x, f, down=2, pad=(1, 1)), atol=1e-6)


def test_modulated_conv_matches_grouped_reference():
    x = torch.randn(3, 5, 8, 8)
    w = torch.randn(4, 5, 3, 3)
    s = torch.randn(3, 5)
    for demod in (True, False):
        a = modulated_conv2d(x, w, s, demod, padding=1)
        b = modulated_conv2d_reference(x, w, s, demod, padding=1)
        assert torch.allclose(a, b, atol=1e-4), (a - b).abs().max()


def priority_flood_depth(h):
    """Reference: priority-flood filling (Barnes 2014), 8-connected, draining
    over the edge, as the Rust metrics fill."""
    import heapq

    rows, cols = h.shape
    filled = np.full_like(h, np.inf)
    queue = []
    for y in range(rows):
        for x in range(cols):
            if y in (0, rows - 1) or x in (0, cols - 1):
                filled[y, x] = h[y, x]
                heapq.heappush(queue, (h[y, x], y, x))
    while queue:
        z, y, x = heapq.heappop(queue)
        for yy in range(max(0, y - 1), min(rows, y + 2)):
            for xx in range(max(0, x - 1), min(cols, x + 2)):
                if filled[yy, xx] == np.inf:
                    filled[yy, xx] = max(h[yy, xx], z)
                    heapq.heappush(queue, (filled[yy, xx], yy, xx))
    return filled - h


def test_depression_depth_matches_priority_flood_and_drains_by_its_gradient():
    g = torch.Generator().manual_seed(0)
    for k in range(4):
        x = torch.randn(2, 1, 23, 31, generator=g)
        if k % 2:
            x = x.cumsum(2)  # long slopes: depressions spill far from the edge
        d = depression_depth(x)
        for i in range(2):
            ref = priority_flood_depth(x[i, 0].numpy().astype(np.float64))
            assert np.abs(d[i, 0].numpy() - ref).max() < 1e-5
    # A walled basin spilling at one rim cell: the gradient of the total depth
    # lowers the pit floor's depth (raises the floor) and lowers the spill cell.
    h = torch.zeros(1, 1, 9, 9)
    h[0, 0, 2:7, 2:7] = 1.0
    h[0, 0, 3:6, 3:6] = 0.2
    h[0, 0, 2, 4] = 0.5
    h.requires_grad_(True)
    d = depression_depth(h)
    assert torch.allclose(d[0, 0, 3:6, 3:6], torch.full((3, 3), 0.3))
    outside = d.detach().clone()
    outside[0, 0, 3:6, 3:6] = 0
    assert float(outside.abs().max()) == 0.0
    d.sum().backward()
    assert torch.equal(h.grad[0, 0, 3:6, 3:6], -torch.ones(3, 3))
    assert float(h.grad[0, 0, 2, 4]) == 9.0 and float(h.grad.abs().sum()) == 18.0
    # Spread over 3×3 boxes: the same depths, and the gradient lowers the
    # spill cell's 3×3 block (an outlet three cells wide), with the same total.
    h2 = h.detach().clone().requires_grad_(True)
    d3 = depression_depth(h2, spread=3)
    assert torch.equal(d3.detach(), d.detach())
    d3.sum().backward()
    rim = h2.grad[0, 0, 1:4, 3:6]
    assert bool((rim > 0).all()) and abs(float(h2.grad.sum()) - float(h.grad.sum())) < 1e-4
    assert float(h2.grad[0, 0, 2, 4]) < 9.0


def test_generator_shapes_and_export_names():
    cfg = PRESETS["tiny"]
    g = Generator(cfg)
    assert g.num_ws == 2 * 4 - 2
    img = g(torch.randn(2, cfg["z_dim"]))
    assert img.shape == (2, 1, 16, 16)
    t = g.export()
    assert "mapping.w_avg" in t and "synthesis.b4.const" in t
    assert t["synthesis.b16.conv0.noise_const"].shape == (16, 16)
    assert t["synthesis.b8.torgb.weight"].shape == (1, cfg["channels"]["8"], 1, 1)


def test_training_step_tensors_stay_on_the_networks_device():
    # `--device cuda` cannot run here; the meta device (shapes, no data)
    # catches a tensor made on the CPU and mixed into a step on another
    # device, as DiffAugment's cutout mask once was.
    cfg = dict(PRESETS["tiny"], noise=True, relief_cond={"mean": 5.0, "std": 1.0}, d_gradients=8.0)
    g, d = Generator(cfg).to("meta"), Discriminator(cfg).to("meta")
    z, c = torch.empty(4, cfg["z_dim"], device="meta"), torch.empty(4, device="meta")
    fake = g(z, c)
    aug = diff_augment(fake, torch.Generator().manual_seed(0))
    logits = d(aug, c)
    assert aug.device.type == "meta" and aug.shape == fake.shape
    assert logits.device.type == "meta" and logits.shape == (4, 1)
    assert curvature_distribution_loss(fake, aug).device.type == "meta"
    # The encoder's inputs and its pass through the generator, as
    # `train-encoder --device` runs them (a residual feature head included).
    from styledem_train.encoder import Encoder, degrade

    ecfg = dict(cfg, encoder_feature_res=4, encoder_feature_residual=True)
    e = Encoder(ecfg).to("meta")
    x = degrade(fake, torch.Generator().manual_seed(0))
    ws, feature = e.forward_full(x, lambda w: g.synthesis(w, noise_mode="const"), through_residual=True)
    rec = g.synthesis(ws, noise_mode="const", feature=feature)
    assert x.device.type == "meta" and rec.device.type == "meta" and rec.shape == fake.shape


def test_relief_conditioning_starts_as_the_unconditioned_model_and_then_depends_on_relief():
    cfg = PRESETS["tiny"]
    ccfg = dict(cfg, relief_cond={"mean": 5.0, "std": 1.0})
    torch.manual_seed(0)
    g, d = Generator(cfg), Discriminator(cfg)
    gc, dc = Generator(ccfg), Discriminator(ccfg)
    # The unconditioned weights load into the conditioned nets; the
    # conditioning's own weights start at zero.
    missing, _ = gc.load_state_dict(g.state_dict(), strict=False)
    assert missing == ["mapping.cond_weight"]
    missing, _ = dc.load_state_dict(d.state_dict(), strict=False)
    assert missing == ["cond_proj"]
    z, c = torch.randn(3, cfg["z_dim"]), torch.tensor([-2.0, 0.0, 2.0])
    x = torch.randn(3, 1, 16, 16)
    with torch.no_grad():
        assert torch.equal(gc(z, c, noise_mode="const"), g(z, noise_mode="const"))
        assert torch.equal(dc(x, c), d(x))
        gc.mapping.cond_weight.normal_()
        dc.cond_proj.normal_()
        w_low, w_high = gc.mapping(z, c - 1), gc.mapping(z, c + 1)
        assert not torch.allclose(w_low, w_high)
        assert not torch.allclose(dc(x, c - 1), dc(x, c + 1))
        # No conditioning value: the mean relief (c = 0).
        assert torch.equal(gc.mapping(z), gc.mapping(z, torch.zeros(3)))
    assert "mapping.cond.weight" in gc.export() and "mapping.cond.weight" not in g.export()


def test_encoder_shapes_and_degradations():
    from styledem_train.encoder import Encoder, degrade
    for preset, res in (("coarse", 64), ("fine", 128)):
        cfg = PRESETS[preset]
        e = Encoder(cfg)
        x = torch.rand(2, 1, res, res) * 2 - 1
        ws = e(x)
        assert ws.shape == (2, 2 * int(np.log2(res)) - 2, cfg["w_dim"])
        y = degrade(x, torch.Generator().manual_seed(0))
        assert y.shape == x.shape and float(y.min()) >= -1.0001 and float(y.max()) <= 1.0001
        assert "style0.linear.weight" in e.export()


def test_slope_distribution_loss_compares_steepness_not_placement():
    from styledem_train.encoder import slope_distribution_loss
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 1, 32, 32, generator=g).cumsum(-1).cumsum(-2) / 40
    # The same relief turned or mirrored has the same slope distribution.
    assert float(slope_distribution_loss(torch.rot90(x, 1, (2, 3)), x)) < 1e-6
    assert float(slope_distribution_loss(x.flip(-1), x)) < 1e-6
    # A smoothed copy is flatter; descending the term steepens it again.
    smooth = F.avg_pool2d(F.pad(x, [2, 2, 2, 2], mode="replicate"), 5, stride=1).requires_grad_(True)
    before = slope_distribution_loss(smooth, x)
    assert before.item() > 1e-3
    before.backward()
    stepped = (smooth - 20.0 * smooth.grad).detach()
    assert float(slope_distribution_loss(stepped, x)) < before.item()


def test_curvature_distribution_loss_compares_sharpness_not_placement():
    g = torch.Generator().manual_seed(1)
    real = torch.randn(4, 1, 32, 32, generator=g).cumsum(-1).cumsum(-2) / 40
    # A batch of the same terrains turned, mirrored or reordered matches.
    assert float(curvature_distribution_loss(torch.rot90(real, 1, (2, 3)), real)) < 1e-6
    assert float(curvature_distribution_loss(real.flip(0).flip(-1), real)) < 1e-6
    # Notches one cell wide cut into the same terrain are far from it, and
    # descending the term fills them in again.
    notch = torch.zeros_like(real)
    notch[:, :, 8:24, 16] = -0.5
    cut = (real + notch).requires_grad_(True)
    before = curvature_distribution_loss(cut, real)
    assert before.item() > 0.1
    before.backward()
    # Descending the gradient raises the notch cells.
    assert float(cut.grad[:, :, 8:24, 16].mean()) < 0
    stepped = (cut - 0.05 * cut.grad / cut.grad.abs().max()).detach()
    assert float(curvature_distribution_loss(stepped, real)) < before.item()


def test_curvature_match_loss_penalises_creases_the_slope_term_rewards():
    from styledem_train.encoder import curvature_match_loss, slope_distribution_loss
    g = torch.Generator().manual_seed(2)
    target = torch.randn(2, 1, 32, 32, generator=g).cumsum(-1).cumsum(-2) / 40
    # Turned or mirrored, a patch matches itself.
    assert float(curvature_match_loss(torch.rot90(target, 1, (2, 3)), target)) < 1e-6
    # Notches one cell wide are far from the target, and the descent fills
    # them in (the slope term alone is not raised by them as much).
    notch = torch.zeros_like(target)
    notch[:, :, 4:28:6, 10:22] = -0.3
    cut = (target + notch).requires_grad_(True)
    before = curvature_match_loss(cut, target)
    assert before.item() > 0.2
    before.backward()
    assert float(cut.grad[notch < 0].mean()) < 0
    stepped = (cut - 0.05 * cut.grad / cut.grad.abs().max()).detach()
    assert float(curvature_match_loss(stepped, target)) < before.item()
    smooth = torch.nn.functional.avg_pool2d(
        torch.nn.functional.pad(target, [1, 1, 1, 1], mode="replicate"), 3, stride=1)
    assert float(curvature_match_loss(smooth, target)) > 0.2


def read_sheet_png(path):
    """An [H, W, 3] array from a PNG as sheets.write_png_rgb writes it (RGB,
    8 bits, one IDAT chunk, no row filters)."""
    with open(path, "rb") as f:
        png = f.read()
    w, h = struct.unpack(">II", png[16:24])
    at, idat = 8, b""
    while at < len(png):
        (n,) = struct.unpack(">I", png[at : at + 4])
        if png[at + 4 : at + 8] == b"IDAT":
            idat += png[at + 8 : at + 8 + n]
        at += 12 + n
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, 1 + 3 * w)
    assert not rows[:, 0].any()
    return rows[:, 1:].reshape(h, w, 3)


def test_tiny_training_runs_resumes_and_exports():
    rng = np.random.default_rng(0)
    from safetensors.numpy import save_file

    n = 32
    patches = rng.uniform(-1, 1, (n, 1, 16, 16)).astype(np.float16)
    with tempfile.TemporaryDirectory() as d:
        data = os.path.join(d, "tiny.safetensors")
        save_file(
            {
                "patches": patches,
                "range_m": np.stack([np.zeros(n), 20.0 + 10.0 * np.arange(n)], 1).astype(np.float32),
                "relief_class": (np.arange(n) % 3).astype(np.uint8),
            },
            data,
            metadata={"format": "styledem-dataset", "cell_size_m": "90", "size": "16"},
        )
        run = os.path.join(d, "run")
        env = dict(os.environ, PYTHONPATH=os.path.join(os.path.dirname(__file__), ".."))
        base = [sys.executable, "-m", "styledem_train", "train", "--data", data, "--run", run,
                "--preset", "tiny", "--batch", "4", "--sheet-kimg", "0.02", "--print-seconds", "0"]
        subprocess.run(base + ["--kimg", "0.04"], check=True, env=env)
        assert os.path.exists(os.path.join(run, "checkpoint.pt"))
        # The run stopped on a sheet (0.04 kimg): `sheet` draws the same one
        # from its checkpoint, and half size is the 2×2 box mean of it.
        sheet = os.path.join(d, "sheet.png")
        subprocess.run([sys.executable, "-m", "styledem_train", "sheet", "--run", run, "--data", data,
                        "--out", sheet], check=True, env=env)
        with open(sheet, "rb") as a, open(os.path.join(run, "samples-000000kimg.png"), "rb") as b:
            assert a.read() == b.read()
        half = os.path.join(d, "half.png")
        subprocess.run([sys.executable, "-m", "styledem_train", "sheet", "--run", run, "--data", data,
                        "--out", half, "--half"], check=True, env=env)
        full, small_sheet = read_sheet_png(sheet), read_sheet_png(half)
        h, w = full.shape[0] // 2, full.shape[1] // 2
        assert small_sheet.shape == (h, w, 3)
        box = full[: 2 * h, : 2 * w].astype(np.float64).reshape(h, 2, w, 2, 3).mean(axis=(1, 3))
        assert np.array_equal(small_sheet, np.round(box).astype(np.uint8))
        out = subprocess.run(base + ["--kimg", "0.08"], check=True, env=env, capture_output=True, text=True)
        assert "resuming" in out.stdout
        assert any(f.startswith("samples-") for f in os.listdir(run))
        small = os.path.join(d, "small.pt")
        subprocess.run([sys.executable, "-m", "styledem_train", "compact", "--run", run, "--out", small],
                       check=True, env=env)
        # Switching noise off on resume: the strengths stay zero through
        # training, and the synthesis no longer depends on the noise drawn.
        # The discriminator is widened to see gradients at the same time.
        run3 = os.path.join(d, "run3")
        shutil.copytree(run, run3)
        before = torch.load(os.path.join(run3, "checkpoint.pt"), map_location="cpu", weights_only=False)
        base3 = [a if a != run else run3 for a in base]
        out = subprocess.run(base3 + ["--kimg", "0.12", "--no-noise", "--d-gradients", "8",
                                      "--depression-weight", "50", "--curvature-weight", "2"], check=True,
                             env=env, capture_output=True, text=True)
        assert "noise inputs off" in out.stdout and "gradients (gain 8)" in out.stdout
        assert "closed depressions (weight 50)" in out.stdout and "  depth " in out.stdout
        assert "curvature distribution pulled" in out.stdout and "  curvature " in out.stdout
        ck = torch.load(os.path.join(run3, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert ck["cfg"]["noise"] is False and ck["kimg"] > 0.1 and ck["cfg"]["d_gradients"] == 8
        assert ck["cfg"]["depression_weight"] == 50 and ck["cfg"]["curvature_weight"] == 2
        with open(os.path.join(run3, "metrics.jsonl")) as f:
            last = f.readlines()[-1]
            assert "depression_depth_fake" in last and "curvature_p99_fake" in last
        wide, narrow = ck["D"]["fromrgb.weight"], before["D"]["fromrgb.weight"]
        assert wide.shape[1] == 3 and narrow.shape[1] == 1 and wide.shape[0] == narrow.shape[0]
        again = subprocess.run(base3 + ["--kimg", "0.14", "--d-gradients", "4"], env=env,
                               capture_output=True, text=True)
        assert again.returncode != 0 and "another gain" in again.stderr
        g = Generator(ck["cfg"])
        g.load_state_dict(ck["G_ema"])
        strengths = [t for k, t in ck["G"].items() if k.endswith("noise_strength")]
        assert strengths and all(float(t.abs().max()) == 0.0 for t in strengths)
        z = torch.randn(2, ck["cfg"]["z_dim"])
        assert torch.equal(g(z, noise_mode="random"), g(z, noise_mode="const"))
        # Relief conditioning switched on when resuming: said once, kept in
        # the cfg (the dataset's log-relief statistics), exported in the card.
        run4 = os.path.join(d, "run4")
        shutil.copytree(run, run4)
        base4 = [a if a != run else run4 for a in base]
        out = subprocess.run(base4 + ["--kimg", "0.12", "--relief-conditioning", "--depression-weight", "10"],
                             check=True, env=env, capture_output=True, text=True)
        assert "relief conditioning from here on" in out.stdout and "  depth " in out.stdout
        out = subprocess.run(base4 + ["--kimg", "0.14", "--relief-conditioning"], check=True, env=env,
                             capture_output=True, text=True)
        assert "relief conditioning from here on" not in out.stdout
        ck4 = torch.load(os.path.join(run4, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert ck4["cfg"]["relief_cond"]["std"] > 0 and "mapping.cond_weight" in ck4["G_ema"]
        with open(os.path.join(run4, "metrics.jsonl")) as f:
            assert "depression_m_fake" in f.readlines()[-1]
        model4 = os.path.join(d, "model4")
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run4, "--out", model4,
                        "--name", "tiny-cond"], check=True, env=env)
        card4 = open(os.path.join(model4, "card.ron")).read()
        assert "log_relief_mean: Some(" in card4 and "log_relief_std: Some(" in card4
        from safetensors.numpy import load_file
        assert "mapping.cond.weight" in load_file(os.path.join(model4, "generator.safetensors"))
        assert "c" in load_file(os.path.join(model4, "golden.safetensors"))
        # --generator ships a model's generator to the bit from a run whose
        # weights are only near it (here its float16 compact checkpoint).
        run5 = os.path.join(d, "run5")
        os.makedirs(run5)
        subprocess.run([sys.executable, "-m", "styledem_train", "compact", "--run", run4, "--out",
                        os.path.join(run5, "checkpoint.pt")], check=True, env=env)
        model5 = os.path.join(d, "model5")
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run5, "--out", model5,
                        "--name", "tiny-cond", "--generator", model4], check=True, env=env)
        for f in ("generator.safetensors",):
            with open(os.path.join(model4, f), "rb") as a, open(os.path.join(model5, f), "rb") as b:
                assert a.read() == b.read()
        g4, g5 = (load_file(os.path.join(m, "golden.safetensors")) for m in (model4, model5))
        assert all(np.array_equal(g4[k], g5[k]) for k in ("w", "img", "img_mixed"))
        # Exporting over a model directory leaves nothing of the model it
        # held: not its recorded figures, nor (for a generator alone) its encoder.
        for f in ("evaluation.json", "encoder.safetensors"):
            with open(os.path.join(model4, f), "w") as stale:
                stale.write("{}")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run4, "--out", model4,
                              "--name", "tiny-cond"], check=True, env=env, capture_output=True, text=True)
        assert out.stdout.count("removed ") == 2
        assert not any(os.path.exists(os.path.join(model4, f)) for f in ("evaluation.json", "encoder.safetensors"))
        run2 = os.path.join(d, "run2")
        base2 = [a if a != run else run2 for a in base]
        out = subprocess.run(base2 + ["--kimg", "0.1", "--init", small], check=True, env=env,
                             capture_output=True, text=True)
        assert "fresh optimiser state" in out.stdout
        erun = os.path.join(d, "enc")
        subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                        "--data", data, "--run", erun, "--kimg", "0.04", "--real-from-kimg", "0.02",
                        "--batch", "4", "--print-seconds", "0"], check=True, env=env)
        # An encoder for the trained-on generator (run3) starts from the first
        # one's weights, with run3's w_avg.
        erun3 = os.path.join(d, "enc3")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run3,
                              "--data", data, "--run", erun3, "--kimg", "0.008", "--init", erun,
                              "--slope-weight", "2", "--depression-weight", "100", "--curvature-weight", "1",
                              "--batch", "4", "--print-seconds", "0", "--snapshot-kimg", "0.004"],
                             check=True, env=env, capture_output=True, text=True)
        assert "from the encoder in" in out.stdout and "slope W1" in out.stdout
        # Snapshots: the weights alone every 4 images, each a run of its own.
        from styledem_train.encoder import encoder_state
        snaps = sorted(os.listdir(os.path.join(erun3, "snapshots")))
        assert snaps == ["kimg-0000004", "kimg-0000008"], snaps
        snap = torch.load(os.path.join(erun3, "snapshots", snaps[0], "checkpoint.pt"), map_location="cpu",
                          weights_only=False)
        assert "opt" not in snap and abs(snap["kimg"] - 0.004) < 1e-9
        assert set(encoder_state(os.path.join(erun3, "snapshots", snaps[0]))[0]) == set(snap["E"])
        assert "excess depth" in out.stdout and "curvature W1" in out.stdout
        e1 = torch.load(os.path.join(erun, "checkpoint.pt"), map_location="cpu", weights_only=False)["E"]
        e3 = torch.load(os.path.join(erun3, "checkpoint.pt"), map_location="cpu", weights_only=False)["E"]
        assert torch.equal(e3["w_avg"], ck["G_ema"]["mapping.w_avg"])
        assert not torch.equal(e3["input.weight"], e1["input.weight"])  # trained on from there
        model = os.path.join(d, "model")
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run, "--out", model,
                        "--name", "tiny", "--encoder-run", erun], check=True, env=env)
        for f in ("generator.safetensors", "golden.safetensors", "card.ron", "encoder.safetensors"):
            assert os.path.exists(os.path.join(model, f))
        # An exported encoder maps back onto the module exactly, and --init
        # takes a model directory.
        from styledem_train.encoder import exported_state
        state = exported_state(os.path.join(model, "encoder.safetensors"))
        trained = torch.load(os.path.join(erun, "checkpoint.pt"), map_location="cpu", weights_only=False)["E"]
        assert state.keys() == trained.keys()
        assert all(torch.equal(state[k], trained[k].half().float()) for k in trained)  # exported in float16
        erun4 = os.path.join(d, "enc4")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                              "--data", data, "--run", erun4, "--kimg", "0.004", "--init", model,
                              "--batch", "4", "--print-seconds", "0"], check=True, env=env,
                             capture_output=True, text=True)
        assert "(exported, fresh optimiser state)" in out.stdout
        # The images seen before a run started from another are counted on:
        # from a run's checkpoint, and from a model card's record.
        def seen(r):
            c = torch.load(os.path.join(r, "checkpoint.pt"), map_location="cpu", weights_only=False)
            return c["kimg"], c["kimg_before"]
        k1, _ = seen(erun)
        assert seen(erun3)[1] == k1 and abs(seen(erun4)[1] - k1) < 1e-3
        assert f'"encoder_images_shown": {int(round(k1 * 1000))}' in open(os.path.join(model, "card.ron")).read()
        # A feature head added to the exported encoder: it starts as no
        # correction, only it trains with --feature-only, and the export
        # carries it (card, tensors, golden outputs through the generator).
        erun5 = os.path.join(d, "enc5")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                              "--data", data, "--run", erun5, "--kimg", "0.008", "--init", model,
                              "--feature-res", "4", "--feature-lr", "1e-3", "--feature-only",
                              "--batch", "4", "--print-seconds", "0"], check=True, env=env,
                             capture_output=True, text=True)
        assert "a new feature head" in out.stdout
        e5 = torch.load(os.path.join(erun5, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert e5["cfg"]["encoder_feature_res"] == 4
        assert all(torch.equal(e5["E"][k], state[k]) for k in state if k != "w_avg")  # W+ path kept
        assert float(e5["E"]["feature.to_x.weight"].abs().max()) > 0  # the head trained from zero
        # Resumed with a lower --feature-lr, the run takes it (the moments
        # carry over from the checkpoint, the rate is the command's).
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                              "--data", data, "--run", erun5, "--kimg", "0.012", "--feature-lr", "3e-4",
                              "--feature-only", "--batch", "4", "--print-seconds", "0"], check=True, env=env,
                             capture_output=True, text=True)
        assert "learning rate 0.001 -> 0.0003" in out.stdout and "resuming" in out.stdout
        e5 = torch.load(os.path.join(erun5, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert [g["lr"] for g in e5["opt"]["param_groups"]] == [3e-4] and e5["kimg"] >= 0.012
        model5 = os.path.join(d, "model5")
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run, "--out", model5,
                        "--name", "tiny-feature", "--encoder-run", erun5], check=True, env=env)
        assert "encoder_feature_res: 4," in open(os.path.join(model5, "card.ron")).read()
        assert "feature.to_img.weight" in load_file(os.path.join(model5, "encoder.safetensors"))
        golden5 = load_file(os.path.join(model5, "golden.safetensors"))
        assert golden5["encoder_feature_x"].shape[1:] == (16, 4, 4) and "encoder_img" in golden5
        # A residual head from the same encoder (its 4² head, of another
        # kind, is left behind), narrower, its skip-image correction kept as
        # the projection (--fixed-projection: to_img stays at zero while the
        # feature correction trains); exported with the card's flag.
        erun6, model6 = os.path.join(d, "enc6"), os.path.join(d, "model6")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                              "--data", data, "--run", erun6, "--kimg", "0.008", "--init", model5,
                              "--feature-res", "4", "--feature-residual", "--feature-hidden", "8",
                              "--fixed-projection", "--feature-lr", "1e-3", "--feature-only", "--batch", "4",
                              "--print-seconds", "0"], check=True, env=env, capture_output=True, text=True)
        assert "a new feature head" in out.stdout
        e6 = torch.load(os.path.join(erun6, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert e6["cfg"]["encoder_feature_residual"] and e6["E"]["feature.conv0.weight"].shape[:2] == (8, 18)
        assert float(e6["E"]["feature.to_img.weight"].abs().max()) == 0
        assert float(e6["E"]["feature.to_x.weight"].abs().max()) > 0
        # Resumed without the flag, the run keeps its own choice.
        subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                        "--data", data, "--run", erun6, "--kimg", "0.012", "--feature-only", "--batch", "4",
                        "--print-seconds", "0"], check=True, env=env, capture_output=True, text=True)
        e6 = torch.load(os.path.join(erun6, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert e6["kimg"] >= 0.012 and float(e6["E"]["feature.to_img.weight"].abs().max()) == 0
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run, "--out", model6,
                        "--name", "tiny-residual", "--encoder-run", erun6], check=True, env=env)
        assert "encoder_feature_residual: true," in open(os.path.join(model6, "card.ron")).read()
        # The W+ path and the residual head trained together (gradients
        # through the residual), W+ alone held to the loss as well
        # (--plain-weight); that weight is refused where W+ does not train.
        erun7 = os.path.join(d, "enc7")
        cmd = [sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run, "--data", data,
               "--run", erun7, "--kimg", "0.008", "--init", erun6, "--feature-res", "4", "--feature-residual",
               "--feature-hidden", "8", "--lr", "1e-3", "--plain-weight", "1", "--ema-kimg", "0.004",
               "--batch", "4", "--print-seconds", "0"]
        refused = subprocess.run(cmd + ["--feature-only"], env=env, capture_output=True, text=True)
        assert refused.returncode != 0 and "--plain-weight needs" in refused.stderr
        out = subprocess.run(cmd, check=True, env=env, capture_output=True, text=True)
        assert "W+ alone" in out.stdout
        e7 = torch.load(os.path.join(erun7, "checkpoint.pt"), map_location="cpu", weights_only=False)
        assert not torch.equal(e7["E"]["input.weight"], e6["E"]["input.weight"])
        assert e7["cfg"]["encoder_feature_residual"]
        # The weights' moving average is kept beside them, and it is what the export takes.
        assert e7["cfg"]["encoder_ema_kimg"] == 0.004
        w_raw, w_avg = e7["E"]["input.weight"], e7["E_ema"]["input.weight"]
        assert not torch.equal(w_raw, w_avg) and not torch.equal(w_avg, e6["E"]["input.weight"])
        # Exported with the encoder of W+ alone taken from the model
        # directory it replaces (read before anything there is written): its
        # W+ path, without the head, in encoder-wplus.safetensors.
        from safetensors.torch import load_file
        before = load_file(os.path.join(model6, "encoder.safetensors"))
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run, "--out", model6,
                        "--name", "tiny-residual", "--encoder-run", erun7, "--wplus-encoder", model6],
                       check=True, env=env)
        wplus = load_file(os.path.join(model6, "encoder-wplus.safetensors"))
        assert set(wplus) == {k for k in before if not k.startswith("feature.")}
        assert all(torch.equal(wplus[k], before[k]) for k in wplus)
        assert torch.equal(exported_state(os.path.join(model6, "encoder.safetensors"))["input.weight"],
                           w_avg.half().float())
        card = open(os.path.join(model6, "card.ron")).read()
        assert "wplus_encoder: true," in card and '"wplus_encoder_images_shown"' in card
        golden = load_file(os.path.join(model6, "golden.safetensors"))
        assert golden["wplus_encoder_out"].shape == golden["encoder_out"].shape
        # A new generator shipped with the encoders a model already has: Encode's
        # (the residual head's kind read from the card) and the one of W+ alone
        # (its file), taken from the model directory it replaces, unchanged.
        before_wplus = load_file(os.path.join(model6, "encoder-wplus.safetensors"))
        before = load_file(os.path.join(model6, "encoder.safetensors"))
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run3, "--out", model6,
                        "--name", "tiny-residual", "--encoder-run", model6, "--wplus-encoder",
                        os.path.join(model6, "encoder-wplus.safetensors")], check=True, env=env)
        after = load_file(os.path.join(model6, "encoder.safetensors"))
        assert after.keys() == before.keys() and all(torch.equal(after[k], before[k]) for k in before)
        after_wplus = load_file(os.path.join(model6, "encoder-wplus.safetensors"))
        assert all(torch.equal(after_wplus[k], before_wplus[k]) for k in before_wplus)
        card_again = open(os.path.join(model6, "card.ron")).read()
        assert "encoder_feature_residual: true," in card_again and "encoder_feature_res: 4," in card_again
        assert card_again.split('"encoder_images_shown": ')[1].split(",")[0] == \
            card.split('"encoder_images_shown": ')[1].split(",")[0]
        assert "encoder_feature_img" in load_file(os.path.join(model6, "golden.safetensors"))
        # One exported file starts a run too, counting the images its card gives it.
        erun8 = os.path.join(d, "enc8")
        out = subprocess.run([sys.executable, "-m", "styledem_train", "train-encoder", "--generator-run", run,
                              "--data", data, "--run", erun8, "--kimg", "0.004", "--init",
                              os.path.join(model6, "encoder-wplus.safetensors"), "--batch", "4",
                              "--print-seconds", "0"], check=True, env=env, capture_output=True, text=True)
        assert "(exported, fresh optimiser state)" in out.stdout
        e8 = torch.load(os.path.join(erun8, "checkpoint.pt"), map_location="cpu", weights_only=False)
        shown = int(card.split('"wplus_encoder_images_shown": ')[1].split(",")[0])
        assert round(e8["kimg_before"] * 1000) == shown > 0
        # Exported again without one, the old file goes with the rest.
        subprocess.run([sys.executable, "-m", "styledem_train", "export", "--run", run, "--out", model6,
                        "--name", "tiny-residual", "--encoder-run", erun7], check=True, env=env)
        assert not os.path.exists(os.path.join(model6, "encoder-wplus.safetensors"))


def test_feature_head_starts_as_no_correction():
    from styledem_train.encoder import Encoder
    cfg = {**PRESETS["fine"], "encoder_feature_res": 16}
    g, e = Generator(cfg).eval(), Encoder(cfg).eval()
    x = torch.rand(2, 1, 128, 128) * 2 - 1
    with torch.no_grad():
        ws, feature = e.forward_full(x)
        assert feature[0].shape == (2, cfg["channels"]["16"], 16, 16) and feature[1].shape == (2, 1, 16, 16)
        assert torch.equal(g.synthesis(ws, "const", feature=feature), g.synthesis(ws, "const"))
        assert torch.equal(ws, e(x))


def test_residual_head_starts_as_the_analytic_projection():
    """Untrained (output convolutions at zero), a residual head corrects the
    skip image by the input's residual against the W+ path's output, pooled
    to its resolution and scaled to the generator's raw units; that alone
    brings the output closer at scales the head resolves."""
    from styledem_train.encoder import Encoder, normalise
    cfg = {**PRESETS["fine"], "encoder_feature_res": 32, "encoder_feature_residual": True}
    g, e = Generator(cfg).eval(), Encoder(cfg).eval()
    torch.manual_seed(0)
    smooth = F.interpolate(torch.randn(2, 1, 8, 8), size=(128, 128), mode="bicubic", align_corners=False)
    x = normalise(smooth)
    with torch.no_grad():
        ws, (dx, dimg) = e.forward_full(x, lambda w: g.synthesis(w, noise_mode="const"))
        raw = g.synthesis(ws, noise_mode="const")
        lo, hi = raw.amin(dim=[1, 2, 3], keepdim=True), raw.amax(dim=[1, 2, 3], keepdim=True)
        want = F.avg_pool2d(x - normalise(raw), 4) * (hi - lo) / 2
        assert torch.equal(dx, torch.zeros_like(dx)) and torch.allclose(dimg, want, atol=1e-6)
        # W+ alone does not need the generator: the head is not run.
        assert torch.equal(e(x), ws)
        before = (normalise(raw) - x).square().mean()
        after = (normalise(g.synthesis(ws, noise_mode="const", feature=(dx, dimg))) - x).square().mean()
        assert after < 0.5 * before, (float(after), float(before))
        try:
            e.forward_full(x)
            raise AssertionError("a residual head without the generator must be refused")
        except ValueError:
            pass


def test_gradient_through_the_residual_leaves_the_coarse_scales_to_the_projection():
    """Differentiated through the residual (as the W+ path trains with a
    residual head), the output's coarse shape hardly depends on W+: the
    projection cancels what W+ would change there. A probe of the coarse
    relief sends W+ a small fraction of the gradient it gets with the
    residual held fixed; a probe of the relief finer than the head's cells
    keeps much more of it."""
    from styledem_train.encoder import Encoder, normalise
    cfg = {**PRESETS["fine"], "encoder_feature_res": 32, "encoder_feature_residual": True}
    g, e = Generator(cfg).eval(), Encoder(cfg).eval()
    torch.manual_seed(0)

    def smooth(n):
        return F.interpolate(torch.randn(n, 1, 8, 8), size=(128, 128), mode="bicubic", align_corners=False)

    x, coarse = normalise(smooth(2)), smooth(2)
    fine = torch.randn(2, 1, 128, 128)
    fine = fine - F.interpolate(F.avg_pool2d(fine, 4), scale_factor=4)

    def synthesize(w):
        return g.synthesis(w, noise_mode="const")

    def share(probe):
        norms = []
        for through in (False, True):
            ws, feature = e.forward_full(x, synthesize, through_residual=through)
            out = normalise(g.synthesis(ws, noise_mode="const", feature=feature))
            grad, = torch.autograd.grad((out * probe).sum(), ws)
            norms.append(float(grad.norm()))
        return norms[1] / norms[0]

    kept_coarse, kept_fine = share(coarse), share(fine)
    assert kept_coarse < 0.2 and kept_fine > 0.4 and kept_coarse < 0.25 * kept_fine, (kept_coarse, kept_fine)

