"""`reloc sample`: draw pose samples for one image; save them (npz) and plot their marginal densities."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import add_sampling_args
    from reloc.device import DEVICE_CHOICES

    p = sub.add_parser("sample", help="sample the pose posterior of one image")
    p.add_argument("--checkpoint", required=True, type=Path)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", type=Path, help="image file (read in colour; grayscale is replicated, alpha dropped)")
    src.add_argument("--data", metavar="SPEC", help="take the image (and its ground truth) from a dataset frame")
    p.add_argument("--frame", type=int, default=0, help="frame index with --data")
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--out", required=True, type=Path, help="npz with R_N33, t_N3 (and T_gt_44, true_modes_N44)")
    p.add_argument("--plot", type=Path, help="PNG of the marginal posterior densities")
    p.add_argument("--axes", default="x,y", help="axes to plot: x, y, z (m), yaw (deg); default x,y")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto")
    add_sampling_args(p)
    return p


def run(args) -> int:
    import torch

    from reloc.data import open_eval_data, read_image
    from reloc.device import resolve_device
    from reloc.inference.sampling import sample, save_samples
    from reloc.models.checkpoint import load_checkpoint
    from reloc.visualization.plots import parse_axes, plot_marginals

    axes = parse_axes(args.axes) if args.plot else None
    T_gt, modes = None, None
    if args.image is not None:
        image = read_image(args.image)
        title = args.image.name
    else:
        seq = open_eval_data(args.data)
        frame = seq[args.frame]
        image, T_gt, modes = frame.image, frame.T_world_cam, frame.true_modes_N44
        title = f"{seq.name} frame {args.frame}"
    device = resolve_device(args.device)
    model = load_checkpoint(args.checkpoint, device)
    generator = torch.Generator(device=device).manual_seed(args.seed)
    R, t = sample(model, image, args.n, precision=args.precision, generator=generator,
                  importance_factor=args.importance_factor)
    save_samples(args.out, R[0], t[0], T_gt_44=T_gt, true_modes_N44=modes)
    print(f"wrote {args.n} samples to {args.out}")
    if args.plot:
        plot_marginals(args.plot, R[0], t[0], axes, T_gt_44=T_gt, modes_K44=modes, title=title)
        print(f"wrote {args.plot}")
    return 0
