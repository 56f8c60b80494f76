"""Filter variants on the TUNING sequences (seeds 0..runs-1), the same CVAE samples for every variant.

    .venv/bin/python benchmarks/tune_filter.py --checkpoint runs/ceiling.pt --json out.json \\
        --variants "{'kde': ({}, {}), 'gate0.8': ({}, {'injection_min_top_share': 0.8})}" [--runs 40] \\
        [--filter-seed 0] [--threads 1]

Each variant is (LocalizeConfig overrides, FilterConfig overrides). Only the CVAE proposal with Augmented MCL
runs (``reloc kidnap`` adds the uniform and no-injection baselines). The samples of a run are drawn once and
cached, so variants differ only in the filter. Keep evaluation seeds (1000 and up) out of tuning.
The filter is chaotic: torch's thread count changes the float rounding of the samples and can flip a run, so
compare variants at one thread count and over several ``--filter-seed`` values.
"""

from __future__ import annotations

import argparse
import ast
import time

import torch

from filter import FilterConfig
from reloc.localization.kidnap import KidnapConfig, kidnap_experiment
from reloc.localization.pipeline import LocalizeConfig
from reloc.localization.sources import open_sample_source, scene_overrides_of
from reloc.outputs import write_json
from reloc_io.settings import updated
from sequences.synthetic import make_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--json", required=True)
    ap.add_argument("--variants", required=True, help="a Python literal: {name: (localize_kw, filter_kw)}")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--filter-seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    variants = ast.literal_eval(args.variants)
    _, model = open_sample_source(args.checkpoint, n=1, seed=0, device="cpu")
    scene = make_scene("ceiling", **scene_overrides_of(model, "ceiling"))
    cache = {}

    def make_samples(r):
        if r not in cache:
            cache[r] = open_sample_source(args.checkpoint, n=1000, seed=r, device="cpu", model=model,
                                          cache=True)[0]  # every variant replays the same frames
        return cache[r]

    out = {}
    for name, (localize_kw, filter_kw) in variants.items():
        t0 = time.time()
        lcfg = LocalizeConfig(n_samples=1000, seed=args.filter_seed,
                              filter=updated(FilterConfig(), **filter_kw), **localize_kw)
        res = kidnap_experiment(scene, make_samples, KidnapConfig(runs=args.runs, frames=300,
                                first_seed=args.first_seed, localize=lcfg),
                                setups={"cvae": ("cvae", "augmented")}, progress=False)
        s = res["proposals"]["cvae"]
        runs = res["per_run"]["cvae"]
        out[name] = {"summary": s, "per_run_ate": [m["ate_rmse_m"] for m in runs],
                     "per_run_single": [m["single_frame_median_translation_after_convergence_m"] for m in runs]}
        print(f"{name:16s} converging {s['converging_rate']:.0%} recovered {s['recovery_rate']:.0%} "
              f"median recovery {s['median_recovery_frames']} ATE {s['ate_rmse_m']:.3f} "
              f"single {s['single_frame_median_translation_m']:.3f} ({time.time() - t0:.0f} s)", flush=True)
        write_json(args.json, out)  # atomic: a stopped run leaves the previous file whole


if __name__ == "__main__":
    main()
