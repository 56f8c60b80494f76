"""The backbone in ONNX Runtime gives torch's features and samples, within a stated tolerance."""

import pytest
import torch

from reloc.config import ModelConfig
from reloc.inference.engines import resolve_engine, set_default_engine
from reloc.inference.sampling import image_features, sample_tensors
from reloc.models import build_model
from reloc.models.base import PoseNormalization

pytest.importorskip("onnxruntime", reason="ONNX Runtime is not installed")
pytest.importorskip("onnx", reason="ONNX Runtime is not installed")

torch.set_num_threads(1)

CONFIGS = {
    "cpu-recipe-like": ModelConfig(backbone="resnet10", base_width=8, image_size=32, resize_size=32, pooling="flatten",
                                   coord_channels=True, hidden_dim=32, embed_dim=32, decoder_depth=2,
                                   encoder_depth=2, critic_depth=2),
    "paper-like": ModelConfig(backbone="resnet10", base_width=8, image_size=32, resize_size=32, hidden_dim=32,
                              embed_dim=32, decoder_depth=2, encoder_depth=2),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_onnxruntime_features_and_samples_equal_torch(name):
    torch.manual_seed(0)
    model = build_model("cvae", CONFIGS[name], PoseNormalization((0.0, 0.0, 0.0), 1.0)).eval()
    x = torch.rand(3, 3, 32, 32)
    f_torch = image_features(model, x, engine="torch")
    f_ort = image_features(model, x, engine="onnxruntime")
    rel = (f_ort - f_torch).abs().max() / f_torch.abs().max()
    assert f_ort.shape == f_torch.shape and rel < 1e-5, float(rel)
    factor = 2 if CONFIGS[name].critic_depth else 1
    R1, t1 = sample_tensors(model, x, 50, generator=torch.Generator().manual_seed(1), importance_factor=factor,
                            features=f_torch)
    R2, t2 = sample_tensors(model, x, 50, generator=torch.Generator().manual_seed(1), importance_factor=factor,
                            features=f_ort)
    torch.testing.assert_close(t2, t1, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(R2, R1, rtol=1e-4, atol=1e-4)


def test_the_session_follows_weight_changes():
    model = build_model("cvae", CONFIGS["paper-like"], PoseNormalization((0.0, 0.0, 0.0), 1.0)).eval()
    x = torch.rand(1, 3, 32, 32)
    before = image_features(model, x, engine="onnxruntime")
    with torch.no_grad():
        model.features.resnet.conv1.weight.mul_(2.0)
    after = image_features(model, x, engine="onnxruntime")
    torch.testing.assert_close(after, image_features(model, x, engine="torch"), rtol=1e-5, atol=1e-5)
    assert not torch.allclose(before, after)


def test_auto_picks_onnxruntime_only_for_cpu_fp32():
    assert resolve_engine("auto", torch.device("cpu"), torch.float32) == "onnxruntime"
    assert resolve_engine("auto", torch.device("cpu"), torch.bfloat16) == "torch"
    assert resolve_engine("auto", torch.device("cuda"), torch.float32) == "torch"
    assert resolve_engine("torch", torch.device("cpu"), torch.float32) == "torch"
    set_default_engine("auto")
