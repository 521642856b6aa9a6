"""Distance-field sampling: trilinear interpolation of a voxel grid of unsigned distances.

The grid is built on the host (``motojax.scene``); these functions only read it. Points outside
the grid read as ``far`` (the field's truncation distance): far from every scene point.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Field(NamedTuple):
    """An unsigned distance field on a regular voxel grid (all leaves are arrays).

    values: (nx, ny, nz) distance (m) from each voxel centre to the nearest scene point,
        clipped at ``far``.
    origin: (3,) world position of the centre of voxel (0, 0, 0).
    voxel_size: () edge length of a voxel (m).
    far: () the value read outside the grid and the clip of ``values``.
    """

    values: jnp.ndarray
    origin: jnp.ndarray
    voxel_size: jnp.ndarray
    far: jnp.ndarray


def sample(field: Field, p_world: jnp.ndarray) -> jnp.ndarray:
    """Trilinear distance at points ``p_world`` (..., 3) -> (...,), in metres.

    Eight scalar gathers from the flattened grid at a base index plus constant corner offsets:
    XLA's CPU gather is fast for scalar rows and slow for multi-element index batches (see
    benchmarks/results/throughput-cpu.json).
    Outside the grid the result is ``field.far``.
    """
    nx, ny, nz = field.values.shape
    u = (p_world - field.origin) / field.voxel_size  # (..., 3) in voxel units
    upper = jnp.array([nx - 1, ny - 1, nz - 1], dtype=u.dtype)
    inside = jnp.all((u >= 0.0) & (u <= upper), axis=-1)
    i0 = jnp.clip(jnp.floor(u), 0.0, upper - 1.0)
    frac = jnp.clip(u - i0, 0.0, 1.0)
    i0 = i0.astype(jnp.int32)
    base = (i0[..., 0] * ny + i0[..., 1]) * nz + i0[..., 2]
    flat = field.values.reshape(-1)
    d = blend(flat.__getitem__, base, ny, nz, frac[..., 0], frac[..., 1], frac[..., 2])
    return jnp.where(inside, d, field.far)


def blend(read, base, ny: int, nz: int, fx, fy, fz):
    """Trilinear blend of the eight voxels of a cell: ``read(flat index)`` gives the values,
    ``base`` the flat index of the cell's low corner on an (nx, ny, nz) grid, ``fx, fy, fz``
    the fractions in it. One scalar read per corner (see :func:`sample` for why); shared with
    the fused Pallas kernel, whose ``read`` indexes a kernel ref."""
    d = 0.0
    for i in (0, 1):
        wx = fx if i else 1.0 - fx
        for j in (0, 1):
            wxy = wx * (fy if j else 1.0 - fy)
            for k in (0, 1):
                w = wxy * (fz if k else 1.0 - fz)
                d = d + w * read(base + (i * ny + j) * nz + k)
    return d
