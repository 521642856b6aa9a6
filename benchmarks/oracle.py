"""Which docking-suite problems can be solved at all: labels found without the annealer.

Every problem of ``benchmarks.docking_suite`` (every target of the 5 procedural families, seeds
0-6, Stretch starting at home at the origin) is labelled solvable or not by dense samples of the
touch manifold: base yaw and arm joints drawn uniformly within their limits, the height matched
by the lift (a slide joint that moves the keypoint only vertically, found by finite differences)
or by Gauss-Newton steps on the arm joints, and the base placed in closed form so that the arm
keypoint AK lies over the target TK::

    base_xy = TK_xy - AK_xy(yaw, arm; base at the origin)

All samples are screened on the scene's distance field with the robot's dense check points; the
best few hundred (fewest violated criteria, then most clearance) are judged by the independent
reference (``benchmarks.reference``: MuJoCo C kinematics, exact point-to-primitive distances to
the cloud), and the best few are refined by Nelder-Mead on the reference itself. A problem is
solvable when a pose the reference calls feasible was found (min_clearance 2 cm, reach_tol, the
robot's margin, joint limits); otherwise the reason says what limits it.

The same problems are also solved by ``mj.solve`` at its defaults and by the naive standoff
(``baselines.naive_standoff``), both judged by the same reference:
``success_motojax_of_solvable``, ``success_naive_of_solvable``.

    python -m benchmarks.oracle [--quick] [--out DIR] [--samples N] [--limit-seconds S]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

import motojax as mj
from benchmarks import common, docking_suite, reference
from motojax import baselines, scenes
from motojax.kernels import field as field_lib

MIN_CLEARANCE = 0.02  # m, what "collision-free" means in the verdict (SolverConfig.min_clearance)
SAMPLES = 100_000
QUICK_SAMPLES = 8_192
BATCH = 4_096
JUDGED = 150  # best screened samples judged by the reference
QUICK_JUDGED = 40
REFINED = 2  # best judged samples refined on the reference
REFINE_EVALS = 80
QUICK_REFINE_EVALS = 40
GN_STEPS = 4  # Gauss-Newton steps on the arm joints for height (after the lift, if any)
QUICK_PROBLEMS = (("table_room", 0), ("counter_wall", 0))
QUICK_PER_SCENE = 1


# ---------------------------------------------------------------------- the touch manifold


def lift_joint(robot: mj.Robot, arm: int = 0, n: int = 64, seed: int = 0) -> tuple[int, float]:
    """(q index, dz/dq) of a slide joint that moves the keypoint vertically only, by finite
    differences at ``n`` random configurations; (-1, 0) when the robot has none."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof)).astype(np.float64)
    q[:, :3] = 0.0
    kp = _keypoints_jit(robot)
    h = 1e-2
    base = np.asarray(kp(jnp.asarray(q, jnp.float32)))[:, arm]
    for j in range(3, robot.dof):
        step = q.copy()
        step[:, j] = np.where(q[:, j] + h <= robot.upper[j], q[:, j] + h, q[:, j] - h)
        dq = (step[:, j] - q[:, j])[:, None]
        grad = (np.asarray(kp(jnp.asarray(step, jnp.float32)))[:, arm] - base) / dq
        if np.all(np.abs(grad[:, :2]) < 1e-3) and np.all(np.abs(np.abs(grad[:, 2]) - 1) < 1e-2):
            return j, float(np.median(grad[:, 2]))
    return -1, 0.0


@partial(jax.jit, static_argnames=("robot",))
def _keypoints(robot, q):
    return robot.kinematics(q).keypoints


def _keypoints_jit(robot):
    return partial(_keypoints, robot)


@partial(jax.jit, static_argnames=("robot", "arm", "lift", "gn_steps"))
def touch(robot, arm: int, lift: int, gn_steps: int, gain, u, target, lower, upper):
    """Touch-manifold poses (n, dof) from ``u`` (n, dof - 2) = [yaw, arm joints]: the height
    matched by the lift ``lift`` (q index; -1 none, ``gain`` = dz/dq) and ``gn_steps``
    Gauss-Newton steps on the arm joints, the base placed so that AK is over TK (3,)."""
    n = u.shape[0]
    q = jnp.concatenate([jnp.zeros((n, 2), u.dtype), u], axis=1)

    def ak(qq):
        return robot.kinematics(qq).keypoints[..., arm, :]

    if lift >= 0:
        for _ in range(2):  # the second pass absorbs the clip at a joint limit
            dz = target[2] - ak(q)[:, 2]
            q = q.at[:, lift].set(jnp.clip(q[:, lift] + dz / gain, lower[lift], upper[lift]))

    def z_one(arm_q, rest):
        return robot.kinematics(jnp.concatenate([rest, arm_q])).keypoints[arm, 2]

    grad_z = jax.vmap(jax.value_and_grad(z_one))
    for _ in range(gn_steps):
        z, g = grad_z(q[:, 3:], q[:, :3])
        r = target[2] - z
        step = g * (r / (jnp.sum(g * g, axis=1) + 1e-6))[:, None]
        q = q.at[:, 3:].set(jnp.clip(q[:, 3:] + step, lower[3:], upper[3:]))
    xy = target[:2] - ak(q)[:, :2]
    return q.at[:, :2].set(xy)


@partial(jax.jit, static_argnames=("robot", "arm"))
def screen(robot, arm: int, fld, q, target, contact_radius):
    """Per pose of ``q`` (n, dof): reach error, keypoint radius and field clearance of the
    dense check points outside the contact ball (each (n,))."""
    kin = robot.kinematics(q)
    ak = kin.keypoints[:, arm]
    reach = jnp.linalg.norm(ak - target, axis=-1)
    radius = jnp.linalg.norm(ak[:, :2] - kin.base[:, :2], axis=-1)
    pts = robot.check_points(q)
    d = field_lib.sample(fld, pts)
    away = jnp.linalg.norm(pts - target, axis=-1) > contact_radius
    return reach, radius, jnp.min(jnp.where(away, d, fld.far), axis=-1)


class Sampler:
    """Touch-manifold samples of one robot arm, screened on a scene's field."""

    def __init__(self, robot: mj.Robot, arm: int = 0, batch: int = BATCH):
        self.robot, self.arm, self.batch = robot, arm, batch
        self.lift, self.gain = lift_joint(robot, arm)
        self.gn_steps = 1 if self.lift >= 0 else GN_STEPS
        self.lower = np.asarray(robot.lower, np.float32)
        self.upper = np.asarray(robot.upper, np.float32)

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, dof - 2) uniform [yaw, arm joints]."""
        return rng.uniform(self.lower[2:], self.upper[2:], size=(n, self.robot.dof - 2))

    def poses(self, u: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(n, dof) touch poses of ``u`` (n, dof - 2), in batches of the compiled size."""
        out = []
        for i in range(0, len(u), self.batch):
            chunk = _pad(u[i : i + self.batch], self.batch)
            q = touch(
                self.robot,
                self.arm,
                self.lift,
                self.gn_steps,
                np.float32(self.gain or 1.0),
                jnp.asarray(chunk, jnp.float32),
                jnp.asarray(target, jnp.float32),
                self.lower,
                self.upper,
            )
            out.append(np.asarray(q)[: len(u) - i])
        return np.concatenate(out)[: len(u)]

    def screened(self, scene: mj.Scene, q: np.ndarray, target, contact_radius: float):
        """(reach, radius, clearance) of every pose of ``q`` on the scene's field."""
        out = []
        for i in range(0, len(q), self.batch):
            chunk = _pad(q[i : i + self.batch], self.batch)
            r = screen(
                self.robot,
                self.arm,
                scene.field,
                jnp.asarray(chunk, jnp.float32),
                jnp.asarray(target, jnp.float32),
                np.float32(contact_radius),
            )
            out.append(np.stack([np.asarray(a) for a in r], axis=1)[: len(q) - i])
        return np.concatenate(out)[: len(q)].T


def _pad(a: np.ndarray, n: int) -> np.ndarray:
    return a if len(a) == n else np.concatenate([a, np.repeat(a[-1:], n - len(a), axis=0)])


# ---------------------------------------------------------------------- placement on the host


def place(judge: reference.Judge, u: np.ndarray, lift: int, gain: float) -> np.ndarray:
    """The touch pose (dof,) of ``u`` = [yaw, arm joints] by MuJoCo C kinematics: the lift
    (or finite-difference Gauss-Newton steps on the arm) for height, the base in closed form."""
    model, t = judge.model, judge.target
    lo, hi = model.lower, model.upper
    q = np.concatenate([[0.0, 0.0], u])
    q[3:] = np.clip(q[3:], lo, hi)
    if lift >= 0:
        for _ in range(2):
            dz = t[2] - model.keypoint(q, judge.arm, judge.offset)[2]
            q[lift] = np.clip(q[lift] + dz / gain, lo[lift - 3], hi[lift - 3])
    else:
        for _ in range(GN_STEPS):
            z = model.keypoint(q, judge.arm, judge.offset)[2]
            g = np.zeros(len(q) - 3)
            for j in range(len(g)):
                e = q.copy()
                e[3 + j] += 1e-4
                g[j] = (model.keypoint(e, judge.arm, judge.offset)[2] - z) / 1e-4
            q[3:] = np.clip(q[3:] + g * (t[2] - z) / (g @ g + 1e-9), lo, hi)
    q[:2] = t[:2] - model.keypoint(q, judge.arm, judge.offset)[:2]
    return q


def refine(judge: reference.Judge, q0: np.ndarray, lift: int, gain: float, evals: int):
    """Nelder-Mead over [yaw, arm joints] (base placed by ``place``) maximising the reference
    clearance with reach, radius and limits as penalties; returns (q, verdict) of the best."""
    span = np.concatenate([[0.2], 0.1 * (judge.model.upper - judge.model.lower)])
    span = np.where(np.isfinite(span), span, 0.3)
    full = np.asarray(q0[2:], np.float64)
    free = np.array([i for i in range(len(full)) if i != lift - 2])  # the lift follows
    best: dict[str, Any] = {"score": math.inf}

    def score(x):
        u = full.copy()
        u[free] = x
        q = place(judge, u, lift, gain)
        v = judge(q)
        s = -min(v["clearance"], 0.25) + 10.0 * (
            max(0.0, v["reach_error"] - 0.5 * judge.reach_tol)
            + max(0.0, judge.r_min - v["radius"])
            + max(0.0, v["radius"] - judge.r_max)
        )
        if s < best["score"]:
            best.update(score=s, q=q, verdict=v)
        return s

    u0, span = full[free], span[free]
    simplex = np.vstack([u0] + [u0 + np.eye(len(u0))[i] * span[i] for i in range(len(u0))])
    minimize(
        score,
        u0,
        method="Nelder-Mead",
        options={"maxfev": evals, "initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-5},
    )
    return best["q"], best["verdict"]


# ---------------------------------------------------------------------- the label


def _order(reach, radius, clear, judge: reference.Judge) -> np.ndarray:
    """Indices of screened samples, best first: least violation of the criteria (m), then the
    most clearance."""
    violation = (
        np.maximum(0, judge.min_clearance - clear)
        + np.maximum(0, judge.r_min - radius)
        + np.maximum(0, radius - judge.r_max)
        + np.maximum(0, reach - judge.reach_tol)
    )
    return np.lexsort((-clear, np.round(violation, 4)))


def label(
    robot: mj.Robot,
    scene: mj.Scene,
    target: np.ndarray,
    config: mj.SolverConfig,
    *,
    sampler: Sampler | None = None,
    samples: int = SAMPLES,
    judged: int = JUDGED,
    refined: int = REFINED,
    refine_evals: int = REFINE_EVALS,
    seed: int = 0,
    points: np.ndarray | None = None,
    judge: reference.Judge | None = None,
) -> dict[str, Any]:
    """The oracle's label of one problem: solvable, the best pose and its reference verdict,
    the best clearance among touching poses and, when unsolvable, why."""
    t0 = time.perf_counter()
    sampler = sampler or Sampler(robot)
    judge = judge or make_judge(
        robot, points if points is not None else scene.points, target, config, arm=sampler.arm
    )
    rng = np.random.default_rng(seed)
    q = sampler.poses(sampler.draw(rng, samples), target)
    reach, radius, clear = sampler.screened(scene, q, target, judge.contact_radius)
    touching = float(np.mean(reach <= judge.reach_tol))
    order = _order(reach, radius, clear, judge)[:judged]
    verdicts = [(q[i], judge(q[i])) for i in order]
    t_judge = time.perf_counter()
    verdicts.sort(key=lambda qv: _rank(qv[1]))
    for q0, _ in verdicts[:refined]:
        verdicts.append(refine(judge, q0, sampler.lift, sampler.gain or 1.0, refine_evals))
    verdicts.sort(key=lambda qv: _rank(qv[1]))
    best_q, best = verdicts[0]
    touch_ok = [v for _, v in verdicts if v["reach_ok"] and v["radius_ok"] and v["limits_ok"]]
    best_clear = max((v["clearance"] for v in touch_ok), default=None)
    out = {
        "solvable": bool(best["feasible"]),
        "best_clearance": best_clear,
        "best_q": best_q,
        "best_verdict": best,
        "reason": "" if best["feasible"] else _why(judge, verdicts, touch_ok, best_clear),
        "samples": samples,
        "touching_fraction": touching,
        "screen_best_clearance": float(clear[order[0]]) if len(order) else None,
        "seconds": time.perf_counter() - t0,
        "seconds_refine": time.perf_counter() - t_judge,
    }
    return out


def _rank(v: dict[str, Any]) -> tuple:
    """Feasible first, most clearance among them; else the largest smallest margin."""
    return (not v["feasible"], -v["clearance"] if v["feasible"] else -v["margin"])


def _why(judge, verdicts, touch_ok, best_clear) -> str:
    if touch_ok:
        return (
            f"best clearance found {100 * best_clear:.2f} cm < min_clearance "
            f"{100 * judge.min_clearance:g} cm"
        )
    reach = min(v["reach_error"] for _, v in verdicts)
    if reach > judge.reach_tol:
        return (
            f"target out of reach: best reach error {100 * reach:.1f} cm > reach_tol "
            f"{100 * judge.reach_tol:g} cm"
        )
    return (
        f"no touching pose with the keypoint radius in [{judge.r_min:g}, {judge.r_max:g}] m "
        f"(best: {verdicts[0][1]['reason']})"
    )


def make_judge(robot, points, target, config: mj.SolverConfig, arm: int = 0) -> reference.Judge:
    """The reference judge at the verdict's thresholds for ``config``."""
    r_min, r_max = config.margin_bounds(robot)
    return reference.Judge(
        robot,
        points,
        target,
        min_clearance=MIN_CLEARANCE,
        reach_tol=config.reach_tol,
        r_min=r_min,
        r_max=r_max,
        contact_radius=config.contact_radius,
        arm=arm,
    )


def judged_answer(judge: reference.Judge, result: mj.DockingResult) -> dict[str, Any]:
    """The reference verdict of a solver's answer, with the solver's own verdict beside it."""
    v = judge(result.q)
    return {
        "feasible": bool(v["feasible"]),
        "own_feasible": bool(result.feasible),
        "clearance": v["clearance"],
        "own_clearance": result.clearance,
        "reach_error": v["reach_error"],
        "radius": v["radius"],
        "reason": v["reason"],
        "seconds": result.stats.get("seconds"),
    }


# ---------------------------------------------------------------------- the benchmark


def problems(quick: bool) -> list[dict[str, Any]]:
    """The docking suite's problems (every target of every family and seed), seed by seed."""
    # seed-major, so that a run stopped by --limit-seconds has covered every family
    jobs = (
        QUICK_PROBLEMS if quick else [(f, s) for s in docking_suite.SEEDS for f in scenes.FAMILIES]
    )
    out = []
    for family, seed in jobs:
        ps = common.procedural(family, seed)
        items = list(zip(ps.target_names, ps.targets, strict=True))
        for name, target in items[: QUICK_PER_SCENE if quick else None]:
            out.append({"family": family, "seed": seed, "target": name, "tk": np.asarray(target)})
    return out


def run_problem(item, quick: bool, voxel: float, sampler: Sampler, sizes: dict) -> dict[str, Any]:
    robot = sampler.robot
    config = common.solver_config(quick)
    scene = common.scene(item["family"], item["seed"], voxel)
    target = item["tk"]
    judge = make_judge(robot, scene.points, target, config)
    lab = label(robot, scene, target, config, sampler=sampler, judge=judge, **sizes)
    problem = mj.DockingProblem(target)
    ours = judged_answer(judge, mj.solve(robot, scene, problem, config, seed=0))
    naive = judged_answer(judge, baselines.naive_standoff(robot, scene, problem, config, seed=0))
    row = {k: item[k] for k in ("family", "seed", "target")}
    row |= {
        "solvable": lab["solvable"],
        "best_clear_cm": None if lab["best_clearance"] is None else 100 * lab["best_clearance"],
        "oracle_reason": lab["reason"],
        "touching_fraction": lab["touching_fraction"],
        "oracle_s": lab["seconds"],
        "best_q": lab["best_q"],
    }
    for who, v in (("motojax", ours), ("naive", naive)):
        row |= {f"{who}_{k}": v[k] for k in v}
        row[f"{who}_clear_cm"] = 100 * v["clearance"]
    return row


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    solvable = [r for r in rows if r["solvable"]]

    def of(who, pool):
        return sum(r[f"{who}_feasible"] for r in pool) / len(pool) if pool else None

    clear = [r["best_clear_cm"] for r in rows if r["best_clear_cm"] is not None]
    return {
        "problems": n,
        "solvable": len(solvable) / n,
        "solvable_count": len(solvable),
        "success_motojax_of_solvable": of("motojax", solvable),
        "success_naive_of_solvable": of("naive", solvable),
        "success_motojax": of("motojax", rows),
        "success_naive": of("naive", rows),
        "own_verdict_motojax": sum(r["motojax_own_feasible"] for r in rows) / n,
        "own_verdict_naive": sum(r["naive_own_feasible"] for r in rows) / n,
        "own_feasible_but_reference_not_motojax": sum(
            r["motojax_own_feasible"] and not r["motojax_feasible"] for r in rows
        ),
        "solved_but_not_solvable": sum(
            (r["motojax_feasible"] or r["naive_feasible"]) and not r["solvable"] for r in rows
        ),
        "best_clear_cm_median": statistics.median(clear) if clear else None,
        "oracle_s_median": statistics.median(r["oracle_s"] for r in rows),
    }


def parse(argv: Sequence[str] | None, doc: str | None = None) -> argparse.Namespace:
    """``--samples`` and ``--limit-seconds`` beside the common benchmark arguments (``doc``:
    the calling benchmark's description)."""
    doc = doc or __doc__
    p = argparse.ArgumentParser(description=doc)
    p.add_argument("--samples", type=int, default=None, help="touch samples per problem")
    p.add_argument("--limit-seconds", type=float, default=None, help="stop after this long")
    own, rest = p.parse_known_args(argv)
    args = common.parse_args(doc, rest)
    args.samples, args.limit_seconds = own.samples, own.limit_seconds
    return args


def sizes(args: argparse.Namespace) -> dict[str, int]:
    """The oracle's sample counts for a (quick or reference) run, as ``label`` takes them."""
    quick = args.quick
    return {
        "samples": args.samples or (QUICK_SAMPLES if quick else SAMPLES),
        "judged": QUICK_JUDGED if quick else JUDGED,
        "refined": 1 if quick else REFINED,
        "refine_evals": QUICK_REFINE_EVALS if quick else REFINE_EVALS,
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse(argv)
    quick = args.quick
    voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
    sizes_ = sizes(args)
    robot = common.robot(docking_suite.ROBOT)
    sampler = Sampler(robot)
    items = problems(quick)
    rows, t0, stopped = [], time.perf_counter(), False
    for i, item in enumerate(items):
        if args.limit_seconds and time.perf_counter() - t0 > args.limit_seconds:
            stopped = True
            break
        rows.append(run_problem(item, quick, voxel, sampler, sizes_))
        r = rows[-1]
        print(
            f"[oracle {i + 1}/{len(items)}] {r['family']} s{r['seed']} {r['target']}: "
            f"solvable={r['solvable']} best_clear={_cm(r['best_clear_cm'])} "
            f"motojax={r['motojax_feasible']} naive={r['naive_feasible']} "
            f"({r['oracle_s']:.1f} s) {r['oracle_reason']}",
            file=sys.stderr,
            flush=True,
        )
    summary = summarize(rows) | {"stopped_by_limit": stopped, "wall_s": time.perf_counter() - t0}
    config = {
        "robot": docking_suite.ROBOT,
        "problems": "docking_suite's: every target of scenes.FAMILIES x seeds "
        + ("(quick subset)" if quick else str(list(docking_suite.SEEDS))),
        "voxel_size": voxel,
        "min_clearance": MIN_CLEARANCE,
        "judge": "benchmarks.reference (MuJoCo C kinematics, exact primitive distances, KD-tree)",
        "sampler": {
            **sizes_,
            "lift_joint": robot.joint_names[sampler.lift] if sampler.lift >= 0 else None,
            "gauss_newton_steps": sampler.gn_steps,
            "screen": "robot.check_points on the scene's distance field",
        },
        "solver_config": common.solver_config(quick).__dict__,
        "motojax": "mj.solve(robot, scene, DockingProblem(target), config, seed=0)",
        "naive": "baselines.naive_standoff(..., seed=0)",
    }
    columns = [
        "family",
        "seed",
        "target",
        "solvable",
        "best_clear_cm",
        "motojax_feasible",
        "motojax_own_feasible",
        "motojax_clear_cm",
        "naive_feasible",
        "naive_clear_cm",
        "oracle_reason",
    ]
    notes = (
        "solvable: the oracle found a pose the reference judge calls feasible (reach <= "
        "reach_tol, exact clearance outside the contact ball >= 2 cm, radius in [r_min, r_max], "
        "joint limits). *_feasible: the reference verdict of each solver's answer; "
        "*_own_feasible: the solver's own verdict. best_clear_cm: the most clearance among "
        "touching poses the oracle found (a lower bound on the best possible)."
    )
    return common.write_results("oracle", args, config, rows, summary, columns=columns, notes=notes)


def _cm(v) -> str:
    return "None" if v is None else f"{v:.1f} cm"


if __name__ == "__main__":
    main()
