"""Algorithm 1's trajectory stage: waypoints from the start to the docking pose, each scored by
the pipeline's one objective (user terms and the region included) plus progress to the goal."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from motojax.kernels import costs
from motojax.robot import Robot
from motojax.solver.inputs import Inputs, Static
from motojax.solver.objective import clearances, context, objective, verdict_clearances

# Waypoint proposals per step that get the verdict's clearance check (the rest are ranked by
# the objective only); see benchmarks/results/stages-cpu.json.
DENSE_WAYPOINTS = 8


def delta(a, b):
    """``b - a`` (..., dof) with the yaw difference wrapped onto the circle."""
    d = b - a
    return d.at[..., 2].set(costs.wrap_angle(d[..., 2]))


@jax.named_scope("trajectory")
def trajectory(robot: Robot, static: Static, key, fld, p: Inputs, goal):
    """Waypoints from ``p.start`` towards the docking pose ``goal`` (dof,).

    Each waypoint is the best of a batch of proposals confined to the box of ``p.step`` around
    the previous waypoint (the straight step towards the goal is always one of them), scored by
    the objective with smoothness to the previous waypoint, plus progress to the goal; the best
    few by score are checked with the verdict's clearance. Once the goal is within one step it
    is taken and kept: no jump exceeds the step limits.
    Returns (T+1, dof) waypoints, (T+1,) their clearance, whether the goal was reached, evals.
    """
    n = static.waypoint_proposals
    w = p.params.weights
    score_fn = objective(static, p.params)

    def advance(prev, k):
        to_goal = delta(prev, goal)
        direct = prev + jnp.clip(to_goal, -p.step, p.step)
        u = jax.random.uniform(k, (n - 1, prev.shape[0]), minval=-1.0, maxval=1.0)
        cand = jnp.concatenate([direct[None], prev + u * p.step], axis=0)
        cand = cand.at[:, 3:].set(jnp.clip(cand[:, 3:], p.lower[3:], p.upper[3:]))
        total, _ = score_fn(cand, context(robot, fld, p, start=prev))
        score = total + w.keypoint * 0.1 * jnp.sum(jnp.abs(delta(cand, goal)) / p.step, axis=-1)
        # Rank all by score, check the clearance of the top few; the straight step always
        # takes the last of those places (ranked -inf first, then put back).
        _, top = jax.lax.top_k((-score).at[0].set(-jnp.inf), min(n, DENSE_WAYPOINTS))
        top = top.at[-1].set(0)
        clear = jnp.min(clearances(robot, fld, p, cand[top]), axis=-1)
        best = cand[top[jnp.argmin(score[top] + 1e3 * jax.nn.relu(p.min_clearance - clear))]]
        arrived = jnp.all(jnp.abs(to_goal) <= p.step)
        nxt = jnp.where(arrived, prev + to_goal, best)
        return nxt, nxt

    keys = jax.random.split(key, static.trajectory_steps)
    last, path = jax.lax.scan(advance, p.start, keys)
    traj = jnp.concatenate([p.start[None], path], axis=0)
    traj = traj.at[:, 2].set(costs.wrap_angle(traj[:, 2]))
    clear = jnp.min(verdict_clearances(robot, static, fld, p, traj), axis=-1)
    reached = jnp.all(jnp.abs(delta(last, goal)) <= 1e-5)
    return traj, clear, reached, jnp.int32(static.trajectory_steps * n)
