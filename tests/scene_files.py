"""Tiny scenes written on the fly in each format the loaders read (Replica, ScanNet, nerfstudio),
shared by the loader tests and the bad-input table."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

W, H = 16, 12


def png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def rgb_png(path: Path, rgb: np.ndarray) -> None:
    png(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pose = np.eye(4)
    pose[:3, :3] = q * np.sign(np.linalg.det(q))
    pose[:3, 3] = rng.normal(size=3)
    return pose

def write_replica(root: Path, n: int = 13, ids=(0, 3, 7, 12), seed: int = 0, names: dict | None = None) -> dict:
    rng = np.random.default_rng(seed)
    seq = root / "Sequence_1"
    poses = np.stack([random_pose(rng) for _ in range(n)])
    images = rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)
    labels = rng.choice(np.asarray(ids, dtype=np.uint8), size=(n, H, W))
    labels[1, 0, 0] = 99  # only in frame 1, which is neither train nor test: must not become a class
    depth_mm = rng.integers(0, 5000, size=(n, H, W), dtype=np.uint16)
    for i in range(n):
        rgb_png(seq / "rgb" / f"rgb_{i}.png", images[i])
        png(seq / "depth" / f"depth_{i}.png", depth_mm[i])
        png(seq / "semantic_class" / f"semantic_class_{i}.png", labels[i])
        # colour renders beside the labels, of another size: the loader must ignore them
        png(seq / "semantic_class" / f"vis_sem_class_{i}.png", np.zeros((5, 7, 3), np.uint8))
    np.savetxt(seq / "traj_w_c.txt", poses.reshape(n, 16))
    if names is not None:
        (root / "classes.json").write_text(json.dumps({str(k): v for k, v in names.items()}))
    return {"poses": poses, "images": images, "labels": labels, "depth_mm": depth_mm}

def write_scannet(root: Path, n: int = 12, bad: int = 3) -> dict:
    rng = np.random.default_rng(1)
    poses = np.stack([random_pose(rng) for _ in range(n)])
    poses[bad] = -np.inf
    # labels at colour size in 2x2 blocks, so a nearest-neighbour halving is exact
    blocks = rng.choice(np.array([0, 1, 2, 5, 7], np.uint16), size=(n, H, W))
    labels = blocks.repeat(2, axis=1).repeat(2, axis=2)
    for i in range(n):
        png(root / "color" / f"{i}.jpg", np.full((2 * H, 2 * W, 3), 10 * i + 5, np.uint8))
        png(root / "depth" / f"{i}.png", np.full((15, 20), 1000 + i, np.uint16))
        png(root / "label-filt" / f"{i}.png", labels[i])
        (root / "pose").mkdir(exist_ok=True)
        np.savetxt(root / "pose" / f"{i}.txt", poses[i])
    K = np.array([[20.0, 0, 15.5, 0], [0, 21.0, 11.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    (root / "intrinsic").mkdir()
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K)
    return {"poses": poses, "blocks": blocks, "K": K}

def look_at_gl(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenGL camera-to-world (x right, y up, looking down -z), world z up."""
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, up, back, eye
    return c2w


TARGET = np.array([0.3, -0.2, 0.5])
FL, CX, CY = 12.0, 7.5, 6.5


def gl_pixel(c2w_gl: np.ndarray, X: np.ndarray) -> tuple[int, int]:
    """Pixel hit by X, computed independently in the OpenGL convention (centres at +0.5)."""
    x, y, z = (np.linalg.inv(c2w_gl) @ np.append(X, 1.0))[:3]
    return int(np.floor(CX + FL * x / -z)), int(np.floor(CY - FL * y / -z))


def write_nerfstudio(root: Path, n: int = 7, split: bool = False, extra: dict | None = None) -> dict:
    rng = np.random.default_rng(2)
    frames, marks = [], []
    marker = TARGET + np.array([0.05, 0.1, 0.08])  # a second world point, off the optical axis
    for i in range(n):
        a = 2 * np.pi * i / n
        c2w = look_at_gl(TARGET + np.array([2 * np.cos(a), 2 * np.sin(a), 0.6 + 0.1 * i]), TARGET)
        u, v = gl_pixel(c2w, marker)
        assert 0 <= u < W and 0 <= v < H
        sem = np.full((H, W), 3, np.uint8)
        sem[v, u] = 2
        name = f"frame_{i + 1}"
        rgb_png(root / "images" / f"{name}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        png(root / "depth" / f"{name}.png", np.full((H // 2, W // 2), 1500 + i, np.uint16))
        frame = {"file_path": f"images/{name}.png", "transform_matrix": c2w.tolist(), "depth_file_path": f"depth/{name}.png"}
        if i % 2:  # the documented key; the others use the semantics/<stem>.png fallback
            frame["semantic_path"] = f"labels/{name}.png"
            png(root / "labels" / f"{name}.png", sem)
        else:
            png(root / "semantics" / f"{name}.png", sem)
        frames.append(frame)
        marks.append((u, v))
    meta = {"fl_x": FL, "fl_y": FL, "cx": CX, "cy": CY, "w": W, "h": H, "camera_model": "OPENCV",
            "depth_unit_scale_factor": 1e-3, "frames": frames[::-1]}  # fmt: skip
    if split:
        meta["train_filenames"] = ["images/frame_2.png", "./images/frame_4.png"]
        meta["test_filenames"] = ["images/frame_7.png"]
    meta.update(extra or {})
    (root / "transforms.json").write_text(json.dumps(meta))
    (root / "panoptic_classes.json").write_text(json.dumps({"thing": ["void", "person", "marker", "table"], "stuff": []}))
    return {"marks": marks, "marker": marker}
