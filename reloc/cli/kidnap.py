"""`reloc kidnap`: kidnapped-robot runs comparing CVAE proposals with uniform and no injection."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import add_sampling_args

    p = sub.add_parser("kidnap", help="kidnapped-robot experiment: CVAE vs uniform vs no injection")
    p.add_argument("--checkpoint", required=True, help="a trained model, or 'oracle' (exact posterior)")
    p.add_argument("--scene", choices=["ceiling", "colors"], default="ceiling")
    p.add_argument("--layout-seed", type=int, default=None,
                   help="scene layout (default: the one the checkpoint was trained on, else 0)")
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--kidnap-at", type=int, default=None, help="default: half-way")
    p.add_argument("--first-seed", type=int, default=1000, help="sequence seeds start here")
    p.add_argument("--json", type=Path, required=True)
    p.add_argument("--particles", type=int, default=None, help="N (default: --filter-config's, else 2000)")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--filter-config", type=Path, default=None,
                   help="YAML of FilterConfig overrides; --particles wins")
    add_sampling_args(p)
    p.add_argument("--no-progress", action="store_true")
    return p


def run(args) -> int:
    from reloc.cli.args import filter_config
    from reloc.inference.sampling import importance_factor_for
    from reloc.localization.kidnap import KidnapConfig, format_table, kidnap_experiment
    from reloc.localization.pipeline import LocalizeConfig
    from reloc.localization.sources import open_sample_source, scene_overrides_of
    from reloc.outputs import provenance, write_json
    from sequences.synthetic import make_scene

    _, model = open_sample_source(args.checkpoint, n=1, seed=args.seed, device=args.device)
    overrides = scene_overrides_of(model, args.scene)
    if args.layout_seed is not None:
        overrides["layout_seed"] = args.layout_seed
    scene = make_scene(args.scene, **overrides)
    # The setting the runs use, recorded with them: the flag, else the checkpoint's own (1 for the oracle, which
    # refuses any other value in open_sample_source).
    lcfg = LocalizeConfig(n_samples=args.samples, seed=args.seed, filter=filter_config(args),
                          importance_factor=importance_factor_for(model, args.importance_factor))
    cfg = KidnapConfig(runs=args.runs, frames=args.frames, kidnap_at=args.kidnap_at, first_seed=args.first_seed,
                       localize=lcfg)

    def make_samples(r: int):
        return open_sample_source(args.checkpoint, n=args.samples, seed=args.seed + r, device=args.device,
                                  precision=args.precision, model=model,
                                  importance_factor=lcfg.importance_factor)[0]

    result = kidnap_experiment(scene, make_samples, cfg, progress=not args.no_progress)
    result["checkpoint"] = args.checkpoint
    result["provenance"] = provenance(args.checkpoint)
    result["scene"] = {"name": args.scene, **scene.config_dict()}
    write_json(args.json, result)
    print(format_table(result))
    return 0
