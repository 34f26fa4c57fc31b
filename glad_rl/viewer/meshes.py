"""Triangle meshes for a browser: the robot's visual geoms from the MuJoCo model, and a patch of the terrain
from the ``HeightGrid`` the physics collides with.

MuJoCo stores a mesh geom's vertices in the geom's frame, which ``geom_pos`` / ``geom_quat`` place in its
body's frame; a viewer poses each body from ``xpos`` / ``xquat`` and gets every geom where MuJoCo has it.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

__all__ = ["GeomMesh", "TerrainPatch", "terrain_patch", "visual_geoms"]

#: Geom groups MuJoCo's own viewer shows by default (``mjvOption.geomgroup``: 0, 1, 2 on); Menagerie puts
#: the G1's visual meshes in group 2 and its collision shapes in group 3.
VISIBLE_GROUPS = (0, 1, 2)


@dataclasses.dataclass
class GeomMesh:
    """One visual geom: ``vertices`` (V, 3) and ``faces`` (F, 3) in the geom frame, placed in body ``body``
    by ``pos`` (3,) and ``quat`` (4,) wxyz; ``rgba`` in [0, 1]."""

    body: int
    vertices: np.ndarray
    faces: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    rgba: np.ndarray


def visual_geoms(model: mujoco.MjModel, max_faces: int | None = None) -> list[GeomMesh]:
    """The visible geoms of every moving body (the world body's, the terrain, are left out) that are
    meshes, boxes, spheres, capsules or cylinders; a mesh of more than ``max_faces`` triangles is
    simplified to about that many (quadric decimation, ``fast_simplification``): the G1's 390,000
    triangles are more than a browser without a GPU draws at a usable rate."""
    out = []
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
        if body == 0 or model.geom_group[g] not in VISIBLE_GROUPS or rgba[3] == 0:
            continue
        kind, size = model.geom_type[g], model.geom_size[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            m = model.geom_dataid[g]
            v0, nv = model.mesh_vertadr[m], model.mesh_vertnum[m]
            f0, nf = model.mesh_faceadr[m], model.mesh_facenum[m]
            vertices, faces = model.mesh_vert[v0:v0 + nv], model.mesh_face[f0:f0 + nf]
            if max_faces is not None and nf > max_faces:
                import fast_simplification

                vertices, faces = fast_simplification.simplify(
                    vertices.astype(np.float32), faces.astype(np.int64), target_reduction=1 - max_faces / nf)
        else:
            mesh = _primitive(kind, size)
            if mesh is None:
                continue
            vertices, faces = mesh.vertices, mesh.faces
        out.append(GeomMesh(body, np.asarray(vertices, np.float32), np.asarray(faces, np.uint32),
                            model.geom_pos[g].copy(), model.geom_quat[g].copy(), np.asarray(rgba).copy()))
    return out


def _primitive(kind: int, size: np.ndarray):
    """A trimesh of the primitive geom ``kind`` with MuJoCo's ``size``, or None for another type."""
    import trimesh.creation

    g = mujoco.mjtGeom
    if kind == g.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if kind == g.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(2, radius=size[0])
    if kind == g.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(2 * size[1], size[0])
    if kind == g.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(size[0], 2 * size[1])
    return None


@dataclasses.dataclass
class TerrainPatch:
    """A square of terrain around ``center`` (world xy, m): ``vertices`` (V, 3) world m, ``faces`` (F, 3)
    counter-clockwise seen from above, and ``light`` (F,) bool, the faces on the light squares of a 1 m
    checker (so that motion shows on flat ground)."""

    center: tuple[float, float]
    vertices: np.ndarray
    faces: np.ndarray
    light: np.ndarray


def terrain_patch(grid, center_xy: tuple[float, float], half_size: float = 6.0,
                  spacing: float = 0.05) -> TerrainPatch:
    """The terrain within ``half_size`` m of ``center_xy``: the ``HeightGrid`` ``grid``'s own points every
    ``spacing`` m or the nearest multiple of its resolution (None: the plane z = 0), split into triangles
    along the diagonal MuJoCo's hfield uses."""
    if grid is None:
        step, n = spacing, int(round(2 * half_size / spacing)) + 1
        xs = center_xy[0] - half_size + step * np.arange(n)
        ys = center_xy[1] - half_size + step * np.arange(n)
        heights = np.zeros((n, n))
    else:
        stride = max(1, round(spacing / grid.resolution))
        step = stride * grid.resolution
        nx, ny = grid.shape
        x0, y0 = grid.origin

        def index_range(center, origin, count):
            lo = max(0, math.floor((center - half_size - origin) / step) * stride)
            hi = min(count - 1, math.ceil((center + half_size - origin) / step) * stride)
            return np.arange(lo, hi + 1, stride)

        ii, jj = index_range(center_xy[0], x0, nx), index_range(center_xy[1], y0, ny)
        if len(ii) < 2 or len(jj) < 2:
            raise ValueError(f"no terrain within {half_size} m of {tuple(center_xy)}")
        xs, ys = grid.world_xy(ii, 0)[0], grid.world_xy(0, jj)[1]
        heights = grid.heights[np.ix_(ii, jj)]
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    vertices = np.stack((gx, gy, heights), -1).reshape(-1, 3).astype(np.float32)
    nx, ny = heights.shape
    a = (np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None, :]).reshape(-1)  # (i, j)
    b, c, d = a + ny, a + ny + 1, a + 1  # (i+1, j), (i+1, j+1), (i, j+1)
    faces = np.concatenate((np.stack((a, b, c), -1), np.stack((a, c, d), -1))).astype(np.uint32)
    centre = vertices[faces].mean(axis=1)
    light = (np.floor(centre[:, 0]) + np.floor(centre[:, 1])) % 2 == 0
    return TerrainPatch((float(center_xy[0]), float(center_xy[1])), vertices, faces, light)
