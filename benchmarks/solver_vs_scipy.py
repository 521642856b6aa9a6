"""motojax ``solve`` against the paper's solver, SciPy ``dual_annealing``
(``motojax.baselines.scipy_dual_annealing``), on the same objective and search box, problem by
problem in the same run: feasible rate, final cost, reach error, clearance, wall seconds,
objective evaluations per second.

Problems: 5 targets of each of the 5 procedural families (more seeds of a family when one scene
has fewer), Stretch, starting at home at the origin. Every scene's field covers the same box,
so the motojax program compiles once (its compile time is reported apart); the first problem is
solved once untimed as a warm-up. Both answers are judged by ``solver.verify``'s criteria.

SciPy gets the paper's setting: its defaults (maxiter=1000, visit 2.62, accept -5, L-BFGS-B
local search) with ``maxfun`` = 20,000 objective calls, whichever ends first; ``--quick`` uses
a small maxfun (measured: at these defaults SciPy stops at maxiter with about 13,000 calls, so
the cap rarely binds). motojax's seconds include Algorithm 1's trajectory and the verification,
which the SciPy run does not compute. SciPy's objective runs on the host CPU also where JAX's
default device is a GPU (one candidate per call: a device round trip per call would slow it
several-fold); motojax runs on the default device. Then all problems again in one
``solve_batch`` call (many worlds) for the per-problem time of batched docking. Outside
``--quick`` every problem is also solved at a lighter budget (``LIGHT``: 16 annealing chains
instead of 64), the ``light_*`` keys: speed against quality.

    python -m benchmarks.solver_vs_scipy [--quick] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

import motojax as mj
from benchmarks import common
from motojax import baselines, scenes, solver

PER_FAMILY = 5
MAXFUN = 20_000
QUICK_FAMILIES = ("table_room", "shelf", "fridge")
QUICK_MAXFUN = 300
ROBOT = "stretch"
# A lighter annealing budget (16 chains instead of 64: 1,024 proposals per step), solved on the
# same problems: how speed trades against feasibility and cost.
LIGHT = {"num_chains": 16}


def problem_list(quick: bool) -> list[dict[str, Any]]:
    if quick:
        return [p for f in QUICK_FAMILIES for p in common.family_problems(f, 1)]
    return [p for f in scenes.FAMILIES for p in common.family_problems(f, PER_FAMILY)]


def _side(prefix: str, r: mj.DockingResult) -> dict[str, Any]:
    seconds = r.stats["seconds"]
    return {
        f"{prefix}_feasible": r.feasible,
        f"{prefix}_cost": r.cost,
        f"{prefix}_reach_cm": 100 * r.reach_error,
        f"{prefix}_clear_cm": 100 * r.clearance,
        f"{prefix}_s": seconds,
        f"{prefix}_evals": r.stats["evaluations"],
        f"{prefix}_evals_per_s": r.stats["evaluations"] / seconds if seconds > 0 else None,
        f"{prefix}_reason": r.reason,
    }


def compare(item: dict[str, Any], quick: bool, voxel: float) -> tuple[dict[str, Any], dict]:
    """One problem, both solvers; the row and the compile seconds of each."""
    robot = common.robot(ROBOT)
    config = common.solver_config(quick)
    scene = common.scene(item["family"], item["seed"], voxel)
    problem = mj.DockingProblem(item["target"])
    ours = mj.solve(robot, scene, problem, config, seed=0)
    maxfun = QUICK_MAXFUN if quick else MAXFUN
    theirs = baselines.scipy_dual_annealing(robot, scene, problem, config, maxfun=maxfun, seed=0)
    row = {"family": item["family"], "seed": item["seed"], "target": item["name"]}
    row |= _side("motojax", ours) | _side("scipy", theirs)
    row["speedup"] = theirs.stats["seconds"] / ours.stats["seconds"]
    row["cost_ratio"] = ours.cost / theirs.cost if theirs.cost > 0 else None
    if not quick:
        light = mj.solve(robot, scene, problem, dataclasses.replace(config, **LIGHT), seed=0)
        row["light_feasible"], row["light_s"] = light.feasible, light.stats["seconds"]
        row["light_speedup"] = theirs.stats["seconds"] / light.stats["seconds"]
        row["light_cost_ratio"] = light.cost / theirs.cost if theirs.cost > 0 else None
    row["trajectory_ok"] = ours.stats["trajectory_ok"]
    compiles = {"motojax": ours.stats["compile_seconds"], "scipy": theirs.stats["compile_seconds"]}
    return row, compiles


def objective_call_us(item: dict[str, Any], quick: bool, voxel: float, calls: int = 300) -> float:
    """Median microseconds of one single-candidate objective call (the SciPy baseline's)."""
    robot = common.robot(ROBOT)
    scene = common.scene(item["family"], item["seed"], voxel)
    problem = mj.DockingProblem(item["target"])
    f, _ = baselines.single_objective(robot, scene, problem, common.solver_config(quick))
    lo, hi = solver.search_box(robot, problem, common.solver_config(quick))
    xs = np.random.default_rng(0).uniform(lo, hi, size=(calls, robot.dof))
    times = []
    for x in xs:
        t0 = time.perf_counter()
        f(x)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times)


def batched(items: list[dict[str, Any]], quick: bool, voxel: float) -> dict[str, Any]:
    """Every problem in one ``solve_batch`` call (many worlds: each scene cropped around its
    target), timed after a warm-up call of the same shapes: the per-problem wall time a user
    gets who docks many problems at once."""
    robot = common.robot(ROBOT)
    config = common.solver_config(quick)
    worlds = [common.scene(it["family"], it["seed"], voxel) for it in items]
    targets = np.stack([it["target"] for it in items])
    mj.solve_batch(robot, worlds, targets, config=config, seed=0)  # compile
    t0 = time.perf_counter()
    results = mj.solve_batch(robot, worlds, targets, config=config, seed=0)
    wall = time.perf_counter() - t0
    return {
        "batch_problems": len(items),
        "batch_padded_to": solver.batch_bucket(len(items)),
        "batch_wall_s": wall,
        "batch_s_per_problem": wall / len(items),
        "batch_feasible_rate": sum(r.feasible for r in results) / len(items),
        "batch_compile_seconds": results[0].stats["compile_seconds"],
    }


def summarize(rows: list[dict[str, Any]], compiles: dict[str, float]) -> dict[str, Any]:
    def med(key: str) -> float | None:
        values = [r[key] for r in rows if r[key] is not None]
        return statistics.median(values) if values else None

    def rate(key: str) -> float:
        return sum(bool(r[key]) for r in rows) / len(rows)

    speedups = [r["speedup"] for r in rows]
    light = {}
    if "light_s" in rows[0]:
        light = {
            "light_config": LIGHT,
            "light_speedup_median": med("light_speedup"),
            "light_feasible_rate": rate("light_feasible"),
            "light_cost_ratio_median": med("light_cost_ratio"),
            "light_seconds_median": med("light_s"),
        }
    return light | {
        "problems": len(rows),
        "speedup_median": med("speedup"),
        "speedup_min": min(speedups),
        "speedup_max": max(speedups),
        "feasible_rate_motojax": rate("motojax_feasible"),
        "feasible_rate_scipy": rate("scipy_feasible"),
        "cost_ratio_median": med("cost_ratio"),
        "motojax_lower_cost_rate": sum(r["motojax_cost"] < r["scipy_cost"] for r in rows)
        / len(rows),
        "seconds_median_motojax": med("motojax_s"),
        "seconds_median_scipy": med("scipy_s"),
        "evals_per_s_median_motojax": med("motojax_evals_per_s"),
        "evals_per_s_median_scipy": med("scipy_evals_per_s"),
        "evals_median_motojax": med("motojax_evals"),
        "evals_median_scipy": med("scipy_evals"),
        "reach_cm_median_motojax": med("motojax_reach_cm"),
        "reach_cm_median_scipy": med("scipy_reach_cm"),
        "clear_cm_median_motojax": med("motojax_clear_cm"),
        "clear_cm_median_scipy": med("scipy_clear_cm"),
        "trajectory_ok_rate_motojax": rate("trajectory_ok"),
        "compile_seconds_motojax": compiles["motojax"],
        "compile_seconds_scipy_objective": compiles["scipy"],
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.parse_args(__doc__, argv)
    voxel = common.QUICK_VOXEL if args.quick else common.FULL_VOXEL
    items = problem_list(args.quick)
    _, compiles = compare(items[0], args.quick, voxel)  # warm-up: compiles both
    call_us = objective_call_us(items[0], args.quick, voxel)
    rows = []
    for it in common.progress(items, "vs scipy"):
        rows.append(compare(it, args.quick, voxel)[0])
        keys = ("family", "target", "motojax_s", "scipy_s", "speedup", "motojax_feasible")
        print({k: rows[-1][k] for k in keys}, flush=True)  # a run stopped early still shows it
    config = {
        "robot": ROBOT,
        "problems": len(items),
        "families": sorted({it["family"] for it in items}),
        "voxel_size": voxel,
        "grid_bounds": common.BOUNDS,
        "solver_config": common.solver_config(args.quick).__dict__,
        "scipy": {
            "maxfun": QUICK_MAXFUN if args.quick else MAXFUN,
            "maxiter": 1000,
            "defaults": "visit 2.62, accept -5, initial_temp 5230, restart 2e-5, L-BFGS-B",
            "fd_step": baselines.FD_STEP,
            "x0": "problem start clipped into the search box",
        },
        "seed": 0,
        "start": "robot home at the origin",
        "warm_up": "first problem solved once by both, untimed",
    }
    columns = [
        "family", "seed", "target", "motojax_feasible", "scipy_feasible", "motojax_cost",
        "scipy_cost", "motojax_reach_cm", "scipy_reach_cm", "motojax_clear_cm",
        "scipy_clear_cm", "motojax_s", "scipy_s", "speedup", "motojax_evals_per_s",
        "scipy_evals_per_s", "light_feasible", "light_s", "light_speedup",
    ]  # fmt: skip
    notes = (
        "speedup = SciPy seconds / motojax seconds (compile excluded); cost on one objective. "
        "speedup_batched_median: SciPy seconds / motojax per-problem wall time when all "
        "problems are solved in one solve_batch call (many worlds, padded to a power of two). "
        "scipy_objective_call_us: median of 300 single-candidate calls at random points of "
        "the box; scipy_overhead_share: the rest of SciPy's time per evaluation (its own "
        "Python: visiting, acceptance, L-BFGS-B and finite differences)."
    )
    summary = summarize(rows, compiles)
    summary["scipy_objective_call_us"] = call_us
    per_eval = [1e6 * r["scipy_s"] / r["scipy_evals"] for r in rows]
    summary["scipy_us_per_eval_median"] = statistics.median(per_eval)
    summary["scipy_overhead_share"] = 1.0 - call_us / summary["scipy_us_per_eval_median"]

    def write():
        return common.write_results(
            "solver_vs_scipy", args, config, rows, summary, columns=columns, notes=notes
        )

    write()  # the single-solve results, kept if a time limit stops the batch below
    summary |= batched(items, args.quick, voxel)
    summary["speedup_batched_median"] = statistics.median(
        r["scipy_s"] / summary["batch_s_per_problem"] for r in rows
    )
    return write()


if __name__ == "__main__":
    main()
