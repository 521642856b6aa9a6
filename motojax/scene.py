"""Scene: a point cloud and its unsigned distance field, built once on the host.

The field stores, at every voxel centre, the exact distance to the nearest scene point, found
with ``scipy.spatial.cKDTree`` queries of the voxel centres. Why a KD-tree rather than a
Euclidean distance transform of an occupancy grid: the KD-tree is exact at the centres, and the
distance is 1-Lipschitz, so trilinear interpolation errs by at most ``voxel_size * sqrt(3) / 2``
anywhere in the grid; an EDT first snaps every point to its voxel, which adds up to another half
diagonal of error and makes thin sheets one voxel thick. With a truncation the queries stay
cheap: values are clipped at ``far`` = truncation, ``distance_upper_bound`` prunes the search,
and voxels that a coarse occupancy EDT proves to be beyond the truncation are not queried at
all (a KD query of a far voxel costs about as much as a near one).

The grid spans the points' bounding box (or ``bounds``) padded by the truncation, so a point
outside the grid is genuinely at least ``far`` from the scene, which is what
``kernels.field.sample`` reads there.

Frames: world, metres, z up; the floor is ``z = 0`` and the base drives on it, so points below
``floor_height`` are kept apart as ``floor_points`` and left out of the field.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from motojax import _cache
from motojax._scene_io import (
    _back_project,
    _check_depths,
    _check_intrinsics,
    _check_poses,
    _read_points,
)
from motojax._validate import count as _positive_int
from motojax._validate import finite as _finite
from motojax._validate import positive as _positive
from motojax.kernels import field as field_lib

logger = logging.getLogger("motojax")


_sample = jax.jit(field_lib.sample)


_DEFAULT_VOXEL = 0.02


_QUERY_CHUNK = 1 << 20  # voxels per KD-tree query slab: at most ~70 MB of temporaries


_LEAF_SIZE = 64  # larger leaves suit planar (scanned-surface) clouds


_BLOCK = 2  # voxels per cell edge of the far-voxel mask


def default_truncation(voxel_size: float) -> float:
    """The default field truncation (m): 0.25 m, or 6 voxels when that is larger."""
    return max(0.25, 6.0 * voxel_size)


@dataclass(frozen=True, eq=False, repr=False)
class Scene:
    """A scene point cloud with its distance field on device. Build it with a ``from_*`` method.

    points: (N, 3) float32 scene points the field was built from (floor removed, cropped).
    floor_points: (M, 3) float32 points removed as floor (``z < floor_height``).
    voxel_size: voxel edge (m). truncation: the field's ``far`` value (m).
    floor_height: the floor cut (m), or None when no floor was removed.
    bounds: (2, 3) [min, max] corners of the region the field covers, before padding.
    grid_bounds: (2, 3) first and last voxel centres (bounds padded by the truncation).
    grid_shape: (nx, ny, nz). field: the ``kernels.field.Field`` on device.
    """

    points: np.ndarray
    floor_points: np.ndarray
    voxel_size: float
    truncation: float
    floor_height: float | None
    bounds: np.ndarray
    grid_bounds: np.ndarray
    grid_shape: tuple[int, int, int]
    field: field_lib.Field
    max_voxels: int

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_points(
        cls,
        points: Any,
        voxel_size: float = _DEFAULT_VOXEL,
        bounds: Any = None,
        floor_height: float | None = 0.03,
        truncation: float | None = None,
        max_voxels: int = 64_000_000,
        crop: tuple[Any, float] | None = None,
    ) -> Scene:
        """Build a scene from ``points`` (N, 3) (metres, z up).

        Rows with a non-finite coordinate are dropped (and counted in the log). ``crop``
        ``(center, radius)`` keeps points within ``radius`` (horizontal) of ``center`` before the
        grid is sized; ``bounds`` (2, 3) keeps points inside that box and fixes the grid region.
        Raises ValueError naming the argument and the value when an input is malformed, or when
        the grid would exceed ``max_voxels``.
        """
        voxel_size = _positive("voxel_size", voxel_size)
        truncation = None if truncation is None else _positive("truncation", truncation)
        floor_height = None if floor_height is None else _finite("floor_height", floor_height)
        max_voxels = _positive_int("max_voxels", max_voxels)
        box = None if bounds is None else _check_bounds(bounds)
        cloud = _clean_points(points)
        fallback = np.zeros(3)
        if crop is not None:
            center_xy, radius = _check_crop(crop)
            cloud = _crop_xy(cloud, center_xy, radius)
            fallback[:2] = center_xy
        if box is not None:
            cloud = _inside_box(cloud, box)
        cloud, floor = _split_floor(cloud, floor_height)
        region = box if box is not None else _region(cloud, floor, fallback)
        return cls._build(cloud, floor, voxel_size, truncation, floor_height, region, max_voxels)

    @classmethod
    def from_file(cls, path: str | os.PathLike, **from_points_kwargs: Any) -> Scene:
        """Load ``.ply`` (trimesh), ``.pcd`` (open3d: the ``[io]`` extra), ``.xyz``/``.npy``
        (numpy) or a mesh (``.obj .stl .glb .gltf``, trimesh; ``.ply`` with faces too) and call
        ``from_points``.

        Meshes are surface-sampled with about 4 points per voxel face area (at least 10,000,
        fixed seed). Raises ValueError naming the path for a missing, unreadable, empty or
        corrupt file, or an unknown extension.
        """
        voxel_size = _positive("voxel_size", from_points_kwargs.get("voxel_size", _DEFAULT_VOXEL))
        points = _read_points(os.fspath(path), voxel_size)
        return cls.from_points(points, **from_points_kwargs)

    @classmethod
    def from_rgbd(
        cls,
        depths: Any,
        intrinsics: Any,
        camera_poses: Any,
        depth_scale: float = 1.0,
        depth_trunc: float = 3.0,
        stride: int = 1,
        **from_points_kwargs: Any,
    ) -> Scene:
        """Fuse depth images into one cloud (open3d back-projection) and call ``from_points``.

        depths: (V, H, W) or (H, W) raw depth (uint16 or float); metres = raw / depth_scale
            (open3d's convention: 1000 for millimetre images).
        intrinsics: (3, 3) shared or (V, 3, 3) pinhole matrices
            [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].
        camera_poses: (4, 4) or (V, 4, 4) T_world_camera, OpenCV camera frame
            (x right, y down, z forward).
        A pixel is used when its depth is finite, > 0 and <= depth_trunc (metres); every
        ``stride``-th row and column, from the first.
        """
        views = _check_depths(depths)
        n_views = views.shape[0]
        K = _check_intrinsics(intrinsics, n_views)
        T_world_camera = _check_poses(camera_poses, n_views)
        depth_scale = _positive("depth_scale", depth_scale)
        depth_trunc = _positive("depth_trunc", depth_trunc)
        stride = _positive_int("stride", stride)
        clouds = [
            _back_project(views[v], K[v], T_world_camera[v], depth_scale, depth_trunc, stride)
            for v in range(n_views)
        ]
        points = np.concatenate(clouds, axis=0)
        if len(points) == 0:
            raise ValueError("depths: no valid pixel (finite, > 0, <= depth_trunc) in any view")
        return cls.from_points(points, **from_points_kwargs)

    def crop(self, center: Any, radius: float) -> Scene:
        """A new scene with the points within ``radius`` (m, horizontal) of ``center`` (2,) or
        (3,) — floor points too — and its field rebuilt with the same voxel size, truncation and
        floor height."""
        c, r = _check_crop((center, radius))
        cloud, floor = _crop_xy(self.points, c, r), _crop_xy(self.floor_points, c, r)
        region = _region(cloud, floor, np.array([c[0], c[1], 0.0]))
        return Scene._build(
            cloud,
            floor,
            self.voxel_size,
            self.truncation,
            self.floor_height,
            region,
            self.max_voxels,
        )

    @classmethod
    def _build(
        cls,
        cloud: np.ndarray,
        floor: np.ndarray,
        voxel_size: float,
        truncation: float | None,
        floor_height: float | None,
        region: np.ndarray,
        max_voxels: int,
    ) -> Scene:
        """Size the grid over ``region`` (2, 3), compute the field on the host and put it on
        device once. ``truncation`` None means the default for ``voxel_size``."""
        _check_grid_size(region, voxel_size, truncation, max_voxels)
        if truncation is None:
            truncation = default_truncation(voxel_size)
        origin, shape = _grid(region, voxel_size, truncation)
        if len(cloud) == 0:
            logger.warning("scene has no points left (floor removed, cropped): field reads far")
        grid = (origin, shape, voxel_size, truncation)
        values = _cache.cached_array(  # the KD queries take seconds for a room
            ("distance_grid", _cache.file_digest(__file__), cloud, grid),
            lambda: _distance_grid(cloud, *grid),
            shape,
            np.float32,
        )
        f = field_lib.Field(
            values=values,
            origin=origin.astype(np.float32),
            voxel_size=np.float32(voxel_size),
            far=np.float32(truncation),
        )
        last = origin + (np.asarray(shape) - 1) * voxel_size
        return cls(
            points=_readonly(cloud),
            floor_points=_readonly(floor),
            voxel_size=float(voxel_size),
            truncation=float(truncation),
            floor_height=floor_height,
            bounds=_readonly(region.astype(np.float64)),
            grid_bounds=_readonly(np.stack([origin, last])),
            grid_shape=shape,
            field=jax.device_put(f),
            max_voxels=max_voxels,
        )

    # ---------------------------------------------------------------- queries

    def distance(self, p_world: Any) -> jax.Array:
        """Distance (m) from points ``p_world`` (..., 3) to the scene points -> (...,).

        Trilinear in the field: within ``voxel_size * sqrt(3) / 2`` of the exact distance inside
        the grid, ``truncation`` beyond it (and wherever the exact distance exceeds it).
        """
        p = jnp.asarray(p_world, dtype=jnp.float32)
        if p.ndim == 0 or p.shape[-1] != 3:
            raise ValueError(f"p_world must have shape (..., 3), got {tuple(p.shape)}")
        return _sample(self.field, p)

    @property
    def nbytes(self) -> int:
        """Bytes of the distance field on device."""
        return int(self.field.values.nbytes)

    def __repr__(self) -> str:
        nx, ny, nz = self.grid_shape
        return (
            f"Scene(points={len(self.points)}, floor_points={len(self.floor_points)}, "
            f"voxel_size={self.voxel_size:g}, grid={nx}x{ny}x{nz}, "
            f"field={_format_bytes(self.nbytes)})"
        )


def _clean_points(points: Any) -> np.ndarray:
    """(N, 3) float32 points with non-finite rows dropped; ValueError when none is usable."""
    try:
        p = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"points must be an (N, 3) array of numbers, got {type(points)}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {p.shape}")
    if len(p) == 0:
        raise ValueError("points is empty: shape (0, 3)")
    finite = np.isfinite(p).all(axis=1)
    n_bad = len(p) - int(finite.sum())
    if n_bad == len(p):
        raise ValueError(f"points has no finite row: all {len(p)} rows contain NaN or inf")
    if n_bad:
        logger.warning("points: dropped %d of %d rows with NaN or inf", n_bad, len(p))
        p = p[finite]
    return p


def _check_bounds(bounds: Any) -> np.ndarray:
    try:
        b = np.asarray(bounds, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be a (2, 3) array [min, max], got {bounds!r}") from None
    if b.shape != (2, 3):
        raise ValueError(f"bounds must have shape (2, 3) [min, max], got shape {b.shape}")
    if not np.isfinite(b).all():
        raise ValueError(f"bounds must be finite, got {b.tolist()}")
    if np.any(b[0] > b[1]):
        raise ValueError(f"bounds must have min <= max on every axis, got {b.tolist()}")
    return b


def _check_crop(crop: Any) -> tuple[np.ndarray, float]:
    try:
        center, radius = crop
    except (TypeError, ValueError):
        raise ValueError(f"crop must be (center, radius), got {crop!r}") from None
    try:
        c = np.asarray(center, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"crop center must be (2,) or (3,) numbers, got {center!r}") from None
    if c.shape not in ((2,), (3,)) or not np.isfinite(c).all():
        raise ValueError(f"crop center must be finite with shape (2,) or (3,), got {center!r}")
    return c[:2], _positive("crop radius", radius)


def _crop_xy(p: np.ndarray, center_xy: np.ndarray, radius: float) -> np.ndarray:
    """Points within ``radius`` horizontally of ``center_xy``; float32 arithmetic, no copies
    beyond the (N,) mask."""
    c = center_xy.astype(np.float32)
    d2 = (p[:, 0] - c[0]) ** 2 + (p[:, 1] - c[1]) ** 2
    return p[d2 <= np.float32(radius) ** 2]


def _inside_box(p: np.ndarray, box: np.ndarray) -> np.ndarray:
    inside = np.all((p >= box[0]) & (p <= box[1]), axis=1)
    n_out = len(p) - int(inside.sum())
    if n_out:
        logger.info("points: dropped %d of %d points outside bounds", n_out, len(p))
    return p[inside]


def _split_floor(p: np.ndarray, floor_height: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(scene points, floor points): the floor is ``z < floor_height``."""
    if floor_height is None:
        return p, np.zeros((0, 3), np.float32)
    is_floor = p[:, 2] < floor_height
    return p[~is_floor], p[is_floor]


def _region(cloud: np.ndarray, floor: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(2, 3) bounding box of the scene points; of the floor points when there are none, and
    the point ``fallback`` (3,) when both are empty, so an empty scene still gets a small valid
    grid."""
    src = cloud if len(cloud) else floor
    if len(src) == 0:
        return np.stack([fallback, fallback]).astype(np.float64)
    return np.stack([src.min(axis=0), src.max(axis=0)]).astype(np.float64)


def _grid(region: np.ndarray, voxel: float, pad: float) -> tuple[np.ndarray, tuple[int, ...]]:
    """Origin (3,) (centre of voxel 0) and shape of a grid whose centres cover ``region`` padded
    by ``pad`` on every side."""
    origin = (region[0] - pad).astype(np.float32).astype(np.float64)  # as the Field stores it
    extent = region[1] + pad - origin
    shape = tuple(bucket(int(n)) for n in np.ceil(extent / voxel - 1e-9).astype(np.int64) + 1)
    return origin, shape


def bucket(n: int) -> int:
    """``n`` rounded up to a shape bucket: a multiple of 16 up to 256, then of 64.

    Grids of nearby sizes then share one shape, so the solver compiled for one scene serves
    the next (the extra voxels hold real distances: the grid just reaches a little further).
    """
    step = 16 if n <= 256 else 64
    return -(-n // step) * step


def _check_grid_size(
    region: np.ndarray, voxel: float, truncation: float | None, max_voxels: int
) -> None:
    """ValueError, with a voxel size that would fit, when the grid exceeds ``max_voxels``."""
    shape = _grid(region, voxel, _pad(voxel, truncation))[1]
    n = math.prod(shape)
    if n <= max_voxels:
        return
    fit = _fitting_voxel(region, voxel, truncation, max_voxels)
    advice = (
        f"use voxel_size>={fit:g}, or crop=(center, radius) / Scene.crop to a smaller area"
        if fit is not None
        else f"no voxel size fits (the smallest grid has {bucket(1) ** 3:,} voxels); "
        "raise max_voxels"
    )
    raise ValueError(
        f"voxel_size={voxel:g}: grid {shape[0]}x{shape[1]}x{shape[2]} = {n:,} voxels exceeds "
        f"max_voxels={max_voxels:,} and would need {_format_bytes(4 * n)} of float32; {advice}"
    )


def _pad(voxel: float, truncation: float | None) -> float:
    return default_truncation(voxel) if truncation is None else truncation


def _fitting_voxel(
    region: np.ndarray, voxel: float, truncation: float | None, max_voxels: int
) -> float | None:
    """A voxel size (a whole number of mm, within 5 % of the smallest) whose grid fits, or
    None when none can (the smallest bucketed grid, 16^3 voxels, is above ``max_voxels``)."""
    if max_voxels < bucket(1) ** 3:
        return None
    v = math.ceil(voxel * 1000.0) / 1000.0
    while math.prod(_grid(region, v, _pad(v, truncation))[1]) > max_voxels:
        v = math.ceil(v * 1.05 * 1000.0) / 1000.0
    return v


def _distance_grid(
    cloud: np.ndarray, origin: np.ndarray, shape: tuple[int, ...], voxel: float, far: float
) -> np.ndarray:
    """(nx, ny, nz) float32 exact distance from each voxel centre to ``cloud``, clipped at
    ``far``. Only voxels that ``_maybe_near`` cannot rule out are queried (a KD query of a far
    voxel costs as much as a near one), in x-slabs of about ``_QUERY_CHUNK`` voxels."""
    values = np.full(shape, far, dtype=np.float32)
    if len(cloud) == 0:
        return values
    from scipy.spatial import cKDTree  # here: a cached field needs no build (nor scipy)
    from tqdm import tqdm

    near = _maybe_near(cloud, origin, shape, voxel, far)
    tree = cKDTree(cloud, leafsize=_LEAF_SIZE)
    nx, ny, nz = shape
    slab = max(1, _QUERY_CHUNK // (ny * nz))
    starts = range(0, nx, slab)
    for i0 in tqdm(starts, desc="distance field", unit="slab", disable=len(starts) < 8):
        idx = np.nonzero(near[i0 : i0 + slab])  # 3 x (M,) voxel indices within the slab
        if len(idx[0]) == 0:
            continue
        centres = origin + np.stack(idx, axis=1) * voxel
        centres[:, 0] += i0 * voxel
        d, _ = tree.query(centres, distance_upper_bound=far, workers=-1)
        values[i0 : i0 + slab][idx] = np.minimum(d, far)
    return values


def _maybe_near(
    cloud: np.ndarray, origin: np.ndarray, shape: tuple[int, ...], voxel: float, far: float
) -> np.ndarray:
    """(nx, ny, nz) bool: False only where the voxel centre is surely >= ``far`` from every
    point. Blocks of ``_BLOCK``³ voxels (cells of edge c) are marked occupied; a voxel and a
    point lie within c·√3/2 of their cells' centres, so a voxel whose cell is at least
    ``far + c·√3`` (EDT over cells) from every occupied cell is far."""
    cell = _BLOCK * voxel
    n_cells = [-(-n // _BLOCK) for n in shape]
    corner = (origin - voxel / 2.0).astype(np.float32)
    empty = np.ones(n_cells, dtype=bool)
    for i in range(0, len(cloud), _QUERY_CHUNK):  # chunked: no (N, 3) int64 for huge clouds
        ijk = np.floor((cloud[i : i + _QUERY_CHUNK] - corner) / np.float32(cell)).astype(np.int32)
        ijk = np.clip(ijk, 0, np.array(n_cells, dtype=np.int32) - 1)
        empty[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = False
    from scipy.ndimage import distance_transform_edt

    near_cell = distance_transform_edt(empty, sampling=cell) < far + math.sqrt(3.0) * cell
    for axis, n in enumerate(shape):
        near_cell = np.repeat(near_cell, _BLOCK, axis=axis).take(np.arange(n), axis=axis)
    return near_cell


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _format_bytes(n: int) -> str:
    if n >= 1 << 30:
        return f"{n / (1 << 30):.1f} GB"
    return f"{n / (1 << 20):.1f} MB"
