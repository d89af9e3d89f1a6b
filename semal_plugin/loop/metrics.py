"""Segmentation metrics as Semantic-NeRF computes them: a confusion matrix over non-void pixels,
per-class IoU for the classes of the scene, mIoU as the nanmean (classes absent from both ground
truth and prediction are NaN and do not count), and pixel accuracy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def confusion_matrix(gt: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """[C, C] counts, rows = ground truth, columns = prediction; void (gt < 0) excluded."""
    gt = np.asarray(gt).ravel()
    pred = np.asarray(pred).ravel()
    keep = gt >= 0
    idx = gt[keep].astype(np.int64) * num_classes + pred[keep].astype(np.int64)
    return np.bincount(idx, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


@dataclass
class SegmentationMetrics:
    miou: float
    per_class_iou: np.ndarray  # [C], NaN where the class is in neither gt nor prediction
    accuracy: float
    confusion: np.ndarray

    @classmethod
    def from_confusion(cls, conf: np.ndarray) -> "SegmentationMetrics":
        tp = np.diag(conf).astype(np.float64)
        union = conf.sum(0) + conf.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            iou = np.where(union > 0, tp / union, np.nan)
        miou = float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")
        return cls(miou, iou, float(tp.sum() / max(conf.sum(), 1)), conf)


def compute_metrics(gt: np.ndarray, pred: np.ndarray, num_classes: int) -> SegmentationMetrics:
    return SegmentationMetrics.from_confusion(confusion_matrix(gt, pred, num_classes))


def evaluate(field, scene, frames: np.ndarray) -> dict:
    """Held-out mIoU, per-class IoU, accuracy and PSNR of a FieldModel over whole rendered frames;
    None (JSON null) for what cannot be measured: no frames, or no labelled pixel in them."""
    import torch

    conf = np.zeros((scene.num_classes, scene.num_classes), np.int64)
    se, npx = 0.0, 0
    for frame in frames:
        out = field.render_frame(scene, int(frame))
        pred = out.logits.argmax(-1).cpu().numpy()
        conf += confusion_matrix(scene.labels[frame].ravel(), pred, scene.num_classes)
        if out.rgb is not None:
            gt = torch.from_numpy(scene.images[frame].reshape(-1, 3)).to(out.rgb.device).float() / 255
            se += float(((out.rgb.float() - gt) ** 2).sum())
            npx += gt.numel()
    m = SegmentationMetrics.from_confusion(conf)
    psnr = -10 * math.log10(se / npx) if npx and se > 0 else None
    labelled = conf.sum() > 0  # no frames, or frames without any labelled pixel: nothing measured
    return {
        "miou": m.miou if labelled and np.isfinite(m.miou) else None,
        "per_class_iou": {n: (None if np.isnan(v) else float(v)) for n, v in zip(scene.class_names, m.per_class_iou)},
        "accuracy": m.accuracy if labelled else None,
        "psnr": psnr,
    }
