"""`semal-plugin view`: a round's export (points.ply, cameras.ply), or a labelled scene's 3D map
(`export labels`: map/mesh.ply, map/points.ply), in Open3D's viewer, or, without a display, how to
open it elsewhere."""

from __future__ import annotations

import json
import os
import socket
import sys
from pathlib import Path

import open3d as o3d

from ..errors import InputError
from .export import default_export_dir, export_run, resolve_round


def display_problem() -> str | None:
    """Why no window can open here, or None when a display server answers. A DISPLAY with no X
    server behind it would make Open3D fall back to offscreen rendering and hang."""
    if sys.platform in ("darwin", "win32"):
        return None
    wayland = os.environ.get("WAYLAND_DISPLAY")
    if wayland:
        sock = Path(wayland) if wayland.startswith("/") else Path(os.environ.get("XDG_RUNTIME_DIR", "/nonexistent")) / wayland
        if sock.exists():
            return None
    display = os.environ.get("DISPLAY")
    if not display:
        return "No display here (DISPLAY and WAYLAND_DISPLAY are unset)."
    if _x_server_answers(display):
        return None
    return f"No display here: DISPLAY={display} is set, but no X server answers there."


def _x_server_answers(display: str, timeout: float = 1.0) -> bool:
    """Whether a connection to the X server of `display` ([host]:N[.screen]) opens."""
    host, _, rest = display.rpartition(":")
    try:
        number = int(rest.split(".")[0])
    except ValueError:
        return False
    try:
        if host in ("", "unix"):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.settimeout(timeout)
                path = f"/tmp/.X11-unix/X{number}"
                try:
                    s.connect(path)
                except OSError:
                    s.connect("\0" + path)  # Linux's abstract socket namespace
            return True
        with socket.create_connection((host, 6000 + number), timeout=timeout):
            return True
    except OSError:
        return False


def view_run(run_dir: Path, round: int | None = None) -> str:
    """Show points.ply and cameras.ply of a round in Open3D's viewer (exporting first if needed);
    without a display, return how to open them elsewhere."""
    k = resolve_round(run_dir, round)
    d = default_export_dir(run_dir, k)
    points, cameras = d / "points.ply", d / "cameras.ply"
    if not (points.is_file() and cameras.is_file()):
        export_run(run_dir, k)
    problem = display_problem()
    if problem is None:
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
        f"{problem} On a machine with a display, open\n"
        f"  {points}  (points: selected regions magenta, others by predicted class, see {d / 'legend.json'})\n"
        f"  {cameras}  (training cameras; magenta = frames with selected regions)\n"
        f"with: python -c '{cmd}'\n"
        f"or in MeshLab / CloudCompare. Per-frame overlays, masks and entropy maps are in {d / 'frames'}."
    )


def view_labels(export_dir: Path) -> str:
    """Show the 3D map of an `export labels` folder, its TSDF mesh coloured by class (the point
    cloud where the export has no mesh); without a display, return how to open it elsewhere."""
    d = Path(export_dir)
    legend = d / "legend.json"
    if not legend.is_file():
        raise InputError(f"{d}: not an `export labels` folder (it has no legend.json)")
    mesh, points = d / "map" / "mesh.ply", d / "map" / "points.ply"
    shown = mesh if mesh.is_file() else points
    if not shown.is_file():
        raise InputError(f"{d / 'map'}: holds neither mesh.ply nor points.ply; export the labels again")
    read = "read_triangle_mesh" if shown == mesh else "read_point_cloud"
    problem = display_problem()
    if problem is None:
        geometry = getattr(o3d.io, read)(str(shown))
        if shown == mesh:
            geometry.compute_vertex_normals()
        o3d.visualization.draw_geometries([geometry], window_name=f"semal-plugin: {d.name}")
        return f"showed {shown}"
    cmd = f"import open3d as o3d; o3d.visualization.draw_geometries([o3d.io.{read}({json.dumps(str(shown))})])"
    return (
        f"{problem} On a machine with a display, open\n"
        f"  {shown}  (coloured by class: the colours and names are in {legend}; points.ply also holds each point's raw class id)\n"
        f"with: python -c '{cmd}'\n"
        "or in MeshLab / CloudCompare."
    )
