"""A semantic 3D map from labelled frames: Open3D's TSDF integration of class-coloured frames into
a triangle mesh, and a point cloud that carries the class id of every point
(docs/labelled-scene.md).

TSDF fusion averages colours, so a vertex on a class boundary gets a blend; each vertex is snapped
to the nearest palette colour, so that every vertex names exactly one class.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from .rays import pixel_rays


TRUNC_VOXELS = 4.0  # the TSDF's truncation band, in voxels (Open3D's examples use 4 to 8)


class SemanticTSDF:
    """Integrates frames whose colour is the class colour into Open3D's sparse voxel-block TSDF
    (`o3d.t.geometry.VoxelBlockGrid`); `mesh` extracts the map. (The legacy ScalableTSDFVolume of
    Open3D 0.20's wheels extracts no mesh at all, not even from a plane.)"""

    def __init__(self, voxel: float, depth_max: float, palette: np.ndarray):
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=float(voxel),
            block_resolution=16,
            block_count=1_000,  # a first guess: the block hash map grows as the surface needs
            device=o3c.Device("CPU:0"),
        )
        self.depth_max = float(depth_max)
        self.palette = np.asarray(palette, np.uint8)

    def integrate(self, classes: np.ndarray, depth: np.ndarray, K: np.ndarray, pose: np.ndarray) -> None:
        """classes [H, W] int (0..C-1, -1 void: not integrated), depth [H, W] metres (z-depth, 0 =
        none), K continuous (pixel centres at +0.5), pose camera-to-world (OpenCV axes, as Open3D's)."""
        depth = np.where((classes >= 0) & np.isfinite(depth), depth, 0.0).astype(np.float32)
        colour = self.palette[np.clip(classes, 0, None)].astype(np.float32) / 255.0
        K = np.asarray(K, np.float64).copy()
        K[:2, 2] -= 0.5  # Open3D puts pixel centres at integer coordinates
        intrinsic, extrinsic = o3c.Tensor(K), o3c.Tensor(np.linalg.inv(pose))
        d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth)))
        c = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(colour)))
        blocks = self.grid.compute_unique_block_coordinates(d, intrinsic, extrinsic, 1.0, self.depth_max, TRUNC_VOXELS)
        self.grid.integrate(blocks, d, c, intrinsic, intrinsic, extrinsic, 1.0, self.depth_max, TRUNC_VOXELS)

    def mesh(self) -> tuple[o3d.t.geometry.TriangleMesh, np.ndarray]:
        """The mesh with every vertex in its class's colour, and [V] class per vertex; a surface
        counts once one frame has seen it."""
        mesh = self.grid.extract_triangle_mesh(weight_threshold=1.0)
        if mesh.vertex.positions.shape[0] == 0:
            return mesh, np.zeros(0, np.int64)
        rgb = mesh.vertex.colors.numpy().astype(np.float64) * 255.0
        pal = self.palette.astype(np.float64)
        cls = np.argmin(((rgb[:, None, :] - pal[None]) ** 2).sum(-1), axis=1)
        mesh.vertex.colors = o3c.Tensor((pal[cls] / 255.0).astype(np.float32))
        return mesh, cls


def labelled_points(
    classes: np.ndarray, depth: np.ndarray, K: np.ndarray, pose: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """([P, 3] world points, [P] class) of one frame on a regular pixel grid of `stride`: every
    pixel with a class and a depth, back-projected o + D d (unit camera-z directions)."""
    h, w = classes.shape
    v, u = np.meshgrid(np.arange(0, h, stride), np.arange(0, w, stride), indexing="ij")
    u, v = u.ravel(), v.ravel()
    z, c = depth[v, u], classes[v, u]
    ok = (z > 0) & np.isfinite(z) & (c >= 0)
    o, d = pixel_rays(K, pose, u[ok], v[ok])
    return (o + z[ok, None] * d).astype(np.float32), c[ok].astype(np.int64)


def class_point_cloud(points: np.ndarray, classes: np.ndarray, raw_ids: np.ndarray, palette: np.ndarray) -> o3d.t.geometry.PointCloud:
    """Points in their class colour with an int32 `class` attribute holding the scene's raw id
    (Open3D writes it to PLY as `property int class`)."""
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    pcd.point.colors = o3d.core.Tensor(np.asarray(palette, np.uint8)[classes].reshape(-1, 3))
    pcd.point["class"] = o3d.core.Tensor(np.asarray(raw_ids, np.int32)[classes].reshape(-1, 1))
    return pcd
