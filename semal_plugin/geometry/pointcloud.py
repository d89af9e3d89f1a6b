"""Open3D point clouds and region centroids C(x) of back-projected points (paper Sec. III-B)."""

from __future__ import annotations

import numpy as np
import open3d as o3d


def point_cloud(points: np.ndarray, colors: np.ndarray | None = None) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(colors, np.float64))
    return pcd


def region_centroids(pcd: o3d.geometry.PointCloud, region_of_point: np.ndarray, num_regions: int) -> np.ndarray:
    """C(x): the mean of each region's points, i.e. `get_center()` of the region's sub-cloud,
    computed for all regions at once by a segment mean over the cloud's points. Regions without
    points get NaN."""
    pts = np.asarray(pcd.points)
    counts = np.bincount(region_of_point, minlength=num_regions).astype(np.float64)
    sums = np.stack([np.bincount(region_of_point, pts[:, i], minlength=num_regions) for i in range(3)], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts[:, None]
