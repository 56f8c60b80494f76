"""`reloc calibrate`: store in a checkpoint how familiar an image is to it (reloc.inference.confidence)."""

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
    p.add_argument("--data", required=True, help="the training data (a spec, as for train; synthetic: its renders)")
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

    outputs = output_set(args, {"--out": args.out}, {"--checkpoint": args.checkpoint, "--data": args.data})
    model = load_checkpoint(args.checkpoint, resolve_device(args.device))
    seq = open_eval_data(args.data)  # a synthetic scene gives held-out renders with their poses
    feats, poses = sequence_features(model, seq, max_frames=args.frames)
    familiarity = calibrate(feats, poses_N44=poses, seed=args.seed)
    with outputs:
        write_with_confidence(args.checkpoint, outputs.tmp("--out"), familiarity, label=f"--out {args.out}")
        outputs.commit()
    d = familiarity.heldback_sorted_H
    print(f"wrote {args.out}: confidence calibrated on {len(feats)} frames of {args.data} ({len(d)} held back; "
          f"their distance median {np.median(d):.4f}, 90th percentile {np.quantile(d, 0.9):.4f})")
    return 0

