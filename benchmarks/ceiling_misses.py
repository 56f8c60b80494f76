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
from its own encoder has not learned to read it, whatever the prior samples do. For a model with an importance
critic, last, per true mode: its share of the prior draws and after resampling, and the critic's weight at the
exact mode against its weight at the draws that land on it (``critic_at_modes``).
"""

from __future__ import annotations

import numpy as np
import torch
from ceiling_breakdown import load, parse_args, samples_of  # this folder's script: the same options and views

from reloc.data import images_to_batch, to_float
from reloc.evaluation.metrics import nearest_pose
from reloc.inference.sampling import image_features
from reloc.models.cvae import kl_per_dim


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
        if model.critic is not None:
            critic_at_modes(model, frames, max(args.importance_factor or 1, 8) * args.samples)
    return 0


@torch.no_grad()
def critic_at_modes(model, frames, proposals: int) -> None:
    """Per true mode of the views without a landmark: its share of ``proposals`` prior draws, its share after
    importance resampling (the critic's normalised weights), and the critic's log-weight at the exact mode and
    at the draws that land on it (within 0.3 m / 20 deg), both relative to the draws' mean weight. A mode the
    critic scores high at its exact pose but low at the draws near it is missed because the critic is sharper
    than the CVAE's aim (archive: ceiling-v20, which widened the critic's jitter for this reason)."""
    generator = torch.Generator().manual_seed(0)
    rows = []
    for f in frames:
        feats = image_features(model, to_float(images_to_batch([f.image], model.config), "cpu"))
        z = torch.randn(1, proposals, model.config.latent_dim, generator=generator)
        R, t_n = model.decode(feats, z)
        context = model.critic_context(feats)
        s = model.critic_logits(context, R, t_n)[0].double()
        log_mean = torch.logsumexp(s, 0) - np.log(proposals)
        w = torch.softmax(s, 0).numpy()
        modes = f.true_modes_N44
        t_modes = model.normalize_t(torch.tensor(modes[:, :3, 3], dtype=torch.float32))
        s_modes = model.critic_logits(context, torch.tensor(modes[:, :3, :3], dtype=torch.float32)[None],
                                      t_modes[None])[0].double() - log_mean
        idx, on = nearest_pose(R[0].numpy(), model.denormalize_t(t_n)[0].numpy(), modes)
        k = len(modes)
        for m in range(k):
            near = on & (idx == m)
            rows.append((near.mean() * k, w[near].sum() * k, float(s_modes[m]),
                         float((s[torch.from_numpy(near)] - log_mean).mean()) if near.any() else np.nan))
    r = np.array(rows)
    low = r[:, 1] < 0.25
    print(f"critic on {proposals} prior draws per view, {len(r)} true modes (shares x K; coverage counts from 0.25)")
    print(f"{'modes':<34} {'n':>4} {'draws share':>12} {'resampled':>10} {'log w at mode':>14} {'at draws on it':>15}")
    for name, m in (("covered after resampling", ~low), ("under 0.25 after resampling", low)):
        if m.any():
            q = r[m]
            print(f"{name:<34} {m.sum():>4} {np.median(q[:, 0]):>12.3f} {np.median(q[:, 1]):>10.3f} "
                  f"{np.median(q[:, 2]):>14.2f} {np.nanmedian(q[:, 3]):>15.2f}")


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
