"""`reloc export`: a weights-only copy of a checkpoint, for shipping a trained model to where it runs."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("export", help="write an inference-only copy of a checkpoint (configs and weights)")
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out instead of refusing")
    return p


def run(args) -> int:
    from reloc.cli.args import output_set
    from reloc.models.checkpoint import export_inference, yaml_path
    from reloc.outputs import sha256

    outputs = output_set(args, {"--out": args.out, "--out (config)": yaml_path(args.out)},
                         {"--checkpoint": args.checkpoint}, labels={"--out (config)": "--out"})
    export_inference(args.checkpoint, args.out, outputs=outputs)
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.1f} MB, sha256 {sha256(args.out)[:16]}...) from {args.checkpoint}")
    return 0
