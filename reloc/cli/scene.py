"""`reloc scene`: render a synthetic ambiguous scene to a sequence (folder or MCAP) or a training set."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("scene", help="write a synthetic scene sequence or training set")
    p.add_argument("name", choices=["ceiling", "colors"])
    p.add_argument("--out", required=True, type=Path, help="output folder, or a .mcap file with --format mcap")
    p.add_argument("--layout-seed", type=int, default=0, help="the scene's content (landmarks, colours)")
    p.add_argument("--seed", type=int, default=0, help="trajectory, odometry noise and nuisances")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--rate", type=float, default=None, help="frame rate in Hz (default: 15 ceiling, 10 colors)")
    p.add_argument("--kidnap-at", type=int, default=None, help="carry the robot away before this frame")
    p.add_argument("--format", choices=["folder", "mcap"], default=None,
                   help="default: mcap when --out ends in .mcap, else folder")
    p.add_argument("--training", action="store_true", help="random poses covering the scene instead of a trajectory")
    p.add_argument("--nuisances", action="store_true", help="exposure changes, sensor noise, blur, vignetting")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a scene config field, e.g. --set n_landmarks=6 (repeatable)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--no-progress", action="store_true")
    return p


def parse_overrides(items: list[str]) -> dict:
    from sequences.errors import SequenceError

    out = {}
    for item in items:
        if "=" not in item:
            raise SequenceError(f"--set {item!r}: expected FIELD=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run(args) -> int:
    from sequences.synthetic import Nuisances, make_scene
    from sequences.writers import write_sequence

    scene = make_scene(args.name, layout_seed=args.layout_seed, **parse_overrides(args.set))
    if args.training:
        seq = scene.training_set(args.frames, seed=args.seed)
    else:
        kwargs = {"rate_hz": args.rate} if args.rate else {}
        seq = scene.sequence(args.frames, seed=args.seed, kidnap_at=args.kidnap_at,
                             nuisances=Nuisances.realistic() if args.nuisances else None, **kwargs)
    fmt = args.format or ("mcap" if args.out.suffix == ".mcap" else "folder")
    metadata = {"scene": args.name, "scene_config": scene.config_dict(), **seq.info()}
    write_sequence(seq, args.out, fmt, metadata=metadata, progress=not args.no_progress, overwrite=args.overwrite)
    checked = seq.poses_N44[:: max(1, len(seq) // 200)]
    n_amb, n_chk = sum(len(scene.modes(T)) > 1 for T in checked), len(checked)
    print(f"wrote {len(seq)} frames of {args.name} (layout {args.layout_seed}, seed {args.seed}) to {args.out} "
          f"[{fmt}]; {n_amb}/{n_chk} sampled views ambiguous")
    return 0
