"""Export a trained run as a styledem model directory: `generator.safetensors`
(effective EMA weights, float32), `golden.safetensors` (fixed inputs and the
trainer's outputs for them, for parity tests in Rust) and `card.ron`."""
import json
import os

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


def export(run, out, name, encoder_run=None):
    ck = torch.load(os.path.join(run, "checkpoint.pt"), map_location="cpu", weights_only=False)
    cfg = ck["cfg"]
    G = Generator(cfg)
    G.load_state_dict(ck["G_ema"])
    G.eval()
    os.makedirs(out, exist_ok=True)
    tensors = G.export()
    save_file(tensors, os.path.join(out, "generator.safetensors"))

    # Golden data: z → w (mapping), a style-mixed W+, and images with const noise.
    g = torch.Generator().manual_seed(2024)
    z = torch.randn(4, cfg["z_dim"], generator=g)
    with torch.no_grad():
        w = G.mapping(z)
        ws = w[:, None].repeat(1, G.num_ws, 1)
        mixed = ws.clone()
        mixed[:, G.num_ws // 2 :] = ws.roll(1, 0)[:, G.num_ws // 2 :]
        img = G.synthesis(ws, noise_mode="const")
        img_mixed = G.synthesis(mixed, noise_mode="const")
        img_trunc = G(z, psi=0.7, noise_mode="const")
    save_file(
        {
            "z": z,
            "w": w.contiguous(),
            "ws_mixed": mixed.contiguous(),
            "img": img.contiguous(),
            "img_mixed": img_mixed.contiguous(),
            "img_psi0.7": img_trunc.contiguous(),
        },
        os.path.join(out, "golden.safetensors"),
    )
    if encoder_run:
        from .encoder import Encoder

        eck = torch.load(os.path.join(encoder_run, "checkpoint.pt"), map_location="cpu", weights_only=False)
        E = Encoder(cfg)
        E.load_state_dict(eck["E"])
        E.eval()
        save_file(E.export(), os.path.join(out, "encoder.safetensors"))
        with torch.no_grad():
            x = torch.tanh(torch.randn(4, 1, cfg["resolution"], cfg["resolution"], generator=g))
            save_file({"encoder_in": x.contiguous(), "encoder_out": E(x).contiguous()},
                      os.path.join(out, "golden-encoder.safetensors"))
    meta = cfg.get("dataset_meta", {})
    hours = ck.get("elapsed_s", 0.0) / 3600
    card = {
        "format": 1,
        "name": name,
        "resolution": cfg["resolution"],
        "num_ws": G.num_ws,
        "z_dim": cfg["z_dim"],
        "w_dim": cfg["w_dim"],
        "mapping_depth": cfg["mapping_depth"],
        "channels": {int(k): v for k, v in cfg["channels"].items()},
        "filter": [1.0, 3.0, 3.0, 1.0],
        "cell_size_m": float(meta.get("cell_size_m", 0.0)),
        "normalisation": "each patch min..max mapped to -1..1",
        "training": {
            "images_shown": int(round(ck["kimg"] * 1000)),
            "hours": round(hours, 3),
            "images_per_hour": int(ck["kimg"] * 1000 / hours) if hours > 0 else 0,
            "batch": cfg["batch"],
            "r1_gamma": float(cfg["r1_gamma"]),
            "lr": float(cfg["lr"]),
            "dataset": cfg.get("dataset", ""),
            "excluded_tiles": json.loads(meta.get("excluded", "[]")),
        },
    }
    text = "// styledem model card, written by training/styledem_train/export.py\nModelCard(\n"
    for k, v in card.items():
        text += f"    {k}: {ron_value(v, 2)},\n"
    text += ")\n"
    with open(os.path.join(out, "card.ron"), "w") as f:
        f.write(text)
    print(f"exported {name} at {ck['kimg']:.1f} kimg to {out}")
