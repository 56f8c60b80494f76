"""nerfstudio / instant-ngp ``transforms.json``: posed images as the NeRF and Gaussian-splatting tools take them.

Which path is read (``is_nerfstudio``): a folder holding ``transforms.json``, or a ``transforms*.json`` file itself
(instant-ngp's ``transforms_train.json`` and the like: open them by their path).

From the format's definition (nerfstudio's ``transforms.json``, of which instant-ngp's is the older form):

- ``frames``: a list; each entry has ``file_path`` (relative to the json's folder) and ``transform_matrix``, the 4x4
  camera-to-world pose in OpenGL/Blender camera axes (x right, y up, z backwards). This reader converts it to the
  project's OpenCV axes (x right, y down, z forward): ``T_world_cam = T_world_cam_gl @ diag(1, -1, -1, 1)``.
- Intrinsics: ``fl_x``, ``fl_y``, ``cx``, ``cy`` (pixels), ``w``, ``h`` at the top level, or on each frame (a
  frame's own value wins). instant-ngp may give ``camera_angle_x`` (radians, horizontal field of view) instead of
  ``fl_x``: ``fl_x = 0.5 w / tan(camera_angle_x / 2)`` (likewise ``camera_angle_y`` for ``fl_y``); without ``fl_y``
  it is ``fl_x``, without ``cx`` / ``cy`` the image centre (``w / 2``, ``h / 2``); without ``w`` / ``h`` (the Blender
  scenes) the size of the first frame's image. Pixel centres sit at +0.5 (nerfstudio and instant-ngp cast rays
  through ``pixel + 0.5``); the project's (OpenCV's) at +0, so ``cx`` and ``cy`` come out 0.5 smaller.
- ``camera_model``: absent (instant-ngp), ``OPENCV``, ``PINHOLE``, ``SIMPLE_PINHOLE``, ``SIMPLE_RADIAL`` or
  ``RADIAL``; its distortion (``k1``, ``k2``, ``k3``, ``k4``, ``p1``, ``p2``) is reported by ``info()`` and not undone:
  images are used as they are. Other models (``OPENCV_FISHEYE``, ``EQUIRECTANGULAR``, ...) are a ``FormatError``.
- ``applied_transform`` (nerfstudio, 3x4): the transform nerfstudio applied to the original (COLMAP) poses. It is
  reported by ``info()``, not undone: the poses are those of the file, in nerfstudio's world.

Choices of this reader:

- Frames keep the file's order (the format has no timestamps): frame ``i`` is stamped ``i / rate_hz`` (30 Hz unless
  told). No odometry: increments of consecutive ground-truth poses plus noise.
- ``file_path`` without an extension that names no file (instant-ngp's ``./train/r_0``) gets ``.png``, then ``.jpg``.
- One image size per sequence: a frame whose own ``w`` / ``h`` differ from the first frame's is a ``FormatError``
  naming the frame. Per-frame focal lengths and principal points of that size are kept: ``frame.intrinsics`` is the
  frame's own, ``seq.intrinsics`` the first frame's.
- ``mask_path``, ``depth_file_path`` and the other keys of the format are not read.
"""

from __future__ import annotations

import json
import math
import numbers
from pathlib import Path

import numpy as np

from ._common import DEFAULT_ODOMETRY_NOISE, PosedImage, PosedImageSequence, image_size, read_text
from .base import Frame, Intrinsics
from .errors import FormatError, MissingDataError
from .geometry import check_pose
from .odometry import OdometryNoise

TRANSFORMS = "transforms.json"
IMAGE_EXTS = (".png", ".jpg")  # tried in this order for a file_path without an extension
# OpenGL/Blender camera axes (x right, y up, z back) -> OpenCV's (x right, y down, z forward): flip y and z.
GL_TO_CV_44 = np.diag([1.0, -1.0, -1.0, 1.0])
# nerfstudio's and instant-ngp's pixel centres sit at +0.5 (the top-left pixel's centre is (0.5, 0.5)); ours at +0.
PIXEL_CENTRE_OFFSET = 0.5
CAMERA_MODELS = (None, "OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def transforms_file(path: Path) -> Path | None:
    """The json a path names: ``path`` when it is a ``transforms*.json`` file, else ``path/transforms.json``."""
    if path.is_file():
        return path if path.suffix == ".json" and path.name.startswith("transforms") else None
    return path / TRANSFORMS if path.is_dir() and (path / TRANSFORMS).is_file() else None


def is_nerfstudio(path: Path) -> bool:
    return transforms_file(path) is not None


def _load_json(path: Path) -> dict:
    try:
        doc = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"not valid JSON ({exc.msg})", line=exc.lineno) from None
    if not isinstance(doc, dict):
        raise FormatError(path, f"expected a JSON object at the top, got {type(doc).__name__}")
    return doc


def _number(value, path: Path, field: str, *, positive: bool = False, below: float | None = None) -> float:
    """A JSON number (not text, not a boolean), finite, > 0 with ``positive``, < ``below`` if given."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (not positive or value > 0) and (below is None or value < below)
    if not ok:
        expected = "a positive number" if positive else "a number"
        raise FormatError(path, f"expected {expected}{f' below {below:g}' if below else ''}, got {value!r}",
                          field=field)
    return float(value)


def _matrix(value, path: Path, field: str, shape: tuple[int, int]) -> np.ndarray:
    rows_ok = isinstance(value, list) and len(value) == shape[0] and all(
        isinstance(r, list) and len(r) == shape[1] for r in value)
    if not rows_ok or not all(isinstance(v, numbers.Real) and not isinstance(v, bool) for r in value for v in r):
        raise FormatError(path, f"expected a {shape[0]}x{shape[1]} matrix (a list of {shape[0]} rows of {shape[1]} "
                          f"numbers), got {json.dumps(value)[:80]}", field=field)
    return np.array(value, dtype=float)


class _Keys:
    """A frame's value for a key: its own, else the file's top-level one; and the field it came from."""

    def __init__(self, doc: dict, entry: dict, index: int):
        self.doc, self.entry, self.index = doc, entry, index

    def field(self, key: str) -> str:
        return f"frames[{self.index}].{key}" if key in self.entry else key

    def get(self, key: str):
        return self.entry.get(key, self.doc.get(key))

    def __contains__(self, key: str) -> bool:
        return key in self.entry or key in self.doc


def _intrinsics(keys: _Keys, path: Path, size: tuple[int, int]) -> Intrinsics:
    """One frame's calibration; ``size`` (width, height) serves where the file gives none."""
    model = keys.get("camera_model")
    if model not in CAMERA_MODELS:
        raise FormatError(path, f"camera model {model!r} is not supported (this reader takes "
                          f"{', '.join(m for m in CAMERA_MODELS if m)} or none)", field=keys.field("camera_model"))
    if ("w" in keys) != ("h" in keys):
        given, missing = ("w", "h") if "w" in keys else ("h", "w")
        raise FormatError(path, f"gives {given} but not {missing}: expected both or neither",
                          field=f"frames[{keys.index}].{missing}" if given in keys.entry else missing)
    if "w" in keys:
        w, h = (_number(keys.get(k), path, keys.field(k), positive=True) for k in ("w", "h"))
        if not (w.is_integer() and h.is_integer()):
            raise FormatError(path, f"expected a whole number of pixels, got {w:g}x{h:g}", field=keys.field("w"))
        w, h = int(w), int(h)
    else:
        w, h = size
    if "fl_x" in keys:
        fx = _number(keys.get("fl_x"), path, keys.field("fl_x"), positive=True)
    elif "camera_angle_x" in keys:
        angle = _number(keys.get("camera_angle_x"), path, keys.field("camera_angle_x"), positive=True, below=math.pi)
        fx = 0.5 * w / math.tan(0.5 * angle)  # instant-ngp: horizontal field of view (radians) -> focal length
    else:
        raise FormatError(path, "no focal length: expected fl_x (or instant-ngp's camera_angle_x), at the top "
                          "level or on the frame", field=f"frames[{keys.index}].fl_x")
    if "fl_y" in keys:
        fy = _number(keys.get("fl_y"), path, keys.field("fl_y"), positive=True)
    elif "camera_angle_y" in keys:
        angle = _number(keys.get("camera_angle_y"), path, keys.field("camera_angle_y"), positive=True, below=math.pi)
        fy = 0.5 * h / math.tan(0.5 * angle)
    else:
        fy = fx
    cx = _number(keys.get("cx"), path, keys.field("cx")) if "cx" in keys else w / 2
    cy = _number(keys.get("cy"), path, keys.field("cy")) if "cy" in keys else h / 2
    # The file's principal point counts from the top-left pixel's corner, OpenCV's from that pixel's centre.
    return Intrinsics(fx, fy, cx - PIXEL_CENTRE_OFFSET, cy - PIXEL_CENTRE_OFFSET, w, h)


def _image_path(folder: Path, file_path: str, json_path: Path, index: int) -> Path:
    path = folder / file_path
    if path.is_file():
        return path
    tried = [path] if path.suffix else [path, *(path.with_name(path.name + ext) for ext in IMAGE_EXTS)]
    found = next((p for p in tried[1:] if p.is_file()), None)
    if found is None:
        also = f" (nor {', '.join(p.name for p in tried[1:])})" if len(tried) > 1 else ""
        raise MissingDataError(f"{path}: image file is missing{also} (frames[{index}].file_path in {json_path})")
    return found


def read_transforms(path: Path) -> tuple[list[PosedImage], list[Intrinsics], dict]:
    """The frames of a ``transforms.json`` in file order, each frame's calibration, and what ``info()`` reports."""
    doc = _load_json(path)
    entries = doc.get("frames")
    if not isinstance(entries, list) or not entries:
        got = "no such key" if "frames" not in doc else f"{type(entries).__name__} {json.dumps(entries)[:40]}"
        raise FormatError(path, f"expected a non-empty list of frames, got {got}", field="frames")
    frames: list[PosedImage] = []
    calibrations: list[Intrinsics] = []
    size = (0, 0)
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise FormatError(path, f"expected an object, got {json.dumps(entry)[:40]}", field=f"frames[{i}]")
        for key in ("file_path", "transform_matrix"):
            if key not in entry:
                raise FormatError(path, f"frame has no {key}", field=f"frames[{i}].{key}")
        file_path = entry["file_path"]
        if not isinstance(file_path, str) or not file_path:
            raise FormatError(path, f"expected a relative image path, got {file_path!r}",
                              field=f"frames[{i}].file_path")
        image = _image_path(path.parent, file_path, path, i)
        field = f"frames[{i}].transform_matrix"
        T_world_gl = check_pose(_matrix(entry["transform_matrix"], path, field, (4, 4)), path, field=field)
        keys = _Keys(doc, entry, i)
        if calibrations:
            size = (calibrations[0].width, calibrations[0].height)
        elif "w" not in keys:
            size = image_size(image)  # the Blender scenes give no size: the first image's is every frame's
        calibration = _intrinsics(keys, path, size)
        if calibrations and (calibration.width, calibration.height) != size:
            raise FormatError(path, f"frame {i} ({file_path!r}) is {calibration.width}x{calibration.height}, but the "
                              f"first frame is {size[0]}x{size[1]}; this reader takes one image size",
                              field=keys.field("w"))
        # OpenGL/Blender camera axes (x right, y up, z back) -> OpenCV's (x right, y down, z forward).
        frames.append(PosedImage(image, T_world_gl @ GL_TO_CV_44, path.stem))
        calibrations.append(calibration)
    first_keys = _Keys(doc, entries[0], 0)
    distortion = {k: _number(first_keys.get(k), path, first_keys.field(k)) for k in DISTORTION_KEYS
                  if k in first_keys and first_keys.get(k) != 0}
    info = {"transforms": str(path), "camera_model": first_keys.get("camera_model") or "none given (pinhole)",
            "distortion": distortion or "none",
            **({"undistortion": "none: images are used as they are"} if distortion else {})}
    if "applied_transform" in doc:
        info["applied_transform"] = _matrix(doc["applied_transform"], path, "applied_transform", (3, 4)).tolist()
        info["applied_transform_note"] = ("nerfstudio's transform of the original poses; the poses are the file's, "
                                          "in the transformed world (not undone)")
    return frames, calibrations, info


class NerfstudioSequence(PosedImageSequence):
    """A nerfstudio / instant-ngp ``transforms.json`` (its folder, or the file); see the module doc."""

    format = "nerfstudio"

    def __init__(self, path: str | Path, *, rate_hz: float = 30.0,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        json_path = transforms_file(path)
        if json_path is None:
            raise MissingDataError(f"{path}: no {TRANSFORMS} (nor is it a transforms*.json file)")
        frames, calibrations, info = read_transforms(json_path)
        self._calibrations = calibrations
        distinct = len(set(calibrations))
        source = (f"{json_path} (principal point moved by -0.5 px to OpenCV's pixel centres)" if distinct == 1 else
                  f"{json_path}, per frame: {distinct} calibrations (seq.intrinsics is the first frame's, "
                  "frame.intrinsics each frame's own; principal points moved by -0.5 px to OpenCV's pixel centres)")
        name = json_path.parent.name if json_path.name == TRANSFORMS else f"{json_path.parent.name}/{json_path.stem}"
        super().__init__(frames, name=name, format=self.format, intrinsics=calibrations[0], rate_hz=rate_hz,
                         odometry_noise=odometry_noise, odometry_seed=odometry_seed,
                         info={"root": str(json_path.parent), "intrinsics_source": source, **info})

    def _load(self, i: int) -> Frame:
        frame = super()._load(i)
        frame.intrinsics = self._calibrations[i]  # the same size as seq.intrinsics, which checked the image
        return frame

    def info(self) -> dict:
        return {**super().info(), "timestamps": f"none in transforms.json: frame index / {self.rate_hz:g} Hz"}
