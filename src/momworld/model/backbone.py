"""ResNet image backbones in plain torch, with torchvision's parameter names.

A ResNet-18/34 (basic blocks, He et al. 2016) without its classifier: images (N, 3, h, w) ->
features (N, 8 width, h / 32, w / 32). The parameter names are torchvision's (`conv1`, `bn1`,
`layer1.0.conv1`, ...), so an ImageNet state dict saved from torchvision or timm's `resnet34`
loads with `load_backbone_weights` from a local file (no download at run time).
ImageNet normalisation happens inside (`ImageNormalize`): the backbone takes RGB in [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from momworld.model.config import BackboneKind

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "BackboneWeightsError", "ImageNormalize", "ResNet",
           "build_backbone", "load_backbone_weights"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BLOCKS = {BackboneKind.RESNET18: (2, 2, 2, 2), BackboneKind.RESNET34: (3, 4, 6, 3)}


class BackboneWeightsError(ValueError):
    """A backbone weights file is unreadable or does not fit the network."""


class ImageNormalize(nn.Module):
    """RGB in [0, 1] (N, 3, h, w) -> (x - mean) / std with ImageNet's statistics."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
                             persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return (images - self.mean) / self.std


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or c_in != c_out:
            self.downsample = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False),
                                            nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skip = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + skip)


class ResNet(nn.Module):
    """Stem (7x7 stride 2, max-pool) and four stages of basic blocks; output stride 32."""

    def __init__(self, blocks: tuple[int, int, int, int], width: int = 64,
                 norm_eval: bool = True) -> None:
        super().__init__()
        self.norm_eval = norm_eval
        self.normalize = ImageNormalize()
        self.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        channels = [width, width * 2, width * 4, width * 8]
        c_in = width
        for i, (n, c) in enumerate(zip(blocks, channels, strict=True)):
            stage = [BasicBlock(c_in if j == 0 else c, c, (1 if i == 0 else 2) if j == 0 else 1)
                     for j in range(n)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*stage))
            c_in = c
        self.out_channels = channels[-1]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def train(self, mode: bool = True) -> ResNet:
        """norm_eval: batch norms stay in eval mode (their affine weights still learn)."""
        super().train(mode)
        if self.norm_eval:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images (N, 3, h, w) RGB in [0, 1] -> features (N, C, ceil(h / 32), ceil(w / 32))."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(self.normalize(images)))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


def build_backbone(kind: BackboneKind, width: int = 64, norm_eval: bool = True) -> ResNet:
    return ResNet(BLOCKS[kind], width, norm_eval)


def load_backbone_weights(backbone: ResNet, path: str | Path) -> None:
    """Load a local state dict (torchvision / timm ResNet names; a `state_dict` or `model`
    wrapper and `module.` / `backbone.` prefixes are accepted; the classifier `fc.*` is
    ignored). The file must hold exactly the backbone's parameters, with their shapes."""
    try:
        data = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, ValueError) as exc:  # a missing or non-torch file
        raise BackboneWeightsError(f"{path}: cannot read backbone weights ({exc})") from None
    for key in ("state_dict", "model"):
        if isinstance(data, dict) and isinstance(data.get(key), dict):
            data = data[key]
    if not isinstance(data, dict):
        raise BackboneWeightsError(f"{path}: expected a state dict, got {type(data).__name__}")
    state = {}
    for name, value in data.items():
        for prefix in ("module.", "backbone."):
            name = name.removeprefix(prefix)
        if not name.startswith("fc."):
            state[name] = value
    own = backbone.state_dict()
    missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    wrong = sorted(k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape))
    if missing or extra or wrong:
        raise BackboneWeightsError(f"{path}: does not fit the backbone (missing {missing[:3]}, "
                                   f"unexpected {extra[:3]}, wrong shape {wrong[:3]}); check "
                                   "model.encoder.camera.backbone and width")
    backbone.load_state_dict({k: state[k] for k in own})
