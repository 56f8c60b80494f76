"""Checkpoints rebuild the model from the file alone and refuse anything they cannot trust."""

import pytest
import torch
import yaml

from reloc.config import TrainConfig
from reloc.errors import CheckpointError
from reloc.models.checkpoint import FORMAT_VERSION, load_checkpoint, read_checkpoint, save_checkpoint, yaml_path
from tests.reloc.models.test_model import NORM, tiny_model

torch.set_num_threads(1)


def saved(tmp_path, **kwargs):
    model = tiny_model(pooling="flatten", coord_channels=True)
    with torch.no_grad():  # make the BatchNorm buffers non-trivial so the test sees them travel
        model.train()(torch.rand(4, 3, 16, 16), torch.eye(3).expand(4, 3, 3), torch.zeros(4, 3), step=0,
                      cfg=TrainConfig(latent_samples=2))
    path = tmp_path / "model.pt"
    save_checkpoint(path, model, TrainConfig(lr=3e-4), iteration=7, data=["synthetic:colors"], **kwargs)
    return model.eval(), path


def test_round_trip_rebuilds_an_identical_model(tmp_path):
    model, path = saved(tmp_path, inference_precision="bf16")
    loaded = load_checkpoint(path)
    assert loaded.config == model.config and loaded.normalization == NORM and loaded.method == "cvae"
    assert loaded.inference_precision == "bf16" and loaded.data_specs == ["synthetic:colors"]
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    x = torch.rand(2, 3, 16, 16)
    Ra, ta = model.sample(x, 20, generator=torch.Generator().manual_seed(3))
    Rb, tb = loaded.sample(x, 20, generator=torch.Generator().manual_seed(3))
    assert torch.equal(Ra, Rb) and torch.equal(ta, tb)
    meta = yaml.safe_load(yaml_path(path).read_text())
    assert meta["train_config"]["lr"] == 3e-4 and meta["model_config"]["pooling"] == "flatten"
    assert meta["normalization"] == {"center": [1.0, 2.0, 3.0], "scale": 2.0}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt", "model.pt.yaml"]  # no temporaries left


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"definitely not a zip file")
    with pytest.raises(CheckpointError, match="not a torch checkpoint"):
        load_checkpoint(junk)
    torch.save({"weights": torch.zeros(3)}, junk)
    with pytest.raises(CheckpointError, match="not a cvae-reloc checkpoint"):
        load_checkpoint(junk)


def rewrite(path, change):
    ckpt = torch.load(path, weights_only=True)
    change(ckpt)
    torch.save(ckpt, path)


def test_incompatible_version(tmp_path):
    _, path = saved(tmp_path)
    rewrite(path, lambda c: c.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(CheckpointError, match=r"format_version.*version 2"):
        read_checkpoint(path)


def test_incompatible_config(tmp_path):
    _, path = saved(tmp_path)
    rewrite(path, lambda c: c["model_config"].update(attention_heads=8))
    with pytest.raises(CheckpointError, match="incompatible config.*attention_heads"):
        load_checkpoint(path)


def test_weights_that_do_not_fit_the_config(tmp_path):
    _, path = saved(tmp_path)
    rewrite(path, lambda c: c["model_config"].update(hidden_dim=48))
    with pytest.raises(CheckpointError, match=r"\[model_state\]"):
        load_checkpoint(path)


def test_unknown_method(tmp_path):
    _, path = saved(tmp_path)
    rewrite(path, lambda c: c.update(method="diffusion"))
    with pytest.raises(CheckpointError, match="unknown method 'diffusion'"):
        load_checkpoint(path)
