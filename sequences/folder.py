"""Our own folder format: everything a Sequence holds, lossless, in files any tool can open.

    <folder>/sequence.json     metadata: format name + version, name, intrinsics, frame count, source info
    <folder>/frames.npz        per-frame arrays (poses, timestamps, odometry, kidnapped flags, true modes)
    <folder>/images/000000.png one lossless PNG per frame (RGB content; PNG stores it as usual)

See docs/formats.md for every field. ``write_folder`` writes atomically; ``FolderSequence`` reads.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reloc_io import atomic_output

from ._common import check_image, encode_image, json_safe, pack_modes, read_image_rgb, unpack_modes
from .base import Frame, Intrinsics, Sequence
from .errors import FormatError, MissingDataError, SequenceError
from .geometry import check_pose

FORMAT_NAME = "cvae-reloc-sequence"
FORMAT_VERSION = 1
METADATA_FILE = "sequence.json"
ARRAYS_FILE = "frames.npz"
IMAGE_DIR = "images"


def is_folder_format(path: Path) -> bool:
    meta = path / METADATA_FILE if path.is_dir() else path
    if meta.name != METADATA_FILE or not meta.is_file():
        return False
    try:
        return json.loads(meta.read_text()).get("format") == FORMAT_NAME
    except (ValueError, OSError, AttributeError):
        return False


def _image_name(i: int) -> str:
    return f"{IMAGE_DIR}/{i:06d}.png"


def write_folder(seq: Sequence, path: str | Path, *, metadata: dict | None = None, progress: bool = True,
                 overwrite: bool = False) -> Path:
    """Write ``seq`` to ``path`` in the folder format; returns ``path``.

    Atomic: frames go to a temporary folder beside ``path`` that is renamed on success. An existing
    ``path`` raises FileExistsError unless ``overwrite``. ``metadata`` (JSON-serialisable) is stored under
    ``"metadata"`` in sequence.json; the source's ``info()`` under ``"source"``.
    """
    path = Path(path)
    n = len(seq)
    if n == 0:
        raise SequenceError(f"{path}: refusing to write an empty sequence")
    intrinsics = seq.intrinsics
    poses = np.full((n, 4, 4), np.nan)  # NaN rows: frames without ground truth
    stamps = np.zeros(n)
    odometry = np.full((n, 4, 4), np.nan)
    kidnapped = np.zeros(n, dtype=bool)
    modes: list[np.ndarray | None] = []
    with atomic_output(path, directory=True, overwrite=overwrite) as tmp:
        (tmp / IMAGE_DIR).mkdir()
        for i, frame in enumerate(tqdm(seq, total=n, desc=f"writing {path.name}", unit="frame",
                                       disable=not progress)):
            check_image(frame.image, intrinsics, f"{seq.name} frame {i}")
            (tmp / _image_name(i)).write_bytes(encode_image(frame.image, ".png"))
            if frame.T_world_cam is not None:
                poses[i] = frame.T_world_cam
            stamps[i] = frame.timestamp
            if frame.T_prev_cur is not None:
                odometry[i] = frame.T_prev_cur
            kidnapped[i] = frame.kidnapped
            modes.append(frame.true_modes_N44)
        arrays = {"poses_N44": poses, "timestamps_N": stamps, "odometry_N44": odometry,
                  "kidnapped_N": kidnapped}
        if any(m is not None for m in modes):
            arrays["true_modes_M44"], arrays["true_modes_count_N"] = pack_modes(modes)
        np.savez(tmp / ARRAYS_FILE, **arrays)
        doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "name": seq.name,
               "source_format": seq.format, "n_frames": n, "intrinsics": intrinsics.to_dict(),
               "image_pattern": f"{IMAGE_DIR}/{{index:06d}}.png",
               "source": json_safe(seq.info()), "metadata": json_safe(metadata or {})}
        if seq.recall_gamma is not None:  # the scene's evaluation protocol travels with its frames
            doc["protocol"] = {"recall_gamma": float(seq.recall_gamma)}
        (tmp / METADATA_FILE).write_text(json.dumps(doc, indent=2) + "\n")
    return path


class FolderSequence(Sequence):
    """Reads a folder written by ``write_folder`` (``path`` is the folder or its sequence.json)."""

    format = "folder"

    def __init__(self, path: str | Path):
        path = Path(path)
        if path.name == METADATA_FILE and path.is_file():
            path = path.parent
        self.path = path
        self.meta = self._read_metadata(path / METADATA_FILE)
        self.name = str(self.meta.get("name", path.name))
        self.recall_gamma = self.meta.get("protocol", {}).get("recall_gamma")
        n = self.meta["n_frames"]
        arrays = self._read_arrays(path / ARRAYS_FILE, n)
        apath = path / ARRAYS_FILE
        # Validate, but keep the stored values: check_pose's re-orthonormalisation would move them by
        # ~1e-16 on every write/read cycle, and this format promises an exact round trip.
        self._poses = arrays["poses_N44"].astype(float)
        for i, T in enumerate(self._poses):
            if not np.all(np.isnan(T)):  # an all-NaN row: this frame has no ground truth
                check_pose(T, apath, field=f"poses_N44[{i}]")
        self._stamps = arrays["timestamps_N"].astype(float)
        if not np.all(np.isfinite(self._stamps)):
            raise FormatError(apath, "contains NaN or inf", field="timestamps_N")
        if np.any(np.diff(self._stamps) < 0):
            i = int(np.flatnonzero(np.diff(self._stamps) < 0)[0]) + 1
            raise FormatError(apath, f"timestamps go backwards at frame {i}", field="timestamps_N")
        self._odometry: list[np.ndarray | None] = []
        for i, T in enumerate(arrays["odometry_N44"]):
            absent = np.all(np.isnan(T))
            if not absent:
                check_pose(T, apath, field=f"odometry_N44[{i}]")
            self._odometry.append(None if absent else T.astype(float))
        self._kidnapped = arrays["kidnapped_N"].astype(bool)
        self._modes: list[np.ndarray | None] = [None] * n
        if "true_modes_count_N" in arrays:
            counts = arrays["true_modes_count_N"]
            if counts.shape != (n,) or counts.min(initial=0) < -1 or \
                    int(counts[counts > 0].sum()) != len(arrays.get("true_modes_M44", ())):
                raise FormatError(apath, "does not match true_modes_M44", field="true_modes_count_N")
            self._modes = unpack_modes(arrays["true_modes_M44"].astype(float), counts)
        for i in range(n):
            if not (path / _image_name(i)).is_file():
                raise MissingDataError(f"{path / _image_name(i)}: image file is missing")

    @staticmethod
    def _read_metadata(meta_path: Path) -> dict:
        try:
            doc = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise MissingDataError(f"{meta_path}: metadata file is missing") from None
        except (ValueError, UnicodeDecodeError) as exc:
            raise FormatError(meta_path, f"not valid JSON ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
            raise FormatError(meta_path, f"expected {FORMAT_NAME!r}", field="format")
        if doc.get("version") != FORMAT_VERSION:
            raise FormatError(meta_path, f"version {doc.get('version')!r} is not supported (this reader "
                              f"reads version {FORMAT_VERSION})", field="version")
        protocol = doc.get("protocol", {})
        gamma = protocol.get("recall_gamma") if isinstance(protocol, dict) else protocol
        if gamma is not None and not (isinstance(gamma, int | float) and 0 < gamma <= 1):
            raise FormatError(meta_path, f"expected a fraction in (0, 1], got {gamma!r}", field="protocol.recall_gamma")
        n = doc.get("n_frames")
        if not isinstance(n, int) or n < 1:
            raise FormatError(meta_path, f"expected a positive integer, got {n!r}", field="n_frames")
        try:
            doc["intrinsics"] = Intrinsics.from_dict(doc["intrinsics"])
        except (KeyError, TypeError, ValueError):
            raise FormatError(meta_path, "expected fx, fy, cx, cy, width, height", field="intrinsics") from None
        return doc

    @staticmethod
    def _read_arrays(apath: Path, n: int) -> dict[str, np.ndarray]:
        try:
            with np.load(apath, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise MissingDataError(f"{apath}: frame arrays file is missing") from None
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise FormatError(apath, f"not a readable .npz archive ({exc})") from None
        shapes = {"poses_N44": (n, 4, 4), "timestamps_N": (n,), "odometry_N44": (n, 4, 4), "kidnapped_N": (n,)}
        for key, shape in shapes.items():
            if key not in arrays:
                raise FormatError(apath, "array is missing", field=key)
            if arrays[key].shape != shape:
                raise FormatError(apath, f"expected shape {shape} (n_frames = {n}), got {arrays[key].shape}",
                                  field=key)
        return arrays

    @property
    def intrinsics(self) -> Intrinsics:
        return self.meta["intrinsics"]

    def __len__(self) -> int:
        return len(self._poses)

    @property
    def poses_N44(self) -> np.ndarray:
        return self._poses.copy()

    @property
    def timestamps_N(self) -> np.ndarray:
        return self._stamps.copy()

    @property
    def kidnapped_N(self) -> np.ndarray:
        return self._kidnapped.copy()

    def _load(self, i: int) -> Frame:
        image_path = self.path / _image_name(i)
        image = check_image(read_image_rgb(image_path), self.intrinsics, image_path)
        modes = self._modes[i]
        T = self._poses[i]
        return Frame(image=image, T_world_cam=None if np.all(np.isnan(T)) else T.copy(),
                     timestamp=float(self._stamps[i]),
                     intrinsics=self.intrinsics, index=i, T_prev_cur=self._odometry[i],
                     kidnapped=bool(self._kidnapped[i]), true_modes_N44=None if modes is None else modes.copy())

    def info(self) -> dict:
        return {"path": str(self.path), "version": self.meta["version"],
                "source_format": self.meta.get("source_format"), "source": self.meta.get("source", {}),
                "metadata": self.meta.get("metadata", {}),
                "frames_with_odometry": sum(o is not None for o in self._odometry),
                "kidnapped_frames": np.flatnonzero(self._kidnapped).tolist(),
                "true_modes": any(m is not None for m in self._modes)}
