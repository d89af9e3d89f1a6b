"""LPIPS left out of the nerfstudio models that semal-plugin builds or registers.

nerfstudio's models build torchmetrics' LPIPS, whose AlexNet weights (`alexnet-owt-7be5be79.pth`)
are downloaded at first use, so `ns-train semantic-nerfw` dies without a network. LPIPS is an image
metric of nerfstudio's evaluation only: nothing trains on it. The adapter never evaluates it, and
the registered methods (`ns-train semal-nerf`, .method) report PSNR and SSIM without it. Importing
this module needs only torch; torchmetrics is imported when a model is built.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn


class LeftOut(nn.Module):
    """Stands in for torchmetrics' LPIPS, whose weights would be downloaded: no weights, and it says so if used."""

    def __init__(self, *args, **kwargs):
        super().__init__()

    def forward(self, *args, **kwargs):
        raise RuntimeError("LPIPS was left out of this model by semal-plugin (its weights would be downloaded)")


class NotComputed(nn.Module):
    """LPIPS while a registered method's evaluation runs: a NaN that the model drops from its metrics."""

    def forward(self, *args, **kwargs):
        return torch.tensor(float("nan"))


@contextlib.contextmanager
def without_lpips():
    """nerfstudio models built inside this block get `LeftOut` instead of LPIPS (they import the
    class from torchmetrics when they build their metrics)."""
    import torchmetrics.image.lpip as lpip

    real = lpip.LearnedPerceptualImagePatchSimilarity
    lpip.LearnedPerceptualImagePatchSimilarity = LeftOut
    try:
        yield
    finally:
        lpip.LearnedPerceptualImagePatchSimilarity = real
