"""The real Rerun viewer renders a recording headless (Vulkan on Mesa's lavapipe) with the saved blueprint.

Needs Debian's ``mesa-vulkan-drivers``; skipped with a reason where no Vulkan driver is installed.
"""

from __future__ import annotations

import ctypes.util
import glob
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from reloc.visualization.recording_lifecycle import make_recorder

from .test_recording import fake_frames, write_run

RERUN_CLI = Path(sys.executable).with_name("rerun")

# View regions as fractions (x0, y0, x1, y1) of the screenshot, from the default blueprint's layout:
# a left column (camera over events), the 3D world view to its right, a row of five plots below.
# The world region stays clear of the top-right corner, where the viewer shows its notifications.
REGIONS = {
    "camera": (0.02, 0.09, 0.23, 0.45),
    "world": (0.26, 0.36, 0.72, 0.72),
    "plots": (0.0, 0.77, 1.0, 0.95),
}


def _vulkan_missing() -> str | None:
    icds = [p for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d") for p in glob.glob(f"{d}/*.json")]
    if not icds:
        return "no Vulkan driver (ICD) installed: apt-get install mesa-vulkan-drivers"
    if ctypes.util.find_library("vulkan") is None:
        return "no Vulkan loader (libvulkan.so.1) installed"
    if not RERUN_CLI.exists():
        return f"rerun CLI not found beside {sys.executable}"
    return None


pytestmark = pytest.mark.skipif(_vulkan_missing() is not None, reason=str(_vulkan_missing()))


def screenshot(rrd: Path, png: Path) -> np.ndarray:
    env = {**os.environ, "WGPU_BACKEND": "vulkan"}
    # --port auto: the headless viewer also hosts a gRPC server; never collide with another viewer.
    cmd = [str(RERUN_CLI), "--headless", "--port", "auto", "--screenshot-to", str(png),
           "--window-size", "1280x720", str(rrd)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and png.exists(), done.stderr[-3000:]
    img = cv2.imread(str(png), cv2.IMREAD_COLOR)
    assert img is not None, f"{png}: not a readable PNG"
    return img


def region_stats(img_bgr: np.ndarray, name: str) -> tuple[float, float]:
    """(fraction of clearly coloured pixels, grey-level standard deviation) inside a view's region."""
    h, w = img_bgr.shape[:2]
    x0, y0, x1, y1 = REGIONS[name]
    crop = img_bgr[int(y0 * h): int(y1 * h), int(x0 * w): int(x1 * w)]
    hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
    coloured = float(((hsv[..., 1] > 80) & (hsv[..., 2] > 80)).mean())
    return coloured, float(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY).std())


# Least fraction of clearly coloured pixels each view shows when the recording has data.
MIN_COLOURED = {"camera": 0.3, "world": 0.005, "plots": 0.002}


def shows_data(img_bgr: np.ndarray) -> bool:
    return all(region_stats(img_bgr, name)[0] > least for name, least in MIN_COLOURED.items())


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> tuple[np.ndarray, np.ndarray]:
    d = tmp_path_factory.mktemp("shots")
    full = write_run(d / "run.rrd", fake_frames(20))
    with make_recorder(d / "empty.rrd"):
        pass  # the same blueprint, no data
    # The headless viewer shoots its first rendered frame; on a loaded machine that can come before the
    # recording has loaded (seen once with a training run on both cores). Up to three tries: a viewer that
    # never shows the data still fails the test below.
    for _ in range(3):
        with_data = screenshot(full, d / "run.png")
        if shows_data(with_data):
            break
    return with_data, screenshot(d / "empty.rrd", d / "empty.png")


def test_screenshot_is_a_real_render(shots):
    full, _ = shots
    assert full.shape[0] >= 720 and full.shape[1] >= 1280
    # Not blank and not a single-colour error page.
    assert full.std() > 20
    for name in REGIONS:
        assert region_stats(full, name)[1] > 5, f"{name} view region is uniform"


def test_views_show_the_data_and_not_without_it(shots):
    full, empty = shots
    for name, min_coloured in MIN_COLOURED.items():
        with_data, without = region_stats(full, name)[0], region_stats(empty, name)[0]
        assert with_data > min_coloured, f"{name}: {with_data:.4f} coloured pixels with data"
        assert without < 0.001, f"{name}: {without:.4f} coloured pixels in an empty recording"
