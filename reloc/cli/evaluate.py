"""`reloc evaluate`: recall, median errors and mode scores of a checkpoint on a dataset, as JSON."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import add_overwrite_arg, add_sampling_args, fraction, positive_int, seed
    from reloc.device import DEVICE_CHOICES

    p = sub.add_parser("evaluate", help="evaluate a checkpoint (recall at 0.1 m/10, 0.2 m/15, 0.3 m/20 deg)")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--data", required=True, metavar="SPEC",
                   help="sequence path or synthetic:NAME?n=200&seed=1000 (random views with true modes)")
    p.add_argument("--json", required=True, type=Path, help="where to write the results")
    p.add_argument("--gamma", type=fraction, default=None, help="fraction of samples that must be near the truth "
                   "(default: the scene's protocol, 0.05 on the synthetic ceiling as in the paper, else 0.1)")
    p.add_argument("--n", type=positive_int, default=1000, help="samples per image")
    p.add_argument("--batch-size", type=positive_int, default=16, help="images sampled together")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto")
    add_sampling_args(p)
    add_overwrite_arg(p)
    p.add_argument("--no-progress", action="store_true")
    return p


def run(args) -> int:
    from reloc.cli.args import check_importance_flag, check_sampling_memory, output_set
    from reloc.data import open_eval_data
    from reloc.device import resolve_device
    from reloc.evaluation.evaluate import evaluate, format_table, protocol_gamma
    from reloc.inference.sampling import importance_factor_for
    from reloc.models.checkpoint import load_checkpoint
    from reloc.outputs import provenance, write_json

    check_importance_flag(args)
    outputs = output_set(args, {"--json": args.json}, {"--checkpoint": args.checkpoint, "--data": args.data})
    frames = open_eval_data(args.data)  # reads poses only: images are decoded when sampled
    batch = min(args.batch_size, len(frames))  # what one batch holds at most

    def check_memory(importance_factor):
        check_sampling_memory("--n", args.n, importance_factor, batch=batch, batch_flag="--batch-size")

    check_memory(args.importance_factor)
    model = load_checkpoint(args.checkpoint, resolve_device(args.device))
    gamma = protocol_gamma(frames) if args.gamma is None else args.gamma
    importance_factor = importance_factor_for(model, args.importance_factor)
    if args.importance_factor is None:  # the checkpoint's own factor, known only now: before any sample
        check_memory(importance_factor)
    result = evaluate(model, frames, n=args.n, gamma=gamma, batch_size=args.batch_size,
                      precision=args.precision, seed=args.seed, progress=not args.no_progress, total=len(frames),
                      importance_factor=importance_factor)
    with outputs:
        write_json(outputs.tmp("--json"), {**result.to_dict(), "data": args.data, "sampling": {
            "n": args.n, "precision": args.precision, "seed": args.seed, "importance_factor": importance_factor},
            "provenance": provenance(args.checkpoint)})
        outputs.commit()
    print(format_table(result))
    print(f"wrote {args.json}")
    return 0
