"""`semal-plugin view`: a round's export (points.ply, cameras.ply) in Open3D's viewer, or, without a
display, how to open it elsewhere."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import open3d as o3d

from .export import default_export_dir, export_run, resolve_round


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


def view_run(run_dir: Path, round: int | None = None) -> str:
    """Show points.ply and cameras.ply of a round in Open3D's viewer (exporting first if needed);
    without a display, return how to open them elsewhere."""
    k = resolve_round(run_dir, round)
    d = default_export_dir(run_dir, k)
    points, cameras = d / "points.ply", d / "cameras.ply"
    if not (points.is_file() and cameras.is_file()):
        export_run(run_dir, k)
    if _has_display():
        o3d.visualization.draw_geometries(
            [o3d.io.read_point_cloud(str(points)), o3d.io.read_line_set(str(cameras))],
            window_name=f"semal-plugin: {Path(run_dir).name} round {k}",
        )
        return f"showed {points} and {cameras}"
    cmd = (
        "import open3d as o3d; o3d.visualization.draw_geometries("
        f"[o3d.io.read_point_cloud({json.dumps(str(points))}), o3d.io.read_line_set({json.dumps(str(cameras))})])"
    )
    return (
        "No display here (DISPLAY and WAYLAND_DISPLAY are unset). On a machine with a display, open\n"
        f"  {points}  (points: selected regions magenta, others by predicted class, see {d / 'legend.json'})\n"
        f"  {cameras}  (training cameras; magenta = frames with selected regions)\n"
        f"with: python -c '{cmd}'\n"
        f"or in MeshLab / CloudCompare. Per-frame overlays, masks and entropy maps are in {d / 'frames'}."
    )
