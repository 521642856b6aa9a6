"""The base's way to the docking pose: a navigation function on the floor (Algorithm 1's seed).

The floor under the field window is a grid of about ``FLOOR_CELL`` (every few voxels of the
field, whose distances stay exact there). Each cell's clearance is the distance from the
vertical column above it to the scene, over the robot's height. A cell where even the disc
inscribed in the base's footprint would touch the scene, wherever in the cell the base
stands, is blocked (so "no way" is never said of a gap the base might pass); elsewhere a
cell costs more the closer the scene comes to the disc that holds the driving robot at any
yaw. A wavefront from the goal's cell (the trajectory's stand-off) then gives every cell the
cost of its cheapest 8-connected way to the goal (``togo``, cost-weighted metres): waypoints
that descend it go around obstacles, and a start the wavefront never reached has no path.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels import field as field_lib

UNREACHED = 1e6  # togo of cells the wavefront did not reach (finite, so that it interpolates)
BLOCKED_COST = 10.0  # how much dearer a blocked cell is where nothing may be blocked
NEAR_COST = 20.0  # extra cost per metre of a cell where the scene touches the driving disc
FLOOR_CELL = 0.08  # m, the floor grid's cell: the guide needs far less than a voxel
SWEEPS_PER_CHECK = 8  # relaxation sweeps between two convergence checks

_NEIGHBOURS = tuple((i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0))


class Floor(NamedTuple):
    """The navigation function of one problem."""

    togo: jax.Array  # (nx, ny) cost of the cheapest way from each cell to the goal
    length: jax.Array  # (nx, ny) length (m) of that way
    origin: jax.Array  # (2,) xy of cell (0, 0)'s centre
    cell: jax.Array  # () cell size (m)
    found: jax.Array  # () whether the start's cell was reached
    blocked_at: jax.Array  # (2,) xy of the reached cell nearest the start (where the way ends)


def inscribed_radius(footprint: np.ndarray) -> float:
    """Radius (m) of the largest disc about the base origin inside the convex outline of the
    base-frame ``footprint`` points (n, 2); 0 when the origin lies outside it."""
    pts = np.asarray(footprint, np.float64)
    centre = pts.mean(axis=0)
    ring = pts[np.argsort(np.arctan2(*(pts - centre).T[::-1]))]
    a, b = ring, np.roll(ring, -1, axis=0)
    edge = b - a
    t = np.clip(np.sum(-a * edge, axis=1) / np.maximum(np.sum(edge**2, axis=1), 1e-12), 0, 1)
    dist = np.linalg.norm(a + t[:, None] * edge, axis=1)
    inside = np.all(edge[:, 0] * -a[:, 1] - edge[:, 1] * -a[:, 0] >= -1e-9)
    return float(dist.min()) if inside else 0.0


def column_clearance(fld: field_lib.Field, cells: int) -> jax.Array:
    """(nx, ny) distance from each floor cell's vertical column to the scene: the minimum over
    the field's heights (which span the robot's), and beyond the field's truncation, the
    distance to the nearest cell holding scene points up to ``cells`` cells away (static): the
    driving robot reaches farther than the truncation."""
    column = jnp.min(fld.values, axis=-1)
    beyond = distance_transform(column < 0.5 * fld.voxel_size, cells) * fld.voxel_size
    return jnp.where(column < fld.far - 1e-4, column, jnp.maximum(column, beyond))


def distance_transform(occupied: jax.Array, reach: int) -> jax.Array:
    """(nx, ny) Euclidean distance (in cells) from each cell to the nearest ``occupied`` one
    when that is at most ``reach`` cells away along each axis, else ``reach + 1``: the minimum
    of squared offsets along y, then along x, over shifted copies."""
    nx, ny = occupied.shape
    cap = jnp.float32((reach + 1) ** 2)
    shifts = jnp.arange(-reach, reach + 1)
    padded = jnp.pad(occupied, reach)

    def along_y(d, k):
        hit = jax.lax.dynamic_slice(padded, (reach, reach + k), (nx, ny))
        return jnp.where(hit, jnp.minimum(d, (k * k).astype(d.dtype)), d), None

    rows, _ = jax.lax.scan(along_y, jnp.full((nx, ny), cap), shifts)
    padded_rows = jnp.pad(rows, reach, constant_values=cap)

    def along_x(d, k):
        other = jax.lax.dynamic_slice(padded_rows, (reach + k, reach), (nx, ny))
        return jnp.minimum(d, other + (k * k).astype(d.dtype)), None

    both, _ = jax.lax.scan(along_x, rows, shifts)
    return jnp.sqrt(jnp.minimum(both, cap))


def floor_factor(voxel_size: float) -> int:
    """Voxels per floor cell: the floor grid's cell is about ``FLOOR_CELL``."""
    return max(1, round(FLOOR_CELL / voxel_size))


def crowding(column, r_in, r_drive, min_clearance) -> jax.Array:
    """(nx, ny) in [0, 1]: how far the scene comes into the disc that holds the driving robot
    at any yaw (``r_drive`` + ``min_clearance``), from 0 (it stays out: the robot may turn
    there) to 1 (it reaches the base's inscribed disc ``r_in``)."""
    near = jnp.maximum(r_drive + min_clearance - r_in, 1e-3)
    return jnp.clip((r_drive + min_clearance - column) / near, 0.0, 1.0)


def cell_costs(column, crowded, r_in, cell, start_column) -> jax.Array:
    """(nx, ny) cost of crossing each cell (m): its size, plus ``NEAR_COST`` per metre times its
    ``crowding``; ``UNREACHED`` where the scene is inside the base's inscribed disc ``r_in``
    wherever the base stands in the cell (the column clearance, sampled at the cell's centre
    and every ``cell`` in height, is within half the cell's diagonal plus half a cell of every
    point of it: distances are 1-Lipschitz). A start whose own cell would be blocked
    (``start_column``; a synthetic start amid the scene's points) blocks nothing: such cells
    cost ``BLOCKED_COST`` times more instead, and nothing is said of whether a way exists."""
    cost = cell * (1.0 + NEAR_COST * crowded)
    limit = r_in - cell * (0.5 * np.sqrt(2.0) + 0.5)
    blocked = jnp.where(start_column < limit, BLOCKED_COST * cost, UNREACHED)
    return jnp.where(column < limit, blocked, cost)


def wavefront(cost: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(nx, ny) cost of the cheapest 8-connected way from each cell to the cell ``goal`` (2,)
    (int), an edge costing its length in cells times the mean of its two cells' costs (none
    into or out of a blocked cell), ``UNREACHED`` where none exists; and (nx, ny) the length of
    that way in cells. Relaxation sweeps until nothing changes (a bound of one sweep per cell
    keeps the loop finite)."""
    nx, ny = cost.shape
    togo = jnp.full((nx, ny), UNREACHED, cost.dtype).at[goal[0], goal[1]].set(0.0)
    padded_cost = jnp.pad(cost, 1, constant_values=UNREACHED)

    def sweep(state, _):
        g, length = state
        padded, padded_length = jnp.pad(g, 1, constant_values=UNREACHED), jnp.pad(length, 1)
        for i, j in _NEIGHBOURS:
            window = (slice(1 + i, 1 + i + nx), slice(1 + j, 1 + j + ny))
            other = padded_cost[window]
            edge = np.hypot(i, j) * 0.5 * (cost + other)
            edge = jnp.where(jnp.maximum(cost, other) >= UNREACHED, UNREACHED, edge)
            via = jnp.minimum(padded[window] + edge, UNREACHED)
            better = via < g
            g = jnp.where(better, via, g)
            length = jnp.where(better, padded_length[window] + np.hypot(i, j), length)
        return (g, length), None

    def body(state):
        g, length, _, n = state
        (new, length), _ = jax.lax.scan(sweep, (g, length), None, length=SWEEPS_PER_CHECK)
        return new, length, jnp.any(new < g), n + SWEEPS_PER_CHECK

    def more(state):
        return state[2] & (state[3] < nx * ny)

    init = (togo, jnp.zeros_like(togo), jnp.bool_(True), jnp.int32(0))
    togo, length, _, _ = jax.lax.while_loop(more, body, init)
    return togo, length


def plan(fld, start_xy, goal_xy, r_in, r_drive, min_clearance, reach: int) -> Floor:
    """The navigation function to ``goal_xy`` on the floor of ``fld`` (every ``floor_factor``-th
    voxel of the field) for a base whose footprint holds the disc ``r_in`` and whose driving
    pose fits in ``r_drive`` (at most ``reach`` cells, static). The start's and the goal's cells
    are never blocked: the robot stands there."""
    cell = fld.voxel_size
    origin = fld.origin[:2]
    shape = jnp.asarray(fld.values.shape[:2])
    column = column_clearance(fld, reach)
    s, g = (_cell_of(xy, origin, cell, shape) for xy in (start_xy, goal_xy))
    crowded = crowding(column, r_in, r_drive, min_clearance)
    cost = cell_costs(column, crowded, r_in, cell, column[s[0], s[1]])
    cost = cost.at[s[0], s[1]].set(cell).at[g[0], g[1]].set(cell)
    togo, length = wavefront(cost, g)
    reached = togo < 0.5 * UNREACHED
    ij = jnp.stack(jnp.meshgrid(*(jnp.arange(n) for n in togo.shape), indexing="ij"), -1)
    centres = origin + cell * ij
    gap = jnp.where(reached, jnp.sum((centres - start_xy) ** 2, axis=-1), jnp.inf)
    nearest = jnp.unravel_index(jnp.argmin(gap), togo.shape)
    return Floor(togo, length * cell, origin, cell, reached[s[0], s[1]], centres[nearest])


def at(floor: Floor, grid: jax.Array, xy) -> jax.Array:
    """(...) ``grid`` (nx, ny) (``floor.togo`` or ``floor.length``) at points ``xy`` (..., 2),
    bilinear between cell centres; outside the grid, its value at the nearest point of the grid
    plus the distance to it."""
    n = jnp.asarray(grid.shape, xy.dtype)
    u = (xy - floor.origin) / floor.cell
    inside = jnp.clip(u, 0.0, n - 1.0)
    i0 = jnp.clip(jnp.floor(inside), 0.0, n - 2.0)
    f = inside - i0
    i0 = i0.astype(jnp.int32)
    v = 0.0
    for a in (0, 1):
        for b in (0, 1):
            w = (f[..., 0] if a else 1 - f[..., 0]) * (f[..., 1] if b else 1 - f[..., 1])
            v = v + w * grid[i0[..., 0] + a, i0[..., 1] + b]
    return v + floor.cell * jnp.linalg.norm(u - inside, axis=-1)


def _cell_of(xy, origin, cell, shape) -> jax.Array:
    """(2,) int index of the cell nearest ``xy`` (clamped into the grid)."""
    return jnp.clip(jnp.round((xy - origin) / cell), 0, shape - 1).astype(jnp.int32)
