"""Collision geometry of a robot's geoms: query points spread over their surfaces for the
optimiser, and the verdict's check spheres, each geom judged with its own shape."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, NamedTuple

import mujoco
import numpy as np

from motojax._mjcf import _readonly, _segments

if TYPE_CHECKING:  # imported where used: MJX (with trimesh) takes ~0.6 s to import
    import trimesh

log = logging.getLogger("motojax")


class _GeomType:
    """MuJoCo geom type codes as plain ints (model arrays hold ints, not enum members)."""

    BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
    SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
    ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
    MESH = int(mujoco.mjtGeom.mjGEOM_MESH)


@dataclass(frozen=True, eq=False)
class VerdictGeometry:
    """The spheres that judge a pose's clearance, each geom with its own shape; hashable (by
    identity) and static, so it can be a ``jit`` static argument.

    voxel_size: the field's voxel edge (m) the spacing is derived from.
    geom: (M,) int32 geom id of each sphere, sorted. local: (M, 3) centres in their geom frames.
    radii: (M,) float32: a sphere's or capsule's radius for its centre or axis points (at most
        half a voxel apart), 0 for surface samples of other shapes (at most half a voxel apart).
    segments: (tree body, (n, 3) body-frame centres) runs for ``kernels.fk.transform_points``.
    """

    voxel_size: float
    geom: np.ndarray
    local: np.ndarray
    radii: np.ndarray
    segments: tuple

    def __len__(self) -> int:
        return len(self.geom)

    @cached_property
    def chunks(self) -> Chunks:
        """The spheres in runs of ``CHUNK``, each run of one geom (its last padded), so that a
        loop can judge only the geoms that need it (``objective.judged_clearances``)."""
        local = np.concatenate([pts for _, pts in self.segments])  # body frames, sphere order
        body = np.concatenate([np.full(len(pts), b) for b, pts in self.segments])
        geoms = np.unique(self.geom)
        parts: dict[str, list] = {k: [] for k in Chunks._fields}
        for k, g in enumerate(geoms):
            idx = np.flatnonzero(self.geom == g)
            for a in range(0, len(idx), CHUNK):
                run = idx[a : a + CHUNK]
                pad = np.r_[run, np.full(CHUNK - len(run), run[0])]
                parts["body"].append(body[run[0]])
                parts["geom_index"].append(k)
                parts["local"].append(local[pad])
                parts["radii"].append(self.radii[pad])
                parts["valid"].append(np.arange(CHUNK) < len(run))
        return Chunks(
            geoms=geoms.astype(np.int32),
            **{k: _readonly(np.asarray(v)) for k, v in parts.items() if k != "geoms"},
        )


CHUNK = 128  # verdict spheres per run of ``VerdictGeometry.chunks``: fingers and wrists fit one


class Chunks(NamedTuple):
    """``VerdictGeometry.chunks``: n runs of ``CHUNK`` spheres."""

    geoms: np.ndarray  # (G,) int32 the verdict's geom ids, sorted
    body: np.ndarray  # (n,) tree body each run hangs on
    geom_index: np.ndarray  # (n,) index into ``geoms`` of each run's geom
    local: np.ndarray  # (n, CHUNK, 3) float32 centres in the body frame
    radii: np.ndarray  # (n, CHUNK) float32
    valid: np.ndarray  # (n, CHUNK) bool: False on the padding


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The surface of geom ``g`` as a triangle mesh in the geom frame."""
    import trimesh

    t, size = int(model.geom_type[g]), model.geom_size[g]
    gt = _GeomType
    if t == gt.BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == gt.SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    if t == gt.ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size)
        return mesh
    if t == gt.CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[32, 32])
    if t == gt.CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
    if t == gt.MESH:
        mid = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf])
    return None


def _surface_points(model, geoms: np.ndarray, n: int, seed: int):
    """Spread n points evenly over the geoms' surfaces.

    Returns (n,) geom index, (n, 3) geom-frame points and (n,) covering radii: every point of a
    dense area-weighted sample of the surface lies within its nearest chosen point's radius, so
    a clearance of eps0 + radius at every chosen point means eps0 for the whole surface (the
    distance to the scene is 1-Lipschitz).
    """
    import trimesh

    meshes = [_geom_mesh(model, int(g)) for g in geoms]
    counts = _allocate(np.array([m.area for m in meshes]), n)
    geom_idx, local, radii = [], [], []
    for k, (g, mesh, c) in enumerate(zip(geoms, meshes, counts, strict=True)):
        if c == 0:
            continue
        dense, _ = trimesh.sample.sample_surface(mesh, 24 * c, seed=seed * 1000 + k)
        chosen, radius = _farthest_points(np.asarray(dense), c)
        local.append(chosen)
        radii.append(radius)
        geom_idx.append(np.full(c, g, dtype=np.int32))
    return (
        np.concatenate(geom_idx),
        np.concatenate(local).astype(np.float32),
        np.concatenate(radii).astype(np.float32),
    )


def covering_radius(model, geom_idx: np.ndarray, local: np.ndarray, seed: int) -> float:
    """(m) the farthest any point of a geom's surface lies from that geom's nearest chosen point
    (``local`` (n, 3) in the frames of geoms ``geom_idx`` (n,)): over the mesh's vertices (the
    corners, where the largest gaps are) and a dense surface sample of each geom."""
    import trimesh
    from scipy.spatial import cKDTree

    worst = 0.0
    for k, g in enumerate(np.unique(geom_idx)):
        mesh = _geom_mesh(model, int(g))
        dense, _ = trimesh.sample.sample_surface(mesh, 8192, seed=seed * 1000 + k)
        probe = np.concatenate([np.asarray(dense), np.asarray(mesh.vertices)])
        worst = max(worst, float(cKDTree(local[geom_idx == g]).query(probe)[0].max()))
    return worst


def _allocate(area: np.ndarray, n: int) -> np.ndarray:
    """Split n points over geoms by area (largest remainder), at least one per geom if n allows."""
    share = area / area.sum() * n
    counts = np.floor(share).astype(int)
    if n >= len(area):
        counts = np.maximum(counts, 1)
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    order = np.argsort(-(share - np.floor(share)), kind="stable")
    for i in order[: n - counts.sum()]:
        counts[i] += 1
    return counts


def _farthest_points(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k of ``points`` (M, 3) by farthest-point sampling from the first, and each chosen
    point's covering radius (the farthest of the points nearest to it)."""
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    owner = np.zeros(len(points), dtype=int)
    for j in range(1, k):
        i = int(np.argmax(dist))
        chosen.append(i)
        d = np.linalg.norm(points - points[i], axis=1)
        owner = np.where(d < dist, j, owner)
        dist = np.minimum(dist, d)
    radius = np.zeros(k)
    np.maximum.at(radius, owner, dist)
    return points[chosen], radius


def _verdict_geometry(model, tree_index, geoms: np.ndarray, voxel: float) -> VerdictGeometry:
    """Check spheres of every collision geom with points at most half a voxel apart."""
    geom_idx, local, radii = [], [], []
    for g in geoms:
        pts, radius = _verdict_spheres(model, int(g), voxel / 2.0)
        geom_idx.append(np.full(len(pts), g, dtype=np.int32))
        local.append(pts)
        radii.append(np.full(len(pts), radius))
    geom, local = np.concatenate(geom_idx), np.concatenate(local).astype(np.float32)
    return VerdictGeometry(
        voxel_size=voxel,
        geom=_readonly(geom),
        local=_readonly(local),
        radii=_readonly(np.concatenate(radii).astype(np.float32)),
        segments=_segments(model, tree_index, geom, local),
    )


def _verdict_spheres(model, g: int, spacing: float) -> tuple[np.ndarray, float]:
    """(n, 3) geom-frame centres and their common radius for geom ``g``."""
    t, size = int(model.geom_type[g]), model.geom_size[g]
    if t == _GeomType.SPHERE:
        return np.zeros((1, 3)), float(size[0])
    if t == _GeomType.CAPSULE:
        z = np.linspace(-size[1], size[1], _intervals(2 * size[1], spacing) + 1)
        return np.c_[0 * z, 0 * z, z], float(size[0])
    if t == _GeomType.BOX:
        return _box_surface(size, spacing), 0.0
    if t == _GeomType.CYLINDER:
        return _cylinder_surface(float(size[0]), float(size[1]), spacing), 0.0
    return _mesh_surface(_geom_mesh(model, g), spacing), 0.0


def _intervals(length: float, spacing: float) -> int:
    return max(1, int(np.ceil(length / spacing - 1e-9)))


def _box_surface(half: np.ndarray, spacing: float) -> np.ndarray:
    """Grid points on the six faces of a box of half-sizes ``half``, at most ``spacing`` apart."""
    axes = [np.linspace(-a, a, _intervals(2 * a, spacing) + 1) for a in half]
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        u, v = np.meshgrid(axes[i], axes[j], indexing="ij")
        for sign in (-1.0, 1.0):
            p = np.empty((u.size, 3))
            p[:, i], p[:, j], p[:, k] = u.ravel(), v.ravel(), sign * half[k]
            faces.append(p)
    return _unique_rows(np.concatenate(faces))


def _cylinder_surface(radius: float, half: float, spacing: float) -> np.ndarray:
    """Rings on the side and concentric rings on the caps, neighbours at most ``spacing`` apart
    (a chord is shorter than its arc)."""
    z = np.linspace(-half, half, _intervals(2 * half, spacing) + 1)
    parts = [_ring(radius, zi, spacing) for zi in z]
    for r in np.linspace(0.0, radius, _intervals(radius, spacing) + 1)[:-1]:
        parts += [_ring(r, -half, spacing), _ring(r, half, spacing)]
    return _unique_rows(np.concatenate(parts))


def _ring(radius: float, z: float, spacing: float) -> np.ndarray:
    n = _intervals(2 * np.pi * radius, spacing) if radius > 0 else 1
    theta = 2 * np.pi * np.arange(n) / n
    return np.c_[radius * np.cos(theta), radius * np.sin(theta), np.full(n, z)]


def _mesh_surface(mesh: trimesh.Trimesh, spacing: float) -> np.ndarray:
    """Vertices of the mesh subdivided to edges of at most ``spacing`` (every surface point
    within spacing/sqrt(3) of one), thinned where the mesh was already finer than that."""
    import trimesh

    verts, _ = trimesh.remesh.subdivide_to_size(
        mesh.vertices, mesh.faces, max_edge=spacing, max_iter=30
    )
    return _thin(_unique_rows(np.asarray(verts)), spacing / 4.0)


def _thin(points: np.ndarray, radius: float) -> np.ndarray:
    """Greedy thinning: every dropped point lies within ``radius`` of a kept one."""
    from scipy.spatial import cKDTree

    keep = np.ones(len(points), dtype=bool)
    for i, near in enumerate(cKDTree(points).query_ball_point(points, radius)):
        if keep[i]:
            keep[near] = False
            keep[i] = True
    return points[keep]


def _unique_rows(p: np.ndarray) -> np.ndarray:
    """Rows of ``p`` without the duplicates shared edges and seams produce (first order kept)."""
    _, first = np.unique(np.round(p, 9), axis=0, return_index=True)
    return p[np.sort(first)]


def _collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Geoms MuJoCo would collide, on moving bodies, of a type we can sample a surface of."""
    keep = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        if _geom_mesh(model, g) is None:
            log.warning("skipping geom %r of unsupported type for query points", model.geom(g).name)
            continue
        keep.append(g)
    if not keep:
        raise ValueError("the robot has no collision geoms (contype/conaffinity non-zero)")
    return np.array(keep, dtype=np.int32)
