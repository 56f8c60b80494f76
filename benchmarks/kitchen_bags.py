"""Real bags in the filter: ``localize`` on ROS 2 bags of real 7-Scenes kitchen frames, with each checkpoint.

Writes two MCAP bags from a 7-Scenes sequence (by default the shared redkitchen seq-02, which no kitchen
model here trains on), with odometry from consecutive ground-truth poses plus the reader's default noise:

- ``OUT/kitchen.mcap``: the sequence as recorded;
- ``OUT/kitchen_kidnapped.mcap``: two stretches of it spliced (``--splice A:B C:D``, by default 0:80 and
  160:200, a jump of 0.8 m), the odometry at the seam reporting a normal step: a kidnapping only the ground
  truth shows, which ``localize`` finds (``LocalizeConfig.kidnap_jump_m``).

Then runs ``reloc.localization.pipeline.localize`` (default filter, 1000 samples per frame, the checkpoint's
own sampling) with every ``--checkpoint NAME=CKPT`` on both bags, and prints and writes (``OUT/kitchen_bags.json``)
per run: converged frame, ATE after convergence against the single-image median on the same frames, the
localized fraction, the kidnappings found and the recovery frames, and dead reckoning (the odometry integrated
from the first ground-truth pose) beside the filter on every frame.

    .venv/bin/python benchmarks/kitchen_bags.py --checkpoint plain=runs/kitchen.pt synth=runs/kitchen_synth.pt \
        --out runs/kitchen_bags [--data ../shared/data/7scenes/redkitchen/seq-02]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from reloc.localization.pipeline import LocalizeConfig, localize
from reloc.localization.sources import open_sample_source
from reloc.outputs import cpu_model, provenance
from reloc_io import atomic_output
from sequences import open_sequence
from sequences.mcap_bag import write_mcap
from sequences.splice import SplicedSequence

KEYS = ("converged_frame", "ate_rmse_m", "single_frame_median_translation_m", "median_translation_m",
        "median_rotation_deg", "single_frame_median_rotation_deg", "localized_fraction", "kidnap_frames_found",
        "recovery_frames", "dead_reckoning_ate_rmse_m", "dead_reckoning_final_error_m", "filter_ate_all_frames_m",
        "odometry_from_first_estimate_ate_m")


def stretch(text: str) -> range:
    a, b = text.split(":")
    return range(int(a), int(b))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", nargs="+", required=True, metavar="NAME=CKPT")
    ap.add_argument("--data", default="../shared/data/7scenes/redkitchen/seq-02")
    ap.add_argument("--splice", nargs="+", type=stretch, default=[range(0, 80), range(160, 200)])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--overwrite", action="store_true", help="rewrite the bags")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    runs = dict(item.split("=", 1) for item in args.checkpoint)
    args.out.mkdir(parents=True, exist_ok=True)
    src = open_sequence(args.data)
    bags = {"kitchen": args.out / "kitchen.mcap", "kitchen_kidnapped": args.out / "kitchen_kidnapped.mcap"}
    for name, seq in (("kitchen", src), ("kitchen_kidnapped", SplicedSequence(src, args.splice))):
        if args.overwrite or not bags[name].exists():
            write_mcap(seq, bags[name], progress=False, overwrite=args.overwrite)
    report = {"data": args.data, "splice": [f"{r.start}:{r.stop}" for r in args.splice], "samples": args.samples,
              "cpu": cpu_model(), "runs": []}
    for model_name, ckpt in runs.items():
        model, origin = None, provenance(checkpoint=ckpt)  # the checkpoint loaded and hashed once per model
        for bag_name, bag_path in bags.items():
            bag = open_sequence(bag_path)
            cfg = LocalizeConfig(n_samples=args.samples, seed=args.seed)
            samples, model = open_sample_source(ckpt, n=args.samples, seed=args.seed, device="cpu", model=model)
            t0 = time.perf_counter()
            result = localize(bag, samples, cfg, progress=False)
            m = result.metrics
            row = {"model": model_name, "checkpoint": ckpt, "bag": str(bag_path), "frames": len(bag),
                   "seconds": time.perf_counter() - t0, "checkpoint_provenance": origin,
                   **{k: m.get(k) for k in KEYS}}
            report["runs"].append(row)
            print(f"{model_name:<10} {bag_name:<18} converged {m['converged_frame']}, ATE {m['ate_rmse_m']:.3f} m "
                  f"(single-image median {m['single_frame_median_translation_m']:.3f} m), filter median "
                  f"{m['median_translation_m']:.3f} m / {m['median_rotation_deg']:.1f} deg, localized "
                  f"{m['localized_fraction']:.2f}, kidnappings found {m['kidnap_frames_found']}, recovery "
                  f"{m['recovery_frames']}; dead reckoning ATE {m['dead_reckoning_ate_rmse_m']:.3f} m against the "
                  f"filter's {m['filter_ate_all_frames_m']:.3f} m on every frame", flush=True)
    with atomic_output(args.out / "kitchen_bags.json", overwrite=True) as tmp:
        tmp.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"wrote {args.out / 'kitchen_bags.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
