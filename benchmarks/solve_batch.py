"""``solve_batch`` wall time against the batch size B, and the card's ceiling numbers.

For each B the docking problems are the targets of procedural scenes (cycled), solved in one
compiled call on one shared scene grid; the first call of each B compiles (reported apart) and
the timed calls are warm. ``seconds`` is a call's wall time, ``pass_seconds`` the compiled
program's run within it (the rest is host work: the problems' inputs and the results). On a
GPU the run also measures the device's memory bandwidth (a large copy) and float32 matmul
rate, the two numbers the roofline in benchmarks/GPU.md uses.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import motojax as mj
from benchmarks import common

GPU_SIZES = (1, 1024, 4096)  # B = 1: a single solve (the same program as ``mj.solve``)
# B also timed at other pass sizes than the default (problems vmapped per pass), the evidence
# for the default of ``motojax.solver.batching`` (not in --quick runs)
SWEEP_B = {"gpu": 1024, "cpu": 16}
SWEEP_PER_PASS = {"gpu": (), "cpu": (16,)}  # GPU: measured, solve_batch-gpu.json at f1bf574


# warm calls timed per batch size: a small batch's median needs more of them (a single solve on a
# GPU is ~15 ms, of which the host's share varies from call to call)
WARM, WARM_SMALL = 2, 10


def _targets(n: int) -> tuple[mj.Scene, np.ndarray]:
    ps = common.procedural("counter_wall", 0)
    scene = mj.Scene.from_points(ps.points, voxel_size=0.02, bounds=common.BOUNDS)
    rng = np.random.default_rng(0)
    jitter = rng.uniform(-0.05, 0.05, size=(n, 3)) * [1, 0, 1]
    return scene, ps.targets[np.arange(n) % len(ps.targets)] + jitter


def _time_batch(robot, scene, targets, config) -> dict:
    """The first call (it compiles) and ``WARM`` warm calls (``WARM_SMALL`` for B <= 64):
    ``seconds`` is the median wall time of a call (what its caller waits: host preparation and
    results included), ``pass_seconds`` the compiled program's run within it
    (``stats["seconds"]``)."""
    first = mj.solve_batch(robot, scene, targets, config=config, seed=0)
    wall, passes = [], []
    for s in range(1, 1 + (WARM_SMALL if len(targets) <= 64 else WARM)):
        t0 = time.perf_counter()
        res = mj.solve_batch(robot, scene, targets, config=config, seed=s)
        wall.append(time.perf_counter() - t0)
        passes.append(res[0].stats["seconds"])
    feasible = np.mean([r.feasible for r in first])
    seconds = float(np.median(wall))
    row = {
        "B": len(targets),
        "per_pass": first[0].stats["per_pass"],
        "compile_s": first[0].stats["compile_seconds"],
        "seconds_median": seconds,
        "pass_seconds_median": float(np.median(passes)),
        "problems_per_s": len(targets) / seconds,
        "evaluations_per_s": sum(r.stats["evaluations"] for r in first) / seconds,
        "feasible_rate": float(feasible),
    }
    print(row, flush=True)  # as it comes: a run stopped at its time limit still shows it
    return row


def _bandwidth_gbs(n: int = 1 << 28) -> float:
    x = jnp.ones(n, jnp.float32)
    copy = jax.jit(lambda a: a * 1.0001)
    copy(x).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(10):
        y = copy(x)
    y.block_until_ready()
    return 10 * 2 * 4 * n / (time.perf_counter() - t0) / 1e9  # read + write


def _matmul_tflops(n: int = 8192) -> float:
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda a: a @ a)
    mm(a).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(10):
        b = mm(a)
    b.block_until_ready()
    return 10 * 2 * n**3 / (time.perf_counter() - t0) / 1e12


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    gpu = jax.default_backend() == "gpu"
    sizes = (1, 16, 64) if args.quick else (GPU_SIZES if gpu else (1, 16, 64))
    config = common.solver_config(args.quick)
    robot = common.robot("stretch")
    scene, targets = _targets(max(sizes))
    rows = []
    for b in common.progress(sizes, "solve_batch sizes"):
        try:
            rows.append(_time_batch(robot, scene, targets[:b], config))
        except MemoryError as err:  # the solver's own clear error: record it and stop
            rows.append({"B": b, "error": str(err)})
            break
    one_b = SWEEP_B.get(jax.default_backend())
    done = {r.get("per_pass") for r in rows if r.get("B") == one_b}
    for per_pass in () if args.quick or not done else SWEEP_PER_PASS[jax.default_backend()]:
        if per_pass in done:
            continue
        other = dataclasses.replace(config, problems_per_pass=per_pass)
        try:
            rows.append(_time_batch(robot, scene, targets[:one_b], other))
        except MemoryError as err:
            rows.append({"B": one_b, "per_pass": per_pass, "error": str(err)})
    if gpu and not args.quick:  # the fused collision kernel in the annealer, at the sweep's B
        fused = dataclasses.replace(config, collision_kernel="pallas")
        try:
            rows.append(_time_batch(robot, scene, targets[:one_b], fused) | {"kernel": "pallas"})
        except MemoryError as err:
            rows.append({"B": one_b, "kernel": "pallas", "error": str(err)})
    rows, refused = [r for r in rows if "error" not in r], [r for r in rows if "error" in r]
    largest = max(rows, key=lambda r: r["B"])
    summary = {"largest_B": largest["B"], "seconds_largest_B": largest["seconds_median"]}
    if refused:
        summary["refused"] = refused[0]
    summary["problems_per_s_best"] = max(r["problems_per_s"] for r in rows)
    single = [r for r in rows if r["B"] == 1]
    if single:
        summary["seconds_single_solve"] = single[0]["seconds_median"]
    for r in rows:
        if r["B"] == one_b:
            kernel = f"_{r['kernel']}" if "kernel" in r else ""
            summary[f"seconds_B{one_b}_per_pass_{r['per_pass']}{kernel}"] = r["seconds_median"]
    if gpu:
        summary["bandwidth_gbs"] = _bandwidth_gbs()
        summary["matmul_f32_tflops"] = _matmul_tflops()
    config_dict = {"sizes": list(sizes), "solver": repr(config), "scene": "counter_wall seed 0"}
    return common.write_results("solve_batch", args, config_dict, rows, summary)


if __name__ == "__main__":
    main()
