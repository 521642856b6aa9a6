"""Algorithm 1's trajectory stage: waypoints from the start to the docking pose, each optimised
on the pipeline's one objective (user terms and the region included), smoothness to the
previous waypoint, and progress along the floor's navigation function (``path``).

The way ends in a straight line: the stand-off (``stand_off``) is the docking pose backed away
from the target by up to ``BACK_OFF`` along a line in that the check points find clear, so the
arm unfolds in the open and slides into place. The floor is planned to the stand-off.

For t = 1..T a waypoint is searched in the box of ``p.step`` around the previous one: a few
rounds of proposals around a centre that moves by annealing acceptance (a worse round best is
taken with probability exp(-worse / temperature), the temperature falling each round), the
proposals narrowing each round (the last is the local refinement). The pick is the best by
score that the dense check points find clear at it and half way there (the best few, each
along its whole move, checked in one call), judged at it and at ``BETWEEN`` of the move; when no
move is clear the robot stays, and the next search spreads wider and weighs collisions more. With
the base within one step of the stand-off, and on the way in, the pick is the straight step on
(there the arm finishes unfolding), and after a refusal one joint alone moves on.
Progress is measured along the navigation function, so the base follows the cheapest way around
obstacles instead of the straight line, and counts the larger of the base's and the yaw's steps
left, so that the robot turns where there is room rather than at the goal. The arm stays at its
driving pose (the robot's ``tuck`` keyframe, else the start's arm) and unfolds towards the
docking pose once the base's remaining steps come down to the arm's; the keypoint and margin
terms weigh in as it unfolds.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels import anneal as anneal_kernels
from motojax.kernels import costs
from motojax.robot import Robot
from motojax.solver import path
from motojax.solver.inputs import Inputs, Static, branch
from motojax.solver.objective import (
    check_distances,
    coarse,
    context,
    judged_clearances,
    objective,
)

# Waypoint proposals per step that get the dense check points' clearance (the rest are ranked
# by the objective only; the verdict judges the one picked).
DENSE_WAYPOINTS = 8
# Proposal spread per round, in step boxes: wide, then the local refinement (each round is a
# sequential step of every explored waypoint; its time: benchmarks/results/stages-cpu.json).
ROUNDS = (0.5, 0.1)
# Headings of the deterministic base proposals: one step along each, descending the way.
HEADINGS = 16
CHECK_MARGIN = 0.005  # m over min_clearance the check points must show (they lie apart)
STALL_WEIGHT = 10.0  # extra collision weight per waypoint that stayed put (no clear move)
STAY = 1e8  # rank of staying put among the checked proposals: after every clear move
BETWEEN = (1.0, 0.5, 0.25, 0.75)  # of the step: where a move is judged (the first two pick it)
PICKED_AT = 2  # BETWEEN's first two: where each candidate is checked, the rest after the pick
# Stand-offs (m back from the docking base, away from the target) where the arm may finish
# unfolding before the straight way in, and the check configurations along the longest way in.
BACK_OFF = (0.1, 0.2, 0.3, 0.45)
APPROACH_CHECKS = 16
LINE_VERDICTS = 2  # of those the check points find clear, the closest also judged by the verdict
assert LINE_VERDICTS < len(BETWEEN)  # with the start's, in the waypoints' rows (``stand_off``)
TEMPERATURE = 0.1  # of the first round, in units of one step of progress; x0.3 per round


class Drive(NamedTuple):
    """Algorithm 1's answer: the waypoints and what is known of them."""

    waypoints: jax.Array  # (T+1, dof) from the start to the goal (when reached)
    # (T+1,) at each and along the move to it: of each geom the verdict's, or where its check
    # points clear by more than their spacing, the lower bound that gives (``judged_clearances``)
    clearance: jax.Array
    inside: jax.Array  # (T+1,) whether the robot's check points lie inside the field window
    reached: jax.Array  # () the last waypoint is the goal
    evaluations: jax.Array  # () objective evaluations spent
    floor: path.Floor  # the navigation function: whether a way exists, where it ends


def delta(a, b):
    """``b - a`` (..., dof) with the yaw difference wrapped onto the circle."""
    d = b - a
    return d.at[..., 2].set(costs.wrap_angle(d[..., 2]))


def driving_radius(robot: Robot, arm) -> jax.Array:
    """() horizontal reach (m) of the robot's surface from its base origin with the arm at
    ``arm``: the disc that holds it at any yaw."""
    q = jnp.concatenate([jnp.zeros(3, arm.dtype), arm])
    return jnp.max(jnp.linalg.norm(robot.check_points(q)[:, :2], axis=-1))


def stand_off(robot: Robot, static: Static, fld, p: Inputs, goal):
    """(dof,) where the way in to the docking pose ``goal`` starts: the goal backed away from the
    target along the floor by the most of ``BACK_OFF`` over which the straight line in, arm at
    its docking pose, is clear by ``CHECK_MARGIN`` (the line's samples lie apart): by the check
    points, and by the verdict's geometry, as the waypoints are judged, at the ``LINE_VERDICTS``
    samples closest among those the check points find clear (``goal`` itself when none is).
    There the arm has unfolded in the open, and the last stretch is a straight line in.

    Also returns () the clearance of ``p.start``, judged as a waypoint's is, and () whether it
    lies inside the field window (``within``): in the same calls as the line's samples (each
    call site compiles its own copy)."""
    away = goal[:2] - p.target[:2]
    heading = jnp.stack([jnp.cos(goal[2]), jnp.sin(goal[2])])
    norm = jnp.linalg.norm(away)
    u = jnp.where(norm > 1e-3, away / jnp.maximum(norm, 1e-3), -heading)
    back = jnp.asarray(BACK_OFF, goal.dtype)
    s = jnp.linspace(0.0, BACK_OFF[-1], APPROACH_CHECKS, dtype=goal.dtype)
    line = jnp.tile(goal, (APPROACH_CHECKS, 1)).at[:, :2].add(s[:, None] * u)
    need = p.min_clearance + CHECK_MARGIN
    qs = jnp.concatenate([line, p.start[None]])
    pts, points = check_distances(robot, fld, p, qs)
    dense = jnp.min(points[:-1], -1)
    _, idx = jax.lax.top_k(-jnp.where(dense >= need, dense, jnp.inf), LINE_VERDICTS)
    # those rows and the start's, the start repeated up to the waypoints' rows (``BETWEEN``): at
    # one shape, the two call sites share their kernels (results/compile_breakdown-cpu*.json)
    rows = jnp.concatenate([idx, jnp.full(len(BETWEEN) - LINE_VERDICTS, APPROACH_CHECKS)])
    exact = judged_clearances(robot, static, fld, p, qs[rows], need, points[rows])
    verdict = jnp.arange(APPROACH_CHECKS)[:, None] == idx[None]  # a mask, where .at[] scatters
    line = exact[None, :LINE_VERDICTS]
    clear = jnp.minimum(dense, jnp.min(jnp.where(verdict, line, jnp.inf), 1)) >= need
    clear = jnp.cumprod(clear.astype(jnp.int32)) > 0  # the line from the goal out, unbroken
    ok = jnp.all((s[None] > back[:, None] + 1e-6) | clear[None], axis=-1)
    d = jnp.max(jnp.where(ok, back, 0.0))
    return goal.at[:2].add(d * u), exact[LINE_VERDICTS], within(fld, pts[-1])


def within(fld, pts) -> jax.Array:
    """(...) whether the points ``pts`` (..., N, 3) lie inside the field window, in x and y."""
    low = fld.origin[:2]
    high = low + fld.voxel_size * (jnp.asarray(fld.values.shape[:2]) - 1)
    return jnp.all((pts[..., :2] >= low) & (pts[..., :2] <= high), axis=(-2, -1))


@jax.named_scope("trajectory")
def trajectory(robot: Robot, static: Static, key, fld, p: Inputs, goal):
    """Waypoints from ``p.start`` to the docking pose ``goal`` (dof,), Algorithm 1; each
    waypoint's clearance is judged at it and at ``BETWEEN`` of the move to it (``Drive``).

    Returns a ``Drive``."""
    w = p.params.weights
    score_fn = objective(static, p.params)
    pre, start_clear, start_in = stand_off(robot, static, fld, p, goal)
    r_in = path.inscribed_radius(np.asarray(static.footprint))
    factor = path.floor_factor(static.voxel)
    floor = path.plan(  # the way to the stand-off: the last stretch in is a straight line
        coarse(fld, factor),
        p.start[:2],
        pre[:2],
        r_in,
        driving_radius(robot, p.tuck),
        p.min_clearance,
        reach=int(np.ceil((robot.extent[0] + 0.05) / (static.voxel * factor))),
    )
    base_step = jnp.min(p.step[:2])
    arm_span = jnp.max(jnp.abs(goal[3:] - p.tuck) / p.step[3:], initial=0.0)
    angles = 2 * jnp.pi * jnp.arange(HEADINGS) / HEADINGS
    ring = base_step * jnp.stack([jnp.cos(angles), jnp.sin(angles)], -1)
    n = static.waypoint_proposals

    def references(prev):
        """Where the arm should be next and how much the docking terms count: the arm unfolds
        once the base's remaining steps (along the way to the stand-off, and turning) come down
        to the arm's, so it is unfolded there."""
        turn = jnp.abs(costs.wrap_angle(goal[2] - prev[2])) / p.step[2]
        left = jnp.maximum(path.at(floor, floor.length, prev[:2]) / base_step, turn)
        unfold = jnp.clip(1.0 - (left - 1.0) / jnp.maximum(arm_span, 1.0), 0.0, 1.0)
        return p.tuck + unfold * (goal[3:] - p.tuck), unfold

    def search(prev, prev_clear, prev_in, stalled, phase, k):
        """The next waypoint after ``prev``, its verdict clearance and whether it lies inside the
        field window (``prev_clear``, ``prev_in``: the previous waypoint's), towards the stand-off
        (``phase`` 0) or, from there, straight in to the goal (1); after ``stalled`` waypoints
        that stayed put, the proposals spread wider (up to the whole step box)."""
        sub = jnp.where(phase, goal, pre)
        arm_ref, unfold = references(prev)

        def explore():
            """Rounds of proposals; the best clear one by the check points (else staying put)."""
            ctx = context(robot, fld, p, start=prev)

            def score(cand):
                total, terms = score_fn(cand, ctx)
                docking = terms["keypoint"] + terms["margin"]
                # each waypoint that stayed put weighs the collision term ten times more
                total = total + STALL_WEIGHT * stalled * terms["collision"]
                straight = jnp.linalg.norm(cand[:, :2] - goal[:2], axis=-1)
                togo = (
                    jnp.where(phase, straight, path.at(floor, floor.togo, cand[:, :2])) / base_step
                )
                yaw = jnp.abs(costs.wrap_angle(goal[2] - cand[:, 2])) / p.step[2]
                arm = jnp.sum(jnp.abs(cand[:, 3:] - arm_ref) / p.step[3:], axis=-1)
                # the base's and the yaw's steps left count as the larger of the two (turning
                # where there is room, before the approach), plus a little of each
                progress = jnp.maximum(togo, yaw) + 0.25 * (togo + yaw) + arm
                return total - (1.0 - unfold) * docking + w.keypoint * 0.1 * progress

            def inside(cand):
                cand = prev + jnp.clip(delta(prev, cand), -p.step, p.step)
                return cand.at[:, 3:].set(jnp.clip(cand[:, 3:], p.lower[3:], p.upper[3:]))

            # one step along each heading, yaw and arm straight towards their references
            turn = costs.wrap_angle(goal[2:3] - prev[2:3])
            rest = jnp.clip(jnp.concatenate([turn, arm_ref - prev[3:]]), -p.step[2:], p.step[2:])
            headings = prev + jnp.concatenate([ring, jnp.tile(rest, (HEADINGS, 1))], axis=-1)
            # the straight step on and staying put (clear when the last waypoint was)
            fixed = inside(jnp.concatenate([sub[None], prev[None], headings]))[:n]
            # every round's noise and acceptance in one draw (each draw site compiles a loop)
            unif = jax.random.uniform(k, (len(ROUNDS), n * prev.shape[0] + 1), prev.dtype)

            def round_(carry, xs):
                centre, centre_f, elite, elite_f = carry
                spread, temp, u, first = xs
                noise = anneal_kernels.normals(u[:-1]).reshape(n, prev.shape[0])
                cand = inside(centre + jnp.minimum(spread * (1.0 + stalled), 1.0) * noise * p.step)
                cand = jnp.where(first, cand.at[: len(fixed)].set(fixed), cand)
                f = score(cand)
                b = jnp.argmin(f)
                worse = jnp.maximum(f[b] - centre_f, 0.0)
                accept = u[-1] < jnp.exp(-worse / temp)
                centre, centre_f = (
                    jnp.where(accept, cand[b], centre),
                    jnp.where(accept, f[b], centre_f),
                )
                pool, pool_f = jnp.concatenate([elite, cand]), jnp.concatenate([elite_f, f])
                _, top = jax.lax.top_k(-pool_f, DENSE_WAYPOINTS)
                return (centre, centre_f, pool[top], pool_f[top]), None

            temps = TEMPERATURE * w.keypoint * 0.1 * 0.3 ** jnp.arange(len(ROUNDS))
            init = (  # the first round's best is always taken: the centre starts at no score
                prev,
                jnp.asarray(jnp.inf, prev.dtype),
                jnp.broadcast_to(prev, (DENSE_WAYPOINTS, prev.shape[0])),
                jnp.full(DENSE_WAYPOINTS, jnp.inf, prev.dtype),
            )
            xs = (jnp.asarray(ROUNDS, prev.dtype), temps, unif, jnp.arange(len(ROUNDS)) == 0)
            (_, _, elite, elite_f), _ = jax.lax.scan(round_, init, xs)
            elite = elite.at[-1].set(prev)  # staying put ranks last among the clear moves
            return elite, elite_f.at[-1].set(STAY)

        # With the base within one step of the stand-off, and on the way in, the pick is the
        # straight step on, so the arm finishes unfolding there by straight steps (proposals
        # stayed put: the floor's navigation function can rise steeply around its goal). After
        # each refused try one joint alone moves on (the one with most of its step left first,
        # the next after another refusal): where the straight move sweeps the arm into the
        # scene, turning first and lifting after may not. Where one problem runs alone, no
        # proposals are searched there (``branch``).
        to_sub = delta(prev, sub)
        near = jnp.all(jnp.abs(to_sub[:3]) <= p.step[:3]) | (phase == 1)
        near = near & (stalled <= prev.shape[0])  # every joint refused: the proposals again
        scale = jnp.minimum(1.0, jnp.min(p.step / jnp.maximum(jnp.abs(to_sub), 1e-9)))
        order = jnp.argsort(-jnp.abs(to_sub) / p.step)
        one = order[jnp.clip(stalled.astype(jnp.int32) - 1, 0, prev.shape[0] - 1)]
        alone = prev.at[one].add(jnp.clip(to_sub[one], -p.step[one], p.step[one]))
        forced = jnp.where(stalled == 0, prev + scale * to_sub, alone)
        dtype = prev.dtype
        cands, ranks = branch(
            static,
            near,
            lambda: (jnp.tile(forced, (DENSE_WAYPOINTS, 1)), jnp.zeros(DENSE_WAYPOINTS, dtype)),
            explore,
        )
        pick, ends, pts = pick_clear_move(prev, cands, ranks, jnp.where(near, 1, len(cands)))
        way = prev + jnp.asarray(BETWEEN, dtype)[:, None] * delta(prev, pick)
        pick_clear = clearance(way, ends)
        stay = (pick_clear < p.min_clearance) & (prev_clear >= p.min_clearance)
        spent = jnp.where(near, 0, len(ROUNDS) * n)  # objective evaluations
        pick_in = within(fld, pts)
        return (
            jnp.where(stay, prev, pick),
            jnp.where(stay, prev_clear, pick_clear),
            jnp.where(stay, prev_in, pick_in),
            spent,
        )

    def pick_clear_move(prev, cands, ranks, tries):
        """The first of the first ``tries`` of ``cands`` (k, dof) by ``ranks`` that the check
        points find clear by ``CHECK_MARGIN`` at it and half way there, else the first by rank
        (the verdict's geometry may still find its move clear); the check points' distances at
        ``BETWEEN`` of the move to it (len(BETWEEN), N_check), and the points at it. One loop
        and one call site of the check points (each site compiles its own copy of the
        kinematics: compile-cpu.json), two configurations a turn: the candidates in turn until
        one is clear, then the pick's move between."""
        need = p.min_clearance + CHECK_MARGIN
        order = jnp.argsort(ranks)
        fracs = jnp.asarray(BETWEEN, prev.dtype)
        end, mid = fracs[:PICKED_AT], fracs[PICKED_AT:]  # each candidate's checks; the pick's

        def turn(c):
            j, best, dense, pts, _ = c
            between = j >= tries  # every try is made, or one was clear: the pick's move
            k = order[jnp.minimum(j, len(cands) - 1)]
            q = jnp.where(between, cands[best], cands[k])
            frac = jnp.where(between, mid, end)
            at, d = check_distances(robot, fld, p, prev + frac[:, None] * delta(prev, q)[None])
            clear = jnp.min(d) >= need
            take = ~between & ((j == 0) | clear)
            best = jnp.where(take, k, best)
            dense = jnp.where(take, dense.at[:PICKED_AT].set(d), dense)  # slices: no scatter
            dense = jnp.where(between, dense.at[PICKED_AT:].set(d), dense)
            pts = jnp.where(take, at[0], pts)
            j = jnp.where(~between & clear, tries, j + 1)
            return j, best, dense, pts, between

        n_check = robot.check_local.shape[0]
        init = (
            jnp.int32(0),
            order[0],
            jnp.full((len(BETWEEN), n_check), fld.far, prev.dtype),
            jnp.zeros((n_check, 3), prev.dtype),
            jnp.bool_(False),
        )
        _, best, dense, pts, _ = jax.lax.while_loop(lambda c: ~c[-1], turn, init)
        return cands[best], dense, pts

    def clearance(qs, dense):
        """() the clearance of configurations ``qs`` (k, dof): of each geom whose check points
        clear the scene by more than their spacing, that lower bound; of the others, the
        verdict's (``judged_clearances``; ``dense``: the check points' distances at ``qs``)."""
        at = p.min_clearance + CHECK_MARGIN
        return jnp.min(judged_clearances(robot, static, fld, p, qs, at, dense))

    def arrived(q):
        return jnp.all(jnp.abs(delta(q, goal)) <= 1e-5)

    def advance(carry):
        t, prev, prev_clear, prev_in, stalled, phase, way, clear, inside, evals = carry
        nxt, nxt_clear, nxt_in, spent = search(prev, prev_clear, prev_in, stalled, phase, keys[t])
        stalled = jnp.where(jnp.all(nxt == prev), stalled + 1.0, 0.0)
        phase = phase | jnp.all(jnp.abs(delta(nxt, pre)) <= 1e-5)
        way, clear = way.at[t + 1].set(nxt), clear.at[t + 1].set(nxt_clear)
        inside = inside.at[t + 1].set(nxt_in)
        return t + 1, nxt, nxt_clear, nxt_in, stalled, phase, way, clear, inside, evals + spent

    # a loop that ends once the goal is reached (in a batch, once every problem's is: those
    # already there keep their state)
    steps = static.trajectory_steps
    keys = jax.random.split(key, steps)
    init = (
        jnp.int32(0),
        p.start,
        start_clear,
        start_in,
        jnp.zeros((), p.start.dtype),
        jnp.bool_(False),
        jnp.tile(p.start, (steps + 1, 1)),
        jnp.full(steps + 1, start_clear),
        jnp.full(steps + 1, start_in),
        jnp.int32(0),
    )
    taken, last, last_clear, last_in, _, _, traj, clear, inside, evals = jax.lax.while_loop(
        lambda c: (c[0] < steps) & ~arrived(c[1]), advance, init
    )
    after = jnp.arange(steps + 1) > taken  # the robot stays where the loop ended
    traj = jnp.where(after[:, None], last, traj)
    clear = jnp.where(after, last_clear, clear)
    traj = traj.at[:, 2].set(costs.wrap_angle(traj[:, 2]))
    return Drive(
        waypoints=traj,
        clearance=clear,
        inside=jnp.where(after, last_in, inside),
        reached=arrived(last),
        evaluations=evals,
        floor=floor,
    )
