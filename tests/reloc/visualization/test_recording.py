"""The Rerun recording: written from made-up frames, read back with rerun's RrdReader, verified by the CLI."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from reloc.cli.recording_args import add_rerun_args, make_recorder_from_args
from reloc.visualization.recording_content import FrameLog, RecordingError
from reloc.visualization.recording_lifecycle import NullRecorder, Recorder, make_recorder
from sequences.base import Intrinsics

RERUN_CLI = Path(sys.executable).with_name("rerun")

PER_FRAME_ENTITIES = [
    "/world/gt_camera", "/world/gt_camera/image", "/world/est_camera", "/world/est_camera/frustum",
    "/world/gt_trajectory/open", "/world/est_trajectory/open", "/world/samples", "/world/particles",
    "/world/hypotheses",
    "/plots/t_err_m", "/plots/r_err_deg", "/plots/ess", "/plots/n_hypotheses", "/plots/w_ratio",
    "/plots/n_injected", "/plots/confidence",
]
STATIC_ENTITIES = ["/world", "/world/axes", "/world/scene/ceiling"]


def T_up_looking(x: float, y: float, yaw: float) -> np.ndarray:
    """A camera at (x, y, 0) looking straight up (+z), image x axis at angle ``yaw`` in the x-y plane."""
    x_axis = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z_axis = np.array([0.0, 0.0, 1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])  # OpenCV: y = z x x
    T[:3, 3] = [x, y, 0.0]
    return T


def ceiling_texture(px: int = 96) -> np.ndarray:
    """A 2x2-cell checker with a bright 'lamp' per cell: enough structure to see in a screenshot."""
    ij = (np.indices((px, px)) // (px // 4)).sum(0) % 2
    tex = np.where(ij[..., None] == 1, 200, 90).astype(np.uint8).repeat(3, axis=2)
    tex[px // 8: px // 8 + 6, px // 8: px // 8 + 6] = (255, 240, 120)
    return tex


def fake_frames(n: int = 20, *, seed: int = 0, image_px: int = 64, n_samples: int = 200,
                n_particles: int = 300) -> list[FrameLog]:
    """A circular drive under a ceiling with a noisy estimate, sample cloud, particles and hypotheses."""
    rng = np.random.default_rng(seed)
    intr = Intrinsics(fx=image_px * 0.8, fy=image_px * 0.8, cx=image_px / 2, cy=image_px / 2,
                      width=image_px, height=image_px)
    frames = []
    for i in range(n):
        a = 2 * np.pi * i / n
        T_gt = T_up_looking(1.5 * np.cos(a), 1.5 * np.sin(a), a + np.pi / 2)
        T_est = T_gt.copy()
        T_est[:3, 3] += rng.normal(0, 0.05, 3) * [1, 1, 0]
        img = np.zeros((image_px, image_px, 3), np.uint8)
        img[:, :, 0] = np.linspace(0, 255, image_px, dtype=np.uint8)[None, :]
        img[:, :, 1] = (i * 12) % 256
        img[image_px // 3: image_px // 2, image_px // 3: image_px // 2] = 255
        modes_K3 = T_gt[:3, 3] + np.array([[0, 0, 0], [1.2, 0, 0], [0, -1.2, 0]])
        samples = modes_K3[rng.integers(0, 3, n_samples)] + rng.normal(0, 0.05, (n_samples, 3)) * [1, 1, 0]
        particles = T_gt[:3, 3] + rng.normal(0, 0.3, (n_particles, 3)) * [1, 1, 0]
        weights = np.exp(-np.sum((particles - T_gt[:3, 3]) ** 2, axis=1) / 0.02)
        hyps = [(T_est, 0.7), (T_up_looking(*modes_K3[1, :2], a - np.pi / 2), 0.2),
                (T_up_looking(*modes_K3[2, :2], a), 0.1)]
        events = ["kidnapped (ground truth)"] if i == n // 2 else (["converged"] if i == 3 else [])
        frames.append(FrameLog(
            index=i, timestamp=i / 15.0, image=img, intrinsics=intr, T_world_cam_gt=T_gt, T_world_cam_est=T_est,
            samples_t_M3=samples, particles_t_N3=particles, particles_w_N=weights, hypotheses=hyps,
            t_err_m=float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])), r_err_deg=float(rng.uniform(0, 5)),
            ess=float(weights.sum() ** 2 / (weights**2).sum()), n_hypotheses=3, w_ratio=float(rng.uniform(0.5, 1)),
            n_injected=float(i % 4), confidence=float(rng.uniform(0.5, 1)), events=events))
    return frames


def write_run(path: Path, frames: list[FrameLog]) -> Path:
    with make_recorder(path, recording_name="test-run") as rec:
        rec.log_scene(texture_rgb=ceiling_texture(), texture_rect_xy=(-2.4, -2.4, 2.4, 2.4), texture_z_m=2.5,
                      camera_bounds_lo_3=(-1.5, -1.5, 0.0), camera_bounds_hi_3=(1.5, 1.5, 0.0))
        for f in frames:
            rec.log_frame(f)
    return path


def read_rows(path: Path) -> tuple[dict[str, list[int]], Counter, dict[str, set[str]]]:
    """Per entity: frame indices of its temporal rows, its number of static rows, and its column names."""
    frames_of: dict[str, list[int]] = {}
    static_rows: Counter = Counter()
    columns: dict[str, set[str]] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        columns.setdefault(chunk.entity_path, set()).update(batch.schema.names)
        if chunk.is_static:
            static_rows[chunk.entity_path] += chunk.num_rows
        else:
            frames_of.setdefault(chunk.entity_path, []).extend(batch.column("frame").to_pylist())
    return frames_of, static_rows, columns


@pytest.fixture(scope="module")
def run_rrd(tmp_path_factory) -> tuple[Path, list[FrameLog]]:
    frames = fake_frames(20)
    return write_run(tmp_path_factory.mktemp("rec") / "run.rrd", frames), frames


def test_every_per_frame_entity_has_one_row_per_frame(run_rrd):
    path, frames = run_rrd
    frames_of, _, _ = read_rows(path)
    want = [f.index for f in frames]
    for entity in PER_FRAME_ENTITIES:
        assert sorted(frames_of.get(entity, [])) == want, entity


def test_static_entities_logged_once_and_nothing_else(run_rrd):
    path, frames = run_rrd
    frames_of, static_rows, columns = read_rows(path)
    for entity in STATIC_ENTITIES:
        assert entity not in frames_of, entity
    assert static_rows["/world"] == 1 and static_rows["/world/axes"] == 1
    assert static_rows["/world/scene/ceiling"] == 1
    assert "Mesh3D:albedo_texture_buffer" in columns["/world/scene/ceiling"]
    assert "Mesh3D:vertex_texcoords" in columns["/world/scene/ceiling"]
    # Events: exactly the ones given, at their frames.
    want_events = sorted(f.index for f in frames for _ in f.events)
    assert sorted(frames_of["/events"]) == want_events
    # Only the expected entities (plus rerun's own recording properties).
    expected = set(PER_FRAME_ENTITIES) | set(STATIC_ENTITIES) | {"/events", "/__properties"}
    assert set(frames_of) | set(static_rows) == expected


def test_content_round_trips(run_rrd):
    path, frames = run_rrd
    chunks = [c for c in RrdReader(path).stream() if not c.is_static]

    def column(entity: str, name: str) -> dict[int, object]:
        out = {}
        for c in chunks:
            if c.entity_path == entity:
                b = c.to_record_batch()
                if name in b.schema.names:
                    out.update(zip(b.column("frame").to_pylist(), b.column(name).to_pylist(), strict=True))
        return out

    particles = column("/world/particles", "Points3D:positions")
    assert len(particles[5]) == len(frames[5].particles_t_N3)
    np.testing.assert_allclose(np.array(particles[5]), frames[5].particles_t_N3, atol=1e-5)
    # The trajectory (fewer frames than a block): frame i holds i + 1 ground-truth points, split at the kidnapping.
    strips = column("/world/gt_trajectory/open", "LineStrips3D:strips")
    assert sum(len(s) for s in strips[len(frames) - 1]) == len(frames)
    assert [len(s) for s in strips[len(frames) - 1]] == [10, 10]
    errs = column("/plots/t_err_m", "Scalars:scalars")
    assert errs[7] == pytest.approx([frames[7].t_err_m])
    # Images are JPEG blobs that decode back to roughly the logged image.
    import cv2

    blob = bytes(column("/world/gt_camera/image", "EncodedImage:blob")[4][0])
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert decoded.shape == frames[4].image.shape
    assert np.abs(decoded.astype(int) - frames[4].image).mean() < 8


def _segments_shown(path: Path, entity: str, frame: int) -> set[tuple]:
    """The line segments a viewer draws for ``entity`` (its closed blocks and its open block) at ``frame``."""
    latest: dict[str, tuple[int, list]] = {}  # entity path -> (frame, strips) of its latest row at or before
    for c in RrdReader(path).stream():
        if c.is_static or not c.entity_path.startswith(entity + "/"):
            continue
        b = c.to_record_batch()
        for f, strips in zip(b.column("frame").to_pylist(), b.column("LineStrips3D:strips").to_pylist(),
                             strict=True):
            if f <= frame and (c.entity_path not in latest or f >= latest[c.entity_path][0]):
                latest[c.entity_path] = (f, strips)
    return {(_pt(a), _pt(b)) for _, strips in latest.values() for s in strips
            for a, b in zip(s[:-1], s[1:], strict=True)}


def _pt(p) -> tuple[float, ...]:
    """A point as the recording stores it (float32), rounded for comparison."""
    return tuple(round(float(v), 4) for v in np.asarray(p, np.float32))


def test_trajectory_in_blocks_shows_exactly_the_path_so_far(tmp_path):
    """With blocks of 4 points, at every frame the viewer draws exactly the segments up to that frame, none across
    the kidnapping (frame 10), and closed blocks are sent once."""
    from reloc.visualization.recording_content import RecordingConfig

    frames = fake_frames(20)
    path = tmp_path / "blocks.rrd"
    with make_recorder(path, config=RecordingConfig(track_block_frames=4)) as rec:
        for f in frames:
            rec.log_frame(f)
    pts = [_pt(f.T_world_cam_gt[:3, 3]) for f in frames]
    for j in (0, 3, 4, 5, 9, 10, 11, 13, 19):
        want = {(pts[i - 1], pts[i]) for i in range(1, j + 1) if i != 10}
        assert _segments_shown(path, "/world/gt_trajectory", j) == want, j
    frames_of, _, _ = read_rows(path)
    done = sorted(e for e in frames_of if e.startswith("/world/gt_trajectory/done/"))
    assert len(done) == 5 and all(len(frames_of[e]) == 1 for e in done)


def test_trajectory_rows_grow_linearly(tmp_path):
    """300 frames send O(frames x block) trajectory points, not the whole path each frame (45 150 points)."""
    from reloc.visualization.recording_content import RecordingConfig

    frames = fake_frames(300, image_px=16, n_samples=4, n_particles=4)
    path = tmp_path / "long.rrd"
    with make_recorder(path, config=RecordingConfig(track_block_frames=16)) as rec:
        for f in frames:
            rec.log_frame(f)
    sent = 0
    for c in RrdReader(path).stream():
        if c.entity_path.startswith("/world/gt_trajectory/"):
            sent += sum(len(s) for row in c.to_record_batch().column("LineStrips3D:strips").to_pylist()
                        for s in row)
    assert 300 <= sent <= 300 * 18
    assert _segments_shown(path, "/world/gt_trajectory", 299) == {
        (_pt(a.T_world_cam_gt[:3, 3]), _pt(b.T_world_cam_gt[:3, 3]))
        for a, b in zip(frames[:-1], frames[1:], strict=True) if b.index != 150}


def test_heavy_entities_every_nth_frame_and_at_events(tmp_path):
    from reloc.visualization.recording_content import RecordingConfig

    frames = fake_frames(20)  # events at frames 3 (converged) and 10 (kidnapped)
    path = tmp_path / "sparse.rrd"
    with make_recorder(path, config=RecordingConfig(heavy_every=4)) as rec:
        for f in frames:
            rec.log_frame(f)
    frames_of, _, _ = read_rows(path)
    heavy = ["/world/gt_camera/image", "/world/samples", "/world/particles", "/world/hypotheses"]
    for entity in heavy:
        assert sorted(frames_of[entity]) == [0, 3, 4, 8, 10, 12, 16], entity
    for entity in set(PER_FRAME_ENTITIES) - set(heavy):
        assert sorted(frames_of[entity]) == list(range(20)), entity
    with pytest.raises(RecordingError, match="heavy_every"):
        RecordingConfig(heavy_every=0)


def test_blueprint_is_saved(run_rrd):
    path, _ = run_rrd
    reader = RrdReader(path)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1


def test_rerun_cli_verifies_the_file(run_rrd):
    path, _ = run_rrd
    assert RERUN_CLI.exists(), f"rerun CLI missing beside {sys.executable}"
    done = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def test_missing_values_clear_state_and_skip_scalars(tmp_path):
    frames = fake_frames(4)
    frames[2].T_world_cam_est = None
    frames[2].samples_t_M3 = None
    frames[2].t_err_m = None
    path = tmp_path / "gaps.rrd"
    with make_recorder(path) as rec:
        for f in frames:
            rec.log_frame(f)
    frames_of, _, columns = read_rows(path)
    assert sorted(frames_of["/plots/t_err_m"]) == [0, 1, 3]
    assert "Clear:is_recursive" in columns["/world/est_camera"]
    assert "Clear:is_recursive" in columns["/world/samples"]
    assert sorted(frames_of["/world/est_camera/frustum"]) == [0, 1, 3]


def test_null_recorder_does_nothing_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rec = make_recorder(None)
    assert isinstance(rec, NullRecorder) and not rec.enabled
    with rec:
        rec.log_scene(texture_rgb=ceiling_texture(), texture_rect_xy=(0, 0, 1, 1), texture_z_m=2.0)
        for f in fake_frames(3):
            rec.log_frame(f)
    assert list(tmp_path.iterdir()) == []
    # Every public method of the real recorder exists on the stub, so the pipeline never branches.
    public = {m for m in dir(Recorder) if not m.startswith("_")}
    assert public <= set(dir(NullRecorder))


def test_failure_mid_run_leaves_no_file(tmp_path):
    path = tmp_path / "crash.rrd"
    with pytest.raises(ZeroDivisionError), make_recorder(path) as rec:
        for f in fake_frames(5):
            rec.log_frame(f)
            if f.index == 2:
                raise ZeroDivisionError("pipeline failed")
    assert list(tmp_path.iterdir()) == []


def test_existing_file_replaced_only_on_success(tmp_path):
    path = tmp_path / "run.rrd"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), make_recorder(path) as rec:
        rec.log_frame(fake_frames(1)[0])
        raise RuntimeError
    assert path.read_bytes() == b"old"
    with pytest.raises(RecordingError, match="already exists"):
        make_recorder(path, overwrite=False)
    write_run(path, fake_frames(2))
    assert path.read_bytes()[:4] != b"old" and len(RrdReader(path).recordings()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]


def test_bad_input_names_the_field(tmp_path):
    frame = fake_frames(1)[0]
    frame.particles_t_N3 = np.zeros((10, 2))
    with pytest.raises(RecordingError, match=r"frame 0: particles_t_N3: expected shape Nx3"):
        with make_recorder(tmp_path / "bad.rrd") as rec:
            rec.log_frame(frame)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RecordingError, match="must end in .rrd"):
        make_recorder(tmp_path / "out.txt")
    with make_recorder(tmp_path / "ok.rrd") as rec, pytest.raises(RecordingError, match="view_coordinates"):
        rec.log_scene(view_coordinates="Z_UP_PLEASE")


def test_cli_args_helper():
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("--rrd", default=None)
    add_rerun_args(parser)
    args = parser.parse_args(["--connect"])
    assert args.connect.startswith("rerun+http://") and not args.serve
    assert parser.parse_args(["--connect", "rerun+http://10.0.0.2:9876/proxy"]).connect.startswith("rerun+http://10")
    assert isinstance(make_recorder_from_args(parser.parse_args([])), NullRecorder)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_a_viewer_fails_fast_and_writes_nothing(tmp_path):
    import time

    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    t0 = time.perf_counter()
    with pytest.raises(RecordingError, match="no Rerun viewer is listening"):
        make_recorder(tmp_path / "run.rrd", connect=url)
    assert time.perf_counter() - t0 < 3.0
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RecordingError, match="expected a URL like"):
        make_recorder(connect="http://127.0.0.1:9876")


def test_serve_and_connect_stream_to_a_server(tmp_path):
    port = _free_port()
    server = make_recorder(serve=True, serve_port=port, open_browser=False, recording_name="served")
    try:
        assert server.serve_url is not None and str(port) in server.serve_url
        # A second process would connect like this; here, a second recorder in the same one.
        with make_recorder(tmp_path / "both.rrd", connect=server.serve_url) as client:
            for f in fake_frames(3):
                client.log_frame(f)
                server.log_frame(f)
    finally:
        server.close()
    frames_of, _, _ = read_rows(tmp_path / "both.rrd")
    assert sorted(frames_of["/world/particles"]) == [0, 1, 2]


def test_recorder_dropped_without_close_leaves_no_temp_file(tmp_path):
    import gc

    rec = make_recorder(tmp_path / "dropped.rrd")
    rec.log_frame(fake_frames(1)[0])
    assert len(list(tmp_path.iterdir())) == 1  # the temporary file, under a hidden name
    del rec
    gc.collect()
    assert list(tmp_path.iterdir()) == []


def test_event_levels_follow_the_event_kind(run_rrd):
    from reloc.visualization.recording_content import event_kind

    assert event_kind("kidnapped (ground truth: carried away)") == "kidnapped"
    assert event_kind("re-injection: 50 particles") == "re-injection"
    assert event_kind("lost: the belief spread out") == "lost"
    path, _ = run_rrd
    levels = {}
    for c in RrdReader(path).stream():
        if c.entity_path == "/events":
            b = c.to_record_batch()
            # Each row holds a one-element list per component.
            for (text,), (level,) in zip(b.column("TextLog:text").to_pylist(),
                                         b.column("TextLog:level").to_pylist(), strict=True):
                levels[text] = level
    assert levels == {"converged": "INFO", "kidnapped (ground truth)": "WARN"}


def test_a_long_file_recording_sends_its_plots_in_batches_with_every_row(tmp_path, monkeypatch):
    from reloc.visualization import recording_content

    monkeypatch.setattr(recording_content, "SCALAR_BATCH_ROWS", 3)  # a run of 3 rows per batch: 7 frames, 3 sends
    frames = fake_frames(7)
    path = tmp_path / "batched.rrd"
    with make_recorder(path) as rec:
        for f in frames:
            rec.log_frame(f)
    frames_of, _, _ = read_rows(path)
    assert sorted(frames_of["/plots/t_err_m"]) == list(range(7))
    values, sends = {}, 0
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/plots/t_err_m" and not chunk.is_static:
            b = chunk.to_record_batch()
            values.update(zip(b.column("frame").to_pylist(), b.column("Scalars:scalars").to_pylist(), strict=True))
            sends += 1
    assert sends == 3  # rows 0-2 and 3-5 as they fill, row 6 at the end
    assert [values[i] for i in range(7)] == [pytest.approx([f.t_err_m]) for f in frames]
