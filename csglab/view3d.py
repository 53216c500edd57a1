"""Off-screen pyvista views of meshes and primitive sets, returned as RGB images.

Rendering is off-screen (no display needed): set VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow for
headless machines (``make test`` does). The image is shown with matplotlib, so notebooks look the
same in JupyterLab, under nbval and in exported HTML.
"""

from __future__ import annotations

import os
import sys

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    # no X server: render through EGL instead of failing over to X (must precede importing VTK)
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import numpy as np  # noqa: E402
import pyvista as pv  # noqa: E402
import trimesh  # noqa: E402

from csglab import mesh as M  # noqa: E402
from csglab.primitives import Primitives  # noqa: E402


def to_pyvista(mesh: trimesh.Trimesh) -> pv.PolyData:
    """A trimesh as pyvista PolyData, carrying its face colours as 'rgba' cell data."""
    faces = np.column_stack((np.full(len(mesh.faces), 3), mesh.faces)).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices), faces)
    colours = getattr(mesh.visual, "face_colors", None)
    if colours is not None and len(colours) == len(mesh.faces):
        poly.cell_data["rgba"] = np.asarray(colours, dtype=np.uint8)
    return poly


def mesh_image(meshes: trimesh.Trimesh | list[trimesh.Trimesh], size: tuple[int, int] = (400, 480),
               view: tuple[float, float, float] = (1.6, 1.1, 2.2), colour: str | None = None,
               opacity: float = 1.0, edges: bool = False) -> np.ndarray:
    """Render one or more meshes off-screen from direction ``view`` (towards the centre) at ``size`` =
    (H, W): (H, W, 3) uint8. Meshes with face colours keep them unless ``colour`` is given."""
    meshes = [meshes] if isinstance(meshes, trimesh.Trimesh) else list(meshes)
    plotter = pv.Plotter(off_screen=True, window_size=[int(size[1]), int(size[0])])  # pyvista: (W, H)
    plotter.set_background("white")
    for m in meshes:
        poly = to_pyvista(m)
        if colour is None and "rgba" in poly.cell_data:
            plotter.add_mesh(poly, scalars="rgba", rgba=True, opacity=opacity, show_edges=edges,
                             smooth_shading=False)
        else:
            plotter.add_mesh(poly, color=colour or "tan", opacity=opacity, show_edges=edges)
    centre = np.mean([m.bounds.mean(0) for m in meshes], axis=0)
    radius = max(float(np.linalg.norm(m.extents)) for m in meshes)
    direction = np.asarray(view, dtype=float) / np.linalg.norm(view)
    plotter.camera_position = [tuple(centre + 2.0 * radius * direction), tuple(centre), (0, 0, 1)]
    image = plotter.screenshot(return_img=True)
    plotter.close()
    return np.asarray(image)


def primitives_image(prims: Primitives, resolution: int = 96, **kw) -> np.ndarray:
    """`mesh_image` of the CSG of ``prims`` (marching cubes, coloured by answering primitive)."""
    return mesh_image(M.extract(prims, resolution=resolution), **kw)


def points_image(clouds: list[tuple[np.ndarray, np.ndarray]], size: tuple[int, int] = (330, 420),
                 eye: tuple[float, float, float] = (0.9, -1.3, -1.6), point_size: float = 2.0) -> np.ndarray:
    """Render point clouds [(points (N, 3), rgb uint8 (N, 3)), …] off-screen at ``size`` = (H, W):
    (H, W, 3) uint8.

    Points are in normalised camera coordinates (y down), seen from ``eye`` towards the origin."""
    plotter = pv.Plotter(off_screen=True, window_size=[int(size[1]), int(size[0])])  # pyvista: (W, H)
    plotter.set_background("#e8ecf0")
    for pts, rgb in clouds:
        pts = np.asarray(pts, np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(rgb) != len(pts):
            raise ValueError("each cloud is (points (N, 3), rgb (N, 3)) with matching N")
        if len(pts):
            plotter.add_points(pts, scalars=np.asarray(rgb, np.uint8), rgb=True, point_size=point_size)
    plotter.camera_position = [eye, (0.0, 0.0, 0.0), (0.0, -1.0, 0.0)]
    image = plotter.screenshot(return_img=True)
    plotter.close()
    return np.asarray(image)
