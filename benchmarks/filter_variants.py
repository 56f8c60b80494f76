"""Filter settings side by side on the very same samples: kidnapped ceiling runs, or recorded bags.

Each ``--variant NAME=OVERRIDES`` is a set of ``FilterConfig`` overrides in YAML flow style (``{}`` for the
defaults; ``use_confidence: false`` turns off the image confidence of a calibrated checkpoint,
``use_measurement_noise: false`` its measured measurement noise, ``initial_pose_from_truth: [M, DEG]`` seeds the
filter at the first frame's ground-truth pose with that spread, as an operator's initial pose would;
``[M, DEG, OFF_M, OFF_DEG]``: the pose given off the truth by OFF_M along world x and OFF_DEG about world z), e.g.
``old='{injection_evidence_frames: 0, lost_likelihood: 0}'``. Every variant sees the same per-frame samples
(one caching sample source per sequence), so differences are the filter's alone.

- ``--scene ceiling``: ``--runs`` sequences of the synthetic ceiling from ``--first-seed`` (0-39 are the tuning
  sequences, 1000-1039 the evaluation ones), kidnapped half-way, as ``reloc kidnap`` runs them;
- ``--bags A.mcap B.mcap ...``: recorded bags with ground truth (``benchmarks/kitchen_bags.py`` writes them).

Prints per variant: converging and recovery rates, median recovery, the pooled ATE, the localized fraction, the
ATE over every frame against dead reckoning's (the odometry from the first ground-truth pose), and writes the
summary and the per-run rows to ``--json``.

    .venv/bin/python benchmarks/filter_variants.py --checkpoint reloc/assets/demo_ceiling.pt --scene ceiling \\
        --runs 40 --first-seed 0 --variant old='{injection_evidence_frames: 0}' new='{}' --json runs/tune.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from scipy.spatial.transform import Rotation

from filter import FilterConfig
from reloc.config import updated
from reloc.localization.kidnap import summarize_runs
from reloc.localization.pipeline import InitialPoseSetting, LocalizeConfig, localize
from reloc.localization.sources import open_sample_source
from reloc.outputs import cpu_model, provenance
from reloc_io import atomic_output
from sequences import open_sequence


def variant(text: str) -> tuple[str, dict]:
    name, _, overrides = text.partition("=")
    return name, yaml.safe_load(overrides or "{}") or {}


def configs(overrides: dict, samples: int, seq) -> LocalizeConfig:
    o = dict(overrides)
    use_confidence = o.pop("use_confidence", True)
    use_noise = o.pop("use_measurement_noise", True)
    start = o.pop("initial_pose_from_truth", None)
    initial = None
    if start is not None:  # the first frame with ground truth: a known start, as an operator would give it
        T = seq.poses_N44[int(np.flatnonzero(seq.has_ground_truth_N)[0])].copy()
        sigma_m, sigma_deg, off_m, off_deg = (list(start) + [0.0, 0.0])[:4]
        T[0, 3] += off_m  # an operator's click: off by off_m along world x and off_deg about world z
        T[:3, :3] = Rotation.from_euler("z", off_deg, degrees=True).as_matrix() @ T[:3, :3]
        initial = InitialPoseSetting(t_world_cam_m=tuple(T[:3, 3]), quat_xyzw=tuple(
            Rotation.from_matrix(T[:3, :3]).as_quat()), sigma_trans_m=sigma_m, sigma_rot_deg=sigma_deg)
    return LocalizeConfig(n_samples=samples, filter=FilterConfig(**o), use_confidence=use_confidence,
                          use_measurement_noise=use_noise, initial_pose=initial)


def pooled(rows: list[dict], key: str, frames_key: str) -> float | None:
    vals = [(r[key], r[frames_key]) for r in rows if r.get(key) is not None]
    return math.sqrt(sum(v * v * k for v, k in vals) / sum(k for _, k in vals)) if vals else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--scene", choices=["ceiling"], default=None)
    ap.add_argument("--layout-seed", type=int, default=None, help="default: the checkpoint's own layout")
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--bags", nargs="*", default=[])
    ap.add_argument("--variant", nargs="+", type=variant, required=True, metavar="NAME=OVERRIDES")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    variants = dict(args.variant)
    model = None
    if args.scene:
        from reloc.localization.sources import scene_overrides_of
        from sequences.synthetic import make_scene

        # The checkpoint's own layout unless --layout-seed names another, as `reloc kidnap` does.
        _, model = open_sample_source(args.checkpoint, n=1, seed=0, device="cpu")
        overrides = scene_overrides_of(model, args.scene)
        if args.layout_seed is not None:
            overrides["layout_seed"] = args.layout_seed
        scene = make_scene(args.scene, **overrides)
        sequences = [(f"seed {args.first_seed + r}", lambda r=r: scene.sequence(
            args.frames, seed=args.first_seed + r, kidnap_at=args.frames // 2)) for r in range(args.runs)]
    else:
        sequences = [(Path(b).name, lambda b=b: open_sequence(b)) for b in args.bags]
    rows: dict[str, list[dict]] = {name: [] for name in variants}
    t0 = time.perf_counter()
    for r, (label, make) in enumerate(sequences):
        seq = make()
        samples, model = open_sample_source(args.checkpoint, n=args.samples, seed=r, device="cpu", model=model,
                                            cache=True)  # every variant replays the same frames
        for name, overrides in variants.items():
            m = localize(seq, samples, updated(configs(overrides, args.samples, seq), seed=r), progress=False).metrics
            per_frame = m.pop("per_frame")
            m["sequence_label"] = label
            m["confidence_mean"] = (float(np.mean([p["confidence"] for p in per_frame]))
                                    if per_frame[0].get("confidence") is not None else None)
            rows[name].append(m)
        print(f"{label}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    summary = {}
    for name, ms in rows.items():
        s = summarize_runs(ms)
        s["localized_fraction_mean"] = float(np.mean([m["localized_fraction"] for m in ms]))
        s["filter_ate_all_frames_m"] = pooled(ms, "filter_ate_all_frames_m", "ground_truth_frames")
        s["odometry_from_first_estimate_ate_m"] = pooled(ms, "odometry_from_first_estimate_ate_m",
                                                         "ground_truth_frames")
        s["reinjection_frames_mean"] = float(np.mean([len(m["reinjections"]) for m in ms]))
        summary[name] = s
    print(f"{'variant':<12} {'conv.':>6} {'recov.':>6} {'med.rec':>7} {'ATE':>7} {'ATE all':>8} {'DR all':>7} "
          f"{'loc.':>5} {'inj.fr':>6}")
    for name, s in summary.items():
        def f(v, spec=".3f"):
            return "-" if v is None else format(v, spec)
        print(f"{name:<12} {s['converging_rate']:>6.0%} {s['recovery_rate']:>6.0%} "
              f"{f(s['median_recovery_frames'], '.1f'):>7} {f(s['ate_rmse_m']):>7} "
              f"{f(s['filter_ate_all_frames_m']):>8} "
              f"{f(s['dead_reckoning_ate_rmse_m']):>7} {s['localized_fraction_mean']:>5.2f} "
              f"{s['reinjection_frames_mean']:>6.1f}")
    if len(sequences) <= 8:
        for name, ms in rows.items():
            for m in ms:
                print(f"  {name:<10} {m['sequence_label']:<24} ATE {m['ate_rmse_m']} "
                      f"all {m['filter_ate_all_frames_m']:.3f}"
                      f" DR {m['dead_reckoning_ate_rmse_m']:.3f} odo-from-estimate "
                      f"{m['odometry_from_first_estimate_ate_m']:.3f} loc {m['localized_fraction']:.2f} recovery "
                      f"{m['recovery_frames']} kidnaps {m['kidnap_frames']} conf {m['confidence_mean']}")
    report = {"checkpoint": args.checkpoint, "cpu": cpu_model(), "provenance": provenance(args.checkpoint),
              "variants": variants, "summary": summary, "per_run": rows,
              "sequences": [label for label, _ in sequences],
              "scene": None if not args.scene else {"name": args.scene, **scene.config_dict()}}
    with atomic_output(args.json, overwrite=True) as tmp:
        tmp.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
