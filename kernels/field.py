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


_CORNERS = jnp.array(
    [[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=jnp.int32
)  # (8, 3)


def sample(field: Field, p_world: jnp.ndarray) -> jnp.ndarray:
    """Trilinear distance at points ``p_world`` (..., 3) -> (...,), in metres.

    One gather of the eight cell corners through flat indices (measured faster on the CPU than
    eight separate gathers). Outside the grid the result is ``field.far``.
    """
    shape = jnp.array(field.values.shape, dtype=jnp.int32)
    u = (p_world - field.origin) / field.voxel_size  # (..., 3) in voxel units
    inside = jnp.all((u >= 0.0) & (u <= (shape - 1).astype(u.dtype)), axis=-1)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, shape - 2)
    frac = jnp.clip(u - i0.astype(u.dtype), 0.0, 1.0)  # (..., 3)
    corners = i0[..., None, :] + _CORNERS  # (..., 8, 3)
    strides = jnp.array([shape[1] * shape[2], shape[2], 1], dtype=jnp.int32)
    flat = jnp.sum(corners * strides, axis=-1)  # (..., 8)
    v = field.values.reshape(-1)[flat]  # (..., 8)
    w = jnp.where(_CORNERS == 1, frac[..., None, :], 1.0 - frac[..., None, :])  # (..., 8, 3)
    d = jnp.sum(v * jnp.prod(w, axis=-1), axis=-1)
    return jnp.where(inside, d, field.far)
