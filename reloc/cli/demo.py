"""`reloc demo`: the shipped ceiling CVAE -> particle filter with a kidnapping -> recording, figure, metrics."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import positive_int
    from reloc.cli.recording_args import add_rerun_args

    p = sub.add_parser("demo", help="localize a kidnapped robot under a repetitive ceiling with the shipped CVAE")
    p.add_argument("--out", type=Path, default=Path("demo_out"))
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--retrain", action="store_true", help="train the demo recipe here instead of using the shipped "
                   "checkpoint (about 25-50 min on 2 CPU cores; cached under OUT/cache)")
    p.add_argument("--iters", type=positive_int, default=None,
                   help="with --retrain: a shorter CVAE budget than the recipe's (a smoke test, not the demo)")
    p.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier demo in --out")
    p.add_argument("--no-progress", action="store_true")
    add_rerun_args(p)
    return p


def run(args) -> int:
    from reloc.cli.args import fmt, print_rows
    from reloc.cli.recording_args import recording_config_from_args
    from reloc.errors import InputError
    from reloc.localization.demo import DemoConfig, run_demo, shipped_provenance

    if args.iters is not None and not args.retrain:
        raise InputError(f"--iters {args.iters}: only with --retrain (the shipped checkpoint is already trained)")
    cfg = DemoConfig(train_overrides={} if args.iters is None else {"iters": args.iters})
    s = run_demo(args.out, cfg, device=args.device, retrain=args.retrain, overwrite=args.overwrite,
                 progress=not args.no_progress, recorder_kwargs={"connect": args.connect, "serve": args.serve,
                                                                  "config": recording_config_from_args(args)})
    f, single = s["filter"], s["single_image"]

    if s["shipped"]:
        p = shipped_provenance()
        how = f"shipped: recipe {p['recipe']}, trained in {p['train_minutes']:.1f} min on {p['cpu']}"
    else:
        how = f"trained here in {s['train_seconds']:.0f} s" if s["trained_now"] else "trained here earlier (cached)"
    recall = single["recall"]
    rows = [
        ("model", f"{s['checkpoint']} ({how})"),
        (f"single image: recall 0.1m/10 0.2m/15 0.3m/20 (gamma {single['gamma']:g})",
         " / ".join(fmt(recall.get(k), ".2f") for k in ("0.1m_10deg", "0.2m_15deg", "0.3m_20deg"))),
        ("single image: mode coverage / precision",
         f"{fmt(single.get('mode_coverage'), '.2f')} / {fmt(single.get('mode_precision'), '.2f')}"),
        ("filter: converged at frame", fmt(f["converged_frame"], "d")),
        ("filter: kidnapped at / recovered after (frames)",
         f"{', '.join(map(str, f['kidnap_frames']))} / {', '.join(fmt(r, 'd') for r in f['recovery_frames'])}"),
        ("filter: ATE RMSE after convergence (m)", fmt(f["ate_rmse_m"])),
        ("filter vs dead reckoning: ATE over every frame (m)",
         f"{fmt(f.get('filter_ate_all_frames_m'))} vs {fmt(f.get('dead_reckoning_ate_rmse_m'))}"),
        ("filter vs single image: median error (m)",
         f"{fmt(f['median_translation_m'])} vs {fmt(f['single_frame_median_translation_m'])}"),
        ("filter: ms per frame (sampling + update)", fmt(1e3 * f["seconds_per_frame"], ".1f")),
    ]
    print()
    print_rows(rows)
    print(f"\n  wrote {args.out}/demo.rrd (open with: rerun {args.out}/demo.rrd), demo.json, demo.png, demo.tum")
    return 0
