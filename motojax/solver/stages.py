"""The device stages of one docking solve, each a pure function under ``jax.named_scope``, and
``dock_one``, their chain:

    dock_search: anneal -> polish -> judge (verify, repair, verify the repair and the
                 alternatives)
    dock_drive:  trajectory -> the final verdict

``verify`` is also the verdict of any given pose (``mj.verify``, ``mj.prepare``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax import anneal as annealer
from motojax.kernels import anneal as anneal_kernels
from motojax.kernels import costs
from motojax.kernels import field as field_lib
from motojax.kernels import region as region_lib
from motojax.robot import Robot, horizontal_radius
from motojax.solver import criteria, touch
from motojax.solver.inputs import Answer, Inputs, Static, branch
from motojax.solver.objective import (
    clearances,
    coarse,
    context,
    objective,
    scorers,
    verdict_clearances,
)
from motojax.solver.trajectory import trajectory

# Points the polish starts from: the annealer's best and the best other chain end.
POLISH_STARTS = 2
# Central-difference step (box widths) of the polish and the repair with
# ``SolverConfig(gradients="differences")``: 3 mm of a 3 m base box, within a 2 cm voxel.
DIFFERENCE = 1e-3


class Found(NamedTuple):
    """What the search hands the trajectory stage (``dock_search`` -> ``dock_drive``)."""

    answer: Answer  # the judged docking pose, before its way there is known
    chains: Answer  # the best other chain ends, judged (the alternatives)
    steps: jax.Array  # () annealing steps taken
    evaluations: jax.Array  # () objective evaluations of the annealing, polish and repair


def dock_one(robot: Robot, static: Static, key, fld, p: Inputs) -> Answer:
    """One docking problem, start to verdict: the pipeline as a chain of named stages. The
    solver compiles its two halves as two programs (``batching``): one compiles while the
    other traces."""
    return dock_drive(robot, static, key, fld, p, dock_search(robot, static, key, fld, p))


def dock_search(robot: Robot, static: Static, key, fld, p: Inputs) -> Found:
    """The docking pose: anneal -> polish -> judge."""
    k_anneal, _ = jax.random.split(key)
    fn, coarse_fn = scorers(robot, static, fld, p)
    res = anneal(robot, static, k_anneal, coarse_fn, coarse(fld, static.coarsen), p)
    q, polish_evals = polish(fn, res, p, static)
    answer, chains, repair_evals = judge(robot, static, fld, p, q, res)
    return Found(answer, chains, res.steps, res.evaluations + polish_evals + repair_evals)


def dock_drive(robot: Robot, static: Static, key, fld, p: Inputs, found: Found) -> Answer:
    """The way from the start to ``found``'s pose (``trajectory``) and the final verdict."""
    _, k_traj = jax.random.split(key)
    drive = trajectory(robot, static, k_traj, fld, p, found.answer.q)
    answer = found.answer._replace(path_found=drive.floor.found, blocked_at=drive.floor.blocked_at)
    return with_verdict(answer, p)._replace(
        trajectory=drive.waypoints,
        waypoint_clearance=drive.clearance,
        waypoint_inside=drive.inside,
        reached=drive.reached,
        steps=found.steps,
        evaluations=found.evaluations + drive.evaluations,
        chains=found.chains,
    )


@jax.named_scope("anneal")
def anneal(robot: Robot, static: Static, key, fn, fld, p: Inputs) -> annealer.Result:
    """Vectorised dual annealing of ``fn`` (q (..., dof) -> cost), warm-started at the start;
    it stops at ``patience`` once its best pose looks feasible on ``fld`` (``looks_feasible``),
    else at the annealer's ``hard_patience``.

    ``static.search == "touch"``: over (yaw, arm joints), each proposal placed on the touch
    manifold (``touch.place``); "box": over the whole search box. The result is in q either way.
    """
    if static.search == "box":
        place, lower, upper = (lambda x: x), p.lower, p.upper
    else:
        lower, upper = p.lower[2:], p.upper[2:]

        def place(x):
            return touch.place(robot, static, p, x)

    def scored(x):  # one placement and kinematics for both (XLA merges the common part)
        q = place(x)
        return fn(q), looks_feasible(robot, fld, p, q)

    x0 = jnp.clip(p.start[-lower.shape[0] :], lower, upper)
    res = annealer.run_fn(key, scored, lower, upper, static.anneal, x0=x0, has_aux=True)
    placed = place(jnp.concatenate([res.x[None], res.chains_x]))  # one copy of place
    return res._replace(x=placed[0], chains_x=placed[1:])


def looks_feasible(robot: Robot, fld, p: Inputs, q) -> jax.Array:
    """(...) the verdict's criteria on the optimiser's own query points at ``q`` (..., dof)
    (cheap, approximate): reach, radius, and clearance of the query spheres outside the
    contact region, the collision term's spheres on the same field."""
    kin = robot.kinematics(q, offsets=p.offsets)
    reach = costs.safe_norm(kin.keypoints[..., p.arm, :] - p.target)
    r = horizontal_radius(kin.keypoints, kin.base)[..., p.arm]
    contact = p.params.contact_radius
    pts, radii, away = costs.outside_contact(kin.points, p.point_radii, p.target, contact)
    d = field_lib.sample(fld, pts) - radii
    clear = jnp.min(jnp.where(away, d, fld.far), axis=-1)
    radius_ok = (r >= p.params.r_min) & (r <= p.params.r_max)
    return (reach <= p.reach_tol) & (clear >= p.min_clearance) & radius_ok


@jax.named_scope("polish")
def polish(fn, res: annealer.Result, p: Inputs, static: Static):
    """Decaying projected-Adam descents from the best points of the annealing (its best and the
    best other chains), each at two first step sizes: the annealer's ``local_lr``, which
    crosses wide basins, and the small ``polish_lr``, which follows the narrow valley of poses
    that touch TK. Returns the best point evaluated, the starts included, yaw wrapped, and the
    evaluations spent."""
    if static.polish_steps == 0:
        return _wrap_yaw(res.x), jnp.int32(0)
    k = min(POLISH_STARTS, static.anneal.num_chains)
    _, idx = jax.lax.top_k(-res.chains_f, k - 1)
    starts = jnp.concatenate([res.x[None], res.chains_x[idx]], axis=0)
    u0 = jnp.tile((starts - p.lower) / (p.upper - p.lower), (2, 1))
    lr = jnp.repeat(jnp.asarray([static.anneal.local_lr, static.polish_lr], u0.dtype), k)

    def refine(u, lr):
        steps, h = static.polish_steps, _difference(static)
        return anneal_kernels.refine_adam(fn, u, p.lower, p.upper, steps, lr, h)

    # each descent's best iterate counts its start, so the best is never worse than res.x
    u, f, evals = jax.vmap(refine)(u0, lr)
    q = p.lower + (p.upper - p.lower) * u[jnp.argmin(f)]
    return _wrap_yaw(q), jnp.sum(evals).astype(jnp.int32)


@jax.named_scope("repair")
def repair(robot: Robot, static: Static, fld, p: Inputs, answer: Answer):
    """A pose near ``answer.q`` that may meet every criterion when ``answer`` misses one: a
    descent on how far it misses them (clearance below min_clearance + 5 mm, reach error above
    half of reach_tol, the radius outside its bounds), which may spend some of the reach
    tolerance on clearance. Returns the pose (``answer.q`` itself when it is feasible or the
    repair is off) and the evaluations spent."""
    if static.repair_steps == 0:
        return answer.q, jnp.int32(0)
    need, tol = p.min_clearance + 0.005, p.reach_tol

    def shortfall(x):
        kin = robot.kinematics(x, offsets=p.offsets)
        reach = costs.safe_norm(kin.keypoints[p.arm] - p.target)
        r = horizontal_radius(kin.keypoints, kin.base)[p.arm]
        clear = jnp.sum(jax.nn.relu(need - clearances(robot, fld, p, x))) / need
        radius = jax.nn.relu(p.params.r_min - r) + jax.nn.relu(r - p.params.r_max)
        return clear + jax.nn.relu(reach - 0.5 * tol) / tol + radius / 0.01

    def fix(q):
        u0 = (q - p.lower) / (p.upper - p.lower)
        u, _, evals = anneal_kernels.refine_adam(
            shortfall,
            u0,
            p.lower,
            p.upper,
            static.repair_steps,
            static.polish_lr,
            _difference(static),
        )
        return _wrap_yaw(p.lower + (p.upper - p.lower) * u), evals.astype(jnp.int32)

    return branch(static, answer.feasible, lambda: (answer.q, jnp.int32(0)), lambda: fix(answer.q))


@jax.named_scope("judge")
def judge(robot: Robot, static: Static, fld, p: Inputs, q, res: annealer.Result):
    """The verdicts of the polished pose ``q``, of its repair where it misses one (``repair``)
    and of the best other annealing chains. Returns the answer, the chains' answers (at least
    ``build.FALLBACK_CHAINS`` of them, capped at the chains there are; the host keeps the
    feasible, distinct ones as alternatives) and the repair's evaluations. The answer is ``q``'s
    where it is feasible, else its repair's where that is, else the cheapest feasible chain
    end's: the optimiser's coarse query points can rank a pose first whose exact geometry
    misses the verdict.

    Every verdict comes from one vmapped ``verify`` (each call site compiles its own copy of the
    verdict), in two rounds: ``q`` with the chains, then the repair with them again."""
    _, idx = jax.lax.top_k(-res.chains_f, static.alternatives)
    others = _wrap_yaw(res.chains_x[idx])

    def round_(carry, first):
        pose, evals = carry
        judged = jax.vmap(lambda qi: verify(robot, static, fld, p, qi))(
            jnp.concatenate([pose[None], others])
        )
        mine = jax.tree.map(lambda a: a[0], judged)
        # the round index is not batched: the second round's repair does not run, in a batch too
        fixed, spent = jax.lax.cond(
            first, lambda: repair(robot, static, fld, p, mine), lambda: (pose, jnp.int32(0))
        )
        return (fixed, evals + spent), judged

    (_, evals), judged = jax.lax.scan(round_, (q, jnp.int32(0)), jnp.asarray([True, False]))

    def take(use, other, a):
        return jax.tree.map(partial(jnp.where, use & ~a.feasible), other, a)

    answer = jax.tree.map(lambda a: a[0, 0], judged)
    fixed = jax.tree.map(lambda a: a[1, 0], judged)
    answer = take(fixed.feasible, fixed, answer)
    chains = jax.tree.map(lambda a: a[1, 1:], judged)
    best = jnp.argmin(jnp.where(chains.feasible, chains.cost, jnp.inf))
    answer = take(chains.feasible[best], jax.tree.map(lambda a: a[best], chains), answer)
    return answer, chains, evals


@jax.named_scope("verify")
def verify(robot: Robot, static: Static, fld, p: Inputs, q) -> Answer:
    """Every criterion of the pose ``q`` (dof,) and the verdict (``criteria``)."""
    cost, terms = objective(static, p.params)(q, context(robot, fld, p))
    kin = robot.kinematics(q, offsets=p.offsets)
    ak = kin.keypoints[p.arm]
    d = verdict_clearances(robot, static, fld, p, q)
    i = jnp.argmin(d)
    zero = jnp.zeros((), jnp.int32)
    to_limit = jnp.minimum(q[3:] - p.lower[3:], p.upper[3:] - q[3:])
    j = jnp.argmin(to_limit)
    answer = Answer(
        q=q,
        cost=cost,
        terms=terms,
        keypoint=ak,
        reach_error=costs.safe_norm(ak - p.target),
        clearance=d[i],
        closest_geom=jnp.asarray(robot.verdict_geom(static.voxel))[i],
        radius=horizontal_radius(kin.keypoints, kin.base)[p.arm],
        region_violation=region_lib.violation(p.region, q, np.asarray(static.footprint)),
        region_applied=p.region.far > 0,
        limit_margin=to_limit[j],
        limit_joint=j + 3,
        margins={},
        feasible=jnp.ones((), bool),
        trajectory=q[None],
        waypoint_clearance=d[i][None],
        waypoint_inside=jnp.ones(1, bool),
        reached=jnp.ones((), bool),
        path_found=jnp.ones((), bool),
        blocked_at=jnp.zeros(2, q.dtype),
        steps=zero,
        evaluations=zero,
    )
    return with_verdict(answer, p)


def with_verdict(answer: Answer, p: Inputs) -> Answer:
    """``answer`` with its margins and verdict computed from its numbers (``criteria``)."""
    margin = criteria.margins(answer, thresholds(p))
    feasible = jnp.all(jnp.stack(list(criteria.met(margin).values())))
    return answer._replace(margins=margin, feasible=feasible)


def thresholds(p: Inputs) -> criteria.Thresholds:
    return criteria.Thresholds(p.reach_tol, p.min_clearance, p.params.r_min, p.params.r_max)


def _difference(static: Static) -> float | None:
    """The descents' central-difference step, or None for reverse-mode gradients."""
    return DIFFERENCE if static.gradients == "differences" else None


def _wrap_yaw(q):
    return q.at[..., 2].set(costs.wrap_angle(q[..., 2]))
