"""Where a solve's time goes: each stage of the docking program (``motojax.solver.stages``) compiled
on its own and timed: one problem unbatched, as a CPU solve runs it, or B problems vmapped, as an
accelerator's pass runs them (a CPU runs a batch one problem after another).

Stages, in the solver's order: ``anneal`` (the annealer on the coarse field, its periodic local
search included), ``anneal_step`` (one annealing step of num_chains x proposals_per_chain
proposals: the anneal's time at ``max_steps`` 1 and 5, differenced), ``polish`` (the two-step-size
descent from the best chains), ``repair`` (the verdict on the dense check points, and the
descent on the criteria), ``trajectory`` (Algorithm 1's waypoints) and ``total`` (the whole
``dock_one``, as the solver runs it). The shares are stage time over ``total``.

    python -m benchmarks.stages [--quick] [--out DIR]

The problems are those of ``benchmarks.solve_batch`` (counter_wall seed 0, jittered targets).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from benchmarks import solve_batch as solve_batch_bench
from motojax.solver import batching, build, objective, stages

CPU_SIZES = (1, 8)
GPU_SIZES = (1024,)
QUICK_SIZES = (1, 2)


def stage_functions(robot, static, alone: bool) -> dict[str, Any]:
    """Per-problem stage functions, jitted, vmapped over (keys, problems[, inputs]) unless
    ``alone`` (one problem unbatched, as a CPU solve runs it: its conditional stages really
    branch): the solver's own stages, called as ``stages.dock_one`` calls them, on the field
    window that ``solve_batch`` cuts around the targets (an argument shared by the batch, as in
    a solve, not a constant folded into the program)."""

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
        answer = stages.verify(robot, static, fld, p, q)
        fixed, _ = stages.repair(robot, static, fld, p, answer)
        return stages.judge(robot, static, fld, p, answer, fixed, res)[0]

    def repair(fld, p, res, q):
        return verdict(fld, p, res, q).q

    def trajectory(k, fld, p, q):
        return stages.trajectory(robot, static, k, fld, p, q).waypoints

    def total(k, fld, p):
        return stages.dock_one(robot, static, k, fld, p)

    steps = {
        f"anneal_{n}": annealer(dataclasses.replace(static.anneal, max_steps=n, patience=10**6))
        for n in (1, 5)
    }
    fns = {"anneal": annealer(static.anneal), **steps, "polish": polish, "repair": repair}
    fns |= {"trajectory": trajectory, "total": total}
    fns["verdict"] = verdict

    keyed = (0, None, 0)  # (key, field, problem): the field is shared by the batch
    axes = {"polish": (None, 0, 0), "repair": (None, 0, 0, 0), "verdict": (None, 0, 0, 0)}
    axes["trajectory"] = (*keyed, 0)

    def batched(name, fn):
        return jax.jit(fn if alone else jax.vmap(fn, in_axes=axes.get(name, keyed)))

    return {name: batched(name, fn) for name, fn in fns.items()}


def measure(robot, config, scene, targets, repeats: int) -> list[dict[str, Any]]:
    """One row per stage for these B problems."""
    static = build.static_settings(robot, config, None)
    voxel = float(scene.field.voxel_size)
    static = dataclasses.replace(static, voxel=voxel, coarsen=objective.coarsen_factor(voxel))
    window = build.fields(robot, scene, targets, config)
    fld = jax.device_put(batching.as_default_float(window))
    problems = [build.inputs(robot, config, t, robot.home(), 0, None, fld=window) for t in targets]
    alone = len(targets) == 1
    p = jax.device_put(batching.as_default_float(problems[0] if alone else build.stack(problems)))
    keys = jax.vmap(jax.random.key)(jnp.arange(len(targets), dtype=jnp.uint32))
    keys = keys[0] if alone else keys
    fns = stage_functions(robot, static, alone)
    res = fns["anneal"](keys, fld, p)
    q = fns["polish"](fld, p, res)
    goal = fns.pop("verdict")(fld, p, res, q).q  # the trajectory drives to the judged answer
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
    for name, fn in fns.items():
        seconds[name] = common.time_call(lambda fn=fn, a=args[name]: fn(*a), repeats)["median_s"]
    seconds["anneal_step"] = (seconds.pop("anneal_5") - seconds.pop("anneal_1")) / 4
    b = len(targets)
    steps = float(np.mean(np.asarray(res.steps)))
    rows = []
    for name in ("anneal", "anneal_step", "polish", "repair", "trajectory", "total"):
        rows.append(
            {
                "B": b,
                "stage": name,
                "seconds": seconds[name],
                "share": seconds[name] / seconds["total"],
                "annealing_steps_mean": steps if name == "anneal" else None,
                "proposals_per_s": (
                    b * config.num_chains * config.proposals_per_chain / seconds[name]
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
    rows = []
    for b in common.progress(sizes, "stages batch sizes"):
        rows += measure(robot, config, scene, targets[:b], repeats=3 if args.quick or gpu else 5)
    summary = {}
    for r in rows:
        summary[f"{r['stage']}_share_B{r['B']}"] = r["share"]
        summary[f"{r['stage']}_seconds_B{r['B']}"] = r["seconds"]
    config_dict = {"sizes": list(sizes), "solver": repr(config), "scene": "counter_wall seed 0"}
    return common.write_results("stages", args, config_dict, rows, summary)


if __name__ == "__main__":
    main()
