"""`reloc sample`: draw pose samples for one image; save them (npz) and plot their marginal densities."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import add_overwrite_arg, add_sampling_args, nonnegative_int, positive_int, seed
    from reloc.device import DEVICE_CHOICES

    p = sub.add_parser("sample", help="sample the pose posterior of one image")
    p.add_argument("--checkpoint", required=True, type=Path)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--image", type=Path, help="image file (read in colour; grayscale is replicated, alpha dropped)")
    src.add_argument("--data", metavar="SPEC", help="take the image (and its ground truth) from a dataset frame")
    p.add_argument("--frame", type=nonnegative_int, default=None, help="frame index with --data (default 0)")
    p.add_argument("--n", type=positive_int, default=1000, help="samples to draw")
    p.add_argument("--out", required=True, type=Path, help="npz with R_N33, t_N3 (and T_gt_44, true_modes_N44)")
    p.add_argument("--plot", type=Path, help="PNG of the posterior: the samples top-down with their headings, "
                   "true modes, ground truth, the training poses with the nearest images (a calibrated checkpoint), "
                   "and the marginal densities")
    p.add_argument("--axes", default=None, help="with --plot: axes to plot: x, y, z (m), yaw (deg); default x,y")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto")
    add_sampling_args(p)
    add_overwrite_arg(p)
    return p


def check_args(args) -> None:
    """What can be refused before the image is read or the model loaded: flags without effect, memory."""
    from reloc.cli.args import check_importance_flag, check_sampling_memory
    from reloc.errors import InputError

    check_importance_flag(args)
    if args.frame is not None and args.data is None:
        raise InputError(f"--frame {args.frame}: only with --data (--image is one frame)")
    if args.axes is not None and args.plot is None:
        raise InputError(f"--axes {args.axes}: only with --plot")
    check_sampling_memory("--n", args.n, args.importance_factor)


def open_frame(spec: str, index: int):
    """Frame ``index`` of the data ``spec``, and the sequence; InputError naming --frame when out of range."""
    from reloc.data import open_eval_data
    from reloc.errors import InputError

    seq = open_eval_data(spec, ground_truth=False)  # one frame's samples need no ground truth
    if not index < len(seq):
        raise InputError(f"--frame {index}: expected a frame index in 0..{len(seq) - 1} ({spec} has {len(seq)} "
                         f"frames), got {index}")
    return seq, seq[index]


def _familiarity(model, image, precision: str):
    """(confidence, the 5 training poses with the nearest image features) of a calibrated checkpoint, else
    (None, None)."""
    fam = getattr(model, "familiarity", None)
    if fam is None:
        return None, None
    from reloc.inference.sampling import image_features, prepare_images

    feats = image_features(model, prepare_images(image, model.config, next(model.parameters()).device),
                           precision=precision).float().cpu().numpy()
    nearest = None if fam.bank_T_K44 is None else fam.bank_T_K44[fam.nearest(feats[0])]
    return float(fam.confidence(feats)[0]), nearest


def run(args) -> int:
    check_args(args)
    import torch

    from reloc.cli.args import check_sampling_memory, output_set
    from reloc.data import read_image
    from reloc.device import resolve_device
    from reloc.inference.sampling import importance_factor_for, sample, save_samples
    from reloc.models.checkpoint import load_checkpoint
    from reloc.visualization.plots import parse_axes, plot_marginals

    outputs = output_set(args, {"--out": args.out, "--plot": args.plot},
                         {"--checkpoint": args.checkpoint, "--image": args.image, "--data": args.data})
    axes = parse_axes(args.axes or "x,y") if args.plot else None
    T_gt, modes = None, None
    if args.image is not None:
        image = read_image(args.image)
        title = args.image.name
    else:
        frame_index = args.frame or 0
        seq, frame = open_frame(args.data, frame_index)
        image, T_gt, modes = frame.image, frame.T_world_cam, frame.true_modes_N44
        title = f"{seq.name} frame {frame_index}"
    device = resolve_device(args.device)
    model = load_checkpoint(args.checkpoint, device)
    importance_factor = importance_factor_for(model, args.importance_factor)
    if args.importance_factor is None:  # the checkpoint's own factor, known only now: before any sample
        check_sampling_memory("--n", args.n, importance_factor)
    generator = torch.Generator(device=device).manual_seed(args.seed)
    R, t = sample(model, image, args.n, precision=args.precision, generator=generator,
                  importance_factor=importance_factor)
    confidence, nearest = _familiarity(model, image, args.precision)
    with outputs:
        save_samples(outputs.tmp("--out"), R[0], t[0], T_gt_44=T_gt, true_modes_N44=modes)
        if args.plot:
            plot_marginals(outputs.tmp("--plot"), R[0], t[0], axes, T_gt_44=T_gt, modes_K44=modes, title=title,
                           nearest_K44=nearest, confidence=confidence)
        outputs.commit()
    print(f"wrote {args.n} samples to {args.out}" + ("" if confidence is None else
                                                        f" (image confidence {confidence:.2f})"))
    if args.plot:
        print(f"wrote {args.plot}")
    return 0
