"""`reloc kidnap`: kidnapped-robot runs comparing CVAE proposals with uniform and no injection."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import (
        MAX_FRAMES,
        add_overwrite_arg,
        add_sampling_args,
        number_arg,
        particle_count,
        positive_int,
        seed,
    )

    p = sub.add_parser("kidnap", help="kidnapped-robot experiment: CVAE vs uniform vs no injection")
    p.add_argument("--checkpoint", required=True, help="a trained model, or 'oracle' (exact posterior)")
    p.add_argument("--scene", choices=["ceiling", "colors"], default="ceiling")
    p.add_argument("--layout-seed", type=seed, default=None,
                   help="scene layout (default: the one the checkpoint was trained on, else 0)")
    p.add_argument("--runs", type=positive_int, default=10)
    p.add_argument("--frames", type=number_arg(int, lo=2, hi=MAX_FRAMES, name="frames"), default=300,
                   help="frames per run (at least 2: one before the kidnapping, one after)")
    p.add_argument("--kidnap-at", type=positive_int, default=None, help="frame in 1..FRAMES-1 (default: half-way)")
    p.add_argument("--first-seed", type=seed, default=1000, help="sequence seeds start here")
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--particles", type=particle_count, default=None, help="N (default: --filter-config's, else 2000)")
    p.add_argument("--samples", type=positive_int, default=1000, help="posterior samples per frame (M)")
    p.add_argument("--seed", type=seed, default=0, help="filter and sampling seed of the first run (+1 per run)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--filter-config", type=Path, default=None,
                   help="YAML of FilterConfig overrides; --particles wins")
    add_sampling_args(p)
    add_overwrite_arg(p)
    p.add_argument("--no-progress", action="store_true")
    return p


def check_args(args):
    """What can be refused before the model is loaded; returns the resolved FilterConfig."""
    from reloc.cli.args import MAX_SEED, check_filter_resources, check_importance_flag, filter_config
    from reloc.errors import InputError

    if args.kidnap_at is not None and not args.kidnap_at < args.frames:
        raise InputError(f"--kidnap-at {args.kidnap_at}: expected a frame in 1..{args.frames - 1} (--frames "
                         f"{args.frames}), got {args.kidnap_at}")
    for flag, first in (("--first-seed", args.first_seed), ("--seed", args.seed)):
        if first + args.runs - 1 > MAX_SEED:  # run r uses first + r
            raise InputError(f"{flag} {first}: with --runs {args.runs} the seeds pass {MAX_SEED}; expected at most "
                             f"{MAX_SEED - args.runs + 1}")
    check_importance_flag(args)
    fcfg = filter_config(args)
    check_filter_resources(args, fcfg, checkpoint_samples=args.checkpoint != "oracle")
    return fcfg


def run(args) -> int:
    fcfg = check_args(args)
    from reloc.cli.args import check_filter_resources, output_set
    from reloc.inference.sampling import importance_factor_for
    from reloc.localization.kidnap import KidnapConfig, format_table, kidnap_experiment
    from reloc.localization.pipeline import LocalizeConfig
    from reloc.localization.sources import open_sample_source, scene_overrides_of
    from reloc.outputs import provenance, write_json
    from sequences.synthetic import make_scene

    outputs = output_set(args, {"--json": args.json}, {"--checkpoint": args.checkpoint,
                                                        "--filter-config": args.filter_config})
    _, model = open_sample_source(args.checkpoint, n=1, seed=args.seed, device=args.device)
    overrides = scene_overrides_of(model, args.scene)
    if args.layout_seed is not None:
        overrides["layout_seed"] = args.layout_seed
    scene = make_scene(args.scene, **overrides)
    # The setting the runs use, recorded with them: the flag, else the checkpoint's own (1 for the oracle, which
    # refuses any other value in open_sample_source).
    lcfg = LocalizeConfig(n_samples=args.samples, seed=args.seed, filter=fcfg,
                          importance_factor=importance_factor_for(model, args.importance_factor))
    if args.importance_factor is None and lcfg.importance_factor > 1:  # the checkpoint's own: before sampling
        check_filter_resources(args, fcfg, checkpoint_samples=True, importance_factor=lcfg.importance_factor)
    cfg = KidnapConfig(runs=args.runs, frames=args.frames, kidnap_at=args.kidnap_at, first_seed=args.first_seed,
                       localize=lcfg)

    def make_samples(r: int):
        return open_sample_source(args.checkpoint, n=args.samples, seed=args.seed + r, device=args.device,
                                  precision=args.precision, model=model,
                                  importance_factor=lcfg.importance_factor, cache=True)[0]  # replayed per setup

    result = kidnap_experiment(scene, make_samples, cfg, progress=not args.no_progress)
    result["checkpoint"] = args.checkpoint
    result["provenance"] = provenance(args.checkpoint)
    result["scene"] = {"name": args.scene, **scene.config_dict()}
    with outputs:
        write_json(outputs.tmp("--json"), result)
        outputs.commit()
    print(format_table(result))
    return 0
