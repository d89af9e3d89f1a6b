"""`semal-plugin info`: what a scene holds."""

from __future__ import annotations

import numpy as np
from rich.table import Table

from ..scene import Scene


def scene_info(scene: Scene) -> dict:
    w, h = scene.image_size
    K = scene.intrinsics[0]
    shares = scene.class_pixel_shares()
    info = {
        "name": scene.name,
        "frames": {"train": int(len(scene.train_ids)), "test": int(len(scene.test_ids))},
        "image_size": [w, h],
        "intrinsics": {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])},
        "num_classes": scene.num_classes,
        "classes": [
            {"id": i, "raw_id": int(raw), "name": name, "pixel_share": float(s)}
            for i, (raw, name, s) in enumerate(zip(scene.class_ids, scene.class_names, shares))
        ],
        "void_share": float((scene.labels < 0).mean()),
        "depth_range": None,
    }
    if scene.depths is not None and (scene.depths > 0).any():
        valid = scene.depths[scene.depths > 0]
        info["depth_range"] = [float(valid.min()), float(valid.max())]
    return info


def info_table(info: dict) -> Table:
    k = info["intrinsics"]
    t = Table(
        title=f"{info['name']}: {info['frames']['train']} train / {info['frames']['test']} test frames, "
        f"{info['image_size'][0]}x{info['image_size'][1]}, fx {k['fx']:.1f} fy {k['fy']:.1f} cx {k['cx']:.1f} cy {k['cy']:.1f}, "
        + (f"depth {info['depth_range'][0]:.2f}-{info['depth_range'][1]:.2f} m" if info["depth_range"] else "no depth")
        + f", void {100 * info['void_share']:.2f}%"
    )
    for col in ("id", "raw id", "class", "pixels"):
        t.add_column(col, justify="right" if col != "class" else "left")
    for c in info["classes"]:
        t.add_row(str(c["id"]), str(c["raw_id"]), c["name"], f"{100 * c['pixel_share']:.3f}%")
    return t
