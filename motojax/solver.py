"""Docking solvers: ``solve``, ``solve_batch``, ``solve_sequence`` and ``evaluate``.

One compiled program per (robot, static settings, scene grid shape, batch size) does the whole
job for a batch of problems, in stages:

1. vectorised dual annealing over base pose and arm joints (the paper's Eq. 6 with the four
   MoTo terms) on a 2x coarser copy of the distance field (cache-resident, 2.3x faster);
2. a polish on the full field from the best chains, at two step sizes;
3. a repair on the criteria themselves when the answer misses one (dense clearance, reach);
4. Algorithm 1's waypoint trajectory from the start;
5. the verification of the answer with the robot's dense check points.

Everything that changes between problems without changing shapes (targets, starts, weights,
thresholds, the field's values) is traced, so a second solve of the same shapes does not
recompile.
"""

from __future__ import annotations

import dataclasses
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax import _cache, anneal
from motojax.kernels import anneal as anneal_kernels
from motojax.kernels import costs
from motojax.kernels import field as field_lib
from motojax.kernels import region as region_lib
from motojax.problem import (
    DockingProblem,
    DockingResult,
    SolverConfig,
    as_targets,
    check_region,
)
from motojax.region import BaseRegion, footprint_points
from motojax.robot import Robot, horizontal_radius
from motojax.scene import Scene

# ---------------------------------------------------------------------- traced and static inputs


class _Problem(NamedTuple):
    """Traced inputs of one docking problem (one arm)."""

    target: jax.Array  # (3,)
    start: jax.Array  # (dof,)
    arm: jax.Array  # () int32
    offsets: jax.Array  # (K, 3)
    lower: jax.Array  # (dof,) search box
    upper: jax.Array  # (dof,)
    params: costs.Params
    reach_tol: jax.Array
    step: jax.Array  # (dof,) per-waypoint step limits of Algorithm 1
    point_radii: jax.Array  # (N_q,) query-point radii used by the collision cost
    region: region_lib.RegionField  # where the base may stand (an all-zero field: anywhere)


class _Answer(NamedTuple):
    """Outputs of one solve, before they become a DockingResult."""

    q: jax.Array
    cost: jax.Array
    terms: dict
    keypoint: jax.Array
    reach_error: jax.Array
    clearance: jax.Array
    closest_geom: jax.Array
    radius: jax.Array
    trajectory: jax.Array
    waypoint_clearance: jax.Array
    reached: jax.Array
    steps: jax.Array
    evaluations: jax.Array
    region_violation: jax.Array  # () metres the base footprint lies outside the region
    limit_margin: jax.Array  # () smallest distance of an arm joint to its limits
    limit_joint: jax.Array  # () index into q of that joint
    chains: Any = None  # _Answer of the best other annealing chains (alternatives)


@dataclass(frozen=True)
class _Static:
    """Everything that fixes the compiled program (hashable)."""

    anneal: anneal.AnnealConfig
    trajectory_steps: int
    waypoint_proposals: int
    alternatives: int
    polish_steps: int
    polish_lr: float
    repair_steps: int
    footprint: tuple[tuple[float, float], ...]
    extra_terms: tuple[tuple[str, Any], ...] = ()
    coarsen: int = 1  # the annealer reads every coarsen-th voxel of the field
    per_pass: int = 0  # problems per pass of solve_batch (0 = all in one)


def _static(robot: Robot, config: SolverConfig, extra_terms) -> _Static:
    return _Static(
        anneal=anneal.AnnealConfig(
            num_chains=config.num_chains,
            proposals_per_chain=config.proposals_per_chain,
            max_steps=config.max_steps,
            patience=config.patience,
            tol=config.tol,
            initial_temp=config.initial_temp,
            local_every=config.local_every,
            local_steps=config.local_steps,
            local_chains=config.local_chains,
            local_method=config.local_method,
            local_lr=config.local_lr,
        ),
        trajectory_steps=config.trajectory_steps,
        waypoint_proposals=config.waypoint_proposals,
        alternatives=min(16, config.num_chains) if config.alternatives else 0,
        polish_steps=config.polish_steps,
        polish_lr=config.polish_lr,
        repair_steps=config.repair_steps,
        footprint=tuple(map(tuple, _footprint(robot).tolist())),
        extra_terms=tuple(sorted((extra_terms or {}).items())),
    )


# ---------------------------------------------------------------------- the compiled core


def _context(robot: Robot, fld: field_lib.Field, p: _Problem, start=None) -> costs.Context:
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


def _objective(static: _Static, params: costs.Params):
    region = region_lib.region_term(params.weights.region, np.asarray(static.footprint))
    return costs.moto(params, {"region": region, **dict(static.extra_terms)})


def _coarse(fld: field_lib.Field, factor: int) -> field_lib.Field:
    """Every ``factor``-th voxel of ``fld`` (stacked fields too): the exact distances at those
    voxel centres on a grid ``factor`` times coarser, ``factor**3`` times smaller."""
    if factor == 1:
        return fld
    values = fld.values[..., ::factor, ::factor, ::factor]
    return fld._replace(values=values, voxel_size=fld.voxel_size * factor)


# The annealer's field is coarsened by 2 while its voxels stay at most this size (m).
COARSE_VOXEL = 0.05


def coarsen_factor(voxel_size: float) -> int:
    """How much coarser than the scene's field the annealer's field is: 2 for voxels up to
    half of ``COARSE_VOXEL``, else 1 (a coarser grid would blur the 5 cm safety margin)."""
    return 2 if 2.0 * voxel_size <= COARSE_VOXEL + 1e-9 else 1


def _objectives(robot: Robot, static: _Static, fld, p: _Problem):
    """``x`` (dof,) -> total cost on the full field, and on the annealer's coarse copy."""
    objective = _objective(static, p.params)
    ctx = _context(robot, fld, p)
    coarse_ctx = _context(robot, _coarse(fld, static.coarsen), p)

    def fn(x):
        return objective(x, ctx)[0]

    def coarse_fn(x):
        return objective(x, coarse_ctx)[0]

    return fn, coarse_fn


def _dock_one(robot: Robot, static: _Static, key, fld, p: _Problem) -> _Answer:
    """Anneal one problem, polish and (if needed) repair the answer, build its trajectory and
    verify it.

    The annealer searches on a coarser copy of the field (``static.coarsen``): its thousands
    of reads per step then hit a grid small enough to stay in cache (2.3x faster per step on a
    2 cm grid, measured on the 2-core CPU), and a global search needs no finer distances. The
    polish, the repair, the trajectory and the verification read the full-resolution field.
    """
    k_anneal, k_traj = jax.random.split(key)
    fn, coarse_fn = _objectives(robot, static, fld, p)
    x0 = jnp.clip(p.start, p.lower, p.upper)
    res = anneal.run_fn(k_anneal, coarse_fn, p.lower, p.upper, static.anneal, x0=x0)
    q, polish_evals = _polish(fn, res, p, static)
    q = q.at[2].set(costs.wrap_angle(q[2]))
    answer, repair_evals = _repair(robot, static, fld, p, q)
    traj, wp_clear, reached, traj_evals = _trajectory(robot, static, k_traj, fld, p, answer.q)
    chains = None
    if static.alternatives:  # the best other chains, judged like the answer
        _, idx = jax.lax.top_k(-res.chains_f, static.alternatives)
        cq = res.chains_x[idx].at[:, 2].set(costs.wrap_angle(res.chains_x[idx, 2]))
        chains = jax.vmap(lambda qi: _verify(robot, static, fld, p, qi))(cq)
    return answer._replace(
        trajectory=traj,
        waypoint_clearance=wp_clear,
        reached=reached,
        steps=res.steps,
        evaluations=res.evaluations + polish_evals + repair_evals + traj_evals,
        chains=chains,
    )


def _polish(fn, res, p: _Problem, static: _Static):
    """Decaying projected-Adam descents from the best points of the annealing (its best and the
    best other chains), each at two first step sizes: the annealer's ``local_lr``, which
    crosses wide basins, and the small ``polish_lr``, which follows the narrow valley of poses
    that touch TK (where the larger step measured no progress at all). Returns the best point,
    the annealer's best included, and the evaluations spent."""
    if static.polish_steps == 0:
        return res.x, jnp.int32(0)
    k = min(_POLISH_STARTS, static.anneal.num_chains)
    _, idx = jax.lax.top_k(-res.chains_f, k - 1)
    starts = jnp.concatenate([res.x[None], res.chains_x[idx]], axis=0)
    u0 = jnp.tile((starts - p.lower) / (p.upper - p.lower), (2, 1))
    lr = jnp.repeat(jnp.asarray([static.anneal.local_lr, static.polish_lr], u0.dtype), k)

    def refine(u, lr):
        return anneal_kernels.refine_adam(fn, u, p.lower, p.upper, static.polish_steps, lr)

    u, f, evals = jax.vmap(refine)(u0, lr)
    i = jnp.argmin(f)
    better = f[i] < fn(res.x)  # the annealer's own cost may come from the coarse field
    q = jnp.where(better, p.lower + (p.upper - p.lower) * u[i], res.x)
    return q, jnp.sum(evals).astype(jnp.int32)


def _feasible(a: _Answer, p: _Problem) -> jax.Array:
    """() whether an answer meets every criterion of the report (the host's ``_report``)."""
    return (
        (a.reach_error <= p.reach_tol)
        & (a.clearance >= p.params.eps0)
        & (a.radius >= p.params.r_min - 1e-6)
        & (a.radius <= p.params.r_max + 1e-6)
        & (a.region_violation <= 1e-3)
        & (a.limit_margin >= -1e-6)
    )


def _repair(robot: Robot, static: _Static, fld, p: _Problem, q) -> tuple[_Answer, jax.Array]:
    """The answer at ``q``, or, when it misses the criteria, at a nearby pose that meets them.

    The objective reads 128 query points; the verdict reads the 1,024 dense check points, and
    the two can disagree by a centimetre or two of clearance. A descent on how far ``q`` misses
    the criteria (dense clearance below eps0 + 5 mm, reach error above half of reach_tol, the
    margin radius outside its bounds), which may spend some of the reach tolerance on
    clearance, replaces the answer when it turns an infeasible answer into a feasible one.
    Returns the verified answer (``_verify``) and the evaluations spent.
    """
    answer = _verify(robot, static, fld, p, q)
    if static.repair_steps == 0:
        return answer, jnp.int32(0)
    eps0, tol = p.params.eps0, p.reach_tol

    def shortfall(x):
        kin = robot.kinematics(x, offsets=p.offsets)
        reach = costs.safe_norm(kin.keypoints[p.arm] - p.target)
        r = horizontal_radius(kin.keypoints, kin.base)[p.arm]
        clear = jnp.sum(jax.nn.relu(eps0 + 0.005 - _clearances(robot, fld, p, x))) / eps0
        radius = jax.nn.relu(p.params.r_min - r) + jax.nn.relu(r - p.params.r_max)
        return clear + jax.nn.relu(reach - 0.5 * tol) / tol + radius / 0.01

    u0 = (q - p.lower) / (p.upper - p.lower)
    u, _, evals = anneal_kernels.refine_adam(
        shortfall, u0, p.lower, p.upper, static.repair_steps, static.polish_lr
    )
    fixed = p.lower + (p.upper - p.lower) * u
    fixed = fixed.at[2].set(costs.wrap_angle(fixed[2]))
    repaired = _verify(robot, static, fld, p, fixed)
    take = ~_feasible(answer, p) & _feasible(repaired, p)
    pick = jax.tree.map(partial(jnp.where, take), repaired, answer)
    return pick, evals.astype(jnp.int32)


def _verify(robot: Robot, static: _Static, fld, p: _Problem, q) -> _Answer:
    """Every criterion of the answer at ``q``, with the dense check points for clearance."""
    objective = _objective(static, p.params)
    cost, terms = objective(q, _context(robot, fld, p))
    kin = robot.kinematics(q, offsets=p.offsets)
    ak = kin.keypoints[p.arm]
    d = _clearances(robot, fld, p, q)
    i = jnp.argmin(d)
    zero = jnp.zeros((), jnp.int32)
    to_limit = jnp.minimum(q[3:] - p.lower[3:], p.upper[3:] - q[3:])
    j = jnp.argmin(to_limit)
    return _Answer(
        q=q,
        cost=cost,
        terms=terms,
        keypoint=ak,
        reach_error=costs.safe_norm(ak - p.target),
        clearance=d[i],
        closest_geom=jnp.asarray(robot.check_geom)[i],
        radius=horizontal_radius(kin.keypoints, kin.base)[p.arm],
        trajectory=q[None],
        waypoint_clearance=d[i][None],
        reached=jnp.ones((), bool),
        steps=zero,
        evaluations=zero,
        region_violation=region_lib.violation(p.region, q, np.asarray(static.footprint)),
        limit_margin=to_limit[j],
        limit_joint=j + 3,
    )


def _clearances(robot: Robot, fld, p: _Problem, q) -> jax.Array:
    """(..., N_check) scene distance of the dense check points at ``q`` (..., dof); points in
    the contact region around the target read as far."""
    pts = robot.check_points(q)
    d = field_lib.sample(fld, pts)
    away = costs.safe_norm(pts - p.target) > p.params.contact_radius
    return jnp.where(away, d, fld.far)


# Waypoint proposals per step that get the dense clearance check (the rest are ranked by the
# query-point cost only). Checking all 256 cost as much as 12 annealing steps per solve.
_DENSE_WAYPOINTS = 16
# Points the final polish starts from: the annealer's best and the best other chain ends.
_POLISH_STARTS = 4


def _trajectory(robot: Robot, static: _Static, key, fld, p: _Problem, goal):
    """Algorithm 1: waypoints from ``p.start`` towards the docking pose ``goal``.

    Each waypoint is the best of a batch of proposals confined to the box of ``p.step`` around
    the previous waypoint (the straight step towards the goal is always one of them), scored by
    keypoint + collision + margin + smoothness to the previous waypoint + progress to the goal.
    Once the goal is within one step it is taken and kept: no jump exceeds the step limits.
    Returns (T+1, dof) waypoints, (T+1,) their clearance, whether the goal was reached, evals.
    """
    n = static.waypoint_proposals
    w = p.params.weights

    def delta(a, b):  # b - a with the yaw difference wrapped
        d = b - a
        return d.at[..., 2].set(costs.wrap_angle(d[..., 2]))

    def advance(prev, k):
        ctx = _context(robot, fld, p, start=prev)
        objective = costs.compose(
            keypoint=costs.keypoint_distance(w.keypoint),
            collision=costs.collision(p.params.eps0, w.collision, p.params.contact_radius),
            margin=costs.margin(p.params.r_min, p.params.r_max, w.margin),
            smoothness=costs.smoothness(w.smoothness),
            region=region_lib.region_term(w.region, np.asarray(static.footprint)),
        )
        to_goal = delta(prev, goal)
        direct = prev + jnp.clip(to_goal, -p.step, p.step)
        u = jax.random.uniform(k, (n - 1, prev.shape[0]), minval=-1.0, maxval=1.0)
        cand = jnp.concatenate([direct[None], prev + u * p.step], axis=0)
        cand = cand.at[:, 3:].set(jnp.clip(cand[:, 3:], p.lower[3:], p.upper[3:]))
        total, _ = objective(cand, ctx)
        score = total + w.keypoint * 0.1 * jnp.sum(jnp.abs(delta(cand, goal)) / p.step, axis=-1)
        # The dense check points judge the waypoints, so they also choose among the best
        # proposals (the straight step always among them): the query-point score ranks all
        # of them, and only the top few pay for the 8x denser clearance check.
        _, top = jax.lax.top_k((-score).at[0].set(-jnp.inf), min(n, _DENSE_WAYPOINTS))
        top = top.at[-1].set(0)  # index 0 ranked last (-inf): put the straight step in its place
        clear = jnp.min(_clearances(robot, fld, p, cand[top]), axis=-1)
        best = cand[top[jnp.argmin(score[top] + 1e3 * jax.nn.relu(p.params.eps0 - clear))]]
        arrived = jnp.all(jnp.abs(to_goal) <= p.step)
        nxt = jnp.where(arrived, prev + to_goal, best)
        return nxt, nxt

    keys = jax.random.split(key, static.trajectory_steps)
    last, path = jax.lax.scan(advance, p.start, keys)
    traj = jnp.concatenate([p.start[None], path], axis=0)
    traj = traj.at[:, 2].set(costs.wrap_angle(traj[:, 2]))
    clear = jnp.min(_clearances(robot, fld, p, traj), axis=-1)
    reached = jnp.all(jnp.abs(delta(last, goal)) <= 1e-5)
    return traj, clear, reached, jnp.int32(static.trajectory_steps * n)


@partial(jax.jit, static_argnames=("robot", "static"))
def _dock_many(robot: Robot, static: _Static, seeds, fld, problems: _Problem) -> _Answer:
    """``_dock_one`` over a leading batch axis of seeds (uint32) and problems, one compiled
    call. The keys are made inside the program: made outside, they would cost a small compile
    of their own in every new process.

    ``fld`` is one field shared by every problem, or (many worlds) fields stacked along a
    leading batch axis, one per problem. With ``static.per_pass`` set, the B problems run as
    B / per_pass passes of ``per_pass`` vmapped problems, one pass after another (``lax.map``):
    pass j holds problems j, j + B/per_pass, ..., so that problems sharded over devices in
    contiguous blocks give every device its share of every pass.
    """
    batched = fld.values.ndim == 4

    def many(seeds, fld, problems):
        keys = jax.vmap(jax.random.key)(seeds)
        one = partial(_dock_one, robot, static)
        return jax.vmap(one, in_axes=(0, 0 if batched else None, 0))(keys, fld, problems)

    n, c = seeds.shape[0], static.per_pass
    if not c or c >= n:
        return many(seeds, fld, problems)

    def split(a):  # (n, ...) -> (n / c passes, c, ...), interleaved
        return a.reshape(c, n // c, *a.shape[1:]).swapaxes(0, 1)

    def merge(a):
        return a.swapaxes(0, 1).reshape(n, *a.shape[2:])

    per_problem = (seeds, fld, problems) if batched else (seeds, problems)
    out = jax.lax.map(
        lambda xs: many(*xs) if batched else many(xs[0], fld, xs[1]),
        jax.tree.map(split, per_problem),
    )
    return jax.tree.map(merge, out)


@partial(jax.jit, static_argnames=("robot",))
def _min_clearance(robot: Robot, fld, q) -> jax.Array:
    """(...,) minimum scene distance over the dense check points at ``q`` (..., dof)."""
    return jnp.min(field_lib.sample(fld, robot.check_points(q)), axis=-1)


@partial(jax.jit, static_argnames=("robot", "static"))
def _evaluate_many(robot: Robot, static: _Static, fld, problem: _Problem, q):
    objective = _objective(static, problem.params)
    return objective(q, _context(robot, fld, problem))


@partial(jax.jit, static_argnames=("robot", "static"))
def _verify_many(robot: Robot, static: _Static, fld, problem: _Problem, q):
    return jax.vmap(lambda qi: _verify(robot, static, fld, problem, qi))(q)


# ---------------------------------------------------------------------- host side


def _params(robot: Robot, config: SolverConfig) -> costs.Params:
    r_min, r_max = config.margin_bounds(robot)
    w = config.weights
    f32 = partial(np.asarray, dtype=np.float32)
    return costs.Params(
        weights=costs.Weights(*(f32(w[k]) for k in costs.Weights._fields)),
        eps0=f32(config.eps0),
        r_min=f32(r_min),
        r_max=f32(r_max),
        contact_radius=f32(config.contact_radius),
    )


def free_start(
    robot: Robot,
    scene: Scene,
    near: Any,
    distance: tuple[float, float] = (1.0, 1.6),
    eps0: float = 0.05,
    seed: int = 0,
) -> np.ndarray:
    """(dof,) a collision-free start: the home arm pose on a base position ``distance`` (m)
    from ``near`` (3,), facing it, where the robot's dense check points clear the scene by
    ``eps0``. Raises ValueError when no such pose is found among 512 samples."""
    rng = np.random.default_rng(seed)
    near = np.asarray(near, dtype=np.float64)
    angle = rng.uniform(-np.pi, np.pi, 512)
    radius = rng.uniform(*distance, 512)
    q = np.tile(robot.home(), (512, 1))
    q[:, 0] = near[0] + radius * np.cos(angle)
    q[:, 1] = near[1] + radius * np.sin(angle)
    q[:, 2] = costs.wrap_angle(angle + np.pi)
    clear = np.asarray(_min_clearance(robot, scene.field, q))
    ok = np.flatnonzero(clear >= eps0)
    if ok.size == 0:
        raise ValueError(f"no collision-free start within {distance} m of {near.tolist()}")
    return q[ok[0]].astype(np.float32)


def check_start(robot: Robot, start: Any) -> np.ndarray:
    """(dof,) start configuration (home when None), validated against the robot's limits."""
    if start is None:
        return robot.home()
    s = np.asarray(start, dtype=np.float64)
    if s.shape != (robot.dof,):
        raise ValueError(
            f"start must be {robot.dof} finite numbers {list(robot.joint_names)}, "
            f"got shape {s.shape}"
        )
    if not np.all(np.isfinite(s)):
        j = int(np.flatnonzero(~np.isfinite(s))[0])
        raise ValueError(f"start must be finite: {robot.joint_names[j]!r} = {s[j]}")
    arm = slice(3, None)
    bad = (s[arm] < robot.lower[arm] - 1e-6) | (s[arm] > robot.upper[arm] + 1e-6)
    if bad.any():
        j = 3 + int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"start: joint {robot.joint_names[j]!r} = {s[j]:.4g} is outside its limits "
            f"[{robot.lower[j]:.4g}, {robot.upper[j]:.4g}]"
        )
    return s.astype(np.float32)


def _search_box(robot: Robot, target: np.ndarray, radius: float, pin_base: np.ndarray | None):
    lower, upper = robot.lower.copy(), robot.upper.copy()
    if pin_base is None:
        lower[:2], upper[:2] = target[:2] - radius, target[:2] + radius
    else:  # a window far below any tolerance keeps the box non-degenerate
        lower[:3], upper[:3] = pin_base - 1e-4, pin_base + 1e-4
    return lower, upper


def _offsets(robot: Robot, arm_offset) -> np.ndarray:
    off = np.zeros((robot.num_arms, 3), np.float32)
    if arm_offset is not None:
        off[:] = arm_offset
    return off


_FOOTPRINTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _footprint(robot: Robot) -> np.ndarray:
    if robot not in _FOOTPRINTS:
        _FOOTPRINTS[robot] = footprint_points(robot)
    return _FOOTPRINTS[robot]


def resolve_region(scene: Scene, region: Any, min_floor_area: float = 1.0):
    """The region a problem uses: the given BaseRegion; by default the scene's observed floor
    when its floor points cover at least ``min_floor_area`` m^2 (5 cm cells), so that a few low
    points (table feet) are not mistaken for a scanned floor; else none ("anywhere")."""
    if isinstance(region, BaseRegion):
        return region
    if region is None and len(scene.floor_points):
        cells = np.unique(np.floor(scene.floor_points[:, :2] / 0.05).astype(np.int64), axis=0)
        if len(cells) * 0.05**2 >= min_floor_area:
            return BaseRegion.from_floor(scene.floor_points)
    return None


def _region_field(region: BaseRegion | None, fld: field_lib.Field) -> region_lib.RegionField:
    """The region resampled onto the xy cells of the distance field ``fld``: its shape follows
    the field's, so a problem compiles to the same program whatever its region (none reads 0,
    allowed, everywhere)."""
    nx, ny = np.shape(fld.values)[-3:-1]
    origin = np.asarray(fld.origin, np.float32)[:2]
    cell = np.float32(fld.voxel_size)
    if region is None:
        zeros = np.zeros((nx, ny), np.float32)
        return region_lib.RegionField(zeros, origin, cell, np.float32(0.0))
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1)
    values = np.asarray(region_lib.sample(region.field, origin + cell * idx), np.float32)
    return region_lib.RegionField(values, origin, cell, np.float32(region.far))


def _problem(
    robot, config, target, start, arm, arm_offset, pin_base=None, region=None, fld=None
) -> _Problem:
    lower, upper = _search_box(robot, target, config.search_radius, pin_base)
    step = np.full(robot.dof, config.max_joint_step, np.float32)
    step[:3] = config.max_base_step
    return _Problem(
        target=np.asarray(target, np.float32),
        start=np.asarray(start, np.float32),
        arm=np.int32(arm),
        offsets=_offsets(robot, arm_offset),
        lower=lower,
        upper=upper,
        params=_params(robot, config),
        reach_tol=np.float32(config.reach_tol),
        step=step,
        point_radii=(config.query_inflation * robot.query_radii).astype(np.float32),
        region=_region_field(region, fld),
    )


def _stack(items: Sequence[_Problem]) -> _Problem:
    """Problems stacked along a new leading axis; region grids padded to one shape."""
    shape = np.max([np.shape(p.region.values) for p in items], axis=0)

    def pad(p: _Problem) -> _Problem:
        v = np.asarray(p.region.values)
        widths = ((0, shape[0] - v.shape[0]), (0, shape[1] - v.shape[1]))
        far = float(p.region.far)
        return p._replace(region=p.region._replace(values=np.pad(v, widths, constant_values=far)))

    return jax.tree.map(lambda *a: np.stack(a), *map(pad, items))


def _arms(robot: Robot, arm) -> list[int]:
    index = robot.arm_index(arm)
    return list(range(robot.num_arms)) if index is None else [index]


_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _compiled(robot: Robot, static: _Static, *args):
    """The compiled ``_dock_many`` for these static settings and argument shapes, the seconds
    spent getting it now and where it came from: "compiled", "loaded" (untraced, from
    motojax's program cache in ``_cache``; not counted by ``compile_count``) or "memory"
    (this process had it: 0.0 s)."""
    shapes = tuple((a.shape, a.dtype, getattr(a, "sharding", None)) for a in jax.tree.leaves(args))
    per_robot = _COMPILED.setdefault(robot, {})
    key = (static, jax.tree.structure(args), shapes)
    if key in per_robot:
        return per_robot[key], 0.0, "memory"
    t0 = time.perf_counter()
    loaded = _cache.load_program("dock_many", robot, static, args)
    if loaded is not None:
        fn, how = loaded
        return fn, (0.0 if how == "memory" else time.perf_counter() - t0), how
    per_robot[key] = _cache.compile_program("dock_many", _dock_many, robot, static, args)
    return per_robot[key], time.perf_counter() - t0, "compiled"


def compile_count(robot: Robot) -> int:
    """How many docking programs have been compiled for ``robot`` in this process."""
    return len(_COMPILED.get(robot, {}))


def _run(robot, fld, config, problems: list[_Problem], seed: int, extra_terms):
    """Solve a list of problems in one compiled call; returns host arrays and the stats
    (seconds, compile_seconds, program: "compiled" / "loaded" / "memory", batch).

    Problem i draws its randomness from ``seed + i``. ``fld``: a shared field, or a list of
    fields of one shape, one per problem (many worlds).
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**31:
        raise ValueError(f"seed must be an int in [0, 2**31), got {seed!r}")
    static = _static(robot, config, extra_terms)
    voxel = float(np.asarray((fld[0] if isinstance(fld, list) else fld).voxel_size))
    n = len(problems)
    devices = jax.local_devices()
    size = -(-batch_bucket(n) // len(devices)) * len(devices)  # a multiple of the devices
    per_pass = _per_pass(config, size, len(devices), devices[0].platform)
    static = dataclasses.replace(
        static, coarsen=coarsen_factor(voxel), per_pass=0 if per_pass == size else per_pass
    )
    seeds = seed + np.arange(size, dtype=np.uint32)
    batch = _stack(problems + problems[-1:] * (size - n))  # padded rows are discarded
    if isinstance(fld, list):
        fld = jax.tree.map(lambda *a: jnp.stack(a), *(fld + fld[-1:] * (size - n)))
    batch, fld = _as_default_float(batch), _as_default_float(fld)
    if len(devices) > 1:
        seeds, fld, batch = _shard(devices, seeds, fld, batch)
    fn, compile_seconds, program = _compiled(robot, static, seeds, fld, batch)
    _check_memory(fn, size)
    t0 = time.perf_counter()
    try:
        out = jax.device_get(fn(seeds, fld, batch))
    except jax.errors.JaxRuntimeError as err:
        if "RESOURCE_EXHAUSTED" not in str(err):
            raise
        raise MemoryError(
            f"solve_batch of {size} problems ran out of device memory; solve fewer problems per "
            f"call or use a coarser voxel_size / a cropped scene"
        ) from None
    out = jax.tree.map(lambda a: a[:n], out)
    timing = {"seconds": time.perf_counter() - t0, "compile_seconds": compile_seconds}
    return out, timing | {"program": program, "batch": n, "per_pass": per_pass}


# Proposals per annealing step over all problems of one solve_batch pass. On a GPU, 2**20
# fills the card (on the H200 of throughput-gpu.json, objective evaluations/s at batch 2**20
# are within 2 % of those at 2**22), while the device memory a pass needs grows with it
# (~16 MB per problem at 64 x 64 proposals). On a CPU one default problem (64 x 64) already
# keeps the cores busy, and a vmapped pass anneals until its slowest problem stops: on the
# 2-core CPU, 16 problems of one scene took 7.98 s in passes of one against 9.46 s in one pass
# (solve_batch-cpu.json). A budget of proposals rather than "one problem" because a scratch
# run (not a committed benchmark) found passes of 4-8 faster than passes of one at 16 chains.
_PROPOSALS_PER_PASS = {"cpu": 2**12}
_PROPOSALS_PER_PASS_DEFAULT = 2**20


def _per_pass(config: SolverConfig, size: int, devices: int, platform: str) -> int:
    """Problems per pass for a padded batch of ``size`` on ``devices`` devices of ``platform``:
    the largest divisor of ``size`` that is a multiple of ``devices`` and at most
    ``config.problems_per_pass`` (default: enough problems for the platform's proposals per
    annealing step, ``_PROPOSALS_PER_PASS``), never fewer than one per device."""
    proposals = _PROPOSALS_PER_PASS.get(platform, _PROPOSALS_PER_PASS_DEFAULT)
    want = config.problems_per_pass or proposals // (
        config.num_chains * config.proposals_per_chain
    )
    want = max(want, devices)
    return max(c for c in range(devices, min(size, want) + 1, devices) if size % c == 0)


def _as_default_float(tree):
    """Floating leaves in JAX's default float (float64 under ``jax_enable_x64``), so that a
    float64 session solves in float64 throughout instead of mixing precisions."""
    dtype = jnp.zeros(()).dtype
    return jax.tree.map(
        lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree
    )


def _check_memory(fn, size: int, stats: dict | None = None) -> None:
    """A clear error before the run when the compiled program cannot fit the device memory
    (``stats``: the device's ``memory_stats()``, read when None)."""
    if stats is None:
        stats = jax.local_devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    if not limit:  # the host CPU reports none: nothing to check against
        return
    try:
        mem = fn.memory_analysis()
        need = mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    except (AttributeError, NotImplementedError, TypeError):
        return
    if need > limit - stats.get("bytes_in_use", 0):
        fits = max(1, int(size * (limit - stats.get("bytes_in_use", 0)) / need))
        raise MemoryError(
            f"solve_batch of {size} problems needs {need / 2**30:.1f} GiB of device memory; "
            f"{limit / 2**30:.1f} GiB is available. Solve at most about {fits} problems per call "
            f"or use a coarser voxel_size / a cropped scene"
        )


def _shard(devices, seeds, fld, batch):
    """Problems spread over all local devices along a 1-D mesh; a shared field replicated."""
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    fld = jax.device_put(fld, split if fld.values.ndim == 4 else whole)
    return jax.device_put(seeds, split), fld, jax.device_put(batch, split)


def batch_bucket(n: int) -> int:
    """Batch sizes are padded to a power of two, so nearby sizes share one compiled program."""
    return 1 << max(0, (n - 1).bit_length())


def _result(robot, config, out: _Answer, i: int, arm: int, target, stats: dict) -> DockingResult:
    pick = jax.tree.map(lambda a: np.asarray(a[i]), out)
    result = _judge(robot, config, pick, arm, target, stats)
    clear_wp = pick.waypoint_clearance[1:]
    note = ""
    if not bool(pick.reached):
        note = f"trajectory did not reach the docking pose in {config.trajectory_steps} steps"
    elif clear_wp.size and clear_wp.min() < config.eps0:
        k = int(np.argmin(clear_wp)) + 1
        note = f"trajectory waypoint {k} has clearance {clear_wp.min() * 100:.1f} cm"
    result.stats.update(
        annealing_steps=int(pick.steps),
        evaluations=int(pick.evaluations),
        trajectory_ok=not note,
        trajectory_note=note,
    )
    if pick.chains is not None:
        result.alternatives = _alternatives(robot, config, pick.chains, arm, target, result)
    return result


def _judge(robot, config, a: _Answer, arm: int, target, stats: dict) -> DockingResult:
    """A DockingResult from one answer's numbers: the report, the reasons, the verdict."""
    report = _report(robot, config, a)
    reasons = [c["why"] for c in report.values() if not c["ok"]]
    q = a.q.astype(np.float64)
    return DockingResult(
        q=q,
        base=q[:3],
        arm=q[3:],
        arm_name=robot.arm_names[arm],
        keypoint=a.keypoint.astype(np.float64),
        target=np.asarray(target, np.float64),
        reach_error=float(a.reach_error),
        clearance=float(a.clearance),
        radius=float(a.radius),
        feasible=not reasons,
        reason="; ".join(reasons),
        terms={k: float(v) for k, v in a.terms.items()},
        cost=float(a.cost),
        trajectory=a.trajectory.astype(np.float64),
        stats={**stats, "closest_geom": robot.model.geom(int(a.closest_geom)).name},
        report=report,
    )


def _report(robot, config, a: _Answer) -> dict[str, dict]:
    """Every criterion: its value, threshold, margin (positive = satisfied) and verdict."""
    r_min, r_max = config.margin_bounds(robot)
    geom = robot.model.geom(int(a.closest_geom)).name
    reach, clear, radius = float(a.reach_error), float(a.clearance), float(a.radius)
    outside = float(a.region_violation)
    joint = robot.joint_names[int(a.limit_joint)]
    rows = {
        "reach_error": (
            reach,
            config.reach_tol,
            config.reach_tol - reach,
            f"reach error {reach * 100:.1f} cm > reach_tol {config.reach_tol * 100:.1f} cm",
        ),
        "clearance": (
            clear,
            config.eps0,
            clear - config.eps0,
            f"clearance {clear * 100:.1f} cm < eps0 {config.eps0 * 100:.1f} cm (geom {geom!r})",
        ),
        "radius": (
            radius,
            [r_min, r_max],
            min(radius - r_min, r_max - radius),
            f"radius {radius:.3f} m outside [r_min, r_max] = [{r_min}, {r_max}]",
        ),
        "base_region": (
            outside,
            0.0,
            -outside,
            f"base footprint {outside * 100:.1f} cm outside the allowed region",
        ),
        "joint_limits": (
            float(a.limit_margin),
            0.0,
            float(a.limit_margin),
            f"joint {joint!r} beyond its limits",
        ),
    }
    report = {}
    for name, (value, threshold, margin, why) in rows.items():
        ok = margin >= (-1e-3 if name == "base_region" else -1e-6)
        report[name] = {
            "value": value,
            "threshold": threshold,
            "margin": margin,
            "ok": ok,
            "why": "" if ok else why,
        }
    report["clearance"]["geom"] = geom
    report["joint_limits"]["joint"] = joint
    return report


def _alternatives(robot, config, chains: _Answer, arm, target, best: DockingResult) -> list:
    """Up to ``config.alternatives`` feasible chain ends, each at least ``min_separation`` from
    the answer and from each other in base position, cheapest first."""
    picked, taken = [], [best.base[:2]] if best.feasible else []
    for c in np.argsort(chains.cost):
        one = jax.tree.map(lambda a, c=c: a[c], chains)
        xy = np.asarray(one.q[:2], np.float64)
        if any(np.linalg.norm(xy - t) < config.min_separation for t in taken):
            continue
        candidate = _judge(robot, config, one, arm, target, {})
        if candidate.feasible:
            candidate.trajectory = np.stack([best.trajectory[0], candidate.q])
            picked.append(candidate)
            taken.append(xy)
        if len(picked) == config.alternatives:
            break
    return picked


def _choose(results: list[DockingResult]) -> DockingResult:
    """The lowest-cost feasible answer over arms, else the lowest-cost one."""
    feasible = [r for r in results if r.feasible]
    return min(feasible or results, key=lambda r: r.cost)


def solve(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    config: SolverConfig | None = None,
    seed: int = 0,
    *,
    extra_terms: dict[str, costs.Term] | None = None,
) -> DockingResult:
    """Dock ``robot`` in ``scene`` for ``problem``: base pose and arm joints (Eq. 6).

    For a robot with several arms and ``problem.arm=None`` every arm is solved in the same batch
    and the lower-cost feasible one is kept. ``extra_terms`` adds user cost terms
    ``(q, ctx) -> (...)`` to the four MoTo terms (they are part of the compiled program).
    """
    return solve_batch(
        robot,
        scene,
        [problem.target],
        [problem.start],
        config,
        seed,
        arm=problem.arm,
        arm_offset=problem.arm_offset,
        base_region=problem.base_region,
        extra_terms=extra_terms,
    )[0]


def world_field(robot: Robot, scene: Scene, target: Any, config: SolverConfig) -> field_lib.Field:
    """The scene's field cut to a box around ``target`` that holds every robot pose the search
    can reach. Boxes of one size give fields of one shape (for many-worlds batches).

    The box is a window of the scene's own voxel grid (whole voxels, padded with the far value
    where it leaves the grid), so every voxel keeps its exact value: no field is rebuilt, and
    the field reads the same as the scene's anywhere in the box.
    """
    horizontal, top = robot.extent
    half = config.search_radius + horizontal + 0.05
    fld = scene.field
    voxel = float(np.asarray(fld.voxel_size))
    origin = np.asarray(fld.origin, np.float64)
    t = np.asarray(target, dtype=np.float64)
    low = np.array([t[0] - half, t[1] - half, 0.0])
    n_xy, n_z = int(np.ceil(2.0 * half / voxel)) + 1, int(np.ceil((top + 0.1) / voxel)) + 1
    shape = np.array([n_xy, n_xy, n_z])
    start = np.floor((low - origin) / voxel).astype(np.int64)
    src = np.asarray(fld.values)
    values = np.full(tuple(shape), np.float32(np.asarray(fld.far)), np.float32)
    lo, hi = np.maximum(start, 0), np.minimum(start + shape, src.shape)
    if np.all(hi > lo):
        dst = tuple(slice(a - s, b - s) for a, b, s in zip(lo, hi, start, strict=True))
        values[dst] = src[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))]
    return fld._replace(values=values, origin=(origin + start * voxel).astype(np.float32))


def _fields(robot, scene, targets, config):
    """The shared field, or one cropped field per target when ``scene`` is a sequence."""
    if isinstance(scene, Scene):
        return scene.field
    scenes_ = list(scene)
    if len(scenes_) != len(targets) or not all(isinstance(s, Scene) for s in scenes_):
        raise ValueError(
            f"scene must be a Scene or a sequence of {len(targets)} Scenes (one per target), "
            f"got {type(scene).__name__} of length {len(scenes_)}"
        )
    return [world_field(robot, s, t, config) for s, t in zip(scenes_, targets, strict=True)]


def solve_batch(
    robot: Robot,
    scene: Scene | Sequence[Scene],
    targets: Any,
    starts: Any = None,
    config: SolverConfig | None = None,
    seed: int = 0,
    *,
    arm: str | int | None = None,
    arm_offset: Any = None,
    base_region: Any = None,
    extra_terms: dict[str, costs.Term] | None = None,
) -> list[DockingResult]:
    """Solve B problems (targets (B, 3), starts (B, dof) or None) in one compiled call.

    ``scene`` is one Scene shared by all problems, or a sequence of B Scenes, one per problem
    (many worlds): each is cropped around its target to one grid shape and the B problems
    still run as one compiled, vmapped call. Problem i uses seed ``seed + i``.
    """
    config = config or SolverConfig()
    targets = as_targets(targets)
    if starts is None or all(s is None for s in starts):
        starts = [None] * len(targets)
    if len(starts) != len(targets):
        raise ValueError(
            f"starts must have {len(targets)} rows (one per target), got {len(starts)}"
        )
    starts = [check_start(robot, s) for s in starts]
    arms = _arms(robot, arm)
    check_region(base_region)
    fld = _fields(robot, scene, targets, config)
    worlds = list(scene) if not isinstance(scene, Scene) else [scene] * len(targets)
    fields = fld if isinstance(fld, list) else [fld] * len(targets)
    problems = [
        _problem(robot, config, t, s, a, arm_offset, region=resolve_region(w, base_region), fld=f)
        for t, s, w, f in zip(targets, starts, worlds, fields, strict=True)
        for a in arms
    ]
    if isinstance(fld, list):
        fld = [f for f in fld for _ in arms]
    out, stats = _run(robot, fld, config, problems, seed, extra_terms)
    results = []
    for b, target in enumerate(targets):
        per_arm = [
            _result(robot, config, out, b * len(arms) + j, a, target, stats)
            for j, a in enumerate(arms)
        ]
        results.append(_choose(per_arm))
    return results


def solve_sequence(
    robot: Robot,
    scene: Scene,
    targets: Any,
    start: Any = None,
    config: SolverConfig | None = None,
    seed: int = 0,
    *,
    arm: str | int | None = None,
    base_region: Any = None,
) -> tuple[list[DockingResult], np.ndarray]:
    """Dock for each subtask's target in turn, each from the previous docking pose.

    A subtask whose target is reachable from where the robot stands keeps the base still (a
    solve with the base pinned is tried first). Returns the results and the joined trajectory.
    """
    config = config or SolverConfig()
    targets = as_targets(targets)
    current = check_start(robot, start)
    results, path = [], [current[None].astype(np.float64)]
    for i, target in enumerate(targets):
        pinned = _solve_pinned(robot, scene, target, current, config, seed + i, arm, base_region)
        problem = DockingProblem(target, current, arm, base_region=base_region)
        res = pinned if pinned.feasible else solve(robot, scene, problem, config, seed + i)
        res.stats["base_moved"] = not pinned.feasible
        results.append(res)
        path.append(res.trajectory[1:])
        current = res.q.astype(np.float32)
    return results, np.concatenate(path, axis=0)


def _solve_pinned(robot, scene, target, start, config, seed, arm, region) -> DockingResult:
    arms = _arms(robot, arm)
    region = resolve_region(scene, region)
    problems = [
        _problem(
            robot,
            config,
            target,
            start,
            a,
            None,
            pin_base=start[:3],
            region=region,
            fld=scene.field,
        )
        for a in arms
    ]
    out, stats = _run(robot, scene.field, config, problems, seed, None)
    best = _choose([_result(robot, config, out, j, a, target, stats) for j, a in enumerate(arms)])
    best.q[:3] = start[:3]  # base is a view of q
    return best


def _single_problem(robot, scene, config, problem: DockingProblem) -> tuple[_Problem, int]:
    start = check_start(robot, problem.start)
    arm = _arms(robot, problem.arm)[0]
    region = resolve_region(scene, problem.base_region)
    p = _problem(
        robot,
        config,
        problem.target,
        start,
        arm,
        problem.arm_offset,
        region=region,
        fld=scene.field,
    )
    return p, arm


def search_box(
    robot: Robot, problem: DockingProblem, config: SolverConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(dof,) lower and upper bounds of the docking search: base within ``search_radius`` of
    the target, yaw on the circle, arm joints within their limits."""
    config = config or SolverConfig()
    lower, upper = _search_box(robot, problem.target, config.search_radius, None)
    return lower, upper


def verify(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    q: Any,
    config: SolverConfig | None = None,
    stats: dict | None = None,
) -> DockingResult:
    """The DockingResult of a given docking configuration ``q`` (dof,), judged exactly as the
    solver judges its own answers (trajectory: the start and ``q`` only). For other solvers."""
    config = config or SolverConfig()
    p, arm = _single_problem(robot, scene, config, problem)
    static = _static(robot, config, None)
    q = np.asarray(q, np.float32)[None]
    out = jax.device_get(_verify_many(robot, static, scene.field, p, q))
    out = out._replace(trajectory=np.stack([np.asarray(p.start)[None], q], axis=1))
    return _result(robot, config, out, 0, arm, problem.target, dict(stats or {}))


def evaluate(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    q: Any,
    config: SolverConfig | None = None,
    *,
    extra_terms: dict[str, costs.Term] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The solver's own objective for candidates ``q`` (..., dof) in one compiled call."""
    config = config or SolverConfig()
    q = np.asarray(q, dtype=np.float32)
    if q.shape[-1:] != (robot.dof,):
        raise ValueError(f"q must have shape (..., {robot.dof}), got {q.shape}")
    p, _ = _single_problem(robot, scene, config, problem)
    static = _static(robot, config, extra_terms)
    total, terms = jax.device_get(_evaluate_many(robot, static, scene.field, p, q))
    return np.asarray(total), {k: np.asarray(v) for k, v in terms.items()}
