"""View synthesis: the warps against exact renders, their conventions, the z-buffer, the config and the stream."""


import cv2
import numpy as np
import pytest
import torch
import yaml
from scipy.spatial.transform import Rotation

from reloc.config import ModelConfig, SampleConfig, SynthesisConfig, TrainConfig, load_yaml, updated
from reloc.data import resize_shortest
from reloc.errors import InputError
from reloc.models.base import PoseNormalization
from reloc.models.checkpoint import configs_from, read_checkpoint, yaml_path
from reloc.training import synthesis as S
from reloc.training.rng import RngRegistry
from reloc.training.streams import SequenceStream, make_stream
from reloc.training.train import train
from sequences.geometry import invert_T, rotation_angle
from sequences.sevenscenes import SevenScenesSequence
from sequences.synthetic import make_scene
from tests.reloc.models.test_model import TINY
from tests.sequences._helpers import KITCHEN, H, W, make_sevenscenes, require

torch.set_num_threads(1)


def pinhole(w: int, h: int, f: float) -> np.ndarray:
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def motion(rotvec_deg, t_m) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t_m
    return T


def mean_abs(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    return float(np.abs(a.astype(int) - b.astype(int)).mean(2)[mask].mean())


# ---- the ceiling scene: exact renders at any pose ------------------------------------------------------------
@pytest.fixture(scope="module")
def ceiling():
    return make_scene("ceiling")


def ceiling_depth(scene, T_world_cam: np.ndarray) -> np.ndarray:
    """z-depth of the ceiling plane z = ceiling_height_m at every pixel of the camera ``T_world_cam``."""
    n, K = scene.config.image_size, scene.intrinsics.K
    v, u = np.mgrid[0:n, 0:n]
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(n * n)])  # z = 1 in the camera
    up = (T_world_cam[:3, :3] @ rays)[2]  # world z of each ray per unit of camera z
    return ((scene.config.ceiling_height_m - T_world_cam[2, 3]) / up).reshape(n, n).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_depth_view_of_the_ceiling_matches_its_render_at_the_new_pose(ceiling, seed):
    rng = np.random.default_rng(seed)
    A = ceiling.sample_poses(1, rng)[0]
    step = motion(rng.choice([-1, 1], 3) * rng.uniform(4, 8, 3), rng.choice([-1, 1], 3) * rng.uniform(0.04, 0.08, 3))
    B = A @ step
    image_a, image_b = ceiling.render(A), ceiling.render(B)
    view, valid = S.depth_view(image_a, ceiling_depth(ceiling, A), ceiling.intrinsics.K, step)
    rotated, rot_valid = S.rotation_view(image_a, ceiling.intrinsics.K, step[:3, :3])
    assert valid.mean() > 0.7  # only what turned out of the frame is lost
    err = mean_abs(view, image_b, valid)
    # Measured: 1.3-1.5 grey levels (two bilinear resamplings), against 9-14 unwarped and 6-11 rotated only.
    assert err < 3.0
    assert err < 0.3 * mean_abs(image_a, image_b, valid)
    assert err < 0.4 * mean_abs(rotated, image_b, valid & rot_valid)  # the translation is needed, and right
    assert not view[~valid].any()  # invalid pixels are black


def test_rotation_view_of_the_ceiling_matches_its_render_after_the_turn(ceiling):
    rng = np.random.default_rng(7)
    A = ceiling.sample_poses(1, rng)[0]
    R_src_new = motion([6.0, -4.0, 9.0], [0, 0, 0])[:3, :3]
    B = A.copy()
    B[:3, :3] = A[:3, :3] @ R_src_new
    view, valid = S.rotation_view(ceiling.render(A), ceiling.intrinsics.K, R_src_new)
    assert valid.mean() > 0.7
    assert mean_abs(view, ceiling.render(B), valid) < 3.0
    wrong, wrong_valid = S.rotation_view(ceiling.render(A), ceiling.intrinsics.K, R_src_new.T)
    assert mean_abs(wrong, ceiling.render(B), wrong_valid) > 5.0  # the other direction is visibly wrong


# ---- conventions --------------------------------------------------------------------------------------------
def test_turning_the_camera_right_moves_the_scene_left():
    w, h, f = 64, 48, 50.0
    K = pinhole(w, h, f)
    yy, xx = np.mgrid[0:h, 0:w]
    blob = np.exp(-((xx - K[0, 2]) ** 2 + (yy - K[1, 2]) ** 2) / 4.0)  # at the principal point
    image = np.repeat((255 * blob).astype(np.uint8)[..., None], 3, axis=2)
    theta = np.radians(12.0)
    R_src_new = Rotation.from_euler("y", theta).as_matrix()  # the new z axis turns towards the source's +x
    view, valid = S.rotation_view(image, K, R_src_new)
    weight = view[..., 0].astype(float) * valid
    u = (weight * xx).sum() / weight.sum()
    v = (weight * yy).sum() / weight.sum()
    assert u == pytest.approx(K[0, 2] - f * np.tan(theta), abs=0.2)
    assert v == pytest.approx(K[1, 2], abs=0.2)
    assert not valid[:, -3:].all() and valid[:, :3].all()  # the right edge turned into unseen space


@pytest.fixture(scope="module")
def kitchen_frame():
    """Frame 0 of the kitchen at the cpu recipe's training size (171x128), its depth and calibration."""
    frame = SevenScenesSequence(require(KITCHEN / "seq-01"), odometry_noise=None)[0]
    image = resize_shortest(frame.image, 128)
    h, w = image.shape[:2]
    depth = cv2.resize(frame.depth_m, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
    return image, depth, frame.intrinsics.scaled(w, h).K


def test_rotating_by_R_then_R_transposed_returns_the_source(kitchen_frame):
    image, _, K = kitchen_frame
    R = motion([5.0, -7.0, 4.0], [0, 0, 0])[:3, :3]
    there, valid_there = S.rotation_view(image, K, R)
    back, valid_back = S.rotation_view(there, K, R.T)
    back_ok = valid_back & S.rotation_view(valid_there.astype(np.uint8)[..., None].repeat(3, 2), K, R.T)[0][..., 0]
    back_ok = back_ok.astype(bool)
    assert back_ok.mean() > 0.5
    assert mean_abs(back, image, back_ok) < 4.0  # two bilinear resamplings blur a little
    assert mean_abs(there, image, valid_there) > 15.0  # while one turn alone moves everything


def test_rotation_view_equals_depth_view_for_a_pure_rotation(kitchen_frame):
    image, depth, K = kitchen_frame
    T = motion([4.0, 7.0, -3.0], [0, 0, 0])
    rotated, valid_rot = S.rotation_view(image, K, T[:3, :3])
    warped, valid_depth = S.depth_view(image, depth, K, T)
    both = valid_rot & valid_depth
    # Measured: 72 % valid with depth (11 % of the kitchen has none) against 81 % for the homography.
    assert both.mean() > 0.6 and not (valid_depth & ~valid_rot).any()
    diff = np.abs(rotated.astype(int) - warped.astype(int)).max(2)[both]
    assert diff.mean() < 0.05 and diff.max() <= 2


def test_depth_view_without_motion_is_the_source_where_depth_is_measured(kitchen_frame):
    image, depth, K = kitchen_frame
    view, valid = S.depth_view(image, depth, K, np.eye(4))
    assert np.array_equal(valid, depth > 0)
    assert np.array_equal(view[valid], image[valid])


# ---- the z-buffer and holes ---------------------------------------------------------------------------------
def test_the_near_occluder_wins_the_pixel_and_what_it_uncovers_is_invalid():
    w, h, f = 64, 48, 50.0
    K = pinhole(w, h, f)
    depth = np.full((h, w), 4.0, np.float32)
    image = np.zeros((h, w, 3), np.uint8)
    image[:] = (0, 0, 255)  # a blue wall at 4 m ...
    depth[18:31, 26:39] = 1.0
    image[18:31, 26:39] = (255, 0, 0)  # ... behind a red square at 1 m
    # Camera 0.2 m to the right: the square shifts left by f t / z = 10 px, the wall by 2.5 px, so the square's new
    # place (columns 16-28) is also where wall points from columns 18-25 land; the nearer must win.
    view, valid = S.depth_view(image, depth, K, motion([0, 0, 0], [0.2, 0, 0]))
    overlap = (slice(20, 29), slice(17, 22))
    assert valid[overlap].all() and (view[overlap] == (255, 0, 0)).all()
    # Wall the square hid from the source (columns 23.5-35.5 after the shift, less what the square still covers):
    # about 7 px wide, wider than max_hole_px, so it stays invalid.
    assert not valid[20:29, 30:35].any()
    assert valid[20:29, 40:60].all() and (view[20:29, 40:60] == (0, 0, 255)).all()


def test_small_depth_holes_are_filled_and_large_ones_stay():
    depth = np.full((30, 40), 2.0, np.float32)
    depth[:, 10] = 0.0  # a one-pixel crack
    depth[5:7, 20] = 0.0
    depth[15:27, 25:37] = 0.0  # a 12 x 12 hole
    filled = S.fill_small_holes(depth, max_hole_px=2)
    assert (filled[:, 10] == 2.0).all() and (filled[5:7, 20] == 2.0).all()
    assert (filled[17:25, 27:35] == 0).all() and (filled[15:27, 25:37] == 0).sum() >= 100
    assert np.array_equal(S.fill_small_holes(depth, 0), depth)


def test_fill_invalid_keeps_valid_pixels_and_fills_the_rest_smoothly():
    h, w = 40, 60
    xx = np.tile(np.linspace(0, 255, w), (h, 1))
    image = np.stack([xx, xx, np.full_like(xx, 100)], 2).astype(np.uint8)  # a horizontal ramp
    valid = np.ones((h, w), bool)
    valid[10:30, 20:40] = False
    broken = image.copy()
    broken[~valid] = 0
    filled = S.fill_invalid(broken, valid)
    assert np.array_equal(filled[valid], image[valid])
    # The gap is filled with values of the ramp around it (within its range, no black, no flat mean).
    assert mean_abs(filled, image, ~valid) < 25 and filled[~valid].min() > 60
    assert filled[20, 21, 0] < filled[20, 38, 0]


# ---- poses and training views -------------------------------------------------------------------------------
def test_perturbation_is_gaussian_in_the_camera_frame_and_seeded():
    T = motion([30.0, -50.0, 120.0], [1.0, 2.0, 3.0])
    news = np.stack([S.perturb_pose(T, 0.1, 10.0, np.random.default_rng(k)) for k in range(3000)])
    rel = invert_T(T) @ news  # each perturbation in the camera frame
    R = news[:, :3, :3]
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9) and np.allclose(np.linalg.det(R), 1.0)
    assert np.std(rel[:, :3, 3], axis=0) == pytest.approx([0.1] * 3, rel=0.08)
    rotvec_deg = np.degrees(Rotation.from_matrix(rel[:, :3, :3]).as_rotvec())
    assert np.std(rotvec_deg, axis=0) == pytest.approx([10.0] * 3, rel=0.08)
    assert np.abs(rel[:, :3, 3].mean(0)).max() < 0.01
    assert np.array_equal(S.perturb_pose(T, 0.1, 10, np.random.default_rng(5)),
                          T @ S.camera_motion(0.1, 10, np.random.default_rng(5)))
    v = np.array([0.3, -0.2, 0.5])
    assert np.allclose(S.rotation_from_rotvec(v), Rotation.from_rotvec(v).as_matrix())


def test_synthesize_by_mode_rejects_poor_views_and_fills_accepted_ones(kitchen_frame):
    image, depth, K = kitchen_frame
    rng = np.random.default_rng(0)
    rot = S.synthesize(image, None, K, SynthesisConfig(mode="rotation", min_valid=0.0), rng)
    assert np.array_equal(rot.T_src_new[:3, 3], np.zeros(3)) and rot.image.shape == image.shape
    assert 0 < rot.valid_fraction < 1 and rot.image.reshape(-1, 3).min(1).max() > 0
    dep = S.synthesize(image, depth, K, SynthesisConfig(mode="depth", min_valid=0.0), rng)
    assert np.linalg.norm(dep.T_src_new[:3, 3]) > 0
    assert S.synthesize(image, None, K, SynthesisConfig(mode="depth"), rng) is None  # no depth: no view
    assert S.synthesize(image, depth, K, SynthesisConfig(mode="depth", min_valid=1.0), rng) is None


# ---- configuration ------------------------------------------------------------------------------------------
def test_config_round_trip_yaml_checkpoint_and_old_checkpoints(tmp_path):
    path = tmp_path / "synthesis.yaml"
    path.write_text(yaml.safe_dump({"train": {"synthesis": {"mode": "depth", "fraction": 0.25, "sigma_deg": 5}}}))
    _, train_cfg, _ = load_yaml(path, ModelConfig(), TrainConfig(), SampleConfig())
    assert train_cfg.synthesis == SynthesisConfig(mode="depth", fraction=0.25, sigma_deg=5.0)
    ckpt = {"model_config": ModelConfig().model_dump(), "train_config": train_cfg.model_dump(),
            "normalization": PoseNormalization((0.0, 0.0, 0.0), 1.0).to_dict()}
    assert ckpt["train_config"]["synthesis"]["mode"] == "depth"
    assert configs_from(ckpt, "x.pt")[1] == train_cfg
    old = dict(ckpt["train_config"])
    del old["synthesis"]  # written before synthesis existed
    assert configs_from({**ckpt, "train_config": old}, "old.pt")[1].synthesis.mode == "off"
    assert TrainConfig().synthesis.mode == "off"


@pytest.mark.parametrize("fields, message", [
    ({"mode": "nerf"}, r"\[synthesis\.mode\]: expected one of off, rotation, depth"),
    ({"fraction": 1.5}, r"\[synthesis\.fraction\]: expected a fraction"),
    ({"min_valid": -0.1}, r"\[synthesis\.min_valid\]"),
    ({"sigma_deg": -1.0}, r"\[synthesis\.sigma_deg\]: expected a number >= 0"),
    ({"sigma_t_m": float("nan")}, r"\[synthesis\.sigma_t_m\]"),
])
def test_bad_synthesis_fields_are_refused(fields, message):
    with pytest.raises(InputError, match=message):
        TrainConfig(synthesis=SynthesisConfig(**fields))


# ---- the training stream ------------------------------------------------------------------------------------
def tiny_kitchen(root, depth: bool = True, n: int = 6):
    make_sevenscenes(root, {"seq-01": n})
    if depth:
        yy, xx = np.mgrid[0:H, 0:W]
        for i in range(n):
            mm = (1500 + 20 * xx + 10 * yy + 50 * i).astype(np.uint16)
            ok, buf = cv2.imencode(".png", mm)
            (root / "seq-01" / f"frame-{i:06d}.depth.png").write_bytes(buf.tobytes())
    return str(root / "seq-01")


def pose_of(batch, k: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = batch.R_B33[k].double().numpy(), batch.t_B3[k].double().numpy()
    return T


def test_stream_replaces_frames_by_views_at_nearby_poses_and_resumes(tmp_path):
    spec = tiny_kitchen(tmp_path)
    seq = SevenScenesSequence(spec, odometry_noise=None)
    cfg = SynthesisConfig(mode="rotation", fraction=1.0, min_valid=0.0)

    def synthesising(rngs):
        stream = SequenceStream([seq], TINY, 4, seed=0, synthesis=cfg, synthesis_rng=rngs.numpy("synthesis"))
        return rngs.source("data", stream)

    rngs = RngRegistry(3)
    stream = synthesising(rngs)
    plain = SequenceStream([seq], TINY, 4, seed=0)
    state = rngs.state_dict()
    a, b = stream.next_batch(), plain.next_batch()
    for k in range(4):
        rel = invert_T(pose_of(b, k)) @ pose_of(a, k)  # the same frame order: the view's pose in its frame's camera
        assert np.linalg.norm(rel[:3, 3]) < 1e-5  # rotation mode: the camera turns, it does not move
        assert 0.5 < np.degrees(rotation_angle(rel[:3, :3])) < 60
    assert not torch.equal(a.images, b.images)
    again_rngs = RngRegistry(3)
    again = synthesising(again_rngs)
    again_rngs.load_state_dict(state, where="test")
    assert torch.equal(again.next_batch().images, a.images)
    plain_rngs = RngRegistry(3)
    make_stream([spec], TINY, 4, plain_rngs)
    assert plain_rngs.names == ("data",)  # without synthesis a stream makes no synthesis generator


def test_depth_mode_needs_depth_and_scenes_refuse_synthesis(tmp_path):
    spec = tiny_kitchen(tmp_path / "nodepth", depth=False)
    with pytest.raises(InputError, match=r"train config \[synthesis\.mode\]: .*seq-01.* has no depth"):
        make_stream([spec], TINY, 4, RngRegistry(0), synthesis=SynthesisConfig(mode="depth"))
    make_stream([spec], TINY, 4, RngRegistry(0), synthesis=SynthesisConfig(mode="rotation"))  # needs none
    with pytest.raises(InputError, match=r"\[synthesis\.mode\]: synthetic:ceiling.* renders every pose exactly"):
        make_stream(["synthetic:ceiling?image_size=32"], TINY, 4, RngRegistry(0),
                    synthesis=SynthesisConfig(mode="rotation"))


def test_training_with_depth_synthesis_stores_it_and_resumes_exactly(tmp_path):
    spec = tiny_kitchen(tmp_path / "data")
    cfg = TrainConfig(iters=6, batch_size=4, latent_samples=4, val_every=0, ckpt_every=3, log_every=1,
                      schedule_reference_iters=1, synthesis=SynthesisConfig(mode="depth", fraction=1.0, min_valid=0.0))
    whole = train([spec], tmp_path / "whole.pt", TINY, cfg, device="cpu")
    train([spec], tmp_path / "split.pt", TINY, updated(cfg, iters=3), device="cpu")
    resumed = train([spec], tmp_path / "split.pt", iters=6, resume=True, device="cpu")
    assert [r["loss"] for r in resumed.history["loss"]] == [r["loss"] for r in whole.history["loss"]]
    stored = read_checkpoint(tmp_path / "whole.pt")["train_config"]["synthesis"]
    assert stored == cfg.synthesis.model_dump() and stored["mode"] == "depth"
    assert yaml.safe_load(yaml_path(tmp_path / "whole.pt").read_text())["train_config"]["synthesis"]["mode"] == "depth"


def test_an_unquoted_yaml_off_is_explained(tmp_path):
    path = tmp_path / "off.yaml"
    path.write_text("train:\n  synthesis:\n    mode: off\n")  # YAML 1.1 reads this as false
    expected = r"train \[synthesis\.mode\]: expected one of off, rotation, depth, got False .*quote it"
    with pytest.raises(InputError, match=expected):
        load_yaml(path, ModelConfig(), TrainConfig(), SampleConfig())
    path.write_text('train:\n  synthesis:\n    mode: "off"\n')
    assert load_yaml(path, ModelConfig(), TrainConfig(), SampleConfig())[1].synthesis.mode == "off"
