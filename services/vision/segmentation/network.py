"""The click-prompted segmentation network: a small U-Net on the crop around a click.

In: the (B, INPUT_CHANNELS, S, S) crops of ``click_crop.network_input``. Out (:class:`Prediction`):
the clicked object's mask logits in the crop, class logits, and the predicted IoU of the mask with
the true one (logit): the network's own confidence, near 0 for a click on the table or background.

The class and IoU heads read the deep features (bottleneck, S/8, S/4) pooled inside the predicted
mask, so they describe the clicked object, not its neighbours, beside the bottleneck's global
average (the context).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from services.vision.segmentation.click_crop import INPUT_CHANNELS


@dataclass(frozen=True)
class NetworkShape:
    """The architecture's sizes; stored in the weights file so a mismatch is caught on load."""

    widths: tuple[int, ...] = (8, 16, 32, 64, 128)
    """[choice] Channels at each of the 5 resolutions (S, S/2, ..., S/16): about 0.5 M parameters,
    2 MB of float32 weights (the issue: a few hundred thousand to a couple of million parameters,
    20 MB at most), 0.15 GFLOP an 80 px crop. Twice as wide cost twice the time a step, and on 2
    busy CPU cores the number of samples seen in the budget mattered more (measured here)."""
    in_channels: int = INPUT_CHANNELS
    n_classes: int = 15
    head_hidden: int = 128
    """[choice] Hidden units of the class and IoU heads."""

    def __post_init__(self) -> None:
        if len(self.widths) != 5 or any(int(w) != w or w < 4 for w in self.widths):
            raise ValueError(f"widths must be 5 channel counts >= 4, got {self.widths!r}")
        if self.n_classes < 1 or self.in_channels < 1 or self.head_hidden < 1:
            raise ValueError(f"n_classes, in_channels and head_hidden must be >= 1, got "
                             f"{self.n_classes!r}, {self.in_channels!r}, {self.head_hidden!r}")

    def to_dict(self) -> dict:
        return {**asdict(self), "widths": list(self.widths)}

    @classmethod
    def from_dict(cls, d: dict) -> "NetworkShape":
        return cls(**{**d, "widths": tuple(d["widths"])})


class Prediction(NamedTuple):
    mask_logits: torch.Tensor    # (B, S, S)
    class_logits: torch.Tensor   # (B, n_classes)
    iou_logit: torch.Tensor      # (B,): sigmoid -> predicted IoU in [0, 1]


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class ClickSegNet(nn.Module):
    def __init__(self, shape: NetworkShape = NetworkShape()) -> None:
        super().__init__()
        self.shape = shape
        w = shape.widths
        self.enc = nn.ModuleList([_block(shape.in_channels, w[0])] + [_block(w[i - 1], w[i]) for i in range(1, 5)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(w[i], w[i - 1], 2, stride=2) for i in range(4, 0, -1)])
        self.dec = nn.ModuleList([_block(2 * w[i - 1], w[i - 1]) for i in range(4, 0, -1)])
        self.mask_head = nn.Conv2d(w[0], 1, 1)
        pooled = 2 * w[4] + w[3] + w[2]
        self.head = nn.Sequential(nn.Linear(pooled, shape.head_hidden), nn.ReLU(inplace=True))
        self.class_head = nn.Linear(shape.head_hidden, shape.n_classes)
        self.iou_head = nn.Linear(shape.head_hidden, 1)

    def forward(self, x: torch.Tensor) -> Prediction:
        skips = []
        for i, block in enumerate(self.enc):
            x = block(x if i == 0 else F.max_pool2d(x, 2))
            skips.append(x)
        bottleneck = x
        feats = {}
        for j, (up, dec) in enumerate(zip(self.up, self.dec)):
            x = dec(torch.cat([up(x), skips[3 - j]], dim=1))
            feats[3 - j] = x
        mask_logits = self.mask_head(x)[:, 0]
        weight = torch.sigmoid(mask_logits).unsqueeze(1)

        def inside(f: torch.Tensor) -> torch.Tensor:
            wgt = weight if f.shape[-1] == weight.shape[-1] else F.adaptive_avg_pool2d(weight, f.shape[-2:])
            return (f * wgt).sum(dim=(2, 3)) / (wgt.sum(dim=(2, 3)) + 1.0)

        h = self.head(torch.cat([bottleneck.mean(dim=(2, 3)), inside(bottleneck), inside(feats[3]), inside(feats[2])],
                                dim=1))
        return Prediction(mask_logits, self.class_head(h), self.iou_head(h)[:, 0])


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())
