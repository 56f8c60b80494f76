"""Training that diverges stops with the last good checkpoint kept; checkpoints and samples holding NaN are
refused; a resumed run must match its checkpoint; the checkpoint path is checked before training starts."""

import pytest
import torch
import yaml

from reloc.cli import main
from reloc.config import ModelConfig, TrainConfig
from reloc.errors import CheckpointError, InputError, TrainingDivergedError
from reloc.models.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from reloc.training.train import train
from tests.reloc.models.test_model import TINY, tiny_model
from tests.reloc.training.test_train import COLORS, tiny_train_cfg

torch.set_num_threads(1)

MODEL = {"backbone": "resnet10", "base_width": 8, "image_size": 16, "resize_size": 16, "hidden_dim": 32,
         "embed_dim": 32, "decoder_depth": 2, "encoder_depth": 2}
TRAIN = {"batch_size": 4, "latent_samples": 4, "val_every": 0, "ckpt_every": 1, "log_every": 1,
         "augment": {"random_crop": False}}


def config(tmp_path, name="tiny.yaml", **train_overrides):
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"model": MODEL, "train": {**TRAIN, **train_overrides}}))
    return path


def run(capsys, *argv) -> tuple[int, list[str]]:
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err.strip().splitlines()


def train_cli(capsys, out, *extra, data=COLORS):
    return run(capsys, "train", "--data", data, "--out", out, "--device", "cpu", "--no-progress", *extra)


def listing(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A checkpoint of 2 iterations, trained through the CLI."""
    d = tmp_path_factory.mktemp("good")
    assert main(["train", "--preset", "paper", "--data", COLORS, "--out", str(d / "m.pt"), "--config",
                 str(config(d)), "--iters", "2", "--device", "cpu", "--no-progress"]) == 0
    return d / "m.pt"


# ---- divergence -----------------------------------------------------------------------------------------
def test_a_run_that_diverges_before_any_checkpoint_writes_none(tmp_path, capsys):
    cfg = config(tmp_path, lr=1e6, ckpt_every=100)
    before = listing(tmp_path)
    rc, err = train_cli(capsys, tmp_path / "d.pt", "--preset", "paper", "--config", cfg, "--iters", "20")
    assert rc == 2 and len(err) == 1
    assert "training diverged at iteration 2" in err[0] and "lr 1e+06" in err[0]
    assert "loss nan" in err[0] and "no checkpoint written" in err[0]
    assert listing(tmp_path) == before


def test_divergence_keeps_the_last_good_checkpoint_and_resume_continues_it(tmp_path, capsys):
    cfg = config(tmp_path, lr=1e6)
    out = tmp_path / "d.pt"
    rc, err = train_cli(capsys, out, "--preset", "paper", "--config", cfg, "--iters", "20")
    assert rc == 2 and len(err) == 1
    assert f"kept {out} from iteration 1" in err[0] and "--resume" in err[0]
    ckpt = read_checkpoint(out)  # finite weights, or it would refuse
    assert ckpt["iteration"] == 1
    kept = listing(tmp_path)
    rc, err = train_cli(capsys, out, "--resume")  # continues from iteration 1, and diverges the same way
    assert rc == 2 and len(err) == 1 and "at iteration 2" in err[0] and f"kept {out} from iteration 1" in err[0]
    assert listing(tmp_path) == kept


def test_the_critic_stage_stops_at_a_non_finite_loss(tmp_path):
    model_cfg = ModelConfig(**{**TINY.__dict__, "base_width": 8, "critic_depth": 2})
    cfg = TrainConfig(**{**tiny_train_cfg(iters=2).__dict__, "critic_weight": 0.0, "critic_iters": 6,
                         "critic_negatives": 5, "critic_lr": 1e30, "ckpt_every": 2})
    out = tmp_path / "c.pt"
    with pytest.raises(TrainingDivergedError, match=r"non-finite loss \(critic (nan|inf)\)") as info:
        train([COLORS], out, model_cfg, cfg, device="cpu")
    iteration = int(str(info.value).split("at iteration ")[1].split(":")[0])
    assert iteration > 2  # in the critic stage
    assert f"kept {out} from iteration" in str(info.value)
    assert load_checkpoint(out) is not None  # what was kept has finite weights


def test_non_finite_weights_are_never_written(tmp_path):
    model = tiny_model()
    with torch.no_grad():
        next(model.parameters())[0, 0, 0, 0] = float("nan")
    with pytest.raises(CheckpointError, match="not written: weight .* holds NaN"):
        save_checkpoint(tmp_path / "x.pt", model, TrainConfig(), iteration=1)
    assert list(tmp_path.iterdir()) == []


# ---- non-finite checkpoints and samples -----------------------------------------------------------------
def _tampered(good, path, name_part, value):
    ckpt = torch.load(good, weights_only=True)
    name = next(k for k in ckpt["model_state"] if name_part in k and ckpt["model_state"][k].is_floating_point())
    tensor = ckpt["model_state"][name]
    tensor[(0,) * tensor.ndim] = value
    torch.save(ckpt, path)
    return name


def test_a_checkpoint_holding_nan_is_refused_at_load(good, tmp_path, capsys):
    bad = tmp_path / "nan.pt"
    name = _tampered(good, bad, "", float("nan"))
    with pytest.raises(CheckpointError, match=f"model_state.{name}"):
        load_checkpoint(bad)
    rc, err = run(capsys, "evaluate", "--checkpoint", bad, "--data", COLORS + "&n=3", "--json", tmp_path / "e.json",
                  "--n", "5", "--device", "cpu", "--no-progress")
    assert rc == 2 and len(err) == 1 and str(bad) in err[0] and name in err[0] and "NaN or inf" in err[0]
    assert not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("command", ["sample", "evaluate"])
def test_non_finite_poses_are_refused_not_written(good, tmp_path, capsys, command):
    bad = tmp_path / "huge.pt"
    _tampered(good, bad, "decoder", 3e38)  # finite weights whose products overflow
    before = listing(tmp_path)
    if command == "sample":
        argv = ["sample", "--checkpoint", bad, "--data", COLORS + "&n=3", "--n", "16", "--out", tmp_path / "s.npz"]
    else:
        argv = ["evaluate", "--checkpoint", bad, "--data", COLORS + "&n=3", "--n", "16", "--json",
                tmp_path / "e.json", "--no-progress"]
    rc, err = run(capsys, *argv, "--device", "cpu")
    assert rc == 2 and len(err) == 1, err
    assert str(bad) in err[0] and "non-finite poses" in err[0]
    assert listing(tmp_path) == before


# ---- resume must match ----------------------------------------------------------------------------------
@pytest.fixture
def copy_of(good, tmp_path):
    out = tmp_path / "r.pt"
    out.write_bytes(good.read_bytes())
    return out


@pytest.mark.parametrize("extra, message", [
    (["--data", "synthetic:ceiling"], "--data: {out} was trained on ['" + COLORS + "']; got ['synthetic:ceiling']"),
    (["--data", COLORS, "--method", "regression"], "--method: {out} was trained with 'cvae'; got 'regression'"),
])
def test_resume_refuses_other_data_or_method(copy_of, capsys, extra, message):
    before = copy_of.read_bytes()
    rc, err = run(capsys, "train", "--out", copy_of, "--resume", "--device", "cpu", "--no-progress", *extra)
    assert rc == 2 and len(err) == 1 and message.format(out=copy_of) in err[0]
    assert copy_of.read_bytes() == before


def test_resume_names_the_same_data_from_another_folder(tmp_path, monkeypatch):
    from reloc.data import open_scene
    from sequences.writers import write_sequence

    write_sequence(open_scene(COLORS).training_set(8, seed=3), tmp_path / "seq", "folder", progress=False)
    monkeypatch.chdir(tmp_path)
    train(["seq"], tmp_path / "m.pt", TINY, tiny_train_cfg(iters=2), device="cpu")
    with pytest.raises(InputError, match="--data: .* was trained on \\['seq'\\]"):  # a sequence, not the scene
        train([COLORS], tmp_path / "m.pt", resume=True, device="cpu")
    assert train([str(tmp_path / "seq")], tmp_path / "m.pt", iters=3, resume=True, device="cpu").history["loss"]


def test_resume_refuses_an_exported_checkpoint(good, tmp_path, capsys):
    out = tmp_path / "w.pt"
    assert main(["export", "--checkpoint", str(good), "--out", str(out)]) == 0
    before = out.read_bytes()
    rc, err = train_cli(capsys, out, "--resume")
    assert rc == 2 and len(err) == 1 and str(out) in err[0] and "cannot be resumed" in err[0]
    assert out.read_bytes() == before


def test_an_explicit_same_method_resumes(copy_of, capsys):
    rc, _ = train_cli(capsys, copy_of, "--resume", "--method", "cvae", "--iters", "3")
    assert rc == 0 and read_checkpoint(copy_of)["iteration"] == 3


# ---- the checkpoint path ---------------------------------------------------------------------------------
def test_out_is_checked_before_training(tmp_path, capsys):
    (tmp_path / "dir.pt").mkdir()
    weights = tmp_path / "resnet.pth"
    weights.write_bytes(b"weights")
    before = listing(tmp_path)
    rc, err = train_cli(capsys, tmp_path / "dir.pt", "--preset", "paper", "--config", config(tmp_path, "c.yaml"))
    assert rc == 2 and len(err) == 1 and f"--out {tmp_path / 'dir.pt'}: a directory is in the way" in err[0]
    rc, err = train_cli(capsys, weights, "--preset", "paper", "--config", tmp_path / "c.yaml", "--backbone-weights",
                        weights, "--overwrite")
    assert rc == 2 and len(err) == 1 and "is an input of this run (--backbone-weights" in err[0]
    assert listing(tmp_path) == {**before, "c.yaml": (tmp_path / "c.yaml").read_bytes()}


def test_a_failed_checkpoint_write_keeps_the_previous_one(copy_of, capsys, monkeypatch):
    before = copy_of.read_bytes()

    def full_disk(*args, **kwargs):
        raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 640 vs 538")

    monkeypatch.setattr(torch, "save", full_disk)
    rc, err = train_cli(capsys, copy_of, "--resume", "--iters", "4")
    assert rc == 2 and len(err) == 1 and f"{copy_of}: cannot write" in err[0]
    assert copy_of.read_bytes() == before
    assert sorted(p.name for p in copy_of.parent.iterdir()) == ["r.pt"]  # no temporaries left
