"""python -m styledem_train {train,export,bench} …"""
import argparse
import time

import torch


def main():
    p = argparse.ArgumentParser(prog="styledem_train")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train (or resume) a generator")
    t.add_argument("--data", required=True, help="dataset from `styledem dataset`")
    t.add_argument("--run", required=True, help="run directory (checkpoint, sheets, metrics)")
    t.add_argument("--preset", default="coarse", choices=["coarse", "fine", "tiny"])
    t.add_argument("--kimg", type=float, default=2000.0, help="stop after this many thousand images")
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--lr", type=float, default=None,
                   help="Adam's learning rate (default 0.0025); kept in the run's cfg, may be changed on resume")
    t.add_argument("--r1-gamma", type=float, default=None)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--device", default="cpu", help="cpu or cuda")
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--ckpt-minutes", type=float, default=5.0)
    t.add_argument("--sheet-kimg", type=float, default=20.0)
    t.add_argument("--print-seconds", type=float, default=30.0)
    t.add_argument(
        "--no-noise",
        action="store_true",
        help="no per-pixel noise inputs (strengths held at zero; kept in the run's cfg from then on)",
    )
    t.add_argument(
        "--d-gradients",
        type=float,
        default=None,
        metavar="GAIN",
        help="the discriminator also sees the height gradients times GAIN (0 = heights only); "
        "switching a run's heights-only discriminator on widens it with zero weights",
    )
    t.add_argument(
        "--depression-weight",
        type=float,
        default=None,
        metavar="W",
        help="penalise the generator by W times its samples' mean depression depth (filled to the spill "
        "level, normalised heights; 0 = off); kept in the run's cfg, may be changed on resume",
    )
    t.add_argument(
        "--depression-spread",
        type=int,
        default=None,
        metavar="K",
        help="the depression penalty's gradient taken through a K×K box mean, so that it carves outlets "
        "K cells wide (1 = at the single spill cell); kept in the run's cfg, may be changed on resume",
    )
    t.add_argument(
        "--curvature-weight",
        type=float,
        default=None,
        metavar="W",
        help="add W times the Wasserstein-1 distance between the batch's curvatures (Laplacians) and a real "
        "batch's, over the real mean (0 = off): pulls the samples' finest texture to real terrain's; kept in the "
        "run's cfg, may be changed on resume",
    )
    t.add_argument(
        "--relief-conditioning",
        action="store_true",
        help="condition the generator and discriminator on each patch's log relief (the conditioning's "
        "weights start at zero, so a run trained without it goes on as it was; kept in the run's cfg)",
    )
    t.add_argument("--init", default=None, help="start from a compact checkpoint when the run has none")
    e = sub.add_parser("export", help="export a run as a model directory")
    e.add_argument("--run", required=True)
    e.add_argument("--out", required=True)
    e.add_argument("--name", required=True)
    e.add_argument("--encoder-run", default=None, metavar="ENCODER_RUN_OR_MODEL",
                   help="also export this encoder (the one Encode uses): an encoder run, or a model directory "
                   "or its encoder.safetensors, to ship the encoder a model already has with a new generator "
                   "(it may be in --out)")
    e.add_argument("--wplus-encoder", default=None, metavar="ENCODER_RUN_OR_MODEL",
                   help="also export the W+ path, without its head, of this encoder run, model directory or "
                   "exported encoder file, as encoder-wplus.safetensors: the encoder of W+ alone, which "
                   "SuperResolve uses (it may be in --out)")
    e.add_argument("--generator", default=None, metavar="MODEL_DIR",
                   help="take the generator from this model directory's generator.safetensors instead of the "
                   "run's weights (it may be in --out): a new encoder shipped beside a model's generator, to the bit")
    en = sub.add_parser("train-encoder", help="train (or resume) the pSp encoder against a trained generator")
    en.add_argument("--generator-run", required=True)
    en.add_argument("--data", required=True, help="real patches, for the fine-tuning phase")
    en.add_argument("--run", required=True)
    en.add_argument("--kimg", type=float, default=200.0)
    en.add_argument("--real-from-kimg", type=float, default=100.0)
    en.add_argument("--batch", type=int, default=16)
    en.add_argument("--lr", type=float, default=None,
                    help="Adam's learning rate (default 2e-4); on resume, given, it replaces the run's")
    en.add_argument("--feature-res", type=int, default=0,
                    help="give a new encoder (or one started with --init) a feature head at this "
                         "resolution (res/4, res/8 or res/16): a correction of the generator's "
                         "features there, placing large-scale relief directly (0: none)")
    en.add_argument("--feature-lr", type=float, default=None,
                    help="the feature head's learning rate (default: --lr); on resume, given, "
                         "it replaces the run's")
    en.add_argument("--feature-residual", action="store_true",
                    help="the new feature head also reads the W+ path's residual: the input minus "
                         "the generator's output for the predicted W+, box-averaged to its resolution")
    en.add_argument("--fixed-projection", action="store_true",
                    help="a residual head's skip-image correction stays the analytic projection (its "
                         "to_img is not trained): only its feature correction learns; kept in the run's cfg")
    en.add_argument("--feature-hidden", type=int, default=None,
                    help="the new feature head's width (default 128)")
    en.add_argument("--plain-weight", type=float, default=0.0,
                    help="with a residual head and the W+ path training: also apply the loss, times W, "
                         "to the generator's output for W+ alone (without the head's correction), so "
                         "that W+ alone stays a good encoding (SuperResolve, StyleMix and Lerp use it)")
    en.add_argument("--feature-only", action="store_true",
                    help="train only the feature head, keeping the W+ path as it is")
    en.add_argument("--ema-kimg", type=float, default=0.0,
                    help="keep a moving average of the encoder's weights with this half-life in thousands of "
                    "images (0 = off), which export and --init take; kept in the run's cfg")
    en.add_argument("--w-weight", type=float, default=1.0)
    en.add_argument("--grad-weight", type=float, default=1.0)
    en.add_argument("--slope-weight", type=float, default=0.0,
                    help="weight of a term matching the distribution of the reconstruction's "
                         "gradient magnitudes to the target's (per patch Wasserstein-1; 0 = off)")
    en.add_argument("--curvature-weight", type=float, default=0.0,
                    help="weight of a term matching the distribution of the reconstruction's "
                         "curvatures (Laplacians) to the target's (per patch Wasserstein-1 over the "
                         "targets' mean curvature; 0 = off): against creases sharper than the target's")
    en.add_argument("--depression-weight", type=float, default=0.0,
                    help="penalise reconstructions by W times the mean depression depth they "
                         "have beyond their target's (normalised heights; 0 = off)")
    en.add_argument("--init", default=None, metavar="ENCODER_RUN_OR_MODEL",
                    help="start from another encoder run's weights, a model directory's "
                         "encoder.safetensors, or one exported encoder file (a model's "
                         "encoder-wplus.safetensors), when this run has none")
    en.add_argument("--seed", type=int, default=0)
    en.add_argument("--device", default="cpu", help="cpu or cuda")
    en.add_argument("--threads", type=int, default=2)
    en.add_argument("--ckpt-minutes", type=float, default=5.0)
    en.add_argument("--snapshot-kimg", type=float, default=0.0,
                    help="also keep the weights (without the optimiser state) every K thousand images, "
                         "in RUN/snapshots/kimg-NNNNNNN/, which export --encoder-run reads as a run (0 = off)")
    en.add_argument("--print-seconds", type=float, default=60.0)
    r = sub.add_parser("export-random", help="a randomly initialised model, for parity tests")
    r.add_argument("--preset", default="tiny")
    r.add_argument("--out", required=True)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--cell-size", type=float, default=540.0, help="metres per cell written in the card")
    r.add_argument("--name", default=None, help="the card's name (default random-PRESET)")
    r.add_argument("--relief-conditioning", action="store_true", help="a mapping conditioned on log relief")
    r.add_argument("--feature-res", type=int, default=0, help="an encoder with a feature head at this resolution")
    r.add_argument("--feature-residual", action="store_true", help="a feature head that reads the W+ path's residual")
    r.add_argument("--feature-hidden", type=int, default=None, help="the feature head's width (default 128)")
    r.add_argument("--wplus-encoder", action="store_true",
                   help="also a second encoder, without a head, for W+ alone (encoder-wplus.safetensors)")
    bi = sub.add_parser("bench-infer", help="inference time of a random model (JSON), for the Rust benches")
    bi.add_argument("--preset", default="coarse")
    bi.add_argument("--seed", type=int, default=0)
    bi.add_argument("--batches", default="1,16")
    bi.add_argument("--iters", type=int, default=10)
    bi.add_argument("--threads", type=int, default=2)
    bs = sub.add_parser("bench-sr", help="the super-resolution pipeline with the PyTorch networks (JSON)")
    bs.add_argument("--preset", default="coarse")
    bs.add_argument("--seed", type=int, default=0)
    bs.add_argument("--k", default="3,6", help="patch grids k×k, (2k-1)² patches each")
    bs.add_argument("--iters", type=int, default=3)
    bs.add_argument("--threads", type=int, default=2)
    c = sub.add_parser("compact", help="write a run's weights as a small checkpoint to commit")
    c.add_argument("--run", required=True)
    c.add_argument("--out", required=True)
    sh = sub.add_parser("sheet", help="the sample sheet of a run's checkpoint (PNG), as training writes it")
    sh.add_argument("--run", required=True, help="a run directory, or a checkpoint file (compact or full)")
    sh.add_argument("--data", required=True, help="the run's dataset (the sheet's reliefs come from it)")
    sh.add_argument("--out", required=True)
    sh.add_argument("--half", action="store_true", help="shrink the sheet 2× (2×2 box mean)")
    b = sub.add_parser("bench", help="training throughput of a preset (images per hour)")
    b.add_argument("--preset", default="coarse")
    b.add_argument("--batch", type=int, default=16)
    b.add_argument("--steps", type=int, default=10)
    b.add_argument("--threads", type=int, default=2)
    a = p.parse_args()
    if a.cmd == "train":
        from .train import train

        train(a)
    elif a.cmd == "train-encoder":
        from .encoder import train_encoder

        train_encoder(a)
    elif a.cmd == "compact":
        from .train import compact

        compact(a.run, a.out)
    elif a.cmd == "sheet":
        from .train import write_sheet

        write_sheet(a.run, a.data, a.out, a.half)
    elif a.cmd == "export":
        from .export import export

        export(a.run, a.out, a.name, a.encoder_run, a.wplus_encoder, a.generator)
    elif a.cmd == "bench-infer":
        from .export import bench_inference

        bench_inference(a.preset, a.seed, [int(b) for b in a.batches.split(",")], a.iters, a.threads)
    elif a.cmd == "bench-sr":
        from .export import bench_super_resolve

        bench_super_resolve(a.preset, a.seed, [int(k) for k in a.k.split(",")], a.iters, a.threads)
    elif a.cmd == "export-random":
        from .export import export_random

        export_random(a.preset, a.out, a.seed, a.cell_size, a.name, a.relief_conditioning, a.feature_res,
                      a.feature_residual, a.feature_hidden, a.wplus_encoder)
    else:
        bench(a)


def bench(a):
    """Times full G+D steps (forward, backward, optimiser) on random data."""
    import torch.nn.functional as F

    from .nets import Discriminator, Generator
    from .train import PRESETS

    torch.set_num_threads(a.threads)
    cfg = PRESETS[a.preset]
    G, D = Generator(cfg), Discriminator(cfg)
    oG = torch.optim.Adam(G.parameters(), lr=0.002, betas=(0.0, 0.99))
    oD = torch.optim.Adam(D.parameters(), lr=0.002, betas=(0.0, 0.99))
    r = cfg["resolution"]
    real = torch.randn(a.batch, 1, r, r)
    for i in range(a.steps + 2):
        if i == 2:
            t = time.time()
        z = torch.randn(a.batch, cfg["z_dim"])
        loss = F.softplus(-D(G(z))).mean()
        oG.zero_grad()
        loss.backward()
        oG.step()
        with torch.no_grad():
            fake = G(z)
        loss = F.softplus(D(fake)).mean() + F.softplus(-D(real)).mean()
        oD.zero_grad()
        loss.backward()
        oD.step()
    dt = (time.time() - t) / a.steps
    print(f"{a.preset}: batch {a.batch}: {dt * 1000:.0f} ms/step, {a.batch / dt * 3600:,.0f} images/hour")


if __name__ == "__main__":
    main()
