"""Reading scenes from files (PLY and meshes through trimesh, PCD and RGB-D fusion through
open3d, XYZ and NPY through NumPy) into point clouds, each error naming the path."""

from __future__ import annotations

import math
import os
import warnings
from typing import Any

import numpy as np

_MESH_SEED = 0  # surface sampling of mesh files is deterministic


_MESH_MIN_POINTS = 10_000


_POINT_EXTS = (".pcd", ".xyz", ".npy")


_MESH_EXTS = (".obj", ".stl", ".glb", ".gltf")


def _read_points(path: str, voxel_size: float) -> np.ndarray:
    """(N, 3) points from a file; ValueError naming the path on any failure."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".ply", *_POINT_EXTS, *_MESH_EXTS):
        raise ValueError(
            f"{path}: unknown extension {ext!r}; supported: .ply .pcd .xyz .npy .obj .stl "
            ".glb .gltf"
        )
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    try:
        points = _READERS[ext](path, voxel_size)
    except ValueError as e:
        if str(e).startswith(path):
            raise
        raise ValueError(f"{path}: could not read ({e})") from e
    except Exception as e:  # the format libraries raise anything on corrupt input
        raise ValueError(f"{path}: could not read ({type(e).__name__}: {e})") from e
    if points.size == 0:
        raise ValueError(f"{path}: empty or unreadable (no points)")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: expected (N, 3) points, got shape {points.shape}")
    return points


def _read_ply(path: str, voxel_size: float) -> np.ndarray:
    """Point-cloud PLY, or a mesh PLY (faces in the header) sampled on its surface (trimesh:
    no open3d needed)."""
    import trimesh

    if _ply_has_faces(path):
        m = trimesh.load(path, force="mesh")
        return _sample_mesh(np.asarray(m.vertices), np.asarray(m.faces), voxel_size)
    cloud = trimesh.load(path)
    return np.asarray(getattr(cloud, "vertices", np.zeros((0, 3))), dtype=np.float32)


def _ply_has_faces(path: str) -> bool:
    """True when the PLY header declares a non-empty face element (header is ASCII even for
    binary files, so a mesh is told from a cloud without reading the body twice)."""
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise ValueError(f"{path}: not a PLY file (no 'ply' magic line)")
        for raw in f:
            words = raw.split()
            if words[:1] == [b"end_header"]:
                return False
            if words[:2] == [b"element", b"face"] and len(words) > 2 and int(words[2]) > 0:
                return True
    raise ValueError(f"{path}: PLY header has no end_header")


def _open3d():
    """open3d, or an ImportError saying how to get it (the ``[io]`` extra)."""
    try:
        import open3d
    except ImportError as err:
        raise ImportError(
            f"this needs open3d ({err}); install it with: pip install 'motojax[io]'"
        ) from None
    return open3d


def _read_pcd(path: str, voxel_size: float) -> np.ndarray:
    o3d = _open3d()

    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        return np.asarray(o3d.io.read_point_cloud(path).points, dtype=np.float32)


def _read_xyz(path: str, voxel_size: float) -> np.ndarray:
    with warnings.catch_warnings():  # an empty file warns; it is reported as empty below
        warnings.simplefilter("ignore", UserWarning)
        return np.loadtxt(path, usecols=(0, 1, 2), dtype=np.float32, ndmin=2, comments="#")


def _read_npy(path: str, voxel_size: float) -> np.ndarray:
    return np.load(path, allow_pickle=False)


def _read_mesh(path: str, voxel_size: float) -> np.ndarray:
    import trimesh

    m = trimesh.load(path, force="mesh")
    return _sample_mesh(np.asarray(m.vertices), np.asarray(m.faces), voxel_size)


_READERS = {
    ".ply": _read_ply,
    ".pcd": _read_pcd,
    ".xyz": _read_xyz,
    ".npy": _read_npy,
    **dict.fromkeys(_MESH_EXTS, _read_mesh),
}


def _mesh_sample_count(area: float, voxel_size: float) -> int:
    """Surface samples for a mesh of ``area`` m²: about 4 per voxel face, at least 10,000."""
    return max(_MESH_MIN_POINTS, math.ceil(4.0 * area / voxel_size**2))


def _sample_mesh(vertices: np.ndarray, faces: np.ndarray, voxel_size: float) -> np.ndarray:
    """(N, 3) float32 points sampled uniformly by area on a triangle mesh, fixed seed."""
    import trimesh

    if len(faces) == 0:
        raise ValueError("mesh has no triangles")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    if not mesh.area > 0.0:
        raise ValueError(f"mesh has zero surface area ({len(faces)} triangles)")
    count = _mesh_sample_count(mesh.area, voxel_size)
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=_MESH_SEED)
    return points.astype(np.float32)


def _check_depths(depths: Any) -> np.ndarray:
    d = np.asarray(depths)
    if d.ndim == 2:
        d = d[None]
    if d.ndim != 3 or 0 in d.shape:
        raise ValueError(f"depths must have shape (V, H, W) or (H, W), got {np.shape(depths)}")
    if not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise ValueError(f"depths must be integer or float, got dtype {d.dtype}")
    return d


def _check_intrinsics(intrinsics: Any, n_views: int) -> np.ndarray:
    K = np.asarray(intrinsics, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(K, (n_views, 3, 3))
    if K.shape != (n_views, 3, 3):
        raise ValueError(
            f"intrinsics must have shape (3, 3) or ({n_views}, 3, 3), got {np.shape(intrinsics)}"
        )
    ok = (
        np.isfinite(K).all(axis=(1, 2))
        & (K[:, 0, 0] > 0)
        & (K[:, 1, 1] > 0)
        & (K[:, 0, 1] == 0)
        & (K[:, 1, 0] == 0)
        & np.all(K[:, 2] == (0.0, 0.0, 1.0), axis=1)
    )
    if not ok.all():
        v = int(np.argmin(ok))
        raise ValueError(
            f"intrinsics[{v}] must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
            f"got {K[v].tolist()}"
        )
    return K


def _check_poses(camera_poses: Any, n_views: int) -> np.ndarray:
    T = np.asarray(camera_poses, dtype=np.float64)
    if T.shape == (4, 4) and n_views == 1:
        T = T[None]
    if T.shape != (n_views, 4, 4):
        raise ValueError(
            f"camera_poses must have shape ({n_views}, 4, 4), got {np.shape(camera_poses)}"
        )
    ok = np.isfinite(T).all(axis=(1, 2)) & np.all(T[:, 3] == (0.0, 0.0, 0.0, 1.0), axis=1)
    if not ok.all():
        v = int(np.argmin(ok))
        raise ValueError(
            f"camera_poses[{v}] must be a finite rigid transform with last row [0, 0, 0, 1], "
            f"got {T[v].tolist()}"
        )
    return T


def _back_project(
    raw: np.ndarray,
    K: np.ndarray,
    T_world_camera: np.ndarray,
    depth_scale: float,
    depth_trunc: float,
    stride: int,
) -> np.ndarray:
    """(P, 3) float32 world points of the valid pixels of one depth image ``raw`` (H, W)."""
    o3d = _open3d()

    depth_m = raw.astype(np.float32) / np.float32(depth_scale)
    valid = np.isfinite(depth_m) & (depth_m > 0.0) & (depth_m <= depth_trunc)
    depth_m = np.ascontiguousarray(np.where(valid, depth_m, 0.0).astype(np.float32))
    h, w = depth_m.shape
    pinhole = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    # open3d drops depth >= its trunc; the <= rule is applied above, so none is dropped here
    cloud = o3d.geometry.PointCloud.create_from_depth_image(
        o3d.geometry.Image(depth_m),
        pinhole,
        extrinsic=np.linalg.inv(T_world_camera),
        depth_scale=1.0,
        depth_trunc=float("inf"),
        stride=stride,
    )
    return np.asarray(cloud.points, dtype=np.float32)
