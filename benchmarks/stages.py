"""Where a solve's time goes: each stage of the docking program (``motojax.solver.stages``) compiled
on its own and timed: one problem unbatched, as a CPU solve runs it, or B problems vmapped, as an
accelerator's pass runs them (a CPU runs a batch one problem after another).

Stages, in the solver's order: ``anneal`` (the annealer on the coarse field, its local search
included where the config has one), ``anneal_step`` (one annealing step of num_chains x
proposals_per_chain proposals: the anneal's time at ``max_steps`` 1 and 5, differenced),
``polish`` (the two-step-size descent from the best chains), ``repair`` (``stages.judge``: the
verdicts of the polished pose, of its repair and of the alternatives, and the repair's descent
on the criteria), ``trajectory`` (Algorithm 1's waypoints), ``total`` (the whole ``dock_one``
in one program) and ``halves`` (the same chain as the solver runs it: its two programs,
``dock_search`` then ``dock_drive``, one after the other; against ``total``, what compiling the
halves apart costs a solve). The shares are stage time over ``total``. B = 1 rows are
medians over ``ALONE`` problems solved one at a time (``share_max``: the largest of their
shares), and the ``mj.solve`` row the median wall time of a warm ``mj.solve`` of each (what a
user waits for: host work and retries included), each timed right after its stages; B > 1 rows
time one batch.

    python -m benchmarks.stages [--quick] [--out DIR]

The problems are those of ``benchmarks.solve_batch`` (counter_wall seed 0, jittered targets).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

import motojax as mj
from benchmarks import common
from benchmarks import solve_batch as solve_batch_bench
from motojax.solver import batching, build, objective, stages

CPU_SIZES = (1, 8)
GPU_SIZES = (1024,)
QUICK_SIZES = (1, 2)
ALONE = 8  # problems timed one at a time for B = 1 (the medians are reported)


def stage_functions(robot, static, alone: bool) -> dict[str, Any]:
    """Per-problem stage functions, jitted, vmapped over (keys, problems[, inputs]) unless
    ``alone`` (one problem unbatched, as a CPU solve runs it: its conditional stages really
    branch): the solver's own stages, called as ``stages.dock_one`` calls them, on the field
    window that ``solve_batch`` cuts around the targets (an argument shared by the batch, as in
    a solve, not a constant folded into the program)."""

    static = dataclasses.replace(static, alone=alone)

    def annealer(cfg):
        def run(k, fld, p):
            _, coarse_fn = objective.scorers(robot, static, fld, p)
            coarse_fld = objective.coarse(fld, static.coarsen)
            cfg_static = dataclasses.replace(static, anneal=cfg)
            return stages.anneal(robot, cfg_static, k, coarse_fn, coarse_fld, p)

        return run

    def polish(fld, p, res):
        return stages.polish(objective.scorers(robot, static, fld, p)[0], res, p, static)[0]

    def verdict(fld, p, res, q):  # the verdict, the repair descent where it fails, the judge
        return stages.judge(robot, static, fld, p, q, res)[0]

    def repair(fld, p, res, q):
        return verdict(fld, p, res, q).q

    def trajectory(k, fld, p, q):
        return stages.trajectory(robot, static, k, fld, p, q).waypoints

    def total(k, fld, p):
        return stages.dock_one(robot, static, k, fld, p)

    def search(k, fld, p):  # the solver's two programs (``solver.batching``)
        return stages.dock_search(robot, static, k, fld, p)

    def drive(k, fld, p, found):
        return stages.dock_drive(robot, static, k, fld, p, found)

    steps = {
        f"anneal_{n}": annealer(dataclasses.replace(static.anneal, max_steps=n, patience=10**6))
        for n in (1, 5)
    }
    fns = {"anneal": annealer(static.anneal), **steps, "polish": polish, "repair": repair}
    fns |= {"trajectory": trajectory, "total": total, "search": search, "drive": drive}
    fns["verdict"] = verdict

    keyed = (0, None, 0)  # (key, field, problem): the field is shared by the batch
    axes = {"polish": (None, 0, 0), "repair": (None, 0, 0, 0), "verdict": (None, 0, 0, 0)}
    axes["trajectory"] = axes["drive"] = (*keyed, 0)

    def batched(name, fn):
        return jax.jit(fn if alone else jax.vmap(fn, in_axes=axes.get(name, keyed)))

    return {name: batched(name, fn) for name, fn in fns.items()}


def measure(robot, config, static, fns, scene, targets, repeats: int) -> dict[str, float]:
    """Seconds per stage for these B problems (``fns`` from ``stage_functions``: unbatched for
    one problem, vmapped for several), and the annealing steps they took on average."""
    window = build.fields(robot, scene, targets, config)
    fld = jax.device_put(batching.as_default_float(window))
    problems = [build.inputs(robot, config, t, robot.home(), 0, None, fld=window) for t in targets]
    alone = len(targets) == 1
    p = jax.device_put(batching.as_default_float(problems[0] if alone else build.stack(problems)))
    keys = jax.vmap(jax.random.key)(jnp.arange(len(targets), dtype=jnp.uint32))
    keys = keys[0] if alone else keys
    res = fns["anneal"](keys, fld, p)
    q = fns["polish"](fld, p, res)
    goal = fns["verdict"](fld, p, res, q).q  # the trajectory drives to the judged answer
    args = {
        "anneal": (keys, fld, p),
        "anneal_1": (keys, fld, p),
        "anneal_5": (keys, fld, p),
        "polish": (fld, p, res),
        "repair": (fld, p, res, q),
        "trajectory": (keys, fld, p, goal),
        "total": (keys, fld, p),
    }
    seconds = {}
    for name, a in args.items():
        fn = fns[name]
        seconds[name] = common.time_call(lambda fn=fn, a=a: fn(*a), repeats)["median_s"]
    search, drive = fns["search"], fns["drive"]
    seconds["halves"] = common.time_call(
        lambda: drive(keys, fld, p, search(keys, fld, p)), repeats
    )["median_s"]
    seconds["anneal_step"] = (seconds.pop("anneal_5") - seconds.pop("anneal_1")) / 4
    seconds["annealing_steps"] = float(np.mean(np.asarray(res.steps)))
    return seconds


def solve_wall(robot, scene, target, config, repeats: int) -> float:
    """Median wall seconds of a warm ``mj.solve`` of one problem (seeds 0, 1, ...)."""
    problem = mj.DockingProblem(target)
    mj.solve(robot, scene, problem, config, verbose=False)
    times = []
    for seed in range(repeats):
        t0 = time.perf_counter()
        mj.solve(robot, scene, problem, config, seed=seed, verbose=False)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def rows_of(config, b: int, runs: list[dict[str, float]]) -> list[dict[str, Any]]:
    """One row per stage: the median over ``runs`` (problems solved one at a time, or one
    batch of B) of its seconds, and its share of the median total."""
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    rows = []
    for name in ("anneal", "anneal_step", "polish", "repair", "trajectory", "total", "halves"):
        rows.append(
            {
                "B": b,
                "problems": len(runs) * b,
                "stage": name,
                "seconds": median[name],
                "share": median[name] / median["total"],
                "share_max": max(r[name] / r["total"] for r in runs),
                "annealing_steps_mean": median["annealing_steps"] if name == "anneal" else None,
                "proposals_per_s": (
                    b * config.num_chains * config.proposals_per_chain / median[name]
                    if name == "anneal_step"
                    else None
                ),
            }
        )
    return rows


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    gpu = jax.default_backend() == "gpu"
    sizes = QUICK_SIZES if args.quick else (GPU_SIZES if gpu else CPU_SIZES)
    config = common.solver_config(args.quick)
    robot = common.robot("stretch")
    scene, targets = solve_batch_bench._targets(max(sizes))
    static = build.static_settings(robot, config, None)
    voxel = float(scene.field.voxel_size)
    static = dataclasses.replace(static, voxel=voxel, coarsen=objective.coarsen_factor(voxel))
    repeats = 3 if args.quick or gpu else 5
    rows = []
    for b in common.progress(sizes, "stages batch sizes"):
        fns = stage_functions(robot, static, alone=b == 1)
        # B = 1: several problems one at a time, as a CPU solves them; else one batch
        batches = [[t] for t in targets[:ALONE]] if b == 1 else [targets[:b]]
        runs, walls = [], []
        for t in batches:
            runs.append(measure(robot, config, static, fns, scene, t, repeats))
            if b == 1:  # what a user waits for: mj.solve of the same problem, host work
                # included, right after its stages (the machine's speed drifts over a run)
                walls.append(solve_wall(robot, scene, t[0], config, repeats))
        rows += rows_of(config, b, runs)
        if walls:
            rows.append({"B": 1, "problems": len(walls), "stage": "mj.solve"})
            rows[-1]["seconds"] = float(np.median(walls))
    summary = {}
    for r in rows:
        if "share" in r:
            summary[f"{r['stage']}_share_B{r['B']}"] = r["share"]
        summary[f"{r['stage']}_seconds_B{r['B']}"] = r["seconds"]
    if "mj.solve_seconds_B1" in summary:
        wall = summary["mj.solve_seconds_B1"]
        summary["trajectory_share_of_mj_solve_B1"] = summary["trajectory_seconds_B1"] / wall
    config_dict = {
        "sizes": list(sizes),
        "alone": ALONE,
        "solver": repr(config),
        "scene": "counter_wall seed 0",
    }
    return common.write_results("stages", args, config_dict, rows, summary)


if __name__ == "__main__":
    main()
