"""Regenerate the README's pictures from the current demo: its summary figure and the Rerun viewer on its recording.

    WGPU_BACKEND=vulkan .venv/bin/python benchmarks/readme_pictures.py --out runs/readme_demo

Runs ``reloc demo --out OUT`` (the shipped checkpoint, the defaults a user gets), copies ``OUT/demo.png`` to
``docs/img/demo_summary.png`` and renders ``OUT/demo.rrd`` in the real viewer, headless, to ``docs/img/viewer.png``
(``benchmarks/viewer_screenshot.py``; needs a Vulkan driver, Debian: mesa-vulkan-drivers). The pictures are written
to temporary names and renamed into place only once both exist, so a failed run leaves the old ones. Prints the
demo's table, so the pictures and the figures quoted beside them come from the same run.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="the demo's output folder (replaced)")
    ap.add_argument("--frame", type=int, default=None, help="the recording's frame the viewer shows (default: last)")
    args = ap.parse_args()
    reloc = str(Path(sys.executable).with_name("reloc"))
    subprocess.run([reloc, "demo", "--out", str(args.out), "--overwrite", "--no-progress"], check=True)
    tmp_summary, tmp_viewer = IMG / ".demo_summary.tmp.png", IMG / ".viewer.tmp.png"  # the viewer wants .png
    try:
        shutil.copyfile(args.out / "demo.png", tmp_summary)
        shot = [sys.executable, str(ROOT / "benchmarks" / "viewer_screenshot.py"), str(args.out / "demo.rrd"),
                str(tmp_viewer)] + ([] if args.frame is None else ["--frame", str(args.frame)])
        subprocess.run(shot, check=True)
        tmp_summary.replace(IMG / "demo_summary.png")
        tmp_viewer.replace(IMG / "viewer.png")
    finally:
        tmp_summary.unlink(missing_ok=True)
        tmp_viewer.unlink(missing_ok=True)
    print(f"wrote {IMG / 'demo_summary.png'} and {IMG / 'viewer.png'} from {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
