"""Where a ceiling model's samples go on the views without a landmark: true modes, excluded copies, or between.

    .venv/bin/python benchmarks/ceiling_misses.py --checkpoint runs/ceiling.pt [--n 200] [--seed 1000]

A view without a landmark in sight renders the same image at every symmetric copy of its pose whose own view
holds no landmark either: those are its true modes. The other copies are *excluded*: the image would show a
landmark there. Each sample of such a view is put in one of three bins (within 0.3 m / 20 deg):
- on a true mode;
- on an excluded copy: the model knows the lattice but not where the landmarks are;
- on neither: a blend between copies, or a pose off the lattice.
Also prints the share of samples the least-visited true mode gets (coverage wants >= 0.25 / K), and, by kind
of view, what the encoder q(z | x, y) puts into z for the true pose (KL to the prior, nats) and how far the
decoder's reconstruction f(z, x), z ~ q(z | x, y), lands from it: a model that cannot reconstruct a kind of view
from its own encoder has not learned to read it, whatever the prior samples do.
"""

from __future__ import annotations

import numpy as np
import torch
from ceiling_breakdown import load, parse_args, samples_of  # this folder's script: the same options and views

from reloc.data import images_to_batch, to_float
from reloc.metrics import nearest_pose
from reloc.model import kl_per_dim
from reloc.sampling import image_features


def main() -> int:
    args = parse_args(__doc__)
    model, scene, all_frames = load(args)
    frames = [f for f in all_frames if scene.landmark_fraction(f.T_world_cam) == 0.0]
    rows = []
    for f, Rb, tb in samples_of(model, frames, args):
        modes = f.true_modes_N44
        copies = scene.symmetric_copies(f.T_world_cam)
        idx, on_mode = nearest_pose(Rb, tb, modes)
        _, on_copy = nearest_pose(Rb, tb, copies)
        counts = np.bincount(idx[on_mode], minlength=len(modes)) / len(tb)
        rows.append((len(modes), len(copies), on_mode.mean(), (on_copy & ~on_mode).mean(),
                     (~on_copy).mean(), counts.min() * len(modes), counts.max() * len(modes)))
    r = np.array(rows)
    print(f"{len(r)} views without a landmark; true modes {r[:, 0].mean():.1f}, symmetric copies in the room "
          f"{r[:, 1].mean():.1f} (means)")
    print(f"samples on a true mode {r[:, 2].mean():.3f}, on an excluded copy {r[:, 3].mean():.3f}, "
          f"on neither {r[:, 4].mean():.3f}")
    print(f"least / most visited true mode, share x K: median {np.median(r[:, 5]):.2f} / {np.median(r[:, 6]):.2f}"
          f" (coverage counts a mode from 0.25)")
    if model.method == "cvae":
        reconstruction(model, scene, all_frames)
    return 0


@torch.no_grad()
def reconstruction(model, scene, frames) -> None:
    x = to_float(images_to_batch([f.image for f in frames], model.config), "cpu")
    feats = image_features(model, x)
    T = torch.tensor(np.array([f.T_world_cam for f in frames]), dtype=torch.float32)
    t_n = model.normalize_t(T[:, :3, 3])
    mu, logvar = model.encode(T[:, :3, :3], t_n, feats)
    kl = kl_per_dim(mu, logvar).sum(1)
    eps = torch.randn(len(frames), 50, mu.shape[1], generator=torch.Generator().manual_seed(1))
    _, t_hat = model.decode(feats, mu[:, None] + (0.5 * logvar).exp()[:, None] * eps)
    err_m = ((t_hat - t_n[:, None]).norm(dim=-1) * model.normalization.scale).median(1).values.numpy()
    frac = np.array([scene.landmark_fraction(f.T_world_cam) for f in frames])
    print(f"{'views':<28} {'n':>4} {'KL (nats)':>10} {'log K':>6} {'reconstruction, median (m)':>27}")
    for name, m in (("no landmark", frac == 0), ("landmark fragment (< 1 %)", (frac > 0) & (frac < 0.01)),
                    ("landmark (>= 1 %)", frac >= 0.01)):
        if m.any():
            log_k = np.mean([np.log(len(f.true_modes_N44)) for f, keep in zip(frames, m, strict=True) if keep])
            print(f"{name:<28} {m.sum():>4} {kl[m].mean():>10.2f} {log_k:>6.2f} {np.median(err_m[m]):>27.3f}")


if __name__ == "__main__":
    raise SystemExit(main())
