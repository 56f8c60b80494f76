"""`reloc info SPEC`: summarise any readable sequence (format, frames, timing, topics, calibration, ground truth,
odometry gaps)."""

from __future__ import annotations

import argparse
import json

from reloc.errors import InputError
from sequences.factory import INTRINSICS_FORM, summarize


def _key_value(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value  # a bare string such as a topic name


def add_parser(subparsers):
    p = subparsers.add_parser(
        "info", help="summarise a sequence in any supported format",
        description="Summarise a sequence: format, frames, duration, topics (MCAP), intrinsics, trajectory "
                    "length. Reads 7-Scenes, Cambridge Landmarks, Ambiguous Relocalization, VaPoR's ceiling "
                    "data, our folder format and ROS 2 MCAP bags (see docs/formats.md).")
    p.add_argument("path", metavar="SPEC",
                   help="a dataset folder, a sequence folder or a .mcap file, with reader options after '?' as for "
                        "every command (e.g. 'run.mcap?intrinsics=585,585,320,240,640,480&image_topic=/cam'; "
                        f"intrinsics: {INTRINSICS_FORM})")
    p.add_argument("--split", choices=["train", "test"], help="datasets: read only this split")
    p.add_argument("-o", "--option", type=_key_value, action="append", default=[], metavar="KEY=VALUE",
                   help="a reader option, value as JSON when it parses (e.g. -o image_topic=/cam/compressed, "
                        "-o rate_hz=15); repeatable")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    return p


def _format(summary: dict) -> str:
    lines = []
    for key, value in summary.items():
        if key == "topics" and isinstance(value, dict):
            lines.append("topics:")
            lines += [f"  {t}  {v['type']}  ({v['messages']} messages)" for t, v in value.items()]
        elif key == "intrinsics" and value is None:
            lines.append("intrinsics: none (no calibration in the data; give one with -o intrinsics=...)")
        elif key == "odometry_gaps" and value:
            lines.append(f"odometry gaps: {len(value)}")
            lines += [f"  frames {g['frames'][0]}-{g['frames'][1]}  ({g['seconds'][0]:.3f}-{g['seconds'][1]:.3f} s, "
                      f"{g['duration_s']:.3f} s without odometry)" for g in value]
        elif key == "odometry_gaps":
            lines.append("odometry gaps: none")
        elif key == "intrinsics":
            lines.append("intrinsics: fx={fx:.2f} fy={fy:.2f} cx={cx:.2f} cy={cy:.2f} {width}x{height}"
                         .format(**value))
        elif isinstance(value, float):
            lines.append(f"{key}: {value:.3f}")
        elif isinstance(value, dict | list) and len(json.dumps(value, default=str)) > 100:
            lines.append(f"{key}: {json.dumps(value, default=str)[:97]}...")
        else:
            lines.append(f"{key}: {value}")
    return "\n".join(lines)


def run(args) -> int:
    options = dict(args.option)
    if args.split is not None:
        if "split" in options:
            raise InputError(f"-o split={options['split']}: given twice, with --split {args.split}")
        options["split"] = args.split
    from reloc.data import open_data

    summary = summarize(open_data(args.path, **options))
    print(json.dumps(summary, indent=2, default=str) if args.json else _format(summary))
    return 0
