"""Recall of the CVAE against the paper's baselines (apr, mdn, wta) at one training budget: a Table I of our own.

    .venv/bin/python benchmarks/bench_accuracy.py --out runs/accuracy [--minutes 25 | --iters 5000]
        [--preset cpu] [--config overrides.yaml] [--scenes ceiling colors kitchen]
        [--methods apr mdn wta cvae-paper cvae] [--seed 0] [--kitchen ../shared/data/7scenes/redkitchen]

Methods (``VARIANTS``): ``apr``, ``mdn`` (a Gaussian tangent-space mixture after BMDN; not Bingham) and ``wta``
on the recipe's backbone; ``cvae-paper``, the paper's CVAE as written (q(z | y), world-frame head, no critic,
plain prior sampling) on the same backbone and training recipe; ``cvae``, the recipe as shipped (with its
critic stage and importance resampling where the recipe has them). Only the CVAE rows with a critic run the
critic stage (``critic_iters``); every other row trains ``iters`` iterations and no more.

Every (scene, method) pair is trained with ``reloc.training.train.train`` from the same preset (model and training
config, batch size, seed) for the same number of iterations: ``--iters``, or with ``--minutes`` as many as the
slowest pair does in that many minutes (each pair's seconds per iteration are measured first by two short
runs, 10 and 40 iterations, so that start-up is not counted). On a shared machine the calibration is at the
mercy of other processes (one such run gave 669 iterations where 2500 fit): prefer ``--iters``. Validation
during training is off (the budget goes to training), and the recipe's settings that do not apply to a scene are
turned off as ``reloc train`` does (``reloc.data.fit_recipe``: no landmark views off the ceiling). Each model is
then evaluated with ``reloc.evaluation.evaluate.evaluate`` on the scene's held-out views with 1000 samples per
view, fp32: recall at 0.1 m/10 deg, 0.2 m/15 deg, 0.3 m/20 deg with gamma = 0.05 on the ceiling (the paper's
value for its ceiling scene) and 0.1 elsewhere, median errors of the point estimate, and mode coverage and
precision where true modes exist. Scenes: ``ceiling`` and ``colors`` train on the synthetic stream and are
evaluated on ``synthetic:NAME?n=200&seed=1000`` (poses the training stream never draws as such, each with its
true modes); ``kitchen`` trains on 7-Scenes redkitchen's training split (seq-01) and is evaluated on its test
split (seq-02), from ``--kitchen``. A real scene wants its own budget and image size, so run it on its own:

    .venv/bin/python benchmarks/bench_accuracy.py --out runs/acc_kitchen --iters 3000 --scenes kitchen \
        --config docs/experiments/baselines-full/kitchen.yaml

Writes ``OUT/SCENE-METHOD.pt`` (checkpoints; a rerun with the same budget reuses them, anything else needs
``--overwrite``) and ``OUT/accuracy.json`` (updated after every pair), and prints the table. The machine is
shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

from reloc.config import load_recipe, load_yaml, recipe_names, updated, without_critic
from reloc.data import fit_recipe, open_eval_data
from reloc.device import resolve_device
from reloc.evaluation.evaluate import evaluate
from reloc.evaluation.metrics import THRESHOLDS, threshold_key
from reloc.models.checkpoint import configs_from, load_checkpoint, read_checkpoint
from reloc.outputs import cpu_model
from reloc.training.train import train
from reloc_io import atomic_output

GAMMA = {"ceiling": 0.05, "colors": 0.1, "kitchen": 0.1}  # the paper's gamma for its ceiling scene; 0.1 elsewhere
# Method rows: (model class in reloc.models.METHODS, ModelConfig overrides). The paper's CVAE as written drops
# this project's deviations (image-conditioned encoder, camera-frame head, critic).
VARIANTS = {
    "apr": ("apr", {}),
    "mdn": ("mdn", {}),
    "wta": ("wta", {}),
    "cvae-paper": ("cvae", {"encoder_input": "pose", "translation_head": "world", "critic_depth": 0}),
    "cvae": ("cvae", {}),
}
CALIBRATION_ITERS = (10, 40)


def scene_specs(scene: str, eval_n: int, kitchen: Path) -> tuple[str, str]:
    """(training spec, held-out spec) of one scene."""
    if scene == "kitchen":
        return f"{kitchen}?split=train", f"{kitchen}?split=test"
    return f"synthetic:{scene}", f"synthetic:{scene}?n={eval_n}&seed=1000"


def row_configs(variant: str, model_cfg, train_cfg, sample_cfg):
    """(class name, ModelConfig, TrainConfig, importance factor) of one method row of ``VARIANTS``."""
    method, overrides = VARIANTS[variant]
    m_cfg = updated(model_cfg, **overrides)
    if method == "cvae" and m_cfg.critic_depth > 0:
        return method, m_cfg, train_cfg, sample_cfg.importance_factor
    m_cfg, t_cfg, s_cfg = without_critic(m_cfg, train_cfg, sample_cfg)  # the baselines have no critic to build
    return method, m_cfg, t_cfg, s_cfg.importance_factor




def seconds_per_iter(spec: str, method: str, model_cfg, train_cfg, device: str) -> float:
    """Wall seconds of one training iteration: the difference of two short runs, so start-up cancels."""
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for iters in CALIBRATION_ITERS:
            start = time.perf_counter()
            train([spec], Path(tmp) / f"{iters}.pt", model_cfg, updated(train_cfg, iters=iters),
                  method=method, device=device)
            times.append(time.perf_counter() - start)
    diff = (times[1] - times[0]) / (CALIBRATION_ITERS[1] - CALIBRATION_ITERS[0])
    # Contention can make the short run the slower one; the long run's mean then bounds the cost from above.
    return diff if diff > 0 else times[1] / CALIBRATION_ITERS[1]


def reusable(path: Path, method: str, model_cfg, train_cfg) -> bool:
    """Whether ``path`` holds this very run (method, configs, iterations); raise if it holds another."""
    if not path.exists():
        return False
    ckpt = read_checkpoint(path)
    stored_model, stored_train, _ = configs_from(ckpt, path)
    if ckpt["method"] == method and stored_model == model_cfg and stored_train == train_cfg \
            and ckpt["iteration"] == train_cfg.iters:
        return True
    raise SystemExit(f"{path}: holds another run (method, config or iterations differ); pass --overwrite or "
                     f"choose another --out")


def cell(values: list[float | None], fmt: str = ".2f") -> str:
    return " / ".join("-" if v is None else format(v, fmt) for v in values)


def table(results: list[dict], scenes: list[str], methods: list[str]) -> str:
    by = {(r["scene"], r["method"]): r["eval"] for r in results}
    keys = [threshold_key(*t) for t in THRESHOLDS]
    width = 20
    head = f"{'scene':<10}" + "".join(f"{m:>{width}}" for m in methods)

    def block(title: str, values) -> list[str]:
        lines = [title, head]
        for s in scenes:
            cells = [cell(values(by[s, m])) if (s, m) in by else "-" for m in methods]
            lines.append(f"{s:<10}" + "".join(f"{c:>{width}}" for c in cells))
        return lines + [""]

    gammas = ", ".join(f"{s} {GAMMA[s]:g}" for s in scenes)
    return "\n".join(
        block(f"recall at {' / '.join(keys)} (gamma: {gammas})", lambda e: [e["recall"][k] for k in keys])
        + block("mode coverage / mode precision (within 0.3 m / 20 deg)",
                lambda e: [e.get("mode_coverage"), e.get("mode_precision")])
        + block("median error of the point estimate (m / deg)",
                lambda e: [e["median_translation_m"], e["median_rotation_deg"]])).rstrip()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for checkpoints and accuracy.json")
    budget = parser.add_mutually_exclusive_group(required=True)
    budget.add_argument("--iters", type=int, help="training iterations of every run")
    budget.add_argument("--minutes", type=float, help="training minutes per run (of the slowest pair)")
    parser.add_argument("--preset", choices=recipe_names(), default="cpu")
    parser.add_argument("--config", type=Path, help="YAML with 'model:' / 'train:' overrides on the preset")
    parser.add_argument("--scenes", nargs="+", default=["ceiling", "colors"], choices=sorted(GAMMA))
    parser.add_argument("--kitchen", type=Path, default=Path("../shared/data/7scenes/redkitchen"),
                        help="7-Scenes redkitchen folder (seq-01 trains, seq-02 tests) for --scenes kitchen")
    parser.add_argument("--methods", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--eval-n", type=int, default=200, help="held-out views per scene")
    parser.add_argument("--samples", type=int, default=1000, help="posterior samples per view")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--overwrite", action="store_true", help="retrain runs whose checkpoints differ")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    if "kitchen" in args.scenes and not (args.kitchen / "seq-01").is_dir():
        parser.error(f"--kitchen {args.kitchen}: no seq-01 folder there (expected 7-Scenes redkitchen)")
    torch.set_num_threads(args.threads)
    recipe = load_recipe(args.preset)
    specs = {s: scene_specs(s, args.eval_n, args.kitchen) for s in args.scenes}

    def scene_configs(scene: str):
        """The preset fitted to the scene as ``reloc train`` fits it, then ``--config``, seed, no validation."""
        m_cfg, t_cfg, s_cfg, notes = fit_recipe(args.preset, recipe.model, recipe.train, recipe.sample,
                                                [specs[scene][0]], "cvae")  # row_configs handles the critic
        for note in notes:
            print(f"{scene}: recipe: {note}", flush=True)
        if args.config:
            m_cfg, t_cfg, s_cfg = load_yaml(args.config, m_cfg, t_cfg, s_cfg)
        return m_cfg, updated(t_cfg, seed=args.seed, val_every=0), s_cfg

    configs = {s: scene_configs(s) for s in args.scenes}
    args.out.mkdir(parents=True, exist_ok=True)

    calibration = {}
    iters = args.iters
    if iters is None:
        for s in args.scenes:
            for m in args.methods:
                method, m_cfg, t_cfg, _ = row_configs(m, *configs[s])
                t_cfg = updated(t_cfg, critic_iters=0)  # calibrate the main stage only
                calibration[f"{s}-{m}"] = sec = seconds_per_iter(specs[s][0], method, m_cfg, t_cfg, args.device)
                print(f"calibration {s:<8} {m:<5} {sec * 1e3:8.1f} ms/iter", flush=True)
        iters = max(1, int(args.minutes * 60 / max(calibration.values())))
    configs = {s: (m_cfg, updated(t_cfg, iters=iters), s_cfg) for s, (m_cfg, t_cfg, s_cfg)
               in configs.items()}
    model_cfg, train_cfg, _ = configs[args.scenes[0]]

    print(f"budget: {iters} iterations of batch {train_cfg.batch_size}, preset {args.preset}, "
          f"load average {os.getloadavg()[0]:.2f}", flush=True)

    # "model" / "train": the first scene's configs (each row stores its own, as fitted to its scene)
    report = {"config": {"preset": args.preset, "overrides": str(args.config) if args.config else None,
                         "model": model_cfg.model_dump(), "train": train_cfg.model_dump(), "iters": iters,
                         "minutes": args.minutes, "eval_n": args.eval_n, "samples": args.samples,
                         "gamma": {s: GAMMA[s] for s in args.scenes}, "threads": args.threads,
                         "calibration_s_per_iter": calibration, "seed": args.seed,
                         "variants": {m: {"class": VARIANTS[m][0], "model_overrides": VARIANTS[m][1]}
                                      for m in args.methods},
                         "cpu_model": cpu_model()},
              "results": []}
    for s in args.scenes:
        train_spec, eval_spec = specs[s]
        frames = list(open_eval_data(eval_spec))
        for m in args.methods:
            method, m_cfg, t_cfg, factor = row_configs(m, *configs[s])
            ckpt = args.out / f"{s}-{m}.pt"
            start, cpu_start = time.perf_counter(), time.process_time()
            reuse = not args.overwrite and reusable(ckpt, method, m_cfg, t_cfg)
            if reuse:
                model, train_s, cpu_s = load_checkpoint(ckpt, resolve_device(args.device)), None, None
            else:
                model = train([train_spec], ckpt, m_cfg, t_cfg, method=method, device=args.device,
                              overwrite=args.overwrite, progress=not args.no_progress).model
                train_s, cpu_s = time.perf_counter() - start, time.process_time() - cpu_start
            result = evaluate(model, frames, n=args.samples, gamma=GAMMA[s], seed=args.seed,
                              progress=not args.no_progress, total=len(frames), importance_factor=factor)
            # train_cpu_seconds: CPU time of this process over all its threads, which a pause does not count
            row = {"scene": s, "method": m, "checkpoint": str(ckpt), "reused": reuse, "train_seconds": train_s,
                   "train_cpu_seconds": cpu_s, "eval_spec": eval_spec, "model": m_cfg.model_dump(),
                   "train": t_cfg.model_dump(), "importance_factor": factor, "load_average": os.getloadavg()[0],
                   "eval": result.to_dict()}
            report["results"].append(row)
            loose = threshold_key(*THRESHOLDS[-1])
            print(f"{s:<8} {m:<5} {'reused' if reuse else f'trained {train_s:.0f} s'}: recall "
                  f"{cell(list(result.recall.values()))} (gamma {GAMMA[s]:g}), coverage "
                  f"{cell([result.mode_coverage])}, precision {cell([result.mode_precision])}; "
                  f"recall@{loose} {result.recall[loose]:.2f}", flush=True)
            with atomic_output(args.out / "accuracy.json") as tmp:
                tmp.write_text(json.dumps(report, indent=2) + "\n")
    print()
    print(table(report["results"], args.scenes, args.methods))
    print(f"\nwrote {args.out / 'accuracy.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
