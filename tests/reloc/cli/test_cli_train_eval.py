"""`reloc train`, `reloc evaluate`, `reloc sample` end to end on a tiny model, and their error lines."""

import json

import cv2
import numpy as np
import pytest
import torch
import yaml

from reloc.cli import main

torch.set_num_threads(1)

COLORS = "synthetic:colors?repeats=2&image_size=16"
TINY_YAML = {
    "model": {"backbone": "resnet10", "base_width": 4, "image_size": 16, "resize_size": 16, "hidden_dim": 32,
              "embed_dim": 32, "decoder_depth": 2, "encoder_depth": 2},
    "train": {"batch_size": 4, "latent_samples": 4, "val_every": 2, "val_size": 4, "val_samples": 20,
              "ckpt_every": 2, "augment": {"random_crop": False}},
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "tiny.yaml").write_text(yaml.safe_dump(TINY_YAML))
    rc = main(["train", "--preset", "paper", "--data", COLORS, "--out", str(d / "m.pt"), "--config",
               str(d / "tiny.yaml"), "--iters", "3", "--seed", "5", "--device", "cpu", "--no-progress"])
    assert rc == 0
    return d


def test_train_writes_checkpoint_and_config(trained):
    meta = yaml.safe_load((trained / "m.pt.yaml").read_text())
    assert meta["iteration"] == 3 and meta["method"] == "cvae" and meta["data"] == [COLORS]
    assert meta["train_config"]["seed"] == 5 and meta["model_config"]["base_width"] == 4
    assert meta["normalization"] == {"center": [2.5, 0.0, 0.0], "scale": 2.5}  # 6 views 1 m apart
    ckpt = torch.load(trained / "m.pt", weights_only=True)
    assert [v["iter"] for v in ckpt["history"]["val"]] == [2]


def test_resume_extends_and_refuses_silent_overwrite(trained, tmp_path, capsys):
    out = tmp_path / "r.pt"
    out.write_bytes((trained / "m.pt").read_bytes())
    assert main(["train", "--data", COLORS, "--out", str(out), "--resume", "--iters", "5", "--device", "cpu",
                 "--no-progress"]) == 0
    assert yaml.safe_load((tmp_path / "r.pt.yaml").read_text())["iteration"] == 5
    assert main(["train", "--data", COLORS, "--out", str(out), "--iters", "2", "--no-progress"]) == 2
    assert "already exists" in capsys.readouterr().err


def test_evaluate_writes_exactly_the_documented_json(trained, capsys):
    out = trained / "eval.json"
    assert main(["evaluate", "--checkpoint", str(trained / "m.pt"), "--data", COLORS + "&n=6", "--json", str(out),
                 "--n", "50", "--gamma", "0.2", "--device", "cpu", "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert set(result) == {"recall", "gamma", "median_translation_m", "median_rotation_deg", "n_images",
                           "mode_coverage", "mode_precision", "data", "sampling", "provenance"}
    assert set(result["provenance"]) == {"command", "commit", "cpu", "created", "checkpoint", "checkpoint_sha256"}
    assert result["provenance"]["command"].startswith("reloc evaluate --checkpoint")
    assert result["sampling"] == {"n": 50, "precision": "fp32", "seed": 0, "importance_factor": 1}
    assert set(result["recall"]) == {"0.1m_10deg", "0.2m_15deg", "0.3m_20deg"}
    assert result["gamma"] == 0.2 and result["n_images"] == 6
    assert all(0 <= v <= 1 for v in result["recall"].values())
    assert "recall@0.3m_20deg" in capsys.readouterr().out


def test_sample_from_a_dataset_frame_with_plot(trained):
    out, plot = trained / "s.npz", trained / "s.png"
    assert main(["sample", "--checkpoint", str(trained / "m.pt"), "--data", COLORS + "&n=3", "--frame", "1",
                 "--n", "64", "--out", str(out), "--plot", str(plot), "--axes", "x,yaw", "--device", "cpu"]) == 0
    z = np.load(out)
    assert z["R_N33"].shape == (64, 3, 3) and z["t_N3"].shape == (64, 3)
    assert z["T_gt_44"].shape == (4, 4) and z["true_modes_N44"].shape == (2, 4, 4)
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 100


def test_sample_from_an_image_file(trained, tmp_path):
    path = tmp_path / "gray.png"
    cv2.imwrite(str(path), np.full((20, 30), 128, np.uint8))  # grayscale file: replicated to RGB on reading
    assert main(["sample", "--checkpoint", str(trained / "m.pt"), "--image", str(path), "--n", "10",
                 "--out", str(tmp_path / "s.npz"), "--device", "cpu"]) == 0
    assert set(np.load(tmp_path / "s.npz")) == {"R_N33", "t_N3"}


@pytest.mark.parametrize("argv, message", [
    (["evaluate", "--checkpoint", "{d}/eval.json", "--data", COLORS, "--json", "{d}/x.json"], "not a torch"),
    (["evaluate", "--checkpoint", "{d}/none.pt", "--data", COLORS, "--json", "{d}/x.json"], "not found"),
    (["sample", "--checkpoint", "{d}/m.pt", "--image", "{d}/none.png", "--out", "{d}/x.npz"], "not an image"),
    (["sample", "--checkpoint", "{d}/m.pt", "--data", COLORS, "--out", "{d}/x.npz", "--plot", "{d}/p.png",
      "--axes", "roll"], "--axes"),
    (["train", "--preset", "paper", "--data", COLORS, "--out", "{d}/y.pt", "--config", "{d}/bad.yaml"], "unknown key"),
    (["evaluate", "--checkpoint", "{d}/m.pt", "--data", COLORS, "--json", "{d}/x.json", "--importance-factor", "0"],
     "--importance-factor must be a whole number >= 1"),
    (["evaluate", "--checkpoint", "{d}/m.pt", "--data", COLORS, "--json", "{d}/x.json", "--importance-factor", "4"],
     "needs a checkpoint trained with an importance critic"),
    (["train", "--data", COLORS, "--out", "{d}/m.pt", "--resume", "--seed", "3"], "keeps the configuration"),
])
def test_bad_input_gives_one_error_line(trained, capsys, argv, message):
    (trained / "eval.json").write_text("{}")
    (trained / "bad.yaml").write_text("model:\n  widht: 3\n")
    assert main([a.format(d=trained) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("data, method, notes", [
    ("synthetic:colors", "cvae", ["ambiguous_fraction 0.15 is for synthetic scenes with landmarks"]),
    ("synthetic:ceiling", "mdn", ["importance critic is the CVAE's; none for --method mdn"]),
])
def test_the_default_recipe_trains_on_any_data_and_method(tmp_path, capsys, data, method, notes):
    """The cpu recipe's ceiling-only settings (views without landmarks, the CVAE's critic) are turned off, with a
    note, where they cannot apply, instead of refusing the run."""
    out = tmp_path / "m.pt"
    short = tmp_path / "short.yaml"  # no critic stage of 16 000 iterations in a test
    short.write_text("train:\n  critic_iters: 0\n  critic_pool: 0\n")
    assert main(["train", "--preset", "cpu", "--data", data, "--method", method, "--iters", "2", "--out", str(out),
                 "--config", str(short), "--device", "cpu", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    for note in notes:
        assert note in printed
    stored = yaml.safe_load((tmp_path / "m.pt.yaml").read_text())
    assert stored["model_config"]["critic_depth"] == (3 if method == "cvae" else 0)
    assert stored["train_config"]["ambiguous_fraction"] == (0.0 if data == "synthetic:colors" else 0.15)
