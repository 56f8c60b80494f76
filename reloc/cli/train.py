"""`reloc train`: train a pose posterior on sequences or a synthetic scene and write a checkpoint."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.config import load_recipe, recipe_names
    from reloc.device import DEVICE_CHOICES

    recipes = [load_recipe(name) for name in recipe_names()]
    epilog = "recipes (--preset):\n" + "\n".join(
        f"  {r.name:<7} {r.description}\n          hardware: {r.hardware}; expected: {r.expected}" for r in recipes)
    p = sub.add_parser("train", help="train a pose posterior and write a checkpoint", epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", nargs="+", required=True, metavar="SPEC",
                   help="sequence path(s) or one synthetic scene (synthetic:ceiling, synthetic:colors?repeats=2)")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write (config also as OUT.yaml)")
    p.add_argument("--preset", choices=[r.name for r in recipes], metavar="RECIPE",
                   help="training recipe, listed below (default: cpu without a GPU, paper with one)")
    p.add_argument("--config", type=Path, help="YAML with 'model:' / 'train:' / 'sample:' overrides on the recipe")
    p.add_argument("--method", help="pose posterior to train: cvae (the paper's; the default), apr (single-pose "
                   "regression), mdn (a mixture of Gaussians in translation and the rotation's tangent space, "
                   "trained winner-takes-all after the paper's BMDN baseline; not a Bingham mixture), wta "
                   "(VaPoR's winners-take-all); on --resume the checkpoint's")
    p.add_argument("--iters", type=int, help="number of iterations (overrides the config)")
    p.add_argument("--seed", type=int, help="base seed of every generator (overrides the config)")
    p.add_argument("--val", metavar="SPEC", help="held-out data for validation recall (synthetic: automatic)")
    p.add_argument("--device", choices=DEVICE_CHOICES, default="auto")
    p.add_argument("--backbone-weights", type=Path, help="torchvision ResNet state dict, e.g. resnet18-f37072fd.pth")
    p.add_argument("--resume", action="store_true", help="continue the run stored in --out exactly")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out instead of refusing")
    p.add_argument("--no-progress", action="store_true")
    return p


def run(args) -> int:
    from reloc.config import default_recipe, load_recipe, load_yaml, updated
    from reloc.data import fit_recipe
    from reloc.device import resolve_device
    from reloc.errors import InputError
    from reloc.models.checkpoint import yaml_path
    from reloc.training.train import train
    from reloc_io import check_output

    if args.config is not None:  # the other inputs (--data, --val, --backbone-weights) are checked by train()
        for path in (args.out, yaml_path(args.out)):
            check_output(path, flag="--out", overwrite=True, inputs={"--config": args.config})
    model_cfg, train_cfg, sample_cfg = None, None, None
    if args.resume:
        given = [flag for flag, value in (("--preset", args.preset), ("--config", args.config), ("--seed", args.seed),
                                          ("--backbone-weights", args.backbone_weights)) if value is not None]
        if given:
            raise InputError(f"{', '.join(given)}: a resumed run keeps the configuration stored in {args.out}; "
                             "only --iters may change")
    else:
        name = args.preset
        if name is None:
            name, why = default_recipe(resolve_device(args.device))
            print(f"recipe: {name} ({why}; choose another with --preset)")
        recipe = load_recipe(name)
        model_cfg, train_cfg, sample_cfg, notes = fit_recipe(name, recipe.model, recipe.train, recipe.sample,
                                                             args.data, args.method or "cvae")
        for note in notes:
            print(f"recipe: {note}")
        if args.config:
            model_cfg, train_cfg, sample_cfg = load_yaml(args.config, model_cfg, train_cfg, sample_cfg)
        if args.seed is not None:
            train_cfg = updated(train_cfg, seed=args.seed)
    result = train(args.data, args.out, model_cfg, train_cfg, sample_cfg, method=args.method, iters=args.iters,
                   val=args.val,
                   device=args.device, resume=args.resume, overwrite=args.overwrite,
                   backbone_weights=args.backbone_weights, progress=not args.no_progress)
    if not result.is_main:  # under torchrun only rank 0 reports
        return 0
    if result.history.get("loss"):
        last = result.history["loss"][-1]
        terms = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if k != "iter")
        print(f"iteration {last['iter']}: {terms}")
    if result.history.get("val"):
        print(f"validation recall: {result.history['val'][-1]['recall']}")
    run = result.history["runs"][-1]
    print(f"iterations {run['from_iteration']}-{run['to_iteration']} in {run['wall_seconds'] / 60:.1f} min on "
          f"{run['cpu']}")
    print(f"wrote {result.checkpoint} (inference precision {result.inference_precision})")
    return 0
