"""What the dataset readers share: image decoding, text parsing, and frames built from posed images.

The public datasets ship images and ground-truth poses but no odometry and no timestamps, so
``PosedImageSequence`` derives ``T_prev_cur`` from consecutive ground-truth poses through the noise
model of ``sequences.odometry`` and stamps frame ``i`` at ``i / rate_hz`` seconds.
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .base import Frame, Intrinsics, Sequence
from .errors import FormatError, MissingDataError, SequenceError
from .odometry import OdometryNoise, odometry_from_poses


class OptionError(SequenceError, ValueError):
    """A reader option has an unusable value (also a ValueError: it is the caller's mistake)."""


def _bound_words(x) -> str:
    """A bound as written: 2**63-1 rather than its 19 digits."""
    if isinstance(x, int) and x >= 2**32 and (x + 1) & x == 0:
        return f"2**{x.bit_length()}-1"
    return str(x)


def _range_words(kind: type, lo, hi, lo_open: bool) -> str:
    what = "an integer" if kind is int else "a number"
    lo, hi = (None if b is None else _bound_words(b) for b in (lo, hi))
    if lo is not None and hi is not None and not lo_open:
        return f"{what} in {lo}..{hi}" if kind is int else f"{what} in [{lo}, {hi}]"
    if lo is not None and hi is not None:
        return f"{what} in ({lo}, {hi}]"
    if lo is not None:
        return f"{what} {'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{what} <= {hi}"
    return what


def _parse_number(text: str, kind: type):
    """The number a text spells (an int kind also takes ``1e6``), else None."""
    try:
        return int(text.strip()) if kind is int else float(text.strip())
    except ValueError:
        pass
    try:
        number = float(text.strip())
    except ValueError:
        return None
    return int(number) if kind is int and number.is_integer() else None


def checked_number(value, kind: type = float, *, lo=None, hi=None, lo_open: bool = False):
    """``value`` (a number, or its text) as ``kind`` (int or float) in [lo, hi] (lo excluded with
    ``lo_open``); floats must be finite. Otherwise ValueError("expected ..., got ..."), for the caller to
    prefix with the flag or option it came from. Booleans are not numbers here.
    """
    expected = _range_words(kind, lo, hi, lo_open)
    number = _parse_number(value, kind) if isinstance(value, str) else value
    # numbers.Integral / Real also take numpy scalars; a bool is an Integral but never a number here.
    ok = isinstance(number, numbers.Real) and not isinstance(number, bool)
    if ok and kind is int:
        ok = isinstance(number, numbers.Integral)
        number = int(number) if ok else number
    if ok and kind is float:
        number = float(number)
        ok = math.isfinite(number)
    if ok:
        ok = ((lo is None or (number > lo if lo_open else number >= lo)) and (hi is None or number <= hi))
    if not ok:
        raise ValueError(f"expected {expected}, got {value!r}")
    return number


# The default noise of derived odometry; pass ``odometry_noise=None`` for exact increments.
DEFAULT_ODOMETRY_NOISE = OdometryNoise()


def _read_bytes(path: Path, what: str) -> np.ndarray:
    """A file's bytes as uint8; MissingDataError / FormatError name the file and what it should hold."""
    try:
        return np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise MissingDataError(f"{path}: {what} file is missing") from None
    except OSError as exc:
        raise FormatError(path, f"cannot read {what} ({exc.strerror or exc})") from None


def read_image_rgb(path: str | Path) -> np.ndarray:
    """Decode an image file to uint8 RGB (H, W, 3); MissingDataError / FormatError name the file."""
    path = Path(path)
    return decode_image_rgb(_read_bytes(path, "image"), path)


# PNG chunks on colour management, text and time. OpenCV ignores what they say, but libpng checks them and prints
# its complaints ("libpng warning: iCCP: known incorrect sRGB profile") to stderr, where Python cannot catch them;
# so they are dropped before decoding. The pixels are the same with or without them.
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IGNORED = {b"iCCP", b"sRGB", b"gAMA", b"cHRM", b"sBIT", b"tEXt", b"zTXt", b"iTXt", b"tIME", b"pHYs",
                b"bKGD", b"hIST", b"sPLT"}


def _without_png_metadata(buf: np.ndarray) -> np.ndarray:
    """``buf`` (encoded bytes) without the chunks of ``_PNG_IGNORED`` when it is a PNG; otherwise unchanged."""
    data = memoryview(np.ascontiguousarray(buf)).cast("B")
    if bytes(data[:8]) != _PNG_SIGNATURE:
        return buf
    kept, pos, dropped = [data[:8]], 8, False
    while pos + 12 <= len(data):
        end = pos + 12 + int.from_bytes(data[pos:pos + 4], "big")
        kind = bytes(data[pos + 4:pos + 8])
        if end > len(data):
            break  # truncated: left as it is for the decoder to judge
        if kind in _PNG_IGNORED:
            dropped = True
        else:
            kept.append(data[pos:end])
        pos = end
        if kind == b"IEND":
            break
    if not dropped:
        return buf
    kept.append(data[pos:])
    return np.frombuffer(b"".join(kept), dtype=np.uint8)


def imdecode_bgr(data: np.ndarray | bytes) -> np.ndarray | None:
    """OpenCV's colour decoding of encoded image bytes (BGR), without libpng's warnings; None if undecodable."""
    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray | memoryview) else data
    return cv2.imdecode(_without_png_metadata(buf), cv2.IMREAD_COLOR) if buf.size else None


def decode_image_rgb(data: np.ndarray | bytes, where: str | Path, *, field: str | None = None) -> np.ndarray:
    """Decode encoded image bytes (PNG, JPEG, ...) to uint8 RGB; ``where`` names the source in errors."""
    bgr = imdecode_bgr(data)
    if bgr is None:
        raise FormatError(where, "not a decodable image (empty, corrupt or unsupported encoding)", field=field)
    # OpenCV decodes to BGR channel order; the project's images are RGB.
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def encode_image(image_rgb: np.ndarray, ext: str, *, jpeg_quality: int = 95) -> bytes:
    """Encode a uint8 RGB image as ``.png`` (lossless) or ``.jpg``."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == ".jpg" else []
    # OpenCV encoders expect BGR channel order; ours is RGB.
    ok, buf = cv2.imencode(ext, cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image_rgb.shape} image as {ext}")
    return buf.tobytes()


# Depth PNGs as the Kinect datasets store them (7-Scenes): uint16 millimetres; 0 and 65535 mean "no measurement".
DEPTH_PNG_INVALID = (0, 65535)


def read_depth_png_m(path: str | Path, width: int, height: int) -> np.ndarray:
    """A 16-bit depth PNG in millimetres -> float32 (H, W) metres, 0 where there is no measurement.

    FormatError naming the file when it is not a single-channel 16-bit image of ``width`` x ``height``.
    """
    path = Path(path)
    data = _read_bytes(path, "depth image")
    raw = cv2.imdecode(_without_png_metadata(data), cv2.IMREAD_UNCHANGED) if data.size else None
    if raw is None:
        raise FormatError(path, "not a decodable depth image (empty, corrupt or unsupported encoding)")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise FormatError(path, f"expected a single-channel 16-bit depth image (millimetres), got {raw.dtype} "
                          f"with {channels} channel(s)")
    if raw.shape != (height, width):
        raise FormatError(path, f"depth image is {raw.shape[1]}x{raw.shape[0]} but its colour image is "
                          f"{width}x{height}")
    depth_m = raw.astype(np.float32) * np.float32(1e-3)  # millimetres -> metres
    depth_m[raw == DEPTH_PNG_INVALID[1]] = 0.0  # 0 mm is already 0 m
    return depth_m


def check_image(image: np.ndarray, intrinsics: Intrinsics, where: str | Path, *,
                field: str | None = None) -> np.ndarray:
    """The image must be uint8 RGB of the size the intrinsics describe."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise FormatError(where, f"expected a uint8 (H, W, 3) image, got {image.dtype} {image.shape}",
                          field=field)
    h, w = image.shape[:2]
    if (w, h) != (intrinsics.width, intrinsics.height):
        raise FormatError(where, f"image is {w}x{h} but the sequence's intrinsics are for "
                          f"{intrinsics.width}x{intrinsics.height}", field=field)
    return image


def parse_floats(tokens: list[str], path: Path, line: int) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        raise FormatError(path, f"expected numbers, got {' '.join(tokens)!r}", line=line) from None


def read_text(path: Path) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise MissingDataError(f"{path}: file is missing") from None
    except UnicodeDecodeError:
        raise FormatError(path, "not a text file") from None


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file (decodes it: OpenCV has no header-only read)."""
    h, w = read_image_rgb(path).shape[:2]
    return w, h


def json_safe(obj):
    """``obj`` as plain JSON values (numpy arrays and scalars converted, anything else by ``str``)."""
    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        return str(o)
    return json.loads(json.dumps(obj, default=default))


def pack_modes(modes: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
    """Ragged per-frame mode lists as one (M, 4, 4) array plus a per-frame count (-1: no modes known)."""
    counts = np.array([-1 if m is None else len(m) for m in modes], dtype=np.int64)
    present = [np.asarray(m, dtype=float).reshape(-1, 4, 4) for m in modes if m is not None]
    stacked = np.concatenate(present) if present else np.zeros((0, 4, 4))
    return stacked, counts


def unpack_modes(stacked_M44: np.ndarray, counts_N: np.ndarray) -> list[np.ndarray | None]:
    out: list[np.ndarray | None] = []
    start = 0
    for c in counts_N:
        if c < 0:
            out.append(None)
        else:
            out.append(stacked_M44[start:start + c])
            start += int(c)
    return out


def checked_option(where, option: str, value, kind: type = float, **bounds):
    """``checked_number`` for a reader option: OptionError naming ``where`` and the option otherwise."""
    try:
        return checked_number(value, kind, **bounds)
    except ValueError as exc:
        raise OptionError(f"{where}: option {option}: {exc}") from None


@dataclass
class PosedImage:
    """One frame of a dataset: where its image is and its ground-truth pose."""

    image_path: Path
    T_world_cam: np.ndarray
    segment: str  # the recording it belongs to (odometry never crosses a segment boundary)
    depth_path: Path | None = None  # a 16-bit millimetre depth PNG beside the image, where the format has one


class PosedImageSequence(Sequence):
    """Frames from image files with known poses; odometry derived from the poses (see module doc).

    Frame ``i`` is stamped ``i / rate_hz``. The first frame of every segment (a recorded sequence such
    as 7-Scenes ``seq-02``) has ``T_prev_cur = None``: consecutive segments are separate recordings.
    """

    def __init__(self, frames: list[PosedImage], *, name: str, format: str, intrinsics: Intrinsics | None,
                 rate_hz: float, odometry_noise: OdometryNoise | None, odometry_seed: int,
                 info: dict | None = None):
        if not frames:
            raise MissingDataError(f"{name}: no frames found")
        rate_hz = checked_option(name, "rate_hz", rate_hz, float, lo=0, lo_open=True)
        odometry_seed = checked_option(name, "odometry_seed", odometry_seed, int, lo=0)
        self._frames = frames
        self.name = name
        self.format = format
        self._intrinsics = intrinsics
        self.rate_hz = float(rate_hz)
        self.odometry_noise = odometry_noise
        self.odometry_seed = int(odometry_seed)
        self._info = dict(info or {})
        self._poses = np.stack([f.T_world_cam for f in frames])
        self._odometry: list[np.ndarray | None] | None = None

    def default_intrinsics(self, width: int, height: int) -> Intrinsics:
        raise NotImplementedError

    @property
    def intrinsics(self) -> Intrinsics:
        if self._intrinsics is None:
            w, h = image_size(self._frames[0].image_path)
            self._intrinsics = self.default_intrinsics(w, h)
        return self._intrinsics

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses.copy()

    @property
    def timestamps_N(self) -> np.ndarray:
        return np.arange(len(self._frames)) / self.rate_hz

    @property
    def image_paths(self) -> list[Path]:
        return [f.image_path for f in self._frames]

    def segment_starts(self) -> list[int]:
        return [i for i, f in enumerate(self._frames) if i == 0 or f.segment != self._frames[i - 1].segment]

    def odometry(self) -> list[np.ndarray | None]:
        """``T_prev_cur`` of every frame (computed once, from one generator seeded by odometry_seed)."""
        if self._odometry is None:
            rng = np.random.default_rng(self.odometry_seed)
            starts = self.segment_starts() + [len(self._frames)]
            odo: list[np.ndarray | None] = []
            for a, b in zip(starts[:-1], starts[1:], strict=True):
                odo.extend(odometry_from_poses(self._poses[a:b], self.odometry_noise, rng))
            self._odometry = odo
        return self._odometry

    def _load(self, i: int) -> Frame:
        f = self._frames[i]
        image = check_image(read_image_rgb(f.image_path), self.intrinsics, f.image_path)
        depth_m = None if f.depth_path is None else read_depth_png_m(f.depth_path, image.shape[1], image.shape[0])
        return Frame(image=image, T_world_cam=self._poses[i].copy(), timestamp=i / self.rate_hz,
                     intrinsics=self.intrinsics, index=i, T_prev_cur=self.odometry()[i],
                     flags={"segment": f.segment, "image_path": str(f.image_path)}, depth_m=depth_m)

    def info(self) -> dict:
        noise = "none (exact increments)" if self.odometry_noise is None else (
            f"derived from ground truth + {self.odometry_noise} (seed {self.odometry_seed})")
        return {"segments": sorted({f.segment for f in self._frames}, key=self.segment_order),
                "timestamps": f"none in the dataset: frame index / {self.rate_hz:g} Hz",
                "odometry": noise, **self._info}

    def segment_order(self, segment: str) -> int:
        return next(i for i, f in enumerate(self._frames) if f.segment == segment)
