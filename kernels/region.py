"""Where the base may stand: a 2-D grid of distances outside the allowed floor region.

The grid is built on the host (``motojax.region``); these functions only read it. A cell holds 0
inside the allowed region and the distance (m) outside it. Points outside the grid read ``far``:
floor that was not mapped counts as not allowed.

The cost term penalises footprint points (fixed in the base frame: x forward, y left, origin at
the base centre ``q[..., 0:2]``, rotated by the yaw ``q[..., 2]``) by their distance outside.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels.costs import Context, Term


class RegionField(NamedTuple):
    """Distance outside the allowed base region on a regular 2-D grid (all leaves are arrays).

    values: (nx, ny) float32 distance (m) from each cell centre to the allowed region, 0 inside;
        ``values[i, j]`` is the cell centred at ``origin + (i, j) * cell_size`` (x first).
    origin: (2,) world xy of the centre of cell (0, 0).
    cell_size: () edge length of a cell (m).
    far: () the value read outside the grid (at least the largest value in the grid).
    """

    values: jax.Array
    origin: jax.Array
    cell_size: jax.Array
    far: jax.Array


def sample(region: RegionField, p_xy: jax.Array) -> jax.Array:
    """Bilinear distance outside the region at world points ``p_xy`` (..., 2) -> (...,), metres.

    Four scalar gathers from the flattened grid at a base index plus constant corner offsets (on
    XLA's CPU a scalar gather per corner is faster than one gather of an (..., 4) index
    array, as in ``kernels.field.sample``). Outside the span of cell centres: ``far``.
    """
    nx, ny = region.values.shape
    u = (p_xy - region.origin) / region.cell_size  # (..., 2) in cell units
    upper = jnp.array([nx - 1, ny - 1], dtype=u.dtype)
    inside = jnp.all((u >= 0.0) & (u <= upper), axis=-1)
    i0 = jnp.clip(jnp.floor(u), 0.0, upper - 1.0)
    frac = jnp.clip(u - i0, 0.0, 1.0)
    i0 = i0.astype(jnp.int32)
    base = i0[..., 0] * ny + i0[..., 1]
    flat = region.values.reshape(-1)
    fx, fy = frac[..., 0], frac[..., 1]
    d = (1.0 - fx) * ((1.0 - fy) * flat[base] + fy * flat[base + 1]) + fx * (
        (1.0 - fy) * flat[base + ny] + fy * flat[base + ny + 1]
    )
    return jnp.where(inside, d, region.far)


def footprint_world(q: jax.Array, footprint: jax.Array | np.ndarray | None) -> jax.Array:
    """World xy (..., F, 2) of base-frame footprint points (F, 2) for configurations (..., dof).

    ``footprint`` None is the base centre alone (F = 1).
    """
    f = jnp.zeros((1, 2), q.dtype) if footprint is None else jnp.asarray(footprint, q.dtype)
    c, s = jnp.cos(q[..., 2:3]), jnp.sin(q[..., 2:3])  # (..., 1)
    x = q[..., 0:1] + c * f[:, 0] - s * f[:, 1]
    y = q[..., 1:2] + s * f[:, 0] + c * f[:, 1]
    return jnp.stack([x, y], axis=-1)


def penalty(region: RegionField, q: jax.Array, footprint=None) -> jax.Array:
    """(...,) sum over the footprint points of their distance outside the region (m)."""
    return jnp.sum(sample(region, footprint_world(q, footprint)), axis=-1)


def violation(region: RegionField, q: jax.Array, footprint=None) -> jax.Array:
    """(...,) the largest distance outside the region over the footprint points (m); 0 when the
    whole footprint stands inside. For the infeasibility report."""
    return jnp.max(sample(region, footprint_world(q, footprint)), axis=-1)


def region_term(
    weight: float | jax.Array = 1.0, footprint: jax.Array | np.ndarray | None = None
) -> Term:
    """Cost term ``(q, ctx) -> (...)``: ``weight * sum_F sample(region, p_F(q))``.

    The region is ``ctx.extra["region"]`` (a :class:`RegionField`), so a new map is a traced
    value and does not recompile while its shape stays. ``footprint`` (F, 2) base-frame points
    (``motojax.region.footprint_points``); None penalises the base centre alone.
    """

    def term(q: jax.Array, ctx: Context) -> jax.Array:
        return weight * penalty(ctx.extra["region"], q, footprint)

    return term
