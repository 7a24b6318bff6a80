"""The dataset cut by `styledem dataset`: patches in [-1, 1], balanced by
relief class, with dihedral augmentation (the 8 rotations and flips)."""
import json

import numpy as np
import torch
from safetensors import safe_open


class PatchDataset:
    def __init__(self, path):
        with safe_open(path, framework="np") as f:
            meta = f.metadata() or {}
            if meta.get("format") != "styledem-dataset":
                raise SystemExit(f"{path}: not a styledem dataset (format {meta.get('format')!r})")
            self.patches = torch.from_numpy(f.get_tensor("patches").astype(np.float32))
            self.range_m = f.get_tensor("range_m")
            self.relief_class = f.get_tensor("relief_class").astype(np.int64)
        self.meta = meta
        self.cell_size_m = float(meta["cell_size_m"])
        self.size = int(meta["size"])
        self.tiles = json.loads(meta.get("tiles", "[]"))
        counts = np.bincount(self.relief_class, minlength=8).astype(np.float64)
        # Each present class gets the same share of samples.
        w = 1.0 / np.maximum(counts[self.relief_class], 1.0)
        self.weights = torch.from_numpy(w / w.sum())
        # Each patch's log relief (ln of max − min in metres) and the
        # dataset's statistics of it, for relief conditioning.
        self.log_relief = torch.from_numpy(
            np.log(np.maximum(self.range_m[:, 1] - self.range_m[:, 0], 1e-3)).astype(np.float32))
        self.log_relief_mean = float(self.log_relief.mean())
        self.log_relief_std = max(float(self.log_relief.std()), 1e-3) if len(self.log_relief) > 1 else 1.0

    def __len__(self):
        return self.patches.shape[0]

    def sample(self, n, generator, with_log_relief=False):
        """n patches, relief-balanced and dihedrally augmented; with
        `with_log_relief` also their log reliefs."""
        idx = self._draw(n, generator)
        x = self.patches[idx]
        k = torch.randint(0, 8, (n,), generator=generator)
        out = torch.empty_like(x)
        for d in range(8):
            sel = (k == d).nonzero().flatten()
            if len(sel):
                y = torch.rot90(x[sel], d % 4, dims=[2, 3])
                if d >= 4:
                    y = torch.flip(y, dims=[3])
                out[sel] = y
        return (out, self.log_relief[idx]) if with_log_relief else out

    def sample_log_relief(self, n, generator):
        """Log reliefs of n patches drawn as `sample` draws them."""
        return self.log_relief[self._draw(n, generator)]

    def _draw(self, n, generator):
        # n patch indices, relief-balanced.
        return torch.multinomial(self.weights, n, replacement=True, generator=generator)
