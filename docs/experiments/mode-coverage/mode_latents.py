"""Per true mode of the ceiling's views without a landmark: what the encoder makes of it and what the decoder
makes of that. Run from the repository root:

    .venv/bin/python docs/experiments/mode-coverage/mode_latents.py --checkpoint CKPT [--n 200] [--seed 1000]

For every true mode y_k of such a view x: mu_k, sigma_k = q(z | x, y_k); |mu_k| (how far into the prior's tail
the mode's latents sit); the decoder's error at z = mu_k and its median error over z ~ q(z | x, y_k) (can the
decoder reach the mode at all, and how blurred is its aim); and the mode's share of 8000 prior draws (within
0.3 m / 20 deg). Modes are split by that share (missed: below 0.25 / K, the coverage threshold at gamma 0.05 for
K = 5).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

sys.path.insert(0, "benchmarks")
from ceiling_breakdown import load, parse_args  # noqa: E402  (the benchmarks folder's script)

from reloc.data import images_to_batch, to_float  # noqa: E402
from reloc.evaluation.metrics import nearest_pose  # noqa: E402
from reloc.inference.sampling import image_features  # noqa: E402


@torch.no_grad()
def main() -> int:
    args = parse_args(__doc__)
    model, scene, frames = load(args)
    frames = [f for f in frames if scene.landmark_fraction(f.T_world_cam) == 0.0]
    g = torch.Generator().manual_seed(0)
    rows = []
    for f in frames:
        feats = image_features(model, to_float(images_to_batch([f.image], model.config), "cpu"))
        modes = f.true_modes_N44
        k = len(modes)
        R = torch.tensor(modes[:, :3, :3], dtype=torch.float32)
        t_n = model.normalize_t(torch.tensor(modes[:, :3, 3], dtype=torch.float32))
        mu, logvar = model.encode(R, t_n, feats.expand(k, -1))
        _, t_mu = model.decode(feats.expand(k, -1), mu[:, None])
        eps = torch.randn(k, 50, mu.shape[1], generator=g)
        _, t_q = model.decode(feats.expand(k, -1), mu[:, None] + (0.5 * logvar).exp()[:, None] * eps)
        scale = model.normalization.scale
        err_mu = ((t_mu[:, 0] - t_n).norm(dim=-1) * scale).numpy()
        err_q = ((t_q - t_n[:, None]).norm(dim=-1) * scale).median(1).values.numpy()
        z = torch.randn(1, 8000, mu.shape[1], generator=g)
        Rd, td = model.decode(feats, z)
        idx, on = nearest_pose(Rd[0].numpy(), model.denormalize_t(td)[0].numpy(), modes)
        share = np.bincount(idx[on], minlength=k) / 8000 * k
        sigma = (0.5 * logvar).exp().mean(1).numpy()
        d = torch.cdist(mu, mu)  # how far apart the view's modes sit in z, in units of their own sigma
        d.fill_diagonal_(float("inf"))
        nearest = (d.min(1).values / torch.tensor(sigma)).numpy()
        for m in range(k):
            rows.append((share[m], float(mu[m].norm()), sigma[m], err_mu[m], err_q[m], nearest[m]))
    r = np.array(rows)
    print(f"{len(frames)} views without a landmark, {len(r)} true modes; medians")
    print(f"{'modes':<28} {'n':>4} {'draws share x K':>16} {'|mu|':>6} {'sigma':>6} {'err at mu (m)':>14} "
          f"{'err over q (m)':>15} {'nearest mode / sigma':>21}")
    for name, m in (("drawn (share x K >= 0.25)", r[:, 0] >= 0.25), ("missed (share x K < 0.25)", r[:, 0] < 0.25)):
        if m.any():
            q = r[m]
            print(f"{name:<28} {m.sum():>4} {np.median(q[:, 0]):>16.3f} {np.median(q[:, 1]):>6.2f} "
                  f"{np.median(q[:, 2]):>6.2f} {np.median(q[:, 3]):>14.3f} {np.median(q[:, 4]):>15.3f} "
                  f"{np.median(q[:, 5]):>21.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
