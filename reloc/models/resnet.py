"""ResNet trunk with torchvision's exact parameter names, and the image-feature head on top of it.

Written here rather than imported because torchvision only comes as a multi-GB CUDA build on our machines;
the names (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``, ...) match torchvision's so
its ImageNet file ``resnet18-f37072fd.pth`` loads with :func:`load_torchvision_weights`. ``fc`` is the
identity: the paper removes the last layer and uses the 512-d pooled features.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from reloc.config import ModelConfig
from reloc.errors import CheckpointError

STAGE_BLOCKS = {"resnet10": (1, 1, 1, 1), "resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """The convolutional trunk; ``forward`` returns the last feature map (B, 8w, ceil(H/32), ceil(W/32))."""

    def __init__(self, variant: str = "resnet18", base_width: int = 64, in_channels: int = 3):
        super().__init__()
        w = base_width
        self.conv1 = nn.Conv2d(in_channels, w, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(w)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes = w
        for i, blocks in enumerate(STAGE_BLOCKS[variant]):
            planes = w * 2**i
            stage = [BasicBlock(inplanes, planes, 1 if i == 0 else 2)]
            stage += [BasicBlock(planes, planes) for _ in range(blocks - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
            inplanes = planes
        self.fc = nn.Identity()  # the paper's "last layer set to identity"
        self.out_channels = inplanes
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def fold_batchnorm(resnet: ResNet) -> ResNet:
    """Fold every BatchNorm of an eval-mode ResNet into the convolution before it, in place.

    Inference only (the running statistics are baked into the weights); torch's ``fuse_conv_bn_eval`` does
    the algebra. Saves one memory-bound pass per convolution (measured in benchmarks/bench_sampling.py).
    """
    fuse = torch.nn.utils.fusion.fuse_conv_bn_eval
    resnet.conv1, resnet.bn1 = fuse(resnet.conv1, resnet.bn1), nn.Identity()
    for block in resnet.modules():
        if isinstance(block, BasicBlock):
            block.conv1, block.bn1 = fuse(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse(block.conv2, block.bn2), nn.Identity()
            if block.downsample is not None:
                block.downsample = nn.Sequential(fuse(block.downsample[0], block.downsample[1]), nn.Identity())
    return resnet


def feature_map_size(image_size: int) -> int:
    """Side of the last feature map: conv1, maxpool and three strided stages each halve it, rounding up."""
    s = image_size
    for _ in range(5):
        s = math.ceil(s / 2)
    return s


class FeatureExtractor(nn.Module):
    """Images in [0, 1], (B, 3, H, W) -> image features (B, feature_dim).

    ImageNet normalisation happens inside, so callers pass plain [0, 1] pixels. With ``coord_channels``
    two channels holding the pixel's x and y in [-1, 1] are appended before ``conv1`` (CoordConv).
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.coord_channels = cfg.coord_channels
        self.resnet = ResNet(cfg.backbone, cfg.base_width, 3 + 2 * cfg.coord_channels)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        if cfg.pooling == "avg":
            self.head = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
            self.out_dim = self.resnet.out_channels
        else:
            side = feature_map_size(cfg.image_size)
            self.head = nn.Sequential(nn.Flatten(), nn.Linear(self.resnet.out_channels * side * side,
                                                              cfg.feature_dim), nn.ReLU(inplace=True))
            self.out_dim = cfg.feature_dim

    # Set by the trainer for mixed-precision training (bf16 on CPUs that do it natively: ~2.7x faster at
    # 128 px); used only in train mode, so evaluation and sampling choose their own precision.
    autocast_dtype: torch.dtype | None = None

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.training and self.autocast_dtype is not None:
            with torch.autocast(images.device.type, dtype=self.autocast_dtype):
                return self._forward(images).float()
        return self._forward(images)

    def _forward(self, images: torch.Tensor) -> torch.Tensor:
        x = (images - self.mean.to(images.dtype)) / self.std.to(images.dtype)
        if self.coord_channels:
            b, _, h, w = x.shape
            ys = torch.linspace(-1.0, 1.0, h, device=x.device, dtype=x.dtype).view(1, 1, h, 1).expand(b, 1, h, w)
            xs = torch.linspace(-1.0, 1.0, w, device=x.device, dtype=x.dtype).view(1, 1, 1, w).expand(b, 1, h, w)
            x = torch.cat([x, xs, ys], dim=1)
        return self.head(self.resnet(x))


def load_torchvision_weights(resnet: ResNet, path: str | Path) -> None:
    """Load a torchvision ResNet state dict (e.g. ``resnet18-f37072fd.pth``) into ``resnet``.

    Every trunk key must be present with the same shape (``fc.*`` is ignored: our ``fc`` is the identity).
    One deliberate exception: with CoordConv our ``conv1`` has 5 input channels; the file's 3 RGB channels
    are copied and the coordinate channels start at zero, so the pretrained network is unchanged at first.
    """
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise CheckpointError(f"{path}: backbone weights file not found") from exc
    except Exception as exc:  # torch raises pickle / zip errors of many kinds for a non-checkpoint file
        raise CheckpointError(f"{path}: not a torch state dict ({type(exc).__name__})") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: expected a state dict (name -> tensor), got {type(state).__name__}")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = resnet.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"{path}: backbone keys do not match this ResNet (missing {missing[:3]}, "
                              f"unexpected {unexpected[:3]}); is it the same variant as the model config?")
    for key, value in state.items():
        want = own[key].shape
        if key == "conv1.weight" and value.shape[1] == 3 and want[1] == 5 and value.shape[0] == want[0]:
            value = torch.cat([value, value.new_zeros(want[0], 2, *value.shape[2:])], dim=1)
        if value.shape != want:
            raise CheckpointError(f"{path} [{key}]: expected shape {tuple(want)}, got {tuple(value.shape)}")
        state[key] = value
    resnet.load_state_dict(state, strict=True)
