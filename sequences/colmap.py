"""COLMAP sparse models (``cameras`` + ``images``, text or binary), the maps most SfM pipelines produce.

Which folder is read (``is_colmap`` / ``model_folder``): the path itself when it holds ``cameras.bin`` and
``images.bin`` or ``cameras.txt`` and ``images.txt`` (binary first when both pairs are there), else its
``sparse/0/``, else its ``sparse/``. So a COLMAP project folder (``images/`` + ``sparse/0/``), ``sparse/0`` itself or
any exported model folder opens. Other models beside ``sparse/0`` (``sparse/1``, ...) are listed by ``info()``, not
read; open one of them by its path. ``points3D`` is never read.

From COLMAP's definition of the files:

- ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]``; ``cameras.bin``: uint64 count, then per camera int32
  id, int32 model id, uint64 width, uint64 height, float64 params (as many as the model has). Little-endian.
- ``images.txt``: two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` then its 2D points
  (``X Y POINT3D_ID`` triples, possibly an empty line); ``images.bin``: uint64 count, then per image int32 id,
  4 float64 qvec, 3 float64 tvec, int32 camera id, the NUL-terminated name, uint64 number of 2D points and that
  many (float64 x, float64 y, int64 point id). Lines starting with ``#`` are comments.
- The quaternion (w first) and translation are world-to-camera: ``T_cam_world = [R(q) | t]``; this reader
  returns ``T_world_cam = inv(T_cam_world)``. COLMAP's camera axes are OpenCV's (x right, y down, z forward).
- Pixel coordinates put the centre of the top-left pixel at (0.5, 0.5); the project (OpenCV) puts it at (0, 0), so
  ``cx`` and ``cy`` come out 0.5 smaller than the file's.
- Camera models read: ``SIMPLE_PINHOLE`` (f cx cy), ``PINHOLE`` (fx fy cx cy), ``SIMPLE_RADIAL`` (f cx cy k),
  ``RADIAL`` (f cx cy k1 k2), ``OPENCV`` (fx fy cx cy k1 k2 p1 p2). The distortion is reported by ``info()`` and not
  undone: images are used as they are (undistort the model with ``colmap image_undistorter`` for exact pinholes).
  Any other model (fisheye, FOV, ...) is a ``FormatError`` naming the file and the camera.

Choices of this reader:

- Images: ``NAME`` is a path relative to the image folder, ``image_dir=`` (relative to the path opened, or
  absolute); by default the nearest ``images/`` at or above the model folder, at most two levels up (from
  ``<project>/sparse/0`` that is ``<project>/images``). Every listed image must exist.
- One calibration per sequence: ``intrinsics`` is the camera of the first frame; an image whose camera differs from it
  (another model, size or parameters, beyond 1e-9 relative) is a ``FormatError`` naming the image and both cameras.
  Cameras no image uses are ignored.
- Frames are ordered by ``NAME`` (sorted as text); the model has no timestamps: frame ``i`` is stamped
  ``i / rate_hz`` (30 Hz unless told). No odometry: increments of consecutive ground-truth poses plus noise,
  starting afresh where the first folder of ``NAME`` changes (``cam0/...`` then ``cam1/...``).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from ._common import (
    DEFAULT_ODOMETRY_NOISE,
    OptionError,
    PosedImage,
    PosedImageSequence,
    _read_bytes,
    parse_floats,
    read_text,
)
from .base import Intrinsics
from .errors import FormatError, MissingDataError
from .geometry import T_from_quat_wxyz, check_quat, invert_T
from .odometry import OdometryNoise

MODEL_FILES = {"binary": ("cameras.bin", "images.bin"), "text": ("cameras.txt", "images.txt")}
IMAGE_DIR = "images"
QUAT_NORM_TOL = 1e-3  # |norm - 1| up to this is rounding (normalised); beyond, a broken row
SAME_CALIBRATION_RTOL = 1e-9  # cameras whose parameters agree this closely are one calibration
# COLMAP's pixel centres sit at +0.5 (the top-left pixel's centre is (0.5, 0.5)); OpenCV's, and ours, at +0.
PIXEL_CENTRE_OFFSET = 0.5

# The camera models read, by name: (model id in the binary files, parameter names in file order).
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
}
# COLMAP's other model ids, only to name them in errors.
OTHER_MODELS = {5: "OPENCV_FISHEYE", 6: "FULL_OPENCV", 7: "FOV", 8: "SIMPLE_RADIAL_FISHEYE", 9: "RADIAL_FISHEYE",
                10: "THIN_PRISM_FISHEYE"}
MODEL_BY_ID = {model_id: name for name, (model_id, _) in CAMERA_MODELS.items()}
IMAGE_COLUMNS = "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
CAMERA_COLUMNS = "CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"


@dataclass(frozen=True)
class ColmapCamera:
    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]  # as the file gives them (COLMAP's pixel convention)

    @property
    def values(self) -> dict[str, float]:
        return dict(zip(CAMERA_MODELS[self.model][1], self.params, strict=True))

    def intrinsics(self) -> Intrinsics:
        v = self.values
        fx, fy = (v["f"], v["f"]) if "f" in v else (v["fx"], v["fy"])
        # COLMAP's principal point counts from the top-left pixel's corner, OpenCV's from that pixel's centre.
        return Intrinsics(fx, fy, v["cx"] - PIXEL_CENTRE_OFFSET, v["cy"] - PIXEL_CENTRE_OFFSET,
                          self.width, self.height)

    def distortion(self) -> dict[str, float]:
        return {k: v for k, v in self.values.items() if k not in ("f", "fx", "fy", "cx", "cy")}

    def same_calibration(self, other: ColmapCamera) -> bool:
        return ((self.model, self.width, self.height) == (other.model, other.width, other.height)
                and np.allclose(self.params, other.params, rtol=SAME_CALIBRATION_RTOL, atol=0.0))

    def describe(self) -> str:
        values = " ".join(f"{k} {v:g}" for k, v in self.values.items())
        return f"camera {self.camera_id}: {self.model} {self.width}x{self.height}, {values}"


@dataclass
class ColmapImage:
    image_id: int
    q_cw_wxyz: np.ndarray  # world-to-camera rotation, w first (unit)
    t_cw: np.ndarray  # world-to-camera translation
    camera_id: int
    name: str
    line: int | None  # where it is in images.txt (None for images.bin)

    @property
    def T_world_cam(self) -> np.ndarray:
        # COLMAP stores world-to-camera (T_cam_world = [R(q) | t], q w first); we keep camera-to-world.
        return invert_T(T_from_quat_wxyz(self.q_cw_wxyz, self.t_cw))


# ---- where the model and the images are --------------------------------------------------------------------
def model_kind(folder: Path) -> str | None:
    """"binary" or "text" when ``folder`` holds that pair of model files (binary first), else None."""
    for kind, files in MODEL_FILES.items():
        if all((folder / f).is_file() for f in files):
            return kind
    return None


def model_folder(path: Path) -> Path | None:
    """The folder holding the model: ``path`` itself, its ``sparse/0`` or its ``sparse`` (in that order)."""
    if not path.is_dir():
        return None
    return next((f for f in (path, path / "sparse" / "0", path / "sparse") if model_kind(f)), None)


def is_colmap(path: Path) -> bool:
    return model_folder(path) is not None


def default_image_dir(model: Path) -> Path | None:
    """The nearest ``images/`` at or above the model folder, at most two levels up (``sparse/0`` -> the project)."""
    return next((f / IMAGE_DIR for f in (model, model.parent, model.parent.parent) if (f / IMAGE_DIR).is_dir()),
                None)


def project_folder(model: Path) -> Path:
    """The COLMAP project a model belongs to: the folder above ``sparse/`` when it is one of its models."""
    if model.name == "sparse":
        return model.parent
    return model.parent.parent if model.parent.name == "sparse" else model


# ---- text files ---------------------------------------------------------------------------------------------
def _int(token: str, path: Path, line: int | None, field: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise FormatError(path, f"expected an integer, got {token!r}", line=line, field=field) from None


def _camera(camera_id: int, model: str, width: int, height: int, params: list[float], path: Path,
            line: int | None, field: str) -> ColmapCamera:
    """A camera checked: a model this reader takes, its number of parameters, positive focal lengths and size.
    ``field`` names the camera's entry in errors (``PARAMS`` on a text line, ``camera N`` in a binary file)."""
    if model not in CAMERA_MODELS:
        raise FormatError(path, f"camera {camera_id}: model {model} is not supported (this reader takes "
                          f"{', '.join(CAMERA_MODELS)})", line=line, field="MODEL" if line is not None else field)
    names = CAMERA_MODELS[model][1]
    if len(params) != len(names):
        raise FormatError(path, f"camera {camera_id}: a {model} camera has {len(names)} parameters "
                          f"({' '.join(names)}), got {len(params)}", line=line, field=field)
    focal = [p for p, name in zip(params, names, strict=True) if name in ("f", "fx", "fy")]
    if not np.all(np.isfinite(params)) or min(focal) <= 0:
        raise FormatError(path, f"camera {camera_id}: expected finite parameters and positive focal lengths, "
                          f"got {list(params)}", line=line, field=field)
    if width < 1 or height < 1:
        raise FormatError(path, f"camera {camera_id}: image size {width}x{height} is not positive", line=line,
                          field="WIDTH HEIGHT" if line is not None else field)
    return ColmapCamera(camera_id, model, width, height, tuple(float(p) for p in params))


def _add_camera(cameras: dict[int, ColmapCamera], camera: ColmapCamera, path: Path, line: int | None) -> None:
    if camera.camera_id in cameras:
        raise FormatError(path, f"camera {camera.camera_id} is defined twice", line=line, field="CAMERA_ID")
    cameras[camera.camera_id] = camera


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    cameras: dict[int, ColmapCamera] = {}
    for n, line in enumerate(read_text(path).splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if len(tokens) < 4:
            raise FormatError(path, f"expected '{CAMERA_COLUMNS}', got {len(tokens)} values", line=n)
        camera_id = _int(tokens[0], path, n, "CAMERA_ID")
        width, height = _int(tokens[2], path, n, "WIDTH"), _int(tokens[3], path, n, "HEIGHT")
        params = parse_floats(tokens[4:], path, n)
        _add_camera(cameras, _camera(camera_id, tokens[1], width, height, params, path, n, "PARAMS"), path, n)
    return cameras


def read_images_text(path: Path) -> list[ColmapImage]:
    lines = read_text(path).splitlines()
    images, k = [], 0
    while k < len(lines):
        n, line = k + 1, lines[k]
        k += 1
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = line.split(maxsplit=9)  # NAME is the rest of the line: it may hold spaces
        if len(tokens) != 10:
            raise FormatError(path, f"expected '{IMAGE_COLUMNS}' (10 fields), got {len(tokens)}", line=n)
        # The line after an image line is its 2D points, whatever it holds (an empty line when there are none).
        points = lines[k].split() if k < len(lines) else []
        k += 1
        if len(points) % 3:
            raise FormatError(path, f"expected the 2D points of the image on line {n} (X Y POINT3D_ID triples), "
                              f"got {len(points)} values", line=n + 1, field="POINTS2D")
        values = parse_floats(tokens[1:8], path, n)
        q = check_quat(values[:4], path, line=n, field="QW QX QY QZ", tol=QUAT_NORM_TOL)
        t = np.array(values[4:7])
        if not np.all(np.isfinite(t)):
            raise FormatError(path, "translation contains NaN or inf", line=n, field="TX TY TZ")
        images.append(ColmapImage(_int(tokens[0], path, n, "IMAGE_ID"), q, t, _int(tokens[8], path, n, "CAMERA_ID"),
                                  tokens[9].strip(), n))
    return images


# ---- binary files -------------------------------------------------------------------------------------------
# Written by hand with struct rather than through pycolmap: it is a heavy compiled dependency for two small files.
class _Cursor:
    """Reads a binary model file front to back; a FormatError names the file and what it was reading."""

    def __init__(self, path: Path, what: str):
        self.path, self.data, self.pos = path, _read_bytes(path, what).tobytes(), 0

    def take(self, fmt: str, field: str) -> tuple:
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise FormatError(self.path, f"file ends at byte {len(self.data)}, {self.pos + size - len(self.data)} "
                              f"bytes short of the {size} expected", field=field)
        values = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return values

    def name(self, field: str) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise FormatError(self.path, "file ends inside a name (no terminating NUL byte)", field=field)
        raw, self.pos = self.data[self.pos:end], end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise FormatError(self.path, f"name {raw[:40]!r} is not UTF-8 text", field=field) from None

    def finish(self) -> None:
        if self.pos != len(self.data):
            raise FormatError(self.path, f"{len(self.data) - self.pos} bytes after the last entry the header "
                              "count announces", field="count")


def read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    cur = _Cursor(path, "COLMAP cameras")
    cameras: dict[int, ColmapCamera] = {}
    (count,) = cur.take("<Q", "count")
    for _ in range(count):
        camera_id, model_id, width, height = cur.take("<iiQQ", f"camera {len(cameras) + 1} of {count}")
        field = f"camera {camera_id}"
        if model_id not in MODEL_BY_ID:
            model = (f"model {OTHER_MODELS[model_id]} (model_id {model_id})" if model_id in OTHER_MODELS
                     else f"model_id {model_id} (no COLMAP camera model has it)")
            raise FormatError(path, f"camera {camera_id}: {model} is not supported (this reader takes "
                              f"{', '.join(CAMERA_MODELS)})", field=f"{field} model_id")
        model = MODEL_BY_ID[model_id]
        params = list(cur.take(f"<{len(CAMERA_MODELS[model][1])}d", f"{field} params"))
        _add_camera(cameras, _camera(camera_id, model, width, height, params, path, None, field), path, None)
    cur.finish()
    return cameras


def read_images_binary(path: Path) -> list[ColmapImage]:
    cur = _Cursor(path, "COLMAP images")
    images = []
    (count,) = cur.take("<Q", "count")
    for k in range(count):
        image_id, qw, qx, qy, qz, tx, ty, tz, camera_id = cur.take("<i7di", f"image {k + 1} of {count}")
        field = f"image {image_id}"
        name = cur.name(f"{field} name")
        (n_points,) = cur.take("<Q", f"{field} num_points2D")
        cur.take(f"<{24 * n_points}x", f"{field} points2D")  # (x, y, point3D_id) triples, not needed here
        q = check_quat([qw, qx, qy, qz], path, field=f"{field} qvec", tol=QUAT_NORM_TOL)
        t = np.array([tx, ty, tz])
        if not np.all(np.isfinite(t)):
            raise FormatError(path, "translation contains NaN or inf", field=f"{field} tvec")
        images.append(ColmapImage(image_id, q, t, camera_id, name, None))
    cur.finish()
    return images


# ---- the sequence -------------------------------------------------------------------------------------------
def _image_root(path: Path, model: Path, image_dir) -> Path:
    if image_dir is None:
        found = default_image_dir(model)
        if found is None:
            tried = ", ".join(str(f / IMAGE_DIR) for f in (model, model.parent, model.parent.parent))
            raise MissingDataError(f"{path}: no image folder for the COLMAP model (looked for {tried}; "
                                   "pass image_dir=)")
        return found
    if not isinstance(image_dir, str | os.PathLike) or not str(image_dir):
        raise OptionError(f"{path}: option image_dir: expected a folder path, got {image_dir!r}")
    root = Path(image_dir) if Path(image_dir).is_absolute() else path / image_dir
    if not root.is_dir():
        raise MissingDataError(f"{root}: image folder is missing (option image_dir={str(image_dir)!r})")
    return root


def _check_cameras(images: list[ColmapImage], cameras: dict[int, ColmapCamera], path: Path) -> ColmapCamera:
    """The first frame's camera, after checking that every image's camera exists and has the same calibration."""
    first = None
    for im in images:
        where = {"line": im.line, "field": "CAMERA_ID" if im.line is not None else f"image {im.image_id} camera_id"}
        camera = cameras.get(im.camera_id)
        if camera is None:
            raise FormatError(path, f"image {im.name!r} uses camera {im.camera_id}, which the cameras file does "
                              f"not define (it has: {', '.join(map(str, sorted(cameras))) or 'none'})", **where)
        if first is None:
            first = camera
        elif not camera.same_calibration(first):
            raise FormatError(path, f"image {im.name!r} uses {camera.describe()}, unlike the first image "
                              f"{images[0].name!r} ({first.describe()}); this reader takes one calibration "
                              "per sequence", **where)
    assert first is not None
    return first


class ColmapSequence(PosedImageSequence):
    """A COLMAP sparse model (see the module doc for which folder is read, and ``image_dir``)."""

    format = "colmap"

    def __init__(self, path: str | Path, *, image_dir: str | Path | None = None, rate_hz: float = 30.0,
                 odometry_noise: OdometryNoise | None = DEFAULT_ODOMETRY_NOISE, odometry_seed: int = 0):
        path = Path(path)
        model = model_folder(path)
        if model is None:
            raise MissingDataError(f"{path}: no COLMAP model (cameras + images, .bin or .txt) in it, in sparse/0 "
                                   "or in sparse")
        kind = model_kind(model)
        cameras_path, images_path = (model / f for f in MODEL_FILES[kind])
        read_cameras, read_images = ((read_cameras_binary, read_images_binary) if kind == "binary"
                                     else (read_cameras_text, read_images_text))
        cameras, images = read_cameras(cameras_path), read_images(images_path)
        if not images:
            raise FormatError(images_path, "lists no images")
        images.sort(key=lambda im: im.name)
        for a, b in zip(images[:-1], images[1:], strict=True):
            if a.name == b.name:
                raise FormatError(images_path, f"image name {a.name!r} is listed twice (image ids {a.image_id} "
                                  f"and {b.image_id})", line=b.line, field="NAME")
        camera = _check_cameras(images, cameras, images_path)
        root = _image_root(path, model, image_dir)
        frames = []
        for im in images:
            image_path = root / im.name
            if not image_path.is_file():
                raise MissingDataError(f"{image_path}: image file is missing (NAME of image {im.image_id} in "
                                       f"{images_path}{'' if im.line is None else f':{im.line}'})")
            parts = PurePosixPath(im.name).parts
            frames.append(PosedImage(image_path, im.T_world_cam, parts[0] if len(parts) > 1 else "."))
        distortion = camera.distortion()
        others = sorted(str(p) for p in (model.parent.iterdir() if model.parent.name == "sparse" else [])
                        if p != model and p.is_dir() and model_kind(p))
        super().__init__(frames, name=project_folder(model).name, format=self.format, intrinsics=camera.intrinsics(),
                         rate_hz=rate_hz, odometry_noise=odometry_noise, odometry_seed=odometry_seed,
                         info={"model": str(model), "model_format": kind, "image_dir": str(root),
                               "intrinsics_source": f"{cameras_path} ({camera.describe()}; principal point "
                                                    "moved by -0.5 px to OpenCV's pixel centres)",
                               "distortion": {"model": camera.model, **distortion} if distortion else "none",
                               **({"undistortion": "none: images are used as they are"} if distortion else {}),
                               "cameras_in_model": len(cameras), "points3D": "not read",
                               **({"other_models": others} if others else {})})

    def info(self) -> dict:
        return {**super().info(), "timestamps": f"none in a COLMAP model: frame index / {self.rate_hz:g} Hz"}
