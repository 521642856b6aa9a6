"""Baselines the motojax solver is measured against, judged exactly as its own answers are.

``scipy_dual_annealing``: the paper's solver (MoTo, Appendix C): SciPy's ``dual_annealing`` on
the same objective over the same search box, one candidate per objective call.

``naive_standoff``: what a navigation stack does without a docking optimiser: drive to the
nearest collision-free base pose at a fixed standoff distance from the target, arm side facing
it, then pick the best arm configuration from there with the base fixed.

Both return a ``DockingResult`` through ``mj.verify``: the same criteria as ``mj.solve``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import dual_annealing

from motojax import solver
from motojax.problem import DockingProblem, DockingResult, SolverConfig
from motojax.robot import Robot
from motojax.scene import Scene

log = logging.getLogger("motojax")

# L-BFGS-B's default finite-difference step (1e-8) is below float32 resolution of a cost of
# order 1-10 (~1e-6): every difference would read 0 or rounding noise and the local search
# would stop at once. This step keeps SciPy's algorithm meaningful on a float32 objective.
FD_STEP = 1e-4
_STANDOFF_ANGLES = 72  # base positions tried on the standoff circle (5 degree spacing)
_ARM_SAMPLES = 2048  # arm configurations per round of the naive arm search
_ARM_ROUNDS = 5  # one uniform round, then rounds around the best with a shrinking width


# ---------------------------------------------------------------------- the objective


def batched_objective(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    config: SolverConfig,
    device: jax.Device | None = None,
) -> Callable[[jax.Array], tuple[jax.Array, dict]]:
    """``q`` (..., dof) -> (total (...), terms): the solver's compiled objective
    (``mj.prepare``) with the problem put on device once (on ``device`` when given)."""
    return solver.prepare(robot, scene, problem, config, device=device).objective


def single_objective(
    robot: Robot, scene: Scene, problem: DockingProblem, config: SolverConfig
) -> tuple[Callable[[np.ndarray], float], float]:
    """The solver's objective for one candidate ``x`` (dof,) -> float, and the seconds of the
    warm-up call (the compile, when this shape is new).

    One jitted call with the field and problem already on device (``mj.evaluate`` rebuilds and
    transfers the problem on every call); the benchmarks set synchronous CPU dispatch
    (``jax_cpu_enable_async_dispatch=False``), which shortens each call.
    """
    fn = batched_objective(robot, scene, problem, config)
    x0 = robot.home()
    t0 = time.perf_counter()
    jax.block_until_ready(fn(x0))
    compile_seconds = time.perf_counter() - t0

    def f(x: np.ndarray) -> float:
        value = float(fn(np.asarray(x, np.float32))[0])
        return value if math.isfinite(value) else math.inf

    return f, compile_seconds


# ---------------------------------------------------------------------- SciPy dual annealing


def scipy_dual_annealing(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    config: SolverConfig | None = None,
    maxfun: int = 20000,
    seed: int = 0,
    *,
    maxiter: int = 1000,
    fd_step: float | None = FD_STEP,
) -> DockingResult:
    """SciPy ``dual_annealing`` on the motojax objective over the solver's search box.

    SciPy's defaults (visit 2.62, accept -5, initial_temp 5230, restart ratio 2e-5, L-BFGS-B
    local search with at most max(6 dof, 100) iterations and finite-difference gradients),
    started from the problem's start clipped into the box, one candidate per objective call as
    in the paper. ``maxfun`` bounds the objective calls (finite-difference ones included);
    ``fd_step`` is the L-BFGS-B finite-difference step (None: SciPy's 1e-8, see ``FD_STEP``).
    A robot with several arms and ``problem.arm=None`` uses its first arm (as ``mj.evaluate``).

    stats: seconds (the SciPy run, compile excluded), compile_seconds, evaluations (nfev),
    iterations (nit), message.
    """
    config = config or SolverConfig()
    f, compile_seconds = single_objective(robot, scene, problem, config)
    lo, hi = solver.search_box(robot, problem, config)
    lo, hi = lo.astype(np.float64), hi.astype(np.float64)
    x0 = np.clip(solver.check_start(robot, problem.start).astype(np.float64), lo, hi)
    options = {"maxiter": min(max(6 * robot.dof, 100), 1000)}  # SciPy's own default
    if fd_step is not None:
        options["eps"] = fd_step
    minimizer = {"method": "L-BFGS-B", "bounds": list(zip(lo, hi, strict=True))}
    t0 = time.perf_counter()
    res = dual_annealing(
        f,
        list(zip(lo, hi, strict=True)),
        maxiter=maxiter,
        maxfun=maxfun,
        minimizer_kwargs={**minimizer, "options": options},
        rng=np.random.default_rng(seed),
        x0=x0,
    )
    seconds = time.perf_counter() - t0
    log.info("dual_annealing: %d evaluations in %.2f s (%s)", res.nfev, seconds, res.message)
    q = np.asarray(res.x, np.float64)
    q[2] = math.remainder(q[2], 2.0 * math.pi)
    stats = {
        "seconds": seconds,
        "compile_seconds": compile_seconds,
        "evaluations": int(res.nfev),
        "iterations": int(res.nit),
        "message": str(res.message[0] if isinstance(res.message, list) else res.message),
        "solver": "scipy.optimize.dual_annealing",
    }
    return _verified(robot, scene, problem, q, config, stats)


# ---------------------------------------------------------------------- naive standoff


def arm_direction(robot: Robot) -> float:
    """Angle (rad, base frame) of the arm keypoint seen from the base centre at the home pose:
    about -pi/2 for Stretch, whose arm extends to the robot's right. A robot with several arms
    uses the mean of their keypoints (a dual-arm robot faces the target with its front)."""
    kin = _kinematics(robot, jnp.asarray(robot.home()))
    v = np.asarray(kin.keypoints).mean(axis=0)[:2] - np.asarray(kin.base)[:2]
    return math.atan2(float(v[1]), float(v[0]))


@partial(jax.jit, static_argnames="robot")
def _kinematics(robot: Robot, q):
    return robot.kinematics(q)


@partial(jax.jit, static_argnames="robot")
def _check_points(robot: Robot, q):
    return robot.check_points(q)


def standoff_poses(
    robot: Robot, target: np.ndarray, standoff: float, start_xy: np.ndarray
) -> np.ndarray:
    """(A, 3) base poses (x, y, yaw) on the circle of radius ``standoff`` around the target,
    the arm direction pointing at the target, nearest to ``start_xy`` first."""
    a = np.linspace(-math.pi, math.pi, _STANDOFF_ANGLES, endpoint=False)
    xy = target[:2] + standoff * np.stack([np.cos(a), np.sin(a)], axis=1)
    heading = np.arctan2(target[1] - xy[:, 1], target[0] - xy[:, 0])
    yaw = np.remainder(heading - arm_direction(robot) + math.pi, 2 * math.pi) - math.pi
    order = np.argsort(np.linalg.norm(xy - start_xy, axis=1), kind="stable")
    return np.concatenate([xy, yaw[:, None]], axis=1)[order]


def base_clearance(robot: Robot, scene: Scene, bases: np.ndarray) -> np.ndarray:
    """(A,) minimum scene distance of the dense check points with the robot at ``bases``
    (A, 3) and its arm at home."""
    q = np.tile(robot.home(), (len(bases), 1))
    q[:, :3] = bases
    pts = _check_points(robot, jnp.asarray(q, jnp.float32))
    return np.asarray(scene.distance(pts)).min(axis=-1)


def _arm_search(robot, scene, problem, config, q_base: np.ndarray, rng) -> tuple[np.ndarray, int]:
    """Best arm joints for the fixed base ``q_base`` (3,) by batched random search: one round
    uniform within the joint limits, then rounds of Gaussian steps around the best so far."""
    lo, hi = robot.lower[3:], robot.upper[3:]
    best, best_cost, evals = None, math.inf, 0
    for k in range(_ARM_ROUNDS):
        if best is None:
            arm = rng.uniform(lo, hi, size=(_ARM_SAMPLES, len(lo)))
            arm[0] = robot.home()[3:]
        else:
            width = 0.25 * 0.5**k * (hi - lo)
            arm = np.clip(best + width * rng.standard_normal((_ARM_SAMPLES, len(lo))), lo, hi)
            arm[0] = best
        q = np.concatenate([np.broadcast_to(q_base, (_ARM_SAMPLES, 3)), arm], axis=1)
        total, _ = solver.evaluate(robot, scene, problem, q, config)
        evals += _ARM_SAMPLES
        i = int(np.argmin(total))
        if total[i] < best_cost:
            best, best_cost = arm[i].copy(), float(total[i])
    return np.concatenate([q_base, best]), evals


def naive_standoff(
    robot: Robot,
    scene: Scene,
    problem: DockingProblem,
    config: SolverConfig | None = None,
    standoff: float | None = None,
    seed: int = 0,
) -> DockingResult:
    """The navigation-stack baseline: stop at a fixed standoff from the target, then reach.

    Base positions on the circle of radius ``standoff`` (default (r_min + r_max) / 2) around
    the target, yawed so the arm side faces it (``arm_direction``), are tried nearest to the
    start first; the first whose robot, arm at home, clears the scene by ``min_clearance`` (check
    points, ``scene.distance``) is taken (the clearest one when none does). The arm joints are
    then the best of a batched random search of the objective with the base fixed. With several
    arms and ``problem.arm=None`` each arm is tried and the best feasible answer kept. A
    ``problem.base_region`` enters through the objective only: the standoff circle ignores it.

    stats: seconds, evaluations, standoff, base_clearance, poses_tried, base_clear.
    """
    config = config or SolverConfig()
    r_min, r_max = config.margin_bounds(robot)
    standoff = 0.5 * (r_min + r_max) if standoff is None else float(standoff)
    arms = [robot.arm_index(problem.arm)] if problem.arm is not None else range(robot.num_arms)
    results = [_naive_for_arm(robot, scene, problem, config, standoff, arm, seed) for arm in arms]
    feasible = [r for r in results if r.feasible]
    return min(feasible or results, key=lambda r: r.cost)


def _naive_for_arm(robot, scene, problem, config, standoff, arm, seed) -> DockingResult:
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    target = np.asarray(problem.target, np.float64)
    start = solver.check_start(robot, problem.start)
    poses = standoff_poses(robot, target, standoff, start[:2].astype(np.float64))
    clear = base_clearance(robot, scene, poses)
    ok = np.flatnonzero(clear >= config.min_clearance)
    pick = int(ok[0]) if len(ok) else int(np.argmax(clear))
    arm_problem = dataclasses.replace(problem, arm=arm)
    q, evals = _arm_search(robot, scene, arm_problem, config, poses[pick], rng)
    stats = {
        "seconds": time.perf_counter() - t0,
        "evaluations": evals,
        "standoff": standoff,
        "base_clearance": float(clear[pick]),
        "poses_tried": pick + 1 if len(ok) else len(poses),
        "base_clear": bool(len(ok)),
        "solver": "naive_standoff",
    }
    return _verified(robot, scene, arm_problem, q, config, stats)


def _verified(robot, scene, problem, q, config, stats: dict) -> DockingResult:
    """``solver.verify`` with this baseline's own statistics (verify reports the solver's
    annealing counters, which are zero for an outside answer)."""
    result = solver.verify(robot, scene, problem, q, config)
    result.stats.update(stats)
    result.stats["annealing_steps"] = stats.get("iterations", 0)
    return result
