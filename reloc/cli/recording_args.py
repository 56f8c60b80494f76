"""The recording flags of the commands that record (``localize``, ``demo``), and the recorder built from them.

Each command owns its ``--rrd OUT.rrd``; ``add_rerun_args`` adds the viewer and cost flags beside it.

rerun's own ``rr.script_add_args`` / ``script_setup`` / ``script_teardown`` are not used: they log to the
global recording and pick exactly one sink, ``--save`` writes straight to the final path (ours writes a
temporary name and renames it into place, guarded against a full disk), ``--connect`` is a switch with the URL
in a separate ``--url`` (ours takes an optional URL), and no flag at all spawns a viewer (ours records nothing).
"""

from __future__ import annotations

import argparse
from typing import Any

from reloc.cli.args import positive_int
from reloc.visualization.recording_content import RecordingConfig
from reloc.visualization.recording_lifecycle import DEFAULT_CONNECT_URL, NullRecorder, Recorder, make_recorder
from reloc_io.settings import default_of


def add_rerun_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--connect [URL]``, ``--serve`` and ``--record-every N``; the command itself owns ``--rrd OUT.rrd``."""
    parser.add_argument(
        "--connect", nargs="?", const=DEFAULT_CONNECT_URL, default=None, metavar="URL",
        help=f"stream the recording to a running Rerun viewer (default: {DEFAULT_CONNECT_URL})")
    parser.add_argument("--serve", action="store_true",
                        help="host a Rerun gRPC server and web viewer in this process and stream to it")
    parser.add_argument("--record-every", type=positive_int, default=default_of(RecordingConfig, "heavy_every"),
                        metavar="N",
                        help="log the camera image, sample cloud, particles and hypotheses every N-th frame "
                             "and at every event (default: every frame); poses, trajectories, errors, plots "
                             "and events are logged every frame")


def recording_config_from_args(args: argparse.Namespace) -> RecordingConfig:
    """The ``RecordingConfig`` of ``--record-every`` (the defaults elsewhere)."""
    default = default_of(RecordingConfig, "heavy_every")
    return RecordingConfig(heavy_every=int(getattr(args, "record_every", default)))


def make_recorder_from_args(args: argparse.Namespace, **kwargs: Any) -> Recorder | NullRecorder:
    """``make_recorder`` from ``--rrd`` (if the command has it), ``--connect`` and ``--serve``."""
    return make_recorder(getattr(args, "rrd", None), connect=getattr(args, "connect", None),
                         serve=bool(getattr(args, "serve", False)), config=recording_config_from_args(args),
                         **kwargs)


__all__ = ["add_rerun_args", "make_recorder_from_args", "recording_config_from_args"]
