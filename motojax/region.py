"""Where the base may stand: allowed floor regions, built on the host, read by the solver.

A :class:`BaseRegion` is a 2-D grid over world xy holding, at every cell centre, 0 where the
base may stand and the distance (m) to the nearest allowed cell otherwise (less half a cell, so
the value approximates the distance past the region's edge, which lies between cell centres).
It comes from polygons (an allowed area and keep-out zones), from a navigable mask, or from the
floor a scan has seen. ``region.field`` is the ``kernels.region.RegionField`` on device; the
cost term ``kernels.region.region_term`` reads it from ``ctx.extra["region"]`` and penalises
the base footprint (:func:`footprint_points`) by its distance outside.

Grid convention: ``values[i, j]`` is the cell centred at ``origin + (i, j) * cell_size``, x
first. Outside the grid the region reads ``far``: unmapped floor is not allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from motojax._validate import finite as _finite
from motojax._validate import positive as _positive
from motojax.kernels import region as region_lib

MAX_CELLS = 16_000_000
_PAD = 1.0  # metres of grid around the polygons' or floor's bounding box
_CIRCLE_SEGMENTS = 32


@dataclass(frozen=True, eq=False, repr=False)
class BaseRegion:
    """Allowed base region on a 2-D grid. Build it with a ``from_*`` constructor.

    values: (nx, ny) float32 distance (m) outside the allowed region at each cell centre, 0 inside.
    origin: (2,) world xy of the centre of cell (0, 0).
    cell_size: cell edge (m).
    far: the distance read outside the grid (m), larger than every value in it.
    """

    values: np.ndarray
    origin: np.ndarray
    cell_size: float
    far: float

    # ---------------------------------------------------------------- constructors

    @classmethod
    def from_polygons(
        cls,
        inside: Any = None,
        keep_out: Any = (),
        cell_size: float = 0.05,
        bounds: Any = None,
    ) -> BaseRegion:
        """Allowed = inside any ``inside`` polygon (or anywhere in ``bounds`` when None) and in
        no ``keep_out`` polygon.

        inside, keep_out: a polygon or a list of polygons, each (n >= 3, 2) world-xy vertices (m).
        bounds: (2, 2) [[xmin, ymin], [xmax, ymax]] the grid covers; default the polygons'
            bounding box padded by 1 m (required when there is no polygon at all).
        Cells are classified by their centres (``matplotlib.path.Path.contains_points``).
        """
        cell_size = _positive("cell_size", cell_size)
        allow = None if inside is None else _polygons("inside", inside)
        if allow is not None and not allow:
            raise ValueError("inside must hold at least one polygon (None: all of bounds), got []")
        forbid = _polygons("keep_out", keep_out)
        if bounds is not None:
            box = _check_bounds(bounds)
        elif allow or forbid:
            box = _padded_box(np.concatenate((allow or []) + forbid), _PAD)
        else:
            raise ValueError("bounds must be given when there is no inside or keep_out polygon")
        origin, shape = _grid(box, cell_size, "bounds")
        centres = _cell_centres(origin, shape, cell_size)
        allowed = np.ones(len(centres), bool) if allow is None else _in_any(allow, centres)
        if forbid:
            allowed &= ~_in_any(forbid, centres)
        return cls._from_allowed(allowed.reshape(shape), origin, cell_size, "the polygons")

    @classmethod
    def from_mask(cls, mask: Any, origin: Any, resolution: float) -> BaseRegion:
        """From a navigable mask (nx, ny) bool, True = the base may stand there.

        ``mask[i, j]`` is the cell centred at ``origin + (i, j) * resolution`` (x first). A ROS
        occupancy grid is (rows = y, columns = x) with ``origin`` at a cell corner: pass
        ``grid.T`` and ``origin + resolution / 2``.
        """
        resolution = _positive("resolution", resolution)
        if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.ndim != 2:
            desc = (
                f"shape {mask.shape}, dtype {mask.dtype}"
                if isinstance(mask, np.ndarray)
                else type(mask).__name__
            )
            raise ValueError(f"mask must be a 2-D bool numpy array (nx, ny), got {desc}")
        if min(mask.shape) < 2 or mask.size > MAX_CELLS:
            raise ValueError(
                f"mask must be at least 2 x 2 and at most {MAX_CELLS} cells, got {mask.shape}"
            )
        o = _finite_array("origin", origin, (2,))
        return cls._from_allowed(mask.copy(), o, resolution, "mask")

    @classmethod
    def from_floor(
        cls,
        floor_points: Any,
        cell_size: float = 0.05,
        min_points: int = 1,
        close: float = 0.1,
    ) -> BaseRegion:
        """Allowed = floor a scan has seen: cells with at least ``min_points`` of ``floor_points``
        (M, 3) (or (M, 2); only xy is used), after a morphological closing with a disc of radius
        ``close`` metres, which fills holes and gaps narrower than about ``2 * close`` so that a
        sparse scan still gives a connected floor. The grid is the points' box padded by
        1 m + ``close``.
        """
        cell_size = _positive("cell_size", cell_size)
        integer = isinstance(min_points, int | np.integer) and not isinstance(min_points, bool)
        if not integer or min_points < 1:
            raise ValueError(f"min_points must be a positive integer, got {min_points!r}")
        close = _finite("close", close)
        if close < 0.0:
            raise ValueError(f"close must be >= 0 (metres), got {close!r}")
        xy = _floor_xy(floor_points)
        origin, shape = _grid(_padded_box(xy, _PAD + close), cell_size, "floor_points")
        idx = np.rint((xy - origin) / cell_size).astype(np.int64)
        counts = np.bincount(idx[:, 0] * shape[1] + idx[:, 1], minlength=shape[0] * shape[1])
        seen = counts.reshape(shape) >= min_points
        allowed = _close(seen, int(round(close / cell_size)))
        return cls._from_allowed(allowed, origin, cell_size, "floor_points")

    @classmethod
    def _from_allowed(
        cls, allowed: np.ndarray, origin: np.ndarray, cell_size: float, source: str
    ) -> BaseRegion:
        """Distance outside (m) from an (nx, ny) bool grid of allowed cells."""
        if not allowed.any():
            raise ValueError(f"{source}: no cell of the grid is allowed")
        from scipy import ndimage  # imported here: a solve needs none of scipy

        edt = ndimage.distance_transform_edt(~allowed, sampling=cell_size)
        values = np.where(allowed, 0.0, edt - 0.5 * cell_size).astype(np.float32)
        far = float(values.max()) + cell_size
        return cls(values, np.asarray(origin, np.float64), float(cell_size), far)

    # ---------------------------------------------------------------- queries

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny) cells."""
        return self.values.shape

    @cached_property
    def field(self) -> region_lib.RegionField:
        """The ``kernels.region.RegionField`` on device (put there once, on first use)."""
        return jax.device_put(
            region_lib.RegionField(
                values=jnp.asarray(self.values, jnp.float32),
                origin=jnp.asarray(self.origin, jnp.float32),
                cell_size=jnp.asarray(self.cell_size, jnp.float32),
                far=jnp.asarray(self.far, jnp.float32),
            )
        )

    def allowed(self, xy: Any) -> np.ndarray:
        """(...,) bool: may the base centre stand at world ``xy`` (..., 2)? The nearest cell
        decides; points off the grid are not allowed."""
        p = np.asarray(xy, dtype=np.float64)
        if p.shape[-1:] != (2,):
            raise ValueError(f"xy must have shape (..., 2), got {p.shape}")
        idx = np.rint((p - self.origin) / self.cell_size)
        on_grid = np.all((idx >= 0) & (idx < np.array(self.shape)) & np.isfinite(idx), axis=-1)
        i = np.where(on_grid[..., None], idx, 0).astype(np.int64)
        return on_grid & (self.values[i[..., 0], i[..., 1]] == 0.0)

    def __repr__(self) -> str:
        frac = float(np.mean(self.values == 0.0))
        return (
            f"BaseRegion(shape={self.shape}, cell_size={self.cell_size}, "
            f"origin={self.origin.tolist()}, allowed={frac:.0%})"
        )


# -------------------------------------------------------------------- footprint


def footprint_points(robot: Any, n: int = 16, height: float | None = 0.25) -> np.ndarray:
    """(n, 2) base-frame xy points (x forward, y left) on the outline of the robot's base.

    The outline is the convex hull of the xy projections of the collision geoms on the body that
    carries ``base_yaw`` (boxes: their corners; spheres, capsules, cylinders, ellipsoids: discs
    of their largest radius at both ends of their axis; meshes: their vertices). ``height``
    keeps only the geoms whose lowest point lies within that many metres of the lowest one (the
    part that stands on the floor, not a torso or an overhanging shoulder); None keeps all.
    Hull corners come first when there are at most ``n``; the rest are spread along the edges
    by length (largest remainder). With more corners than ``n`` (round outlines), the points are
    evenly spaced in arc length from the corner of largest x. Deterministic.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
        raise ValueError(f"n must be an integer >= 3, got {n!r}")
    if height is not None and _finite("height", height) < 0.0:
        raise ValueError(f"height must be >= 0 or None, got {height!r}")
    model, body = robot.model, robot.base_body
    geoms = [int(g) for g in robot.collision_geoms if int(model.geom_bodyid[g]) == body]
    if not geoms:
        raise ValueError(f"the base body {model.body(body).name!r} has no collision geoms")
    outlines = [_geom_points_base(model, g) for g in geoms]
    if height is not None:
        low = np.array([o[:, 2].min() for o in outlines])
        outlines = [o for o, z in zip(outlines, low, strict=True) if z <= low.min() + height]
    hull = _hull(np.concatenate(outlines)[:, :2])
    return _spread(hull, int(n)).astype(np.float32)


def _geom_points_base(model: mujoco.MjModel, g: int) -> np.ndarray:
    """(m, 3) points of geom ``g``, in its body's frame, whose xy hull is the geom's outline."""
    t, size = int(model.geom_type[g]), model.geom_size[g]
    if t == int(mujoco.mjtGeom.mjGEOM_BOX):
        local = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * size
    elif t == int(mujoco.mjtGeom.mjGEOM_MESH):
        mid = int(model.geom_dataid[g])
        a, m = int(model.mesh_vertadr[mid]), int(model.mesh_vertnum[mid])
        local = model.mesh_vert[a : a + m].astype(np.float64)
    else:
        local = _disc_ends(t, size)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[g] / np.linalg.norm(model.geom_quat[g]))
    if t in (int(mujoco.mjtGeom.mjGEOM_BOX), int(mujoco.mjtGeom.mjGEOM_MESH)):
        return model.geom_pos[g] + local @ rot.reshape(3, 3).T
    return _discs(model.geom_pos[g] + local[:, :3] @ rot.reshape(3, 3).T, local[:, 3])


def _disc_ends(t: int, size: np.ndarray) -> np.ndarray:
    """(2, 4) axis ends (geom frame) and radius of a round geom's xy-disc cover."""
    if t == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        half, radius = 0.0, size[0]
    elif t == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        half, radius = 0.0, float(np.max(size))
    else:  # capsule, cylinder: radius size[0], half-length size[1] along the geom z axis
        half, radius = size[1], size[0]
    return np.array([[0.0, 0.0, -half, radius], [0.0, 0.0, half, radius]])


def _discs(centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(k * S, 3) points on horizontal circles of ``radii`` (k,) around ``centres`` (k, 3), with
    each centre's z lowered by its radius (the bottom of a sphere or capsule end)."""
    ang = np.linspace(0.0, 2.0 * np.pi, _CIRCLE_SEGMENTS, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=-1)
    pts = [c + r * ring - np.array([0.0, 0.0, r]) for c, r in zip(centres, radii, strict=True)]
    return np.concatenate(pts)


def _hull(xy: np.ndarray) -> np.ndarray:
    """(V, 2) convex hull corners, counter-clockwise, starting at the corner of largest x
    (then largest y); collinear points are not corners.

    Andrew's monotone chain on the sorted points (a few dozen geom points here): the solve path
    then needs no scipy import, which costs 0.3 s of a 3 s warm start.
    """
    pts = np.unique(np.asarray(xy, np.float64), axis=0)  # sorted by x, then y
    if len(pts) < 3:
        raise ValueError(f"a base outline needs 3 points not on one line, got {len(pts)}")

    def chain(points: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in points:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax) > 1e-12:
                    break  # a left turn: out[-1] stays a corner
                out.pop()
            out.append(p)
        return out

    v = np.array(chain(pts)[:-1] + chain(pts[::-1])[:-1])
    if len(v) < 3:
        raise ValueError("a base outline needs 3 points not on one line, got a degenerate set")
    start = np.lexsort((-v[:, 1], -v[:, 0]))[0]
    return np.roll(v, -start, axis=0)


def _spread(hull: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points along the closed polygon ``hull`` (V, 2): the corners plus edge points when
    V <= n, else evenly spaced in arc length."""
    edges = np.roll(hull, -1, axis=0) - hull
    length = np.linalg.norm(edges, axis=1)
    if len(hull) > n:
        s = np.arange(n) * length.sum() / n
        cum = np.r_[0.0, np.cumsum(length)]
        e = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(hull) - 1)
        return hull[e] + edges[e] * ((s - cum[e]) / length[e])[:, None]
    extra = _largest_remainder(length, n - len(hull))
    pts = []
    for corner, edge, k in zip(hull, edges, extra, strict=True):
        t = np.arange(k + 1) / (k + 1)
        pts.append(corner + t[:, None] * edge)
    return np.concatenate(pts)


def _largest_remainder(weights: np.ndarray, total: int) -> np.ndarray:
    """Split ``total`` into integer shares proportional to ``weights`` (stable ties)."""
    share = weights / weights.sum() * total
    counts = np.floor(share).astype(int)
    order = np.argsort(-(share - counts), kind="stable")
    counts[order[: total - counts.sum()]] += 1
    return counts


# -------------------------------------------------------------------- grids


def _grid(box: np.ndarray, cell_size: float, what: str) -> tuple[np.ndarray, tuple[int, int]]:
    """Origin (centre of cell (0, 0)) and (nx, ny) of cells tiling ``box`` (2, 2), at least 2 x 2;
    ValueError when that exceeds MAX_CELLS."""
    extent = box[1] - box[0]
    nx, ny = (max(2, math.ceil(e / cell_size)) for e in extent)
    if nx * ny > MAX_CELLS:
        fit = float(np.sqrt(extent[0] * extent[1] / MAX_CELLS))
        raise ValueError(
            f"cell_size={cell_size} over {what} spanning {extent[0]:.2f} x {extent[1]:.2f} m gives "
            f"{nx} x {ny} = {nx * ny} cells > {MAX_CELLS}; use cell_size >= {fit:.3g} or a "
            f"smaller area"
        )
    return box[0] + 0.5 * cell_size, (nx, ny)


def _cell_centres(origin: np.ndarray, shape: tuple[int, int], cell_size: float) -> np.ndarray:
    """(nx * ny, 2) world xy of the cell centres, x-major (row i, column j -> i * ny + j)."""
    i, j = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    return origin + cell_size * np.stack([i.ravel(), j.ravel()], axis=-1)


def _in_any(polygons: list[np.ndarray], xy: np.ndarray) -> np.ndarray:
    """(N,) bool: is each point of ``xy`` (N, 2) inside at least one polygon?"""
    from matplotlib.path import Path  # imported here: matplotlib is not on the solve path

    hit = np.zeros(len(xy), bool)
    for poly in polygons:
        hit |= Path(poly).contains_points(xy)
    return hit


def _close(mask: np.ndarray, radius: int) -> np.ndarray:
    """Morphological closing of ``mask`` with a disc of ``radius`` cells; the array is padded
    first so that the erosion does not eat the border."""
    if radius < 1:
        return mask
    r = np.arange(-radius, radius + 1)
    disc = (r[:, None] ** 2 + r[None, :] ** 2) <= radius**2
    padded = np.pad(mask, radius + 1)
    from scipy import ndimage  # imported here: a solve needs none of scipy

    closed = ndimage.binary_closing(padded, structure=disc)
    return closed[radius + 1 : -(radius + 1), radius + 1 : -(radius + 1)]


def _padded_box(xy: np.ndarray, pad: float) -> np.ndarray:
    """(2, 2) bounding box of ``xy`` (N, 2) grown by ``pad`` on every side."""
    return np.stack([xy.min(axis=0) - pad, xy.max(axis=0) + pad])


# -------------------------------------------------------------------- validation


def _finite_array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be an array of numbers of shape {shape}, got {value!r}"
        ) from None
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _check_bounds(bounds: Any) -> np.ndarray:
    b = _finite_array("bounds", bounds, (2, 2))
    if np.any(b[0] >= b[1]):
        raise ValueError(f"bounds must be [[xmin, ymin], [xmax, ymax]] with min < max, got {b}")
    return b


def _polygons(name: str, value: Any) -> list[np.ndarray]:
    """A polygon (n, 2) or a list of them -> list of (n >= 3, 2) finite float64 arrays."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None  # ragged: a list of polygons with different vertex counts
    if arr is not None and arr.ndim == 2:
        return [_polygon(name, arr)]
    if arr is not None and arr.ndim not in (1, 3):
        raise ValueError(f"{name} must be a polygon (n, 2) or a list of them, got {arr.shape}")
    return [_polygon(f"{name}[{k}]", p) for k, p in enumerate(value)]


def _polygon(name: str, value: Any) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an (n, 2) array of vertices, got {value!r}") from None
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"{name} must be an (n >= 3, 2) array of vertices, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} must be finite, got {p.tolist()}")
    return p


def _floor_xy(floor_points: Any) -> np.ndarray:
    try:
        p = np.asarray(floor_points, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"floor_points must be an (M, 3) array of numbers, got {type(floor_points)}"
        ) from None
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"floor_points must have shape (M, 3), got {p.shape}")
    if len(p) == 0:
        raise ValueError("floor_points is empty: no floor was observed")
    if not np.isfinite(p).all():
        bad = int((~np.isfinite(p).all(axis=1)).sum())
        raise ValueError(f"floor_points must be finite, got {bad} rows with NaN or inf")
    return p[:, :2]
