"""Ship a trained checkpoint as the demo's: export it weights-only into the package and stamp its provenance.

    .venv/bin/python benchmarks/demo_checkpoint.py --checkpoint runs/demo.pt [--overwrite]

Writes ``reloc/assets/demo_ceiling.pt`` (``reloc export`` of the checkpoint) and ``reloc/assets/demo_ceiling.json``:
the recipe, the training command, commit, CPU and wall time (from the checkpoint's own history, or the flags for a
checkpoint that predates it), both files' hashes, and the figures measured here on the demo's held-out views (all
of them, and the first 30, which the test suite re-measures).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from reloc.evaluation.evaluate import evaluate, protocol_gamma
from reloc.localization.demo import SHIPPED_CHECKPOINT, SHIPPED_PROVENANCE, DemoConfig
from reloc.models.checkpoint import export_inference, load_checkpoint, read_checkpoint
from reloc.outputs import cpu_model, sha256, write_json
from sequences.synthetic import make_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, type=Path)
    ap.add_argument("--recipe", default="demo")
    ap.add_argument("--train-command", help="for a checkpoint whose history holds no run record")
    ap.add_argument("--train-commit", help="for a checkpoint whose history holds no run record")
    ap.add_argument("--train-cpu", help="for a checkpoint whose history holds no run record")
    ap.add_argument("--train-seconds", type=float, help="for a checkpoint whose history holds no run record")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if SHIPPED_CHECKPOINT.exists() and not args.overwrite:
        raise SystemExit(f"{SHIPPED_CHECKPOINT} exists; pass --overwrite to replace it")
    full = read_checkpoint(args.checkpoint)
    runs = full.get("history", {}).get("runs") or [{}]
    run = runs[-1]
    export_inference(args.checkpoint, SHIPPED_CHECKPOINT)
    model = load_checkpoint(SHIPPED_CHECKPOINT)
    cfg = DemoConfig()
    views = make_scene(cfg.scene, layout_seed=cfg.layout_seed).training_set(cfg.eval_views, seed=cfg.eval_seed)
    gamma = protocol_gamma(views)
    every = evaluate(model, views, n=cfg.localize.n_samples, gamma=gamma, seed=cfg.seed)
    first = evaluate(model, [views[i] for i in range(30)], n=cfg.localize.n_samples, gamma=gamma, seed=cfg.seed)
    record = {
        "recipe": args.recipe,
        "data": full.get("data"),
        "train_command": args.train_command or run.get("command"),
        "train_commit": args.train_commit or run.get("commit"),
        "cpu": args.train_cpu or run.get("cpu") or cpu_model(),
        "train_minutes": (args.train_seconds or sum(r.get("wall_seconds", 0.0) for r in runs)) / 60,
        "iterations": int(full["iteration"]),
        "source_checkpoint_sha256": sha256(args.checkpoint),
        "shipped_checkpoint_sha256": sha256(SHIPPED_CHECKPOINT),
        "sample_config": model.sample_config.model_dump(),
        "measured_on": cpu_model(),
        "demo_views": every.to_dict(),
        "first_30_views": first.to_dict(),
    }
    write_json(SHIPPED_PROVENANCE, record)
    print(f"wrote {SHIPPED_CHECKPOINT} ({SHIPPED_CHECKPOINT.stat().st_size / 1e6:.1f} MB) and {SHIPPED_PROVENANCE}")
    print(f"demo views: recall {every.recall}, coverage {every.mode_coverage:.3f}, "
          f"precision {every.mode_precision:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
