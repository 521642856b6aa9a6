"""The collision hinge of Eq. 7 as one fused Pallas (Triton) kernel, for NVIDIA GPUs.

Per block of candidates, in one pass: the N_q query points are placed in the world (from the
poses of the bodies that carry them, or read already placed), the distance field is read at
each (eight corner reads, trilinear, as ``kernels.field.sample``), the contact-region mask is
applied (``costs.outside_contact``) and ``sum_j relu(eps0 - (D(p_j) - r_j))`` is summed;
one float per candidate leaves the kernel.

It computes ``kernels.costs.collision`` (weight 1), which stays the CPU path and the oracle;
derivatives are the oracle's (``jax.custom_jvp``), so the solver's local search differentiates
the same function as before. Off the GPU, pass ``Config(interpret=True)`` (tests).

Points are processed in static chunks of ``Config.chunk``, in the order of
``fk.transform_points`` (one contiguous run per body). A chunk that spans several bodies
transforms it with each body's pose and keeps, per point, its own body's result.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pltriton

from motojax.kernels import costs
from motojax.kernels import field as field_lib

# Layout of the kernel's scalar input: field origin (3), voxel size, far, eps0, contact radius,
# target (3), padded to a power of two.
_NUM_SCALARS = 16
_FRAME = 12  # a pose as R (3x3, row-major) then t (3)


class Config(NamedTuple):
    """Static launch parameters (hashable). ``block`` candidates per program, ``chunk`` query
    points per step (both powers of two, as Triton tensors are), ``num_warps`` per program."""

    block: int = 64
    chunk: int = 8
    num_warps: int = 4
    interpret: bool = False


class _Spec(NamedTuple):
    """Everything static about one kernel: input mode, point runs, grid shape, launch."""

    mode: str  # "points": world-frame points in; "poses": body poses in
    runs: tuple[tuple[int, int, int], ...]  # (pose slot, first point, end point), "poses" only
    num_points: int  # N_q
    grid: tuple[int, int, int]  # (nx, ny, nz)
    corners: bool  # read a packed (cells, 8) corner array instead of the flat grid
    config: Config


class _Points(NamedTuple):
    """Stands in for ``Kinematics`` so the oracle reads the points it is given."""

    points: jax.Array


# ---------------------------------------------------------------------- public functions


def collision_from_points(
    p_world: jax.Array,
    radii: jax.Array,
    fld: field_lib.Field,
    target: jax.Array,
    eps0: jax.Array | float,
    contact_radius: jax.Array | float = 0.0,
    config: Config | None = None,
) -> jax.Array:
    """Hinge sum (...,) of the world-frame query points ``p_world`` (..., N_q, 3) with radii
    ``radii`` (N_q,): the fused field read and hinge, the transform left to the caller."""
    spec = _Spec("points", (), p_world.shape[-2], fld.values.shape, False, config or Config())
    return _hinge(spec, p_world, None, radii, fld, None, target, eps0, contact_radius)


def collision_from_poses(
    rot: jax.Array,
    pos: jax.Array,
    segments: tuple[tuple[int, np.ndarray], ...],
    radii: jax.Array,
    fld: field_lib.Field,
    target: jax.Array,
    eps0: jax.Array | float,
    contact_radius: jax.Array | float = 0.0,
    corners: jax.Array | None = None,
    config: Config | None = None,
) -> jax.Array:
    """Hinge sum (...,) with the query-point transform fused in.

    rot (..., n_bodies, 3, 3), pos (..., n_bodies, 3): world poses of the bodies (``fk.forward``
        stacked). segments: (body, (n, 3) body-frame points) runs, as ``fk.transform_points``
        takes them; the points are in that order and ``radii`` (N_q,) follows it.
    corners: ``pack_corners(fld)`` to read each cell's eight corners as one record (8x the
        field's memory, a quarter of the read requests); None reads the grid itself.
    """
    bodies = tuple(sorted({int(b) for b, _ in segments}))
    slot = {b: s for s, b in enumerate(bodies)}
    runs, start = [], 0
    for b, local in segments:
        runs.append((slot[int(b)], start, start + len(local)))
        start += len(local)
    local = jnp.asarray(np.concatenate([loc for _, loc in segments]), jnp.float32)
    index = np.array(bodies)
    frames = (rot[..., index, :, :], pos[..., index, :])
    corner = corners is not None
    spec = _Spec("poses", tuple(runs), start, fld.values.shape, corner, config or Config())
    return _hinge(spec, frames, local, radii, fld, corners, target, eps0, contact_radius)


def pack_corners(fld: field_lib.Field) -> jax.Array:
    """(cells, 8) the eight corner values of every grid cell, corner ``4i + 2j + k`` at offset
    (i, j, k); cells ordered like voxels over an (nx-1, ny-1, nz-1) grid."""
    v = fld.values
    nx, ny, nz = v.shape
    parts = [
        v[i : nx - 1 + i, j : ny - 1 + j, k : nz - 1 + k]
        for i in (0, 1)
        for j in (0, 1)
        for k in (0, 1)
    ]
    return jnp.stack(parts, axis=-1).reshape(-1, 8)


# ---------------------------------------------------------------------- oracle and derivative


def _oracle(p_world, radii, fld, target, eps0, contact_radius):
    """``kernels.costs.collision`` with weight 1 on the points ``p_world`` (..., N_q, 3)."""
    ctx = costs.Context(
        target=target,
        start=None,
        arm=None,
        field=fld,
        point_radii=radii,
        kinematics=None,
        arm_groups=(),
        kin=_Points(p_world),
    )
    return costs.collision(eps0, 1.0, contact_radius)(None, ctx)


def _world_points(spec: _Spec, frames, local):
    if spec.mode == "points":
        return frames
    rot, pos = frames
    parts = [
        pos[..., s, None, :] + local[a:b] @ jnp.swapaxes(rot[..., s, :, :], -1, -2)
        for s, a, b in spec.runs
    ]
    return jnp.concatenate(parts, axis=-2)


def _reference(spec, frames, local, radii, fld, corners, target, eps0, contact_radius):
    del corners  # the same values as fld.values, repacked
    p_world = _world_points(spec, frames, local)
    return _oracle(p_world, radii, fld, target, eps0, contact_radius)


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _hinge(spec, frames, local, radii, fld, corners, target, eps0, contact_radius):
    return _pallas(spec, frames, local, radii, fld, corners, target, eps0, contact_radius)


def _hinge_jvp(spec, primals, tangents):
    """The oracle's value and tangent, differentiated only in the inputs that carry one."""
    flat_p, tree = jax.tree.flatten(primals)
    flat_t = jax.tree.leaves(tangents, is_leaf=lambda t: isinstance(t, SymbolicZero))
    live = [i for i, t in enumerate(flat_t) if not isinstance(t, SymbolicZero)]

    def of_live(*xs):
        args = list(flat_p)
        for i, x in zip(live, xs, strict=True):
            args[i] = x
        return _reference(spec, *jax.tree.unflatten(tree, args))

    return jax.jvp(of_live, [flat_p[i] for i in live], [flat_t[i] for i in live])


_hinge.defjvp(_hinge_jvp, symbolic_zeros=True)


# ---------------------------------------------------------------------- the kernel


def _pallas(spec: _Spec, frames, local, radii, fld, corners, target, eps0, contact_radius):
    """Flatten the candidates, pad them to whole blocks, launch, unpad."""
    cfg = spec.config
    if spec.mode == "points":
        lead = frames.shape[:-2]
        rows = frames.reshape(-1, 3 * spec.num_points)
    else:
        rot, pos = frames
        lead = pos.shape[:-2]
        pose = jnp.concatenate([rot.reshape(rot.shape[:-2] + (9,)), pos], axis=-1)
        rows = pose.reshape(-1, pose.shape[-2] * _FRAME)
    rows = rows.astype(jnp.float32)
    n = rows.shape[0]
    padded = pl.cdiv(max(n, 1), cfg.block) * cfg.block
    if padded != n:
        rows = jnp.pad(rows, ((0, padded - n), (0, 0)))
    points = _point_table(spec, local, radii)
    scalars = _scalars(fld, target, eps0, contact_radius)
    table = (corners if spec.corners else fld.values).reshape(-1)
    out = pl.pallas_call(
        partial(_kernel, spec),
        out_shape=jax.ShapeDtypeStruct((padded,), jnp.float32),
        grid=(padded // cfg.block,),
        in_specs=[
            pl.BlockSpec((_NUM_SCALARS,), lambda i: (0,)),
            pl.BlockSpec(points.shape, lambda i: (0, 0)),
            pl.BlockSpec((cfg.block, rows.shape[1]), lambda i: (i, 0)),
            pl.BlockSpec(table.shape, lambda i: (0,) * table.ndim),
        ],
        out_specs=pl.BlockSpec((cfg.block,), lambda i: (i,)),
        interpret=cfg.interpret,
        compiler_params=pltriton.CompilerParams(num_warps=cfg.num_warps, num_stages=1),
        name="motojax_collision",
    )(scalars, points, rows, table)
    return out[:n].reshape(lead)


def _point_table(spec: _Spec, local, radii):
    """(4, N_pad): body-frame x, y, z and radius per point; padding points get radius -inf,
    which makes their hinge exactly 0."""
    n, chunk = spec.num_points, spec.config.chunk
    pad = -n % chunk
    xyz = jnp.zeros((n, 3), jnp.float32) if local is None else local.astype(jnp.float32)
    table = jnp.concatenate([xyz.T, radii.astype(jnp.float32)[None, :]], axis=0)
    fill = jnp.array([[0.0], [0.0], [0.0], [-jnp.inf]], jnp.float32)
    return jnp.concatenate([table, jnp.broadcast_to(fill, (4, pad))], axis=1) if pad else table


def _scalars(fld, target, eps0, contact_radius):
    parts = [
        jnp.reshape(fld.origin, (3,)),
        jnp.reshape(fld.voxel_size, (1,)),
        jnp.reshape(fld.far, (1,)),
        jnp.reshape(eps0, (1,)),
        jnp.reshape(contact_radius, (1,)),
        jnp.reshape(target, (3,)),
    ]
    s = jnp.concatenate([jnp.asarray(p, jnp.float32) for p in parts])
    return jnp.pad(s, (0, _NUM_SCALARS - s.shape[0]))


def _kernel(spec: _Spec, scalars_ref, points_ref, rows_ref, table_ref, out_ref):
    cfg = spec.config
    s = [scalars_ref[k] for k in range(10)]
    origin, voxel, far, eps0, contact, target = s[0:3], s[3], s[4], s[5], s[6], s[7:10]
    acc = jnp.zeros((cfg.block,), jnp.float32)
    for lo in range(0, spec.num_points + (-spec.num_points % cfg.chunk), cfg.chunk):
        cols = pl.ds(lo, cfg.chunk)
        p = _chunk_points(spec, points_ref, rows_ref, lo)
        r = points_ref[3, cols][None, :]
        dx, dy, dz = (p[i] - target[i] for i in range(3))
        sq = (dx * dx + dy * dy) + dz * dz
        dist = jnp.where(sq > 0.0, jnp.sqrt(jnp.where(sq > 0.0, sq, 1.0)), 0.0)
        # a sphere reaching into the contact ball counts by its part outside it, as in
        # ``costs.outside_contact``: the sphere spanning that stretch of the ray from the target
        low, high = jnp.maximum(dist - r, contact), dist + r
        cut = (dist - r < contact) & (contact > 0.0)
        scale = jnp.where(cut, 0.5 * (low + high) / jnp.maximum(dist, 1e-9), 1.0)
        p = tuple(target[i] + (dx, dy, dz)[i] * scale for i in range(3))
        r = jnp.where(cut, 0.5 * (high - low), r)
        d = _trilinear(spec, table_ref, p, origin, voxel, far) - r
        hinge = jnp.where(high > contact, jnp.maximum(eps0 - d, 0.0), 0.0)
        acc = acc + jnp.sum(hinge, axis=1)
    out_ref[...] = acc


def _chunk_points(spec: _Spec, points_ref, rows_ref, lo: int):
    """World x, y, z (block, chunk) of the chunk of points starting at ``lo``."""
    chunk = spec.config.chunk
    if spec.mode == "points":
        n = spec.num_points
        if lo + chunk > n:  # the last, partial chunk: reread the last point for the padding
            row = jax.lax.broadcasted_iota(jnp.int32, (spec.config.block, 1), 0)
            col = jnp.minimum(lo + jax.lax.broadcasted_iota(jnp.int32, (1, chunk), 1), n - 1)
            return tuple(rows_ref[row, 3 * col + k] for k in range(3))
        return tuple(rows_ref[:, pl.ds(3 * lo + k, chunk, stride=3)] for k in range(3))
    local = [points_ref[k, pl.ds(lo, chunk)][None, :] for k in range(3)]
    col = jax.lax.broadcasted_iota(jnp.int32, (1, chunk), 1) + lo
    out = None
    for slot, a, b in spec.runs:
        if b <= lo or a >= lo + chunk:
            continue
        f = [rows_ref[:, _FRAME * slot + e][:, None] for e in range(_FRAME)]
        xyz = tuple(
            f[9 + i] + ((f[3 * i] * local[0] + f[3 * i + 1] * local[1]) + f[3 * i + 2] * local[2])
            for i in range(3)
        )
        out = (
            xyz
            if out is None
            else tuple(jnp.where(col >= a, v, o) for v, o in zip(xyz, out, strict=True))
        )
    return out


def _trilinear(spec: _Spec, table_ref, p, origin, voxel, far):
    """``kernels.field.sample`` on a (block, chunk) tile, same operations in the same order."""
    nx, ny, nz = spec.grid
    upper = (float(nx - 1), float(ny - 1), float(nz - 1))
    u = [(p[i] - origin[i]) / voxel for i in range(3)]
    inside = (u[0] >= 0.0) & (u[0] <= upper[0])
    for i in (1, 2):
        inside = inside & (u[i] >= 0.0) & (u[i] <= upper[i])
    i0 = [jnp.clip(jnp.floor(u[i]), 0.0, upper[i] - 1.0) for i in range(3)]
    fx, fy, fz = (jnp.clip(u[i] - i0[i], 0.0, 1.0) for i in range(3))
    ix, iy, iz = (v.astype(jnp.int32) for v in i0)
    if spec.corners:
        d = _corner_record(table_ref, (ix * (ny - 1) + iy) * (nz - 1) + iz, fx, fy, fz)
    else:
        d = field_lib.blend(table_ref.__getitem__, (ix * ny + iy) * nz + iz, ny, nz, fx, fy, fz)
    return jnp.where(inside, d, far)


def _corner_record(table_ref, cell, fx, fy, fz):
    """Trilinear value from each cell's eight packed corners, read as one (..., 8) record."""
    v = table_ref[cell[..., None] * 8 + jax.lax.broadcasted_iota(jnp.int32, (1, 1, 8), 2)]
    corner = jax.lax.broadcasted_iota(jnp.int32, (1, 1, 8), 2)
    wx = jnp.where((corner & 4) != 0, fx[..., None], 1.0 - fx[..., None])
    wy = jnp.where((corner & 2) != 0, fy[..., None], 1.0 - fy[..., None])
    wz = jnp.where((corner & 1) != 0, fz[..., None], 1.0 - fz[..., None])
    return jnp.sum((wx * wy) * wz * v, axis=-1)
