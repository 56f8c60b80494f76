"""The field workflow end to end: a robot's bags without ground truth, localized, scored by evo, read by rosbags.

From a 7-Scenes sequence with ground truth (by default the shared redkitchen seq-02, which the kitchen model
does not train on) this writes the bags a robot would bring back, each as a ROS 2 MCAP:

- ``with_gt.mcap``: camera, calibration, odometry (consecutive poses plus the readers' default noise) and the
  ground-truth topic;
- ``robot.mcap``: the same without the ground-truth topic (what a robot records);
- ``robot_cut90.mcap``: ``robot.mcap`` cut at 90 % of its bytes (a recorder that lost power: no summary, no
  footer, a partial last chunk);
- ``robot_odom_gap.mcap``: ``robot.mcap`` with every ``/odom`` message of frames ``--gap A:B`` removed (an
  odometry stall).

Then it runs ``reloc localize`` on each, as a user would (one process per run, ``--tum --json --bag --rrd
--figure``), scores every TUM output with evo (``evo_ape tum``, no alignment) against the sequence's poses kept
aside, reads the output bags back with rosbags (topics, counts, types, and ``map -> odom`` composed with the
input's ``/odom`` against the estimate), and prints and writes ``OUT/field_bags.json``.

    .venv/bin/python benchmarks/field_bags.py --checkpoint runs/kitchen_synth.pt --out runs/field
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from reloc.outputs import cpu_model, provenance
from reloc_io import atomic_output
from sequences import open_sequence
from sequences.mcap_bag import write_mcap
from sequences.tum import read_tum, write_tum
from sequences.views import WithoutGroundTruth

RELOC = Path(sys.executable).with_name("reloc")
EVO_APE = Path(sys.executable).with_name("evo_ape")


def copy_without(src: Path, dst: Path, drop) -> int:
    """``src`` rewritten to ``dst`` without the messages ``drop(topic, log_time)`` picks; returns how many went."""
    dropped = 0
    with open(src, "rb") as f_in, atomic_output(dst, overwrite=True) as tmp, open(tmp, "wb") as f_out:
        reader = make_reader(f_in)
        summary = reader.get_summary()
        writer = Writer(f_out)
        writer.start(profile="ros2", library="field_bags")
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
                    for cid, c in summary.channels.items()}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            if drop(channel.topic, message.log_time):
                dropped += 1
                continue
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()
    return dropped


def localize(bag: Path, ckpt: str, out: Path, seed: int) -> dict:
    """``reloc localize`` in its own process; its exit status, outputs, printed table, warnings and wall time."""
    out.mkdir(parents=True, exist_ok=True)
    cmd = [str(RELOC), "localize", "--checkpoint", ckpt, "--sequence", str(bag), "--seed", str(seed),
           "--tum", str(out / "estimate.tum"), "--json", str(out / "run.json"), "--bag", str(out / "estimate.mcap"),
           "--bag-with-input", "--rrd", str(out / "run.rrd"), "--figure", str(out / "run.png"), "--no-progress",
           "--device", "cpu", "--overwrite"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    return {"command": " ".join(cmd[1:]), "exit_status": proc.returncode, "seconds": time.perf_counter() - t0,
            "printed": proc.stdout, "stderr": proc.stderr.strip(),
            "outputs": sorted(p.name for p in out.iterdir())}


def evo_ape(ref: Path, est: Path) -> float:
    """evo's APE RMSE (translation, metres, no alignment) of ``est`` against ``ref``, associated by stamp."""
    proc = subprocess.run([str(EVO_APE), "tum", str(ref), str(est)], capture_output=True, text=True, check=True)
    return float(re.search(r"rmse\s+([0-9.eE+-]+)", proc.stdout).group(1))


def T_of(position, orientation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([orientation.x, orientation.y, orientation.z, orientation.w]).as_matrix()
    T[:3, 3] = [position.x, position.y, position.z]
    return T


def read_back(bag: Path) -> dict:
    """The output bag as rosbags reads it: per topic its type and count, and the map -> odom check."""
    msgs = defaultdict(list)
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for connection, _, raw in reader.messages():
            if connection.topic in ("/odom", "/amcl_pose", "/tf", "/particlecloud", "/localization/path"):
                msgs[connection.topic].append(reader.deserialize(raw, connection.msgtype))
            else:
                msgs[connection.topic].append(None)

    def ns(header):
        return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec

    odom = {ns(m.header): T_of(m.pose.pose.position, m.pose.pose.orientation) for m in msgs["/odom"]}
    est = {ns(m.header): T_of(m.pose.pose.position, m.pose.pose.orientation) for m in msgs["/amcl_pose"]}
    worst, checked = 0.0, 0
    for m in msgs["/tf"]:
        for tf in m.transforms:
            if tf.header.frame_id == "map" and ns(tf.header) in odom:
                T = T_of(tf.transform.translation, tf.transform.rotation) @ odom[ns(tf.header)]
                worst = max(worst, float(np.abs(T - est[ns(tf.header)]).max()))
                checked += 1
    counts = Counter({t: len(v) for t, v in msgs.items()})
    return {"topics": {t: {"type": types[t], "messages": counts[t]} for t in sorted(types)},
            "map_odom_checked_frames": checked, "map_odom_worst_abs_diff": worst}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--data", default="../shared/data/7scenes/redkitchen/seq-02")
    ap.add_argument("--gap", default="100:150", help="frames A:B whose /odom messages are removed")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    src = open_sequence(args.data)
    ref = args.out / "reference.tum"
    write_tum(ref, src.timestamps_N, src.poses_N44)
    bags = {"with_gt": args.out / "with_gt.mcap", "robot": args.out / "robot.mcap"}
    write_mcap(src, bags["with_gt"], progress=False, overwrite=True)
    write_mcap(WithoutGroundTruth(src), bags["robot"], progress=False, overwrite=True)
    data = bags["robot"].read_bytes()
    bags["robot_cut90"] = args.out / "robot_cut90.mcap"
    with atomic_output(bags["robot_cut90"], overwrite=True) as tmp:
        tmp.write_bytes(data[: int(0.9 * len(data))])
    a, b = (int(v) for v in args.gap.split(":"))
    stamps_ns = np.round(src.timestamps_N * 1e9).astype(np.int64)
    window = (int(stamps_ns[a]), int(stamps_ns[b - 1]))
    bags["robot_odom_gap"] = args.out / "robot_odom_gap.mcap"
    removed = copy_without(bags["robot"], bags["robot_odom_gap"],
                           lambda topic, t: topic == "/odom" and window[0] <= t <= window[1])
    info_gap = subprocess.run([str(RELOC), "info", str(bags["robot_odom_gap"])], capture_output=True, text=True,
                              check=False)
    report = {"data": args.data, "checkpoint": args.checkpoint, "cpu": cpu_model(),
              "provenance": provenance(args.checkpoint), "odom_messages_removed": removed,
              "info_odom_gap_bag": info_gap.stdout, "runs": {}}
    for name, bag in bags.items():
        run = localize(bag, args.checkpoint, args.out / name, args.seed)
        if run["exit_status"] == 0:
            m = json.loads((args.out / name / "run.json").read_text())
            run["frames"] = m["frames"]
            run["ground_truth_frames"] = m["ground_truth_frames"]
            run["evo_ape_rmse_m"] = evo_ape(ref, args.out / name / "estimate.tum")
            run["dead_reckoning_ate_rmse_m"] = m.get("dead_reckoning_ate_rmse_m")
            run["read_back"] = read_back(args.out / name / "estimate.mcap")
        report["runs"][name] = run
        print(f"{name:<16} exit {run['exit_status']}, {run.get('frames')} frames, evo APE "
              f"{run.get('evo_ape_rmse_m', float('nan')):.4f} m, {run['seconds']:.1f} s; "
              f"stderr: {run['stderr'][:200] or '-'}", flush=True)
    # The cut bag against the uncut one on the frames it recovered; the gap bag against the bag without the gap.
    cut, full = (args.out / n / "estimate.tum" for n in ("robot_cut90", "robot"))
    if cut.exists():
        stamps, _ = read_tum(cut)
        full_stamps, full_poses = read_tum(full)
        keep = np.isin(np.round(full_stamps, 6), np.round(stamps, 6))
        write_tum(args.out / "robot_on_cut_frames.tum", full_stamps[keep], full_poses[keep])
        report["uncut_on_recovered_frames_evo_ape_rmse_m"] = evo_ape(ref, args.out / "robot_on_cut_frames.tum")
        report["recovered_frames"] = int(len(stamps))
    with atomic_output(args.out / "field_bags.json", overwrite=True) as tmp:
        tmp.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"reloc info on the bag with the odometry gap ({removed} /odom messages removed):\n{info_gap.stdout}")
    for name, run in report["runs"].items():
        if "read_back" in run:
            rb = run["read_back"]
            ours = {t: v for t, v in rb["topics"].items() if t in ("/amcl_pose", "/particlecloud", "/tf",
                                                                    "/localization/path")}
            print(f"{name}: rosbags reads {ours}; map->odom o odom vs estimate on {rb['map_odom_checked_frames']} "
                  f"frames, worst |diff| {rb['map_odom_worst_abs_diff']:.2e}")
    print(f"cut at 90 %: {report.get('recovered_frames')} frames recovered, evo APE "
          f"{report['runs']['robot_cut90'].get('evo_ape_rmse_m')} m against the uncut run's "
          f"{report.get('uncut_on_recovered_frames_evo_ape_rmse_m')} m on the same frames")
    print(f"wrote {args.out / 'field_bags.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
