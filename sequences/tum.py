"""TUM trajectory files (``timestamp tx ty tz qx qy qz qw``), the format evo reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from reloc_io import atomic_output

from .errors import FormatError


def write_tum(path: str | Path, timestamps_N: np.ndarray, poses_N44: np.ndarray) -> None:
    poses = np.asarray(poses_N44, float)
    quat_xyzw = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # TUM stores x y z w, scipy too
    rows = np.column_stack([np.asarray(timestamps_N, float), poses[:, :3, 3], quat_xyzw])
    with atomic_output(path) as tmp:
        np.savetxt(tmp, rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    path = Path(path)
    stamps, poses = [], []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.startswith("#"):
            continue
        vals = line.split()
        if len(vals) != 8:
            raise FormatError(path, f"TUM rows need 8 values (timestamp tx ty tz qx qy qz qw), got {len(vals)}",
                              line=i)
        v = np.array(vals, float)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(v[4:8]).as_matrix()
        T[:3, 3] = v[1:4]
        stamps.append(v[0])
        poses.append(T)
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)
