"""`reloc calibrate`: store in a checkpoint how familiar an image is to it (reloc.inference.confidence) and, from
held-out frames, how wrong its samples are (reloc.inference.measurement_noise)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import add_overwrite_arg, positive_int, seed

    p = sub.add_parser("calibrate", help="calibrate a checkpoint's per-frame confidence on its training data",
                       description="Compute the image features of the training data, hold back stretches of it, "
                                   "and store in a copy of the checkpoint how far a familiar view's feature lies "
                                   "from the rest: the per-frame confidence that `localize` tempers each frame by.")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--data", required=True, nargs="+", metavar="SPEC",
                   help="the training data (one or more specs, as for train; synthetic: its renders)")
    p.add_argument("--heldout", nargs="+", metavar="SPEC",
                   help="stretches of recordings with ground truth the model was NOT trained on (one spec "
                        "each, e.g. 'seq-01?frames=200:250', 'synthetic:ceiling?frames=100&seed=500'): the filter's "
                        "kernel width and likelihood power are "
                        "fitted to the model's error there and stored in the checkpoint")
    p.add_argument("--samples", type=positive_int, default=1000, help="samples per held-out frame (default 1000)")
    p.add_argument("--out", required=True, type=Path, help="the calibrated checkpoint")
    p.add_argument("--frames", type=positive_int, default=1000, help="frames used, evenly spaced (default 1000)")
    p.add_argument("--seed", type=seed, default=0, help="which stretches are held back")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    add_overwrite_arg(p)
    return p


def run(args) -> int:
    from reloc.cli.args import output_set
    from reloc.data import open_eval_data
    from reloc.device import resolve_device
    from reloc.inference.confidence import calibrate, sequence_features
    from reloc.models.checkpoint import load_checkpoint, write_with_confidence

    inputs = {"--checkpoint": args.checkpoint}
    inputs.update({f"--data {spec}": spec for spec in args.data})
    inputs.update({f"--heldout {spec}": spec for spec in args.heldout or []})
    outputs = output_set(args, {"--out": args.out}, inputs)
    model = load_checkpoint(args.checkpoint, resolve_device(args.device))
    # Each spec's frames in path order, one after the other (a synthetic scene gives renders with their poses).
    parts = [sequence_features(model, open_eval_data(spec), max_frames=args.frames) for spec in args.data]
    feats, poses = np.concatenate([f for f, _ in parts]), np.concatenate([p for _, p in parts])
    familiarity = calibrate(feats, poses_N44=poses, seed=args.seed)
    noise = None
    if args.heldout:
        from reloc.inference.measurement_noise import heldout_noise
        from reloc.localization.sources import open_localize_sequence  # a sequence: consecutive frames

        noise = heldout_noise(model, [open_localize_sequence(spec) for spec in args.heldout], n=args.samples,
                              seed=args.seed, names=args.heldout)
    with outputs:
        write_with_confidence(args.checkpoint, outputs.tmp("--out"), familiarity, label=f"--out {args.out}",
                              measurement_noise=noise)
        outputs.commit()
    d = familiarity.heldback_sorted_H
    print(f"wrote {args.out}: confidence calibrated on {len(feats)} frames of {', '.join(args.data)} "
          f"({len(d)} held back; their distance median {np.median(d):.4f}, 90th percentile {np.quantile(d, 0.9):.4f})")
    if noise is not None:
        print(f"measurement noise: {noise.summary()}")
    return 0

