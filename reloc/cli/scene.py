"""`reloc scene`: render a synthetic ambiguous scene to a sequence (folder or MCAP) or a training set."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import frame_count, positive_float, positive_int, seed

    p = sub.add_parser("scene", help="write a synthetic scene sequence or training set")
    p.add_argument("name", choices=["ceiling", "colors"])
    p.add_argument("--out", required=True, type=Path, help="output folder, or a .mcap file with --format mcap")
    p.add_argument("--layout-seed", type=seed, default=0, help="the scene's content (landmarks, colours)")
    p.add_argument("--seed", type=seed, default=0, help="trajectory, odometry noise and nuisances")
    p.add_argument("--frames", type=frame_count, default=300)
    p.add_argument("--rate", type=positive_float, default=None,
                   help="frame rate in Hz (default: 15 ceiling, 10 colors; not with --training)")
    p.add_argument("--kidnap-at", type=positive_int, default=None,
                   help="carry the robot away before this frame, in 1..FRAMES-1 (not with --training)")
    p.add_argument("--format", choices=["folder", "mcap"], default=None,
                   help="default: mcap when --out ends in .mcap, else folder")
    p.add_argument("--training", action="store_true", help="random poses covering the scene instead of a trajectory")
    p.add_argument("--nuisances", action="store_true",
                   help="exposure changes, sensor noise, blur, vignetting (not with --training)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a scene config field, e.g. --set n_landmarks=6 (repeatable)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--no-progress", action="store_true")
    return p


def parse_overrides(scene: str, items: list[str]) -> dict:
    """``--set FIELD=VALUE`` items (values as JSON where they parse), each checked against the scene's config
    field: InputError naming the item otherwise."""
    from reloc.errors import InputError
    from sequences.synthetic import ConfigFieldError, check_overrides

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"--set {item}: expected FIELD=VALUE, e.g. --set n_landmarks=6")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
        try:
            out.update(check_overrides(scene, {key: out[key]}))
        except ConfigFieldError as exc:
            raise InputError(f"--set {item}: {exc.reason}") from None
    if "layout_seed" in out:
        raise InputError(f"--set layout_seed={out['layout_seed']}: use --layout-seed")
    return out


def check_args(args) -> dict:
    """What can be refused before the scene is built: flags without effect, ranges; returns the overrides."""
    from reloc.errors import InputError

    if args.training:
        given = [flag for flag, value in (("--rate", args.rate), ("--kidnap-at", args.kidnap_at),
                                          ("--nuisances", args.nuisances or None)) if value is not None]
        if given:
            raise InputError(f"{', '.join(given)}: only without --training (a training set is random poses, "
                             "not a trajectory)")
    elif args.kidnap_at is not None and not args.kidnap_at < args.frames:
        raise InputError(f"--kidnap-at {args.kidnap_at}: expected a frame in 1..{args.frames - 1} (--frames "
                         f"{args.frames}), got {args.kidnap_at}")
    return parse_overrides(args.name, args.set)


def run(args) -> int:
    overrides = check_args(args)
    from reloc.errors import InputError
    from reloc_io import check_output

    fmt = args.format or ("mcap" if args.out.suffix == ".mcap" else "folder")
    check_output(args.out, flag="--out", overwrite=args.overwrite, directory=fmt == "folder")
    from sequences.synthetic import ConfigFieldError, Nuisances, make_scene
    from sequences.writers import write_sequence

    try:
        scene = make_scene(args.name, layout_seed=args.layout_seed, **overrides)
    except ConfigFieldError as exc:  # a field out of its range, or several that do not fit together
        item = next((i for i in args.set if i.partition("=")[0] == exc.field), None)
        if item is not None:
            raise InputError(f"--set {item}: {exc.reason}") from None
        raise InputError(f"--set {' '.join(args.set)}: {exc}" if args.set else str(exc)) from None
    if args.training:
        seq = scene.training_set(args.frames, seed=args.seed)
    else:
        kwargs = {"rate_hz": args.rate} if args.rate is not None else {}
        seq = scene.sequence(args.frames, seed=args.seed, kidnap_at=args.kidnap_at,
                             nuisances=Nuisances.realistic() if args.nuisances else None, **kwargs)
    metadata = {"scene": args.name, "scene_config": scene.config_dict(), **seq.info()}
    write_sequence(seq, args.out, fmt, metadata=metadata, progress=not args.no_progress, overwrite=args.overwrite)
    checked = seq.poses_N44[:: max(1, len(seq) // 200)]
    n_amb, n_chk = sum(len(scene.modes(T)) > 1 for T in checked), len(checked)
    print(f"wrote {len(seq)} frames of {args.name} (layout {args.layout_seed}, seed {args.seed}) to {args.out} "
          f"[{fmt}]; {n_amb}/{n_chk} sampled views ambiguous")
    return 0
