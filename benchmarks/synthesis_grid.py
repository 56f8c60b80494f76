"""A figure of synthesised training views (reloc.training.synthesis) and the cost of one view.

    .venv/bin/python benchmarks/synthesis_grid.py --data "../shared/data/7scenes/redkitchen?split=train" \
        --out docs/experiments/view-synthesis/synthesis_grid.png [--rows 4] [--size 200] [--seed 0] [--time 30]

Rows: frames spread over the sequence. Columns: the frame, two rotation-only views, two depth views (each at a
motion drawn as training draws it, SynthesisConfig's sigmas; the motion and the valid share in the caption,
invalid pixels magenta), and the last depth view as training receives it (invalid pixels filled). ``--size`` is the
shortest edge the frames are resized to first (training uses ModelConfig.resize_size). A footer line stamps the
command and commit. ``--time N`` also prints the median cost of one view (warp, validity and fill) over N draws,
at 171x128 (the cpu recipe's training size) and at the data's own size.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from reloc.config import SynthesisConfig, updated
from reloc.data import open_data
from reloc.outputs import provenance
from reloc.training.synthesis import camera_motion, depth_view, fill_invalid, resize_frame, rotation_view, synthesize
from reloc_io import atomic_output
from sequences.geometry import rotation_angle

MAGENTA = (255, 0, 255)
CAPTION_PX = 22
FONT = cv2.FONT_HERSHEY_SIMPLEX


def tile(image: np.ndarray, valid: np.ndarray | None, caption: str) -> np.ndarray:
    """An RGB tile with its invalid pixels magenta and a caption bar underneath."""
    out = image.copy()
    if valid is not None:
        out[~valid] = MAGENTA
    bar = np.full((CAPTION_PX, out.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, caption, (4, CAPTION_PX - 7), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([out, bar])


def motion_words(T_src_new: np.ndarray) -> str:
    angle = float(np.degrees(rotation_angle(T_src_new[:3, :3])))
    shift_cm = float(np.linalg.norm(T_src_new[:3, 3])) * 100
    return f"{angle:.1f} deg" if shift_cm == 0 else f"{angle:.1f} deg, {shift_cm:.1f} cm"


def row(frame, cfg: SynthesisConfig, size: int, rng: np.random.Generator) -> np.ndarray:
    image, depth, K = resize_frame(frame.image, frame.depth_m, frame.intrinsics, size)
    tiles = [tile(image, None, f"frame {frame.index}")]
    for mode in ("rotation", "rotation", "depth", "depth"):
        T = camera_motion(cfg.sigma_t_m, cfg.sigma_deg, rng)
        if mode == "rotation":
            T[:3, 3] = 0.0
            view, valid = rotation_view(image, K, T[:3, :3])
        elif depth is None:
            view, valid = np.zeros_like(image), np.zeros(image.shape[:2], bool)
        else:
            view, valid = depth_view(image, depth, K, T)
        verdict = "" if valid.mean() >= cfg.min_valid else " REJECTED"
        tiles.append(tile(view, valid, f"{mode}: {motion_words(T)}, valid {valid.mean():.0%}{verdict}"))
    tiles.append(tile(fill_invalid(view, valid), None, "as trained (invalid filled)"))
    return np.hstack(tiles)


def time_views(seq, cfg: SynthesisConfig, n: int) -> None:
    frame = seq[0]
    rng = np.random.default_rng(0)
    for size in (128, min(frame.image.shape[:2])):
        image, depth, K = resize_frame(frame.image, frame.depth_m, frame.intrinsics, size)
        for mode in ("rotation", "depth"):
            mode_cfg = updated(cfg, mode=mode, min_valid=0.0)  # every view is completed, filled included
            costs = []
            for _ in range(n):
                start = time.perf_counter()
                synthesize(image, depth, K, mode_cfg, rng)
                costs.append(time.perf_counter() - start)
            print(f"{image.shape[1]}x{image.shape[0]} {mode}: {np.median(costs) * 1e3:.1f} ms per view "
                  f"(median of {n})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a data spec with depth (e.g. a 7-Scenes scene)")
    ap.add_argument("--out", required=True, type=Path, help="PNG to write")
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--size", type=int, default=200, help="shortest edge of the frames before synthesis")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time", type=int, default=0, metavar="N", help="also time N views per mode and size")
    args = ap.parse_args()
    seq = open_data(args.data)
    cfg = SynthesisConfig(mode="depth")
    rng = np.random.default_rng(args.seed)
    picks = np.linspace(0, len(seq) - 1, args.rows).round().astype(int)
    grid = np.vstack([row(seq[int(i)], cfg, args.size, rng) for i in picks])
    stamp = provenance()
    footer = np.full((CAPTION_PX, grid.shape[1], 3), 255, np.uint8)
    cv2.putText(footer, f"{stamp['command']}  (commit {stamp['commit']}; sigma {cfg.sigma_t_m * 100:g} cm / "
                f"{cfg.sigma_deg:g} deg per axis; magenta: invalid)", (4, CAPTION_PX - 7), FONT, 0.42, (0, 0, 0),
                1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", cv2.cvtColor(np.vstack([grid, footer]), cv2.COLOR_RGB2BGR),  # OpenCV wants BGR
                           [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise SystemExit("OpenCV could not encode the figure")
    with atomic_output(args.out) as tmp:
        tmp.write_bytes(png.tobytes())
    print(f"wrote {args.out} ({grid.shape[1]}x{grid.shape[0] + CAPTION_PX})")
    if args.time:
        time_views(seq, cfg, args.time)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
