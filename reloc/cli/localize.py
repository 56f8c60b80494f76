"""`reloc localize`: run the CVAE-seeded particle filter over a sequence; write JSON, .rrd, TUM, figure."""

from __future__ import annotations

import argparse
from pathlib import Path


def _name_arg(text: str) -> tuple[str, str]:
    from sequences.ros2_estimate import EstimateTopics

    key, sep, value = text.partition("=")
    keys = list(EstimateTopics.__dataclass_fields__)
    if not sep or key not in keys or not value:
        raise argparse.ArgumentTypeError(f"expected KEY=NAME with KEY one of {', '.join(keys)}, got {text!r}")
    return key, value


def add_parser(sub) -> argparse.ArgumentParser:
    from reloc.cli.args import (
        add_overwrite_arg,
        add_sampling_args,
        nonnegative_float,
        particle_count,
        positive_float,
        positive_int,
        seed,
    )
    from reloc.cli.recording_args import add_rerun_args

    p = sub.add_parser("localize", help="particle-filter localization over a sequence")
    p.add_argument("--checkpoint", required=True,
                   help="a trained model, or 'oracle' (a synthetic sequence's exact posterior, for testing)")
    p.add_argument("--sequence", required=True,
                   help="any readable sequence, or synthetic:ceiling?layout_seed=0&frames=300&seed=3&kidnap_at=150")
    p.add_argument("--rrd", type=Path, default=None, help="write a Rerun recording here")
    p.add_argument("--json", type=Path, default=None, help="write the metrics JSON here")
    p.add_argument("--tum", type=Path, default=None, help="write the estimated trajectory (TUM format) here")
    p.add_argument("--figure", type=Path, default=None, help="write the summary figure (PNG) here")
    p.add_argument("--bag", type=Path, default=None, metavar="OUT.mcap",
                   help="write the estimate as ROS 2 messages, as nav2's AMCL publishes them: "
                        "PoseWithCovarianceStamped on /amcl_pose, the particles as a PoseArray on /particlecloud, "
                        "map -> odom on /tf, the estimated nav_msgs/Path on /localization/path; stamped with "
                        "each image's stamp")
    p.add_argument("--bag-with-input", action="store_true",
                   help="with --bag and an MCAP --sequence: copy the input bag's messages in too, so that one file "
                        "opens in Foxglove with camera, odometry and estimate together")
    p.add_argument("--bag-name", type=_name_arg, action="append", default=[], metavar="KEY=NAME",
                   help="a topic or frame name of --bag (keys: pose, particles, tf, path, map_frame, odom_frame, "
                        "base_frame; defaults nav2's); repeatable")
    p.add_argument("--bag-particles", type=positive_int, default=500, metavar="N",
                   help="particles per PoseArray (decimated by their weights; default 500)")
    p.add_argument("--particles", type=particle_count, default=None, help="N (default: --filter-config's, else 2000)")
    p.add_argument("--filter-config", type=Path, default=None,
                   help="YAML of FilterConfig overrides (e.g. outlier_weight: 0.15); --particles and --injection win")
    p.add_argument("--samples", type=positive_int, default=1000, help="posterior samples per frame (M)")
    p.add_argument("--proposal", choices=["cvae", "uniform"], default="cvae")
    p.add_argument("--injection", choices=["augmented", "constant", "none"], default=None,
                   help="re-injection rule (default: --filter-config's, else augmented)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--frames", type=positive_int, default=None, help="only the first N frames")
    p.add_argument("--kidnap-jump-m", type=nonnegative_float, default=0.5, metavar="M",
                   help="count a frame as a kidnapping where the ground truth moved this much more than the odometry "
                   "(real recordings carry no kidnap flag; 0: off)")
    p.add_argument("--kidnap-jump-deg", type=nonnegative_float, default=30.0, metavar="DEG",
                   help="the same for rotation (either triggers)")
    p.add_argument("--initial-pose", type=float, nargs=7, default=None, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                   help="a known start: the camera's pose in the model's world at the first frame (position in m, "
                        "quaternion x y z w); the filter is seeded there instead of from the first image. A bag's "
                        "own /initialpose messages (an operator's \"2D Pose Estimate\") re-seed it when they come")
    p.add_argument("--initial-pose-sigma", type=nonnegative_float, nargs=2, default=None, metavar=("M", "DEG"),
                   help="with --initial-pose: its spread, position std (m) and orientation std (degrees) per axis "
                        "(default 0.1 5)")
    p.add_argument("--ignore-initial-poses", action="store_true",
                   help="do not re-seed at the recording's own initial poses (a bag's /initialpose)")
    p.add_argument("--realtime", action="store_true",
                   help="play the sequence at its own timestamps, as a robot's camera delivers it: the filter takes "
                        "the newest frame; frames that arrive while it is busy are dropped (counted; their odometry "
                        "is composed into the next frame's, never lost; no estimate of theirs is written); reports "
                        "frames processed and dropped, latency percentiles and the real-time factor")
    p.add_argument("--realtime-speed", type=positive_float, default=1.0, metavar="S",
                   help="with --realtime: play S times as fast as recorded (default 1)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    add_sampling_args(p)
    add_overwrite_arg(p)
    p.add_argument("--no-progress", action="store_true")
    add_rerun_args(p)
    return p


def run(args) -> int:
    from reloc.cli.args import check_filter_resources, check_importance_flag, filter_config, output_set
    from reloc.errors import InputError
    from reloc.localization.pipeline import config_path_of

    fcfg = filter_config(args, injection=args.injection)
    check_importance_flag(args)
    check_filter_resources(args, fcfg, checkpoint_samples=args.checkpoint != "oracle")
    if (args.bag_with_input or args.bag_name) and args.bag is None:
        raise InputError("--bag-with-input and --bag-name go with --bag OUT.mcap")
    if args.realtime_speed != 1.0 and not args.realtime:
        raise InputError("--realtime-speed goes with --realtime")
    if args.initial_pose_sigma is not None and args.initial_pose is None:
        raise InputError("--initial-pose-sigma goes with --initial-pose")
    if args.bag_with_input and not _is_mcap_spec(args.sequence):
        raise InputError(f"--bag-with-input: --sequence {args.sequence} is not an MCAP bag (nothing to copy)")
    outputs = output_set(args, {"--rrd": args.rrd, "--json": args.json, "--json (config)": config_path_of(args.json),
                                "--tum": args.tum, "--figure": args.figure, "--bag": args.bag},
                         {"--checkpoint": args.checkpoint, "--sequence": args.sequence,
                          "--filter-config": args.filter_config}, labels={"--json (config)": "--json"})
    with outputs:
        metrics = _run(args, fcfg, outputs)
        outputs.commit()
    print_summary(metrics)
    return 0


def _is_mcap_spec(spec: str) -> bool:
    from sequences.mcap_bag import is_mcap

    path = Path(spec) if Path(spec).exists() else Path(str(spec).partition("?")[0])
    return path.exists() and is_mcap(path)


def _bag_writer(args, outputs, seq):
    """The --bag writer (a do-nothing context without --bag), the input bag's messages copied in when asked."""
    import contextlib

    from sequences.ros2_estimate import EstimateBagWriter, EstimateTopics

    if "--bag" not in outputs:
        return contextlib.nullcontext(None)
    writer = EstimateBagWriter(outputs.tmp("--bag"), topics=EstimateTopics(**dict(args.bag_name)),
                               max_particles=args.bag_particles, path_every=30, overwrite=True, rng_seed=args.seed)
    if args.bag_with_input:  # the bag the sequence reads (a frames=A:B view reads its source's)
        writer.copy_from(getattr(seq, "path", None) or seq.src.path)
    return writer


def _initial_pose(args):
    """--initial-pose (and its sigma) as the setting, or None."""
    from reloc.localization.pipeline import InitialPoseSetting

    if args.initial_pose is None:
        return None
    sigma = dict(zip(("sigma_trans_m", "sigma_rot_deg"), args.initial_pose_sigma or (), strict=False))
    return InitialPoseSetting(t_world_cam_m=args.initial_pose[:3], quat_xyzw=args.initial_pose[3:], **sigma)


def _run(args, fcfg, outputs) -> dict:
    from reloc.cli.args import check_filter_resources
    from reloc.cli.recording_args import recording_config_from_args
    from reloc.localization.pipeline import DiscardedRows, LocalizeConfig, localize, log_scene, write_outputs
    from reloc.localization.sources import open_localize_sequence, open_sample_source
    from reloc.outputs import JsonRows
    from reloc.visualization.recording_lifecycle import make_recorder

    seq = open_localize_sequence(args.sequence)
    cfg = LocalizeConfig(n_samples=args.samples, proposal=args.proposal, seed=args.seed,
                         importance_factor=args.importance_factor, filter=fcfg, kidnap_jump_m=args.kidnap_jump_m,
                         kidnap_jump_deg=args.kidnap_jump_deg, realtime=args.realtime,
                         realtime_speed=args.realtime_speed, initial_pose=_initial_pose(args),
                         use_initial_poses=not args.ignore_initial_poses)
    samples, _ = open_sample_source(args.checkpoint, n=args.samples, seed=args.seed, device=args.device,
                                    precision=args.precision, importance_factor=cfg.importance_factor)
    cfg.importance_factor = getattr(samples, "importance_factor", 1)  # the setting used, in the outputs
    if args.importance_factor is None and cfg.importance_factor > 1:  # the checkpoint's own: before sampling
        check_filter_resources(args, fcfg, checkpoint_samples=True, importance_factor=cfg.importance_factor)
    recorder = make_recorder(outputs.tmp("--rrd") if "--rrd" in outputs else None, connect=args.connect,
                             serve=args.serve, recording_name=seq.name, label=f"--rrd {args.rrd}",
                             config=recording_config_from_args(args))
    with recorder, _bag_writer(args, outputs, seq) as bag:
        log_scene(recorder, seq)
        # The per-frame rows go to disk as they come (copied into the JSON at the end), or nowhere without --json:
        # a run of any length holds only compact arrays in memory.
        rows = (lambda: JsonRows(outputs.tmp("--json"))) if "--json" in outputs else DiscardedRows
        result = localize(seq, samples, cfg, recorder=recorder, progress=not args.no_progress,
                          max_frames=args.frames, estimate_sink=bag, row_store=rows)
        recorder.wait_while_serving()
    write_outputs(result, cfg, outputs, extra_config={"checkpoint": args.checkpoint, "sequence": args.sequence},
                  checkpoint=args.checkpoint)
    return result.metrics


def print_summary(m: dict) -> None:
    from reloc.cli.args import fmt, print_rows

    rows = [("frames", str(m["frames"]))]
    if "metrics_absent" in m:
        rows.append(("ground truth", "none: errors, ATE, convergence and recovery are not computed"))
    else:
        rows += [
            ("ground truth", f"{m['ground_truth_frames']} of {m['frames']} frames (the metrics use those)"
             if m["ground_truth_frames"] < m["frames"] else "every frame"),
            ("converged at frame", fmt(m["converged_frame"], "d")),
            ("kidnappings", ", ".join(map(str, m["kidnap_frames"])) or "-"),
            ("recovery (frames)", ", ".join(fmt(r, "d") for r in m["recovery_frames"]) or "-"),
            ("ATE RMSE after convergence (m)", fmt(m["ate_rmse_m"])),
            ("ATE RMSE dead reckoning (m)", fmt(m["dead_reckoning_ate_rmse_m"])),
            ("median error filter (m / deg)",
             f"{fmt(m['median_translation_m'])} / {fmt(m['median_rotation_deg'], '.2f')}"),
            ("median error single image (m / deg)",
             f"{fmt(m['single_frame_median_translation_m'])} / {fmt(m['single_frame_median_rotation_deg'], '.2f')}"),
            ("localized fraction", fmt(m["localized_fraction"])),
        ]
    rows += [
        ("frames without odometry", str(m["frames_without_odometry"])),
        ("re-injections (frames)", str(len(m["reinjections"]))),
        *([("seeded at a given initial pose (frames)", ", ".join(str(s["frame"]) for s in m["initial_poses_applied"]))]
          if m.get("initial_poses_applied") else []),
        ("re-injection held back (frames, longest run)",
         f"{m['injection_held_back_frames']}, {m['longest_held_back_run']}"),
        ("ms per frame", fmt(1e3 * m["seconds_per_frame"], ".1f")),
    ]
    rows.append(("start-up before the first frame (s)", fmt(m.get("startup_seconds"), ".2f")))
    rt = m.get("realtime")
    if rt is not None:
        lat = rt["latency_ms"]
        rows += [
            ("real time: speed, frames processed / dropped",
             f"{rt['speed']:g}x, {rt['frames_processed']} / {rt['frames_dropped']}"),
            ("latency p50 / p95 / p99 / max (ms)",
             " / ".join(fmt(lat[k], ".1f") for k in ("p50_ms", "p95_ms", "p99_ms", "max_ms"))),
            ("first frame latency (ms)", fmt(rt["first_frame_latency_ms"], ".1f")),
            ("real-time factor (busy / recording)", fmt(rt["realtime_factor"], ".2f")),
        ]
    else:
        rows.append(("first frame (ms)", fmt(None if m.get("first_frame_seconds") is None
                                             else 1e3 * m["first_frame_seconds"], ".1f")))
    print_rows(rows)
