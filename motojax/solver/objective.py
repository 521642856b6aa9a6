"""The one objective every stage scores poses with, and the fields it reads.

``objective(static, params)`` composes the four MoTo terms (Eq. 6-9), the base-region term and
the user's ``extra_terms``; annealing, polish, trajectory waypoints, ``evaluate`` and ``verify``
all call it, so a user term applies everywhere.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels import costs
from motojax.kernels import field as field_lib
from motojax.kernels import region as region_lib
from motojax.robot import Robot
from motojax.solver.inputs import Inputs, Static

# The annealer's field is coarsened by 2 while its voxels stay at most this size (m): a coarser
# grid would blur the collision margin; see benchmarks/results/stages-cpu.json.
COARSE_VOXEL = 0.05


def coarsen_factor(voxel_size: float) -> int:
    """How much coarser than the scene's field the annealer's field is: 2 for voxels up to
    half of ``COARSE_VOXEL``, else 1."""
    return 2 if 2.0 * voxel_size <= COARSE_VOXEL + 1e-9 else 1


def coarse(fld: field_lib.Field, factor: int) -> field_lib.Field:
    """Every ``factor``-th voxel of ``fld`` (stacked fields too): the exact distances at those
    voxel centres on a grid ``factor`` times coarser, ``factor**3`` times smaller."""
    if factor == 1:
        return fld
    values = fld.values[..., ::factor, ::factor, ::factor]
    return fld._replace(values=values, voxel_size=fld.voxel_size * factor)


def context(robot: Robot, fld: field_lib.Field, p: Inputs, start=None) -> costs.Context:
    """The cost context of problem ``p`` on field ``fld``; ``start`` replaces the smoothness
    reference (a trajectory's previous waypoint)."""
    return costs.Context(
        target=p.target,
        start=p.start if start is None else start,
        arm=p.arm,
        field=fld,
        point_radii=p.point_radii,
        kinematics=partial(robot.kinematics, offsets=p.offsets),
        arm_groups=robot.arm_groups,
        extra={"region": p.region},
    )


def objective(static: Static, params: costs.Params):
    """``(q (..., dof), ctx) -> (total (...), terms)``: MoTo's terms, the region, user terms."""
    region = region_lib.region_term(params.weights.region, np.asarray(static.footprint))
    return costs.moto(params, {"region": region, **dict(static.extra_terms)})


def scorers(robot: Robot, static: Static, fld, p: Inputs):
    """``x (dof,) -> total`` on the full field, and on the annealer's coarse copy."""
    fn = objective(static, p.params)
    ctx = context(robot, fld, p)
    coarse_ctx = context(robot, coarse(fld, static.coarsen), p)
    return (lambda x: fn(x, ctx)[0]), (lambda x: fn(x, coarse_ctx)[0])


def clearances(robot: Robot, fld, p: Inputs, q) -> jax.Array:
    """(..., N_check) scene distance of the robot's dense check points at ``q`` (..., dof), the
    repair's and the waypoints' stand-in for the verdict; points in the contact region around
    the target read as far."""
    pts = robot.check_points(q)
    d = field_lib.sample(fld, pts)
    away = costs.safe_norm(pts - p.target) > p.params.contact_radius
    return jnp.where(away, d, fld.far)


def verdict_clearances(robot: Robot, static: Static, fld, p: Inputs, q) -> jax.Array:
    """(..., M) clearance of each of the verdict's check spheres at ``q`` (..., dof): field
    distance of its centre minus its radius (``robot.verdict_geometry``: spheres and capsules
    by their axes, other shapes by surface samples half a voxel apart). Spheres reaching into
    the contact region around the target read as far."""
    pts = robot.verdict_points(q, static.voxel)
    radii = jnp.asarray(robot.verdict_radii(static.voxel), pts.dtype)
    d = field_lib.sample(fld, pts) - radii
    away = costs.safe_norm(pts - p.target) - radii > p.params.contact_radius
    return jnp.where(away, d, fld.far)
