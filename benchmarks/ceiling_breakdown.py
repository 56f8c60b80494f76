"""Where a ceiling model succeeds and fails: recall, coverage and precision per kind of view.

    .venv/bin/python benchmarks/ceiling_breakdown.py --checkpoint runs/ceiling.pt [--n 200] [--seed 1000]

Splits the held-out views (``synthetic:ceiling?n=N&seed=S``, the evaluation set of ``reloc evaluate``) by the
number of true modes and, for the views that see a landmark, by the fraction of the image the landmark
covers; prints recall@0.3 m/20 deg (gamma 0.05), mode coverage and mode precision per group.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from reloc.data import open_eval_data, open_scene
from reloc.evaluation import metrics
from reloc.inference.sampling import sample
from reloc.localization.sources import scene_overrides_of
from reloc.models.checkpoint import load_checkpoint

GAMMA = 0.05
FRACTION_BINS = ((0.0, 0.01), (0.01, 0.03), (0.03, 1.01))


def parse_args(doc: str):
    """The options of the ceiling diagnostics (this script and ceiling_misses.py)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--importance-factor", type=int, default=None,
                    help="critic resampling (default: the checkpoint's own setting)")
    return ap.parse_args()


def load(args):
    """(model, the ceiling scene it was trained on, the held-out views of ``reloc evaluate``)."""
    torch.set_num_threads(args.threads)
    model = load_checkpoint(args.checkpoint).eval()
    layout = [f"{k}={v}" for k, v in scene_overrides_of(model, "ceiling").items()]
    scene = open_scene("synthetic:ceiling" + ("?" + "&".join(layout) if layout else ""))
    frames = list(open_eval_data("synthetic:ceiling?" + "&".join([f"n={args.n}", f"seed={args.seed}", *layout])))
    return model, scene, frames


def samples_of(model, frames, args):
    """(frame, R_N33, t_N3) for every frame, drawn 16 images at a time as ``args`` says."""
    generator = torch.Generator().manual_seed(0)  # the latents: the same figures on every run
    for i in range(0, len(frames), 16):
        batch = frames[i:i + 16]
        R, t = sample(model, [f.image for f in batch], args.samples, generator=generator,
                      importance_factor=args.importance_factor)
        yield from zip(batch, R, t, strict=True)


def main() -> int:
    args = parse_args(__doc__)
    model, scene, frames = load(args)
    rows = []
    for f, Rb, tb in samples_of(model, frames, args):
        R_gt, t_gt = f.T_world_cam[:3, :3], f.T_world_cam[:3, 3]
        hit = metrics.query_hits(Rb, tb, R_gt, t_gt, GAMMA)["0.3m_20deg"]
        cov, prec = metrics.mode_scores(Rb, tb, f.true_modes_N44)
        rows.append((len(f.true_modes_N44), scene.landmark_fraction(f.T_world_cam), hit, cov, prec))
    rows = np.array(rows, dtype=float)

    def line(name: str, mask: np.ndarray) -> str:
        if not mask.any():
            return f"{name:<40} {0:>5}"
        r = rows[mask]
        return f"{name:<40} {len(r):>5} {r[:, 2].mean():>8.2f} {r[:, 3].mean():>9.2f} {r[:, 4].mean():>10.2f}"

    print(f"{'views':<40} {'n':>5} {'recall':>8} {'coverage':>9} {'precision':>10}")
    print(line("all", np.ones(len(rows), bool)))
    for lo, hi in FRACTION_BINS:
        print(line(f"landmark in view, {lo:.0%}-{min(hi, 1):.0%} of the pixels",
                   (rows[:, 1] > 0) & (rows[:, 1] >= lo) & (rows[:, 1] < hi)))
    for k in np.unique(rows[rows[:, 1] == 0, 0]).astype(int):
        print(line(f"no landmark, {k} true modes", (rows[:, 1] == 0) & (rows[:, 0] == k)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
