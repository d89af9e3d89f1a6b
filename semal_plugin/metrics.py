"""Segmentation metrics as Semantic-NeRF computes them: a confusion matrix over non-void pixels,
per-class IoU for the classes of the scene, mIoU as the nanmean (classes absent from both ground
truth and prediction are NaN and do not count), and pixel accuracy."""

from __future__ import annotations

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
