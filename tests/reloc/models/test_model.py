"""The network: shapes, rotations, the KL term, normalisation, torchvision-compatible ResNet weights."""

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from reloc.config import ModelConfig, TrainConfig
from reloc.errors import CheckpointError, InputError
from reloc.inference.sampling import sample
from reloc.models import build_model
from reloc.models.base import PoseNormalization, matrix_to_rotation_6d, rotation_6d_to_matrix
from reloc.models.cvae import kl_to_standard_normal
from reloc.models.resnet import ResNet, feature_map_size, fold_batchnorm, load_torchvision_weights

torch.set_num_threads(1)  # tiny models: one thread beats two on a shared 2-core machine

# A model small enough for tests: one block per stage, 4 channels, 16x16 input.
TINY = ModelConfig(backbone="resnet10", base_width=4, image_size=16, resize_size=16, hidden_dim=32,
                   embed_dim=32, decoder_depth=2, encoder_depth=2)
NORM = PoseNormalization((1.0, 2.0, 3.0), 2.0)


def tiny_model(**overrides):
    cfg = ModelConfig(**{**TINY.__dict__, **overrides})
    torch.manual_seed(0)
    return build_model("cvae", cfg, NORM)


def random_rotations(n, seed=0):
    from scipy.spatial.transform import Rotation

    return torch.tensor(Rotation.random(n, random_state=seed).as_matrix(), dtype=torch.float32)


@pytest.mark.parametrize("batch", [2, 5])  # batch 1 appears in the numpy test (eval mode)
@pytest.mark.parametrize("head", [dict(pooling="avg"), dict(pooling="flatten", coord_channels=True)])
def test_sample_and_loss_shapes(batch, head):
    model = tiny_model(**head)
    images = torch.rand(batch, 3, 16, 16)
    R, t = model.eval().sample(images, 7, generator=torch.Generator().manual_seed(0))
    assert R.shape == (batch, 7, 3, 3) and t.shape == (batch, 7, 3)
    model.train()
    loss, terms = model(images, random_rotations(batch), torch.randn(batch, 3), step=10,
                        cfg=TrainConfig(latent_samples=5), generator=torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert set(terms) == {"kl", "rot", "trans", "beta"}


def test_numpy_images_of_any_size_are_resized_and_give_numpy_samples():
    model = tiny_model().eval()
    image = np.random.default_rng(0).integers(0, 256, (50, 70, 3), dtype=np.uint8)
    R, t = sample(model, image, 9)
    assert isinstance(R, np.ndarray) and R.shape == (1, 9, 3, 3) and t.shape == (1, 9, 3)
    R2, _ = sample(model, np.stack([image, image]), 4)
    assert R2.shape == (2, 4, 3, 3)


@pytest.mark.parametrize("image, expected", [
    (np.zeros((32, 32), np.uint8), "shape"),  # grayscale
    (np.zeros((32, 32, 4), np.uint8), "shape"),  # RGBA
    (np.zeros((32, 32, 3), np.float32), "dtype"),
    (np.zeros((4, 4, 3), np.uint8), "too small"),
])
def test_unusable_images_are_rejected(image, expected):
    with pytest.raises(InputError, match=expected):
        sample(tiny_model(), image, 3)


def test_prepared_tensor_must_have_the_model_input_size():
    with pytest.raises(InputError, match=r"\(B, 3, 16, 16\)"):
        sample(tiny_model(), torch.rand(1, 3, 20, 20), 3)


def test_gram_schmidt_gives_rotations_and_gradients():
    x = torch.randn(200, 6, requires_grad=True)
    R = rotation_6d_to_matrix(x)
    eye = torch.eye(3).expand(200, 3, 3)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(200), atol=1e-5)
    (R * torch.randn(3, 3)).sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    R0 = random_rotations(10)
    assert torch.allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R0)), R0, atol=1e-6)


def test_kl_matches_numerical_integration():
    mu, logvar = np.array([0.7, -1.2]), np.array([-0.5, 0.9])
    expected = 0.0
    for m, lv in zip(mu, logvar, strict=True):
        q, p = stats.norm(m, np.exp(lv / 2)), stats.norm(0, 1)
        expected += integrate.quad(lambda z, q=q, p=p: q.pdf(z) * (q.logpdf(z) - p.logpdf(z)), -20, 20)[0]
    got = kl_to_standard_normal(torch.tensor(mu), torch.tensor(logvar)).item()
    assert got == pytest.approx(expected, rel=1e-6)
    assert kl_to_standard_normal(torch.zeros(4), torch.zeros(4)).item() == 0.0


def test_normalisation_maps_training_bounds_into_unit_box():
    norm = PoseNormalization.from_bounds([0.0, 0.0, 1.5], [4.8, 3.6, 1.5])
    assert norm.center == pytest.approx((2.4, 1.8, 1.5)) and norm.scale == pytest.approx(2.4)
    model = build_model("cvae", TINY, norm)
    corners = torch.tensor([[0.0, 0.0, 1.5], [4.8, 3.6, 1.5]])
    t_n = model.normalize_t(corners)
    assert t_n.abs().max() <= 1.0 + 1e-6 and t_n.abs().max() >= 1.0 - 1e-6
    assert torch.allclose(model.denormalize_t(t_n), corners)
    assert PoseNormalization.from_positions(np.zeros((3, 3))).scale > 0  # degenerate set stays usable


def test_samples_are_in_world_units():
    """Zero decoder output (normalised origin) must come back as the normalisation centre."""
    model = tiny_model().eval()
    with torch.no_grad():
        model.decoder[-1].weight.zero_()
        model.decoder[-1].bias.zero_()
    _, t = model.sample(torch.rand(2, 3, 16, 16), 5)
    assert torch.allclose(t, torch.tensor(NORM.center).expand(2, 5, 3))


def test_resnet18_names_are_torchvisions():
    keys = list(ResNet("resnet18").state_dict())
    assert len(keys) == 120  # torchvision's resnet18 has 122 entries, fc.weight and fc.bias included
    for k in ("conv1.weight", "bn1.running_var", "layer1.0.conv1.weight", "layer2.0.downsample.0.weight",
              "layer2.0.downsample.1.num_batches_tracked", "layer4.1.bn2.bias"):
        assert k in keys


@pytest.mark.parametrize("size", [16, 33, 128, 224])
def test_flatten_head_size_formula(size):
    net = ResNet("resnet10", 4).eval()
    assert net(torch.rand(1, 3, size, size)).shape[-1] == feature_map_size(size)


def test_torchvision_style_weights_load_by_name(tmp_path):
    cfg = ModelConfig(base_width=8)
    source = ResNet("resnet18", 8)
    state = dict(source.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.randn(1000, 64), torch.randn(1000)  # as in torchvision's file
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(state, path)
    for coord in (False, True):
        model = build_model("cvae", ModelConfig(**{**cfg.__dict__, "coord_channels": coord}), NORM)
        load_torchvision_weights(model.features.resnet, path)
        got = model.features.resnet.state_dict()
        for k, v in source.state_dict().items():
            if k == "conv1.weight" and coord:
                assert torch.equal(got[k][:, :3], v) and not got[k][:, 3:].any()
            else:
                assert torch.equal(got[k], v), k
    del state["layer3.1.conv2.weight"]
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="missing"):
        load_torchvision_weights(ResNet("resnet18", 8), path)
    with pytest.raises(CheckpointError, match="shape"):
        torch.save(dict(ResNet("resnet18", 16).state_dict()), path)
        load_torchvision_weights(ResNet("resnet18", 8), path)


def test_folding_batchnorm_keeps_the_features():
    net = ResNet("resnet18", base_width=8)
    with torch.no_grad():  # non-trivial running statistics and affine parameters
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5), m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5), m.bias.uniform_(-0.2, 0.2)
    net.eval()
    x = torch.rand(2, 3, 64, 64)
    ref = net(x)
    folded = fold_batchnorm(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert torch.allclose(folded(x), ref, atol=1e-4, rtol=1e-4)


def test_samples_do_not_depend_on_the_inference_copy():
    model = tiny_model().eval()
    images = np.random.default_rng(0).integers(0, 255, (2, 16, 16, 3), dtype=np.uint8)
    R1, t1 = sample(model, images, 50, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():  # change the weights: the cached folded copy must be rebuilt
        model.features.resnet.conv1.weight.mul_(1.5)
    R2, t2 = sample(model, images, 50, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():  # the model itself, no inference copy
        x = torch.tensor(images).permute(0, 3, 1, 2).float() / 255
        direct = model.sample_from_features(model.features(x), 50, torch.Generator().manual_seed(3))
    assert not np.allclose(t1, t2)
    np.testing.assert_allclose(R2, direct[0].double().numpy(), atol=1e-4)
    np.testing.assert_allclose(t2, model.denormalize_t(direct[1]).double().numpy(), atol=1e-4)
    # A weight whose data is swapped for another tensor (as .to() does) keeps its version counter: seen too.
    conv = model.features.resnet.conv1
    conv.weight.data = conv.weight.data * 0.5
    R3, t3 = sample(model, images, 50, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        direct = model.sample_from_features(model.features(x), 50, torch.Generator().manual_seed(3))
    assert not np.allclose(t2, t3)
    np.testing.assert_allclose(t3, model.denormalize_t(direct[1]).double().numpy(), atol=1e-4)


def test_invalid_model_config_is_named():
    with pytest.raises(InputError, match=r"\[pooling\]"):
        build_model("cvae", ModelConfig(pooling="max"), NORM)
    with pytest.raises(InputError, match="unknown method"):
        build_model("nope", TINY, NORM)


def test_image_conditioned_encoder_sees_the_image_everywhere_it_encodes():
    """encoder_input "pose+image": q(z | x, y) in the loss; the same pose encodes differently for two images,
    and a pose-only call is a clear error."""
    model = tiny_model(encoder_input="pose+image")
    images = torch.rand(3, 3, 16, 16)
    loss, _ = model.train()(images, random_rotations(3), torch.randn(3, 3), step=10,
                            cfg=TrainConfig(latent_samples=4), generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert model.encoder_image_embed[0].weight.grad.abs().sum() > 0  # the image reaches the encoder
    model.eval()
    with torch.no_grad():
        feats = model.features(images[:2])
        R = random_rotations(1).expand(2, 3, 3)
        mu, _ = model.encode(R, torch.zeros(2, 3), feats)
        assert not torch.allclose(mu[0], mu[1])
        mu_BN, _ = model.encode(R[:, None].expand(2, 5, 3, 3), torch.zeros(2, 5, 3), feats)  # broadcast
        torch.testing.assert_close(mu_BN[:, 0], mu)
    with pytest.raises(InputError, match="needs the image features"):
        model.encode(R, torch.zeros(2, 3))
    img = np.random.default_rng(3).integers(0, 255, (2, 16, 16, 3), dtype=np.uint8)
    R1, t1 = sample(model, img, 20, generator=torch.Generator().manual_seed(5))
    assert np.isfinite(t1).all() and R1.shape == (2, 20, 3, 3)


def test_unknown_encoder_input_is_named():
    with pytest.raises(InputError, match=r"encoder_input"):
        tiny_model(encoder_input="image")


def test_world_plus_camera_translation_head():
    from reloc.models.base import pose_from_output

    out = torch.randn(2, 5, 12)
    R, t = pose_from_output(out)
    R9, t9 = pose_from_output(out[..., :9])
    assert torch.allclose(R, R9) and torch.equal(t9, out[..., :3])
    # t = a + R b: the camera-frame part turns with the decoded rotation
    assert torch.allclose(t, out[..., :3] + torch.einsum("bmij,bmj->bmi", R, out[..., 9:12]), atol=1e-6)
    model = tiny_model(translation_head="world+camera")
    assert model.decoder[-1].out_features == 12
    R, t = model.eval().sample(torch.rand(2, 3, 16, 16), 4, generator=torch.Generator().manual_seed(0))
    assert R.shape == (2, 4, 3, 3) and t.shape == (2, 4, 3)
    with pytest.raises(InputError, match="translation_head"):
        ModelConfig(translation_head="camera")


def test_critic_takes_the_context_once_per_image():
    """The critic's first layer over [encoded pose, context], split into the pose's share and the context's
    (taken once per image): the same logits as the layer on the concatenated input, and the same gradients."""
    from reloc.models.base import CRITIC_FREQUENCIES, positional_encoding

    model = tiny_model(critic_depth=3)
    feats = torch.randn(3, model.features.out_dim)
    R = random_rotations(3 * 11, seed=4).reshape(3, 11, 3, 3)
    t = torch.randn(3, 11, 3)
    context = model.critic_context(feats)
    y = positional_encoding(torch.cat([t, matrix_to_rotation_6d(R)], -1), CRITIC_FREQUENCIES)
    reference = model.critic(torch.cat([y, context.unsqueeze(1).expand(-1, 11, -1)], -1)).squeeze(-1)
    logits = model.critic_logits(context, R, t)
    torch.testing.assert_close(logits, reference, atol=1e-5, rtol=1e-5)
    g1 = torch.autograd.grad(logits.square().sum(), model.critic[0][0].weight)[0]
    g2 = torch.autograd.grad(reference.square().sum(), model.critic[0][0].weight)[0]
    torch.testing.assert_close(g1, g2, atol=1e-5, rtol=1e-4)
