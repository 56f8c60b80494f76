"""Open any supported sequence from its path, and summarise it.

``open_sequence(path, **options)`` picks the reader from what the path holds, checked in this order:

- a ``.mcap`` file                                         -> ROS 2 MCAP bag (``McapSequence``)
- a folder with ``sequence.json`` naming our format        -> our folder format (``FolderSequence``)
- a folder with ``dataset_train.txt`` / ``dataset_test.txt`` (or one of those files)
                                                           -> Cambridge Landmarks (``CambridgeSequence``)
- a folder of ``seq-XX/`` with ``frame-*.pose.txt``, or one ``seq-XX`` folder
                                                           -> 7-Scenes (``SevenScenesSequence``)
- ``<scene>/{train,test}/seqXX/rgb_matched/``, a split folder, or one ``seqXX`` folder
                                                           -> Ambiguous Relocalization (``AmbiguousRelocSequence``)
- a folder holding a COLMAP model (``cameras`` + ``images``, ``.bin`` or ``.txt``), or whose ``sparse/0/`` or
  ``sparse/`` holds one (a COLMAP project: ``images/`` + ``sparse/0/``)  -> COLMAP (``ColmapSequence``)
- a folder with ``transforms.json``, or a ``transforms*.json`` file  -> nerfstudio / instant-ngp
                                                           (``NerfstudioSequence``); a folder with both a COLMAP
                                                           model and ``transforms.json`` reads as COLMAP: open
                                                           the json itself for the other
- a folder with ``poses.txt`` and ``images/`` (or that ``poses.txt``) -> VaPoR ceiling data (``VaporSequence``)

``options`` go to the reader (an option it does not take is an error listing the ones it does); their values
are checked first (a number where one is expected, positive rates, text topics), so a bad value is one
``OptionError`` naming the option.
``split`` (datasets): None (default) = every frame the path holds, train before test; "train" / "test"
pick one split. ``intrinsics`` may be an ``Intrinsics`` or its dict; ``odometry_noise`` an
``OdometryNoise``, its dict, or None for exact increments. ``image_dir`` (COLMAP) is a folder path.
"""

from __future__ import annotations

import dataclasses
import inspect
import os
from pathlib import Path

import numpy as np

from ._common import OptionError, checked_number
from .ambiguous import AmbiguousRelocSequence, is_ambiguous
from .base import Intrinsics, Sequence, ground_truth_summary
from .cambridge import CambridgeSequence, is_cambridge
from .colmap import ColmapSequence, is_colmap
from .errors import MissingDataError, UnknownFormatError
from .folder import FolderSequence, is_folder_format
from .geometry import trajectory_length_m
from .mcap_bag import McapSequence, is_mcap
from .nerfstudio import NerfstudioSequence, is_nerfstudio
from .odometry import OdometryNoise
from .sevenscenes import SevenScenesSequence, is_sevenscenes
from .vapor import VaporSequence, is_vapor

# (format, detector, reader, what the detector looks for), in detection order.
READERS = [
    ("mcap", is_mcap, McapSequence, "a .mcap file (or a rosbag2 folder holding one)"),
    ("folder", is_folder_format, FolderSequence, "sequence.json of format 'cvae-reloc-sequence'"),
    ("cambridge", lambda p: is_cambridge(p) or (p.is_file() and p.name in ("dataset_train.txt",
                                                                            "dataset_test.txt")),
     CambridgeSequence, "dataset_train.txt / dataset_test.txt (Cambridge Landmarks)"),
    ("7scenes", is_sevenscenes, SevenScenesSequence, "seq-XX/frame-XXXXXX.pose.txt (7-Scenes)"),
    ("ambiguous", is_ambiguous, AmbiguousRelocSequence,
     "{train,test}/seqXX/rgb_matched/ (Ambiguous Relocalization)"),
    # The mapping tools' outputs: COLMAP first, as the source a transforms.json beside it was made from.
    ("colmap", is_colmap, ColmapSequence, "cameras + images .bin/.txt, here or in sparse/0 or sparse (COLMAP)"),
    ("nerfstudio", is_nerfstudio, NerfstudioSequence, "transforms.json (nerfstudio / instant-ngp)"),
    # Last: poses.txt beside images/ is the most generic layout, so any format above wins a folder that has both.
    ("vapor", is_vapor, VaporSequence, "poses.txt beside images/ (VaPoR ceiling data)"),
]


def detect_format(path: str | Path) -> str:
    """The format name of ``path`` ("mcap", "folder", "cambridge", "7scenes", "ambiguous", "colmap", "nerfstudio",
    "vapor")."""
    path = Path(path)
    if not path.exists():
        raise MissingDataError(f"{path}: no such file or folder")
    for name, detect, _, _ in READERS:
        if detect(path):
            return name
    looked_for = "; ".join(what for *_, what in READERS)
    raise UnknownFormatError(f"{path}: not a sequence this project reads (looked for: {looked_for})")


# Options some reader takes, by kind of value; open_sequence checks them before any reader runs.
_POSITIVE_NUMBERS = ("rate_hz", "max_time_gap_s")
_TEXTS = ("split", "image_topic", "camera_info_topic", "odometry_topic", "ground_truth_topic")
_FOLDERS = ("image_dir",)


INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height")
INTRINSICS_FORM = "six comma-separated numbers fx,fy,cx,cy,width,height (e.g. 585,585,320,240,640,480)"


def _intrinsics_text(text: str) -> list:
    """``"585,585,320,240,640,480"`` -> its six numbers (checked by ``_intrinsics`` afterwards)."""
    parts = [p.strip() for p in text.strip().strip("[]()").split(",")]
    values = []
    for key, part in zip(INTRINSICS_KEYS, parts, strict=False):
        try:
            values.append(float(part))
        except ValueError:
            raise ValueError(f"expected {INTRINSICS_FORM}, got {text!r} ({key} = {part!r} is not a number)") from None
    if len(parts) != len(INTRINSICS_KEYS):
        raise ValueError(f"expected {INTRINSICS_FORM}, got {len(parts)} values in {text!r}")
    return [int(v) if k in ("width", "height") and v == int(v) else v for k, v in zip(INTRINSICS_KEYS, values,
                                                                                       strict=True)]


def _intrinsics(value: dict) -> Intrinsics:
    rules = {"fx": (float, 0, True), "fy": (float, 0, True), "cx": (float, None, False),
             "cy": (float, None, False), "width": (int, 1, False), "height": (int, 1, False)}
    if set(value) != set(rules):
        raise ValueError(f"expected the keys {', '.join(rules)}, got {', '.join(map(str, value)) or 'none'}")
    out = {}
    for k, (kind, lo, lo_open) in rules.items():
        try:
            out[k] = checked_number(value[k], kind, lo=lo, lo_open=lo_open)
        except ValueError as exc:
            raise ValueError(f"{k}: {exc}") from None
    return Intrinsics(**out)


def _odometry_noise(value: dict) -> OdometryNoise:
    known = [f.name for f in dataclasses.fields(OdometryNoise)]
    unknown = sorted(set(map(str, value)) - set(known))
    if unknown:
        raise ValueError(f"no field {', '.join(unknown)} (it has: {', '.join(known)})")
    alphas = {}
    for k, v in value.items():
        try:
            alphas[k] = checked_number(v, float, lo=0)
        except ValueError as exc:
            raise ValueError(f"{k}: {exc}") from None
    return OdometryNoise(**alphas)


def _check_option(name: str, value):
    """A reader option's value checked (and converted: dicts to Intrinsics / OdometryNoise); ValueError
    saying what was expected otherwise."""
    if name in _POSITIVE_NUMBERS:
        return checked_number(value, float, lo=0, lo_open=True)
    if name == "odometry_seed":
        return checked_number(value, int, lo=0)
    if name in _TEXTS:
        if value is not None and not isinstance(value, str):
            raise ValueError(f"expected a {'split name' if name == 'split' else 'topic name'}, got {value!r}")
        return value
    if name in _FOLDERS and value is not None:
        if not isinstance(value, str | os.PathLike) or not str(value):
            raise ValueError(f"expected a folder path, got {value!r}")
        return value
    if name == "intrinsics":
        if isinstance(value, str):  # the string form of a spec: intrinsics=fx,fy,cx,cy,width,height
            value = _intrinsics_text(value)
        if isinstance(value, list | tuple):
            if len(value) != len(INTRINSICS_KEYS):
                raise ValueError(f"expected {INTRINSICS_FORM}, got {len(value)} values {list(value)!r}")
            value = dict(zip(INTRINSICS_KEYS, value, strict=True))
        if isinstance(value, dict):
            return _intrinsics(value)
        if value is not None and not isinstance(value, Intrinsics):
            raise ValueError(f"expected {INTRINSICS_FORM} or {{fx, fy, cx, cy, width, height}}, got {value!r}")
    if name == "odometry_noise":
        if isinstance(value, dict):
            return _odometry_noise(value)
        if value is not None and not isinstance(value, OdometryNoise):
            raise ValueError(f"expected None or {{alpha1, alpha2, alpha3, alpha4}}, got {value!r}")
    if name == "T_base_cam" and value is not None:
        try:
            T = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            T = None
        if T is None or T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"expected a 4x4 matrix (a list of 4 rows of 4 numbers), got {value!r}")
        return T
    return value


def open_sequence(path: str | Path, **options) -> Sequence:
    """Open ``path`` with the reader its content calls for (see the module doc)."""
    path = Path(path)
    fmt = detect_format(path)
    reader = next(cls for name, _, cls, _ in READERS if name == fmt)
    accepted = [p for p in inspect.signature(reader.__init__).parameters if p not in ("self", "path")]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise OptionError(f"{path}: the {fmt} reader takes no option {', '.join(unknown)} "
                          f"(it takes: {', '.join(accepted) or 'none'})")
    checked = {}
    for key, value in options.items():
        try:
            checked[key] = _check_option(key, value)
        except ValueError as exc:
            raise OptionError(f"{path}: option {key}: {exc}") from None
    return reader(path, **checked)


def _intrinsics_or_none(seq: Sequence) -> dict | None:
    """The calibration as a dict, or None for a sequence that has none (VaPoR, Ambiguous without camera.yaml)."""
    try:
        return seq.intrinsics.to_dict()
    except MissingDataError:
        return None


def odometry_gap_rows(seq: Sequence) -> list[dict]:
    """The sequence's odometry gaps as rows for ``reloc info``: frames and seconds (first, last) and duration."""
    stamps = seq.timestamps_N
    rows = []
    for a, b in seq.odometry_gaps:
        # The gap lasts from the last frame that had odometry (a - 1) to the last frame without it (b).
        rows.append({"frames": [int(a), int(b)], "seconds": [round(float(stamps[a]), 3), round(float(stamps[b]), 3)],
                     "duration_s": round(float(stamps[b] - stamps[max(a - 1, 0)]), 3)})
    return rows


def summarize(seq: Sequence) -> dict:
    """Facts about a sequence for ``reloc info``: format, size, timing, calibration, ground truth, odometry
    gaps, trajectory, extras. Trajectory figures use the frames that have ground truth (None without any)."""
    has_gt = seq.has_ground_truth_N
    poses = seq.poses_N44[has_gt]
    stamps = seq.timestamps_N
    dt = np.diff(stamps)
    extras = seq.info()
    return {
        "name": seq.name,
        "format": seq.format,
        "frames": len(seq),
        "duration_s": float(stamps[-1] - stamps[0]) if len(stamps) else 0.0,
        "rate_hz": float(1.0 / np.median(dt)) if len(dt) and np.median(dt) > 0 else None,
        "intrinsics": _intrinsics_or_none(seq),
        "ground_truth": ground_truth_summary(seq),
        "odometry_gaps": extras.pop("odometry_gaps", None) or odometry_gap_rows(seq),
        "trajectory_length_m": trajectory_length_m(poses) if len(poses) else None,
        "extent_m": np.round(np.ptp(poses[:, :3, 3], axis=0), 3).tolist() if len(poses) else None,
        **{k: v for k, v in extras.items() if k not in ("name", "format", "ground_truth")},
    }
