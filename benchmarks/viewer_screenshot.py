"""Render a recording in the real Rerun viewer, headless, at a chosen frame (default: its last) to a PNG.

    WGPU_BACKEND=vulkan .venv/bin/python benchmarks/viewer_screenshot.py demo_out/demo.rrd docs/img/viewer.png

Needs a Vulkan driver (Debian: mesa-vulkan-drivers). The viewer loads the whole file, moves its time cursor to the
frame, and waits for its start-up notifications to fade before the screenshot (the README's picture).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rerun.experimental import ViewerClient


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--frame", type=int, default=None, help="frame to show (default: the last one)")
    ap.add_argument("--port", type=int, default=9877)
    ap.add_argument("--settle", type=float, default=12.0, help="seconds to wait for notifications to fade")
    args = ap.parse_args()
    # Past the last frame, every entity shows its latest value: the last frame's.
    frame = args.frame if args.frame is not None else 2**40
    viewer = ViewerClient.spawn(headless=True, port=args.port, hide_welcome_screen=True,
                                executable_path=str(Path(sys.executable).with_name("rerun")))
    try:
        viewer.open(str(args.rrd.resolve()))
        time.sleep(2.0)
        viewer.set_time("frame", sequence=frame, play_state="paused")
        time.sleep(args.settle)
        viewer.save_screenshot(str(args.png.resolve()))
    finally:
        viewer.quit()
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
