"""The baselines (apr, mdn, wta): interface, rotations, checkpoints, seeded sampling, learning, and the modes each
one finds on the colors scene (three colours x three repeats: every image has three true modes 3 m apart)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from reloc.cli import main
from reloc.config import AugmentConfig, ModelConfig, TrainConfig
from reloc.data import open_scene
from reloc.evaluation.metrics import mode_scores, rotation_error_deg
from reloc.inference.sampling import sample
from reloc.models import METHODS, build_model
from reloc.models.base import PoseNormalization
from reloc.models.baselines import WTAPosePosterior
from reloc.models.checkpoint import load_checkpoint, save_checkpoint
from reloc.training.train import derived_seed, train

torch.set_num_threads(1)  # tiny models: one thread beats two on a shared 2-core machine

BASELINES = ("apr", "mdn", "wta")
TINY = ModelConfig(backbone="resnet10", base_width=4, image_size=16, resize_size=16, hidden_dim=32, embed_dim=32,
                   decoder_depth=2, encoder_depth=2)
NORM = PoseNormalization((1.0, 2.0, 3.0), 2.0)
COLORS = "synthetic:colors?image_size=16"  # 3 colours x 3 repeats, 1 m apart: 3 modes per image
NO_AUG = AugmentConfig(random_crop=False, blur_prob=0.0)


def tiny(method, cfg=TINY):
    torch.manual_seed(0)
    return build_model(method, cfg, NORM)


def random_rotations(n, seed=0):
    from scipy.spatial.transform import Rotation

    return torch.tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float32)


def assert_rotations(R):
    eye = torch.eye(3, dtype=R.dtype).expand(R.shape)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=1e-5)


def test_the_registry_names_every_method_whichever_module_is_imported_first():
    assert {"cvae", *BASELINES} <= set(METHODS)
    code = "import reloc.models.baselines; from reloc.models import METHODS; print(sorted(METHODS))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['apr', 'cvae', 'mdn', 'wta']"


@pytest.mark.parametrize("method", BASELINES)
@pytest.mark.parametrize("batch", [1, 3])
def test_shapes_rotations_and_loss(method, batch):
    model = tiny(method).eval()
    images = torch.rand(batch, 3, 16, 16)
    R, t = model.sample(images, 7, generator=torch.Generator().manual_seed(0))
    assert R.shape == (batch, 7, 3, 3) and t.shape == (batch, 7, 3)
    assert_rotations(R)
    assert torch.isfinite(t).all()
    model.train()
    b = max(batch, 2)  # BatchNorm in training needs more than one image
    loss, terms = model(torch.rand(b, 3, 16, 16), random_rotations(b), torch.randn(b, 3), step=0,
                        cfg=TrainConfig(latent_samples=20), generator=torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert {"rot", "trans"} <= set(terms) and all(v.ndim == 0 and not v.requires_grad for v in terms.values())
    loss.backward()  # every parameter takes part (DistributedDataParallel requires it)
    assert all(p.grad is not None for p in model.parameters())


def test_apr_is_a_delta_posterior():
    model = tiny("apr").eval()
    R, t = model.sample(torch.rand(2, 3, 16, 16), 5, generator=torch.Generator().manual_seed(0))
    assert torch.equal(R, R[:, :1].expand_as(R)) and torch.equal(t, t[:, :1].expand_as(t))
    assert not torch.equal(t[0], t[1])  # ... one pose per image, not one for all


def test_mdn_samples_follow_its_mixture():
    """Components set by hand: two with weights 0.75 / 0.25 and known spreads; the samples must match."""
    model = tiny("mdn").eval()
    k = model.n_components
    bias = torch.zeros(k, 10)
    bias[:, 3], bias[:, 7] = 1.0, 1.0  # 6-D identity rotation: columns e1, e2
    bias[0, :3], bias[1, :3] = torch.tensor([0.5, 0.0, 0.0]), torch.tensor([-0.5, 0.0, 0.0])
    bias[:, 9] = -30.0  # the other components never get picked ...
    bias[0, 9], bias[1, 9] = math.log(0.75), math.log(0.25)  # ... and these two hold 0.75 and 0.25
    sigma_t, sigma_r = 0.02, 0.05  # normalised units, radians
    with torch.no_grad():
        model.pose_out.weight.zero_()
        model.pose_out.bias.copy_(bias.flatten())
        model.spread_out.weight.zero_()
        model.spread_out.bias.copy_(torch.tensor([math.log(sigma_t), math.log(sigma_r)]).repeat(k))
    n = 4000
    R, t = sample(model, torch.rand(1, 3, 16, 16), n, generator=torch.Generator().manual_seed(1))
    R, t = R[0].double().numpy(), t[0].double().numpy()
    centre = np.array(NORM.center)
    first = t[:, 0] > centre[0]  # component 0 sits at +0.5 normalised = +1 m from the centre
    assert first.mean() == pytest.approx(0.75, abs=0.03)
    resid = t - centre - np.where(first[:, None], [1.0, 0, 0], [-1.0, 0, 0])
    assert resid.std(0) == pytest.approx([sigma_t * NORM.scale] * 3, rel=0.1)  # isotropic, in world units
    angle = np.radians(rotation_error_deg(R, np.eye(3)))
    assert np.sqrt(np.mean(angle**2)) == pytest.approx(np.sqrt(3) * sigma_r, rel=0.1)  # |w| of a 3-D Gaussian
    assert_rotations(torch.from_numpy(R))


def test_wta_supervises_the_best_fraction_alpha():
    assert [WTAPosePosterior.n_winners(m) for m in (10, 64, 1000)] == [1, 4, 50]


@pytest.mark.parametrize("method", BASELINES)
def test_checkpoint_round_trip_and_seeded_sampling(method, tmp_path):
    model = tiny(method).eval()
    path = save_checkpoint(tmp_path / "m.pt", model, TrainConfig(), iteration=0, data=[COLORS])
    assert yaml.safe_load((tmp_path / "m.pt.yaml").read_text())["method"] == method
    loaded = load_checkpoint(path)
    assert type(loaded) is type(model) and loaded.normalization == NORM
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[key], b[key]) for key in a)
    images = torch.rand(2, 3, 16, 16)

    def draw(m, seed):
        return sample(m, images, 50, generator=torch.Generator().manual_seed(seed))

    R1, t1 = draw(model, 3)
    R2, t2 = draw(loaded, 3)
    assert torch.equal(R1, R2) and torch.equal(t1, t2)
    _, t3 = draw(loaded, 4)
    assert torch.equal(t1, t3) == (method == "apr")  # a delta posterior ignores the generator


@pytest.mark.parametrize("method", BASELINES)
def test_a_short_run_reduces_the_loss(method, tmp_path):
    cfg = TrainConfig(iters=80, batch_size=8, lr=3e-3, latent_samples=32, val_every=0, ckpt_every=10_000, log_every=1,
                      augment=NO_AUG)
    torch.manual_seed(derived_seed(cfg.seed, 0, "init"))  # the initialisation train() will start from
    model = build_model(method, TINY, PoseNormalization.from_bounds([0, 0, 0], [8, 0, 0])).eval()
    scene = open_scene(COLORS)
    poses = scene.view_pose(np.arange(9))
    images = torch.tensor(np.stack([scene.render(T) for T in poses])).permute(0, 3, 1, 2).float() / 255
    R, t = torch.tensor(poses[:, :3, :3]).float(), torch.tensor(poses[:, :3, 3]).float()

    def held_out_loss(m):
        with torch.no_grad():
            return float(m.eval()(images, R, t, step=0, cfg=cfg, generator=torch.Generator().manual_seed(0))[0])

    before = held_out_loss(model)
    result = train([COLORS], tmp_path / "m.pt", TINY, cfg, method=method, device="cpu")
    after = held_out_loss(result.model)
    assert after < before - 0.5  # d_pose starts near 2-3 (random rotations, lambda_t = 4)
    rows = result.history["loss"]
    assert np.mean([r["rot"] for r in rows[-10:]]) < 0.5 * np.mean([r["rot"] for r in rows[:10]])


def view_frames(scene):
    poses = scene.view_pose(np.arange(scene.n_views))
    return [(scene.render(T), scene.modes(T)) for T in poses]


@pytest.fixture(scope="module")
def colors_models(tmp_path_factory):
    """Each baseline trained 600 steps on the colors scene (about 5-8 s each on a shared core)."""
    d = tmp_path_factory.mktemp("colors")
    model_cfg = ModelConfig(backbone="resnet10", base_width=4, image_size=16, resize_size=16, hidden_dim=64,
                            embed_dim=32, decoder_depth=3)
    cfg = TrainConfig(iters=600, batch_size=16, lr=3e-3, latent_samples=64, val_every=0, ckpt_every=10_000,
                      augment=NO_AUG)
    return {m: train([COLORS], d / f"{m}.pt", model_cfg, cfg, method=m, device="cpu").model for m in BASELINES}


def scores(model, threshold, n=300):
    """Mean mode coverage and precision over the 9 views (reloc.evaluation.metrics.mode_scores, share 0.25)."""
    got = []
    for image, modes in view_frames(open_scene(COLORS)):
        R, t = sample(model, image, n, generator=torch.Generator().manual_seed(0))
        assert len(modes) == 3
        got.append(mode_scores(R[0], t[0], modes, threshold=threshold))
    return tuple(np.mean(got, axis=0))


def test_colors_modes_apr_collapses_to_one(colors_models):
    """A delta posterior can hold at most one of three modes 3 m apart; APR's d_pose optimum is their geometric
    median, the middle one, so its single pose lands on a true mode (precision 1 at 1 m)."""
    coverage, precision = scores(colors_models["apr"], (1.0, 20.0))
    assert coverage == pytest.approx(1 / 3)
    assert precision > 0.6  # observed 1.0: the middle mode


def test_colors_modes_mdn_places_its_components_on_all_of_them(colors_models):
    """Observed over seeds 0-3: coverage 1.0 and precision 0.73-0.93 within 0.5 m (a spread of samples uniform
    along the 9 m line would give precision 0.3); at 0.3 m coverage is 0.78-1.0."""
    coverage, precision = scores(colors_models["mdn"], (0.5, 20.0))
    assert coverage >= 0.85
    assert precision > 0.55


def test_colors_modes_wta_reaches_all_of_them(colors_models):
    """600 steps spread WTA's samples over the whole line (every mode within 1 m, where APR reaches one and an
    untrained decoder only the middle one); sharpening them onto the modes takes longer, see the slow test.
    Observed over seeds 0-3: coverage 1.0 at 1 m, precision 0.58-0.63 (uniform along the line: about 0.6)."""
    coverage, _ = scores(colors_models["wta"], (1.0, 20.0))
    assert coverage >= 0.85


@pytest.mark.slow
def test_colors_modes_wta_sharpens_with_training(tmp_path):
    """2500 steps (about 25 s): WTA's samples gather on the modes: observed coverage 1.0 and precision 0.53-0.63
    within 0.5 m after 2000 steps (a spread uniform along the line: 0.3)."""
    model_cfg = ModelConfig(backbone="resnet10", base_width=4, image_size=16, resize_size=16, hidden_dim=64,
                            embed_dim=32, decoder_depth=3)
    cfg = TrainConfig(iters=2500, batch_size=16, lr=3e-3, latent_samples=64, val_every=0, ckpt_every=10_000,
                      augment=NO_AUG)
    model = train([COLORS], tmp_path / "wta.pt", model_cfg, cfg, method="wta", device="cpu").model
    coverage, precision = scores(model, (0.5, 20.0))
    assert coverage >= 0.85
    assert precision > 0.45


@pytest.mark.parametrize("method", BASELINES)
def test_cli_train_evaluate_localize(method, tmp_path):
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump({
        "model": {k: getattr(TINY, k) for k in ("backbone", "base_width", "image_size", "resize_size",
                                                "hidden_dim", "embed_dim", "decoder_depth")},
        "train": {"batch_size": 4, "latent_samples": 8, "val_every": 0, "augment": {"random_crop": False}}}))
    ckpt = str(tmp_path / "m.pt")
    assert main(["train", "--preset", "paper", "--method", method, "--data", COLORS, "--out", ckpt, "--config",
                 str(tmp_path / "tiny.yaml"), "--iters", "3", "--device", "cpu", "--no-progress"]) == 0
    assert yaml.safe_load((tmp_path / "m.pt.yaml").read_text())["method"] == method
    assert main(["evaluate", "--checkpoint", ckpt, "--data", COLORS + "&n=4", "--json", str(tmp_path / "e.json"),
                 "--n", "20", "--device", "cpu", "--no-progress"]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["n_images"] == 4
    assert main(["localize", "--checkpoint", ckpt, "--sequence", "synthetic:colors?image_size=16&frames=5",
                 "--particles", "100", "--samples", "20", "--json", str(tmp_path / "l.json"), "--device", "cpu",
                 "--no-progress"]) == 0
    assert (tmp_path / "l.json").is_file()
