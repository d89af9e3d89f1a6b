"""Turn a trained field into PoolStats: render only what the strategy declared it needs."""

from __future__ import annotations

import numpy as np
import torch

from ..field import FieldModel
from ..geometry.pointcloud import point_cloud, region_centroids
from ..geometry.rays import frame_rays, pixel_rays, ray_points, to_tensors
from .regions import Regions
from ..scene import Scene
from .stats import NEEDS, PoolStats, sample_region_pixels


def pixel_entropy(logits: torch.Tensor) -> torch.Tensor:
    """-sum_c p_c log p_c of the rendered semantic distribution (paper Eq. 4), in nats."""
    logp = torch.log_softmax(logits.float(), dim=-1)
    return -(logp.exp() * logp).sum(-1)


def _segment_mean(values: np.ndarray, segments: np.ndarray, n: int) -> np.ndarray:
    counts = np.maximum(np.bincount(segments, minlength=n), 1).astype(np.float64)
    if values.ndim == 1:
        return np.bincount(segments, values, minlength=n) / counts
    return np.stack([np.bincount(segments, values[:, i], minlength=n) for i in range(values.shape[1])], 1) / counts[:, None]


def score_pool(
    field: FieldModel,
    scene: Scene,
    regions: Regions,
    labelled: np.ndarray,
    needs: frozenset[str],
    pixels_per_region: int | None = 32,
    seed: int = 0,
    view_width: int = 80,
) -> PoolStats:
    unknown = set(needs) - NEEDS
    if unknown:
        raise ValueError(f"unknown PoolStats needs: {sorted(unknown)}")
    stats = PoolStats(frames=regions.frames, sizes=regions.sizes, labelled=np.asarray(labelled, bool))
    n_reg = regions.num_regions
    if needs & {"entropy", "features", "centroids", "class_probs"}:
        rng = np.random.default_rng(seed)
        f, r, c, reg = sample_region_pixels(regions.maps, n_reg, pixels_per_region, rng)
        origins, dirs = [], []
        for j, frame in enumerate(scene.train_ids):
            sel = f == j
            o, d = pixel_rays(scene.intrinsics[frame], scene.poses[frame], c[sel], r[sel])
            origins.append(o)
            dirs.append(d)
        origins, dirs = np.concatenate(origins), np.concatenate(dirs)  # same order as (f, r, c): f is sorted
        out = field.render_rays(*to_tensors(origins, dirs, field.device))
        if "entropy" in needs:
            stats.entropy = _segment_mean(pixel_entropy(out.logits).cpu().numpy().astype(np.float64), reg, n_reg)
        if "features" in needs:
            feats = out.features.float().cpu().numpy().astype(np.float64)
            stats.features = _segment_mean(feats, reg, n_reg).astype(np.float32)
        if "class_probs" in needs:
            probs = torch.softmax(out.logits.float(), -1).cpu().numpy().astype(np.float64)
            stats.class_probs = _segment_mean(probs, reg, n_reg).astype(np.float32)
        if "centroids" in needs:
            pts = ray_points(origins, dirs, out.depth.float().cpu().numpy())
            stats.centroids = region_centroids(point_cloud(pts), reg, n_reg).astype(np.float32)
    if "views" in needs:
        stats.views = _view_stats(field, scene, regions, view_width)
    return stats


def _view_stats(field: FieldModel, scene: Scene, regions: Regions, view_width: int):
    """ViewAL's inputs on a reduced grid (every frame rendered at about `view_width` columns):
    per-pixel softmax and rendered depth; the region map is sampled at the reduced pixel centres."""
    from .view_stats import compute_view_stats

    w, h = scene.image_size
    s = max(1, w // view_width)
    wr, hr = w // s, h // s
    probs, depths, Ks = [], [], []
    for frame in scene.train_ids:
        K = scene.intrinsics[frame].copy()
        K[:2] /= s
        o, d = frame_rays(K, scene.poses[frame], wr, hr)
        out = field.render_rays(*to_tensors(o, d, field.device))
        probs.append(torch.softmax(out.logits.float(), -1).cpu().numpy().reshape(hr, wr, -1))
        depths.append(out.depth.float().cpu().numpy().reshape(hr, wr))
        Ks.append(K)
    rows = np.minimum(np.arange(hr) * s + s // 2, h - 1)
    cols = np.minimum(np.arange(wr) * s + s // 2, w - 1)
    maps = regions.maps[:, rows][:, :, cols]
    return compute_view_stats(
        np.stack(probs), np.stack(depths), scene.poses[scene.train_ids], np.stack(Ks), maps, num_regions=regions.num_regions
    )
