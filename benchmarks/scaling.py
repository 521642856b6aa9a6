"""How motojax's costs grow:

1. distance-field build time and peak memory against scene points (1e3-1e7) and voxel size
   (1-4 cm), one subprocess per size (peak RSS from ``getrusage``), points sampled on the
   ``kitchen`` procedural mesh;
2. objective evaluations/s against the number of collision query points N_q (32-512);
3. solve time per annealing step against proposals per step (num_chains x
   proposals_per_chain, 1024-16384);
4. solve time against the trajectory length T (8-64 waypoints);
5. a 10,000,000-point scene loaded from a ``.npy`` file, cropped around a target,
   its field built and a docking solve run, in a subprocess whose peak RSS must stay < 8 GB.

Solve sweeps use no local search (``local_steps=0``) and run exactly ``max_steps`` = 20 steps
(``patience`` = 20), so a step's time is comparable across sizes; every size compiles its own
program (compile seconds are recorded, not timed).

    python -m benchmarks.scaling [--quick] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import json
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
import trimesh

import motojax as mj
from benchmarks import common, throughput
from motojax import baselines

MESH_SCENE = ("kitchen", 0)
# (voxel size, points) builds over the whole kitchen (a 4.1 x 4.1 x 2 m box). The KD-tree
# query of a voxel far from a dense surface visits every leaf within that distance, so a build
# costs ~ voxels x points at large N (measured 1e6 points at 2 cm: 50 s; 1e7 at 4 cm: 100 s on
# the busy 2-core machine): 1e7 points run at 4 cm here and at 2 cm (cropped) in the issue-7
# check; 1 cm stops at 1e6 (~7 min).
FIELD_JOBS = tuple(
    [(0.04, n) for n in (1_000, 10_000, 100_000, 1_000_000, 10_000_000)]
    + [(0.02, n) for n in (1_000, 10_000, 100_000, 1_000_000)]
    + [(0.01, n) for n in (1_000, 10_000, 100_000, 1_000_000)]
)
QUICK_FIELD_JOBS = ((0.04, 1_000), (0.04, 100_000))
NQ = (32, 64, 128, 256, 512)
QUICK_NQ = (32, 128)
NQ_BATCH = 4096
PROPOSALS = ((32, 32), (32, 64), (64, 64), (64, 128), (128, 128))
TRAJECTORY = (8, 16, 32, 64)
SWEEP_STEPS = 20
BIG_POINTS = 10_000_000
QUICK_BIG_POINTS = 1_000_000
BIG_CROP_RADIUS = 2.0
RSS_LIMIT_GB = 8.0
MAX_VOXELS = 100_000_000  # the kitchen at 1 cm is 512 x 512 x 256 (bucketed) = 67M voxels
WORKER_TIMEOUT_S = 1800
QUICK_WORKER_TIMEOUT_S = 240


# ---------------------------------------------------------------------- subprocess workers


def _peak_rss_mb() -> float:
    """Peak resident memory of this process (MB): VmHWM of /proc/self/status, which starts
    afresh at exec. (``getrusage``'s ru_maxrss does not: a child reports at least what its
    parent held when it forked.)"""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def field_worker(path: str, n: int, voxel: float) -> dict[str, Any]:
    """Build the field of the first ``n`` points of ``path``; times and peak RSS."""
    points = np.load(path, mmap_mode="r")[:n].copy()
    rss0 = _peak_rss_mb()
    t0 = time.perf_counter()
    scene = mj.Scene.from_points(points, voxel_size=voxel, max_voxels=MAX_VOXELS)
    jax.block_until_ready(scene.field.values)
    return {
        "build_s": time.perf_counter() - t0,
        "rss_before_mb": rss0,
        "peak_rss_mb": _peak_rss_mb(),
        "grid": list(scene.grid_shape),
        "voxels": int(np.prod(scene.grid_shape)),
        "field_mb": scene.nbytes / 2**20,
        "scene_points": len(scene.points),
    }


def big_worker(path: str, target: list[float], quick: bool) -> dict[str, Any]:
    """Issue 7: load a .npy scene, crop around ``target``, build the field, solve once."""
    t0 = time.perf_counter()
    crop = (np.asarray(target[:2]), BIG_CROP_RADIUS)
    kwargs: dict[str, Any] = {"voxel_size": common.FULL_VOXEL, "crop": crop}
    if quick:  # the grid of the quick suite: its solver program comes from the cache
        kwargs = {"voxel_size": common.QUICK_VOXEL, "crop": crop, "bounds": common.BOUNDS}
    scene = mj.Scene.from_file(path, **kwargs)
    t_scene = time.perf_counter() - t0
    rss_scene = _peak_rss_mb()
    robot = common.robot("stretch")
    res = mj.solve(robot, scene, mj.DockingProblem(target), common.solver_config(quick))
    return {
        "scene_s": t_scene,
        "rss_after_scene_mb": rss_scene,
        "compile_s": res.stats["compile_seconds"],
        "solve_s": res.stats["seconds"],
        "feasible": res.feasible,
        "reason": res.reason,
        "scene_points": len(scene.points),
        "grid": list(scene.grid_shape),
        "peak_rss_mb": _peak_rss_mb(),
    }


def _run_worker(kind: str, spec: dict[str, Any], timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.scaling", "--worker", kind, json.dumps(spec)]
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, timeout=timeout, env=common.subprocess_env(),
            cwd=common.ROOT,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or not lines:
        return {"error": f"exit {proc.returncode}: {proc.stderr.strip()[-400:]}"}
    return json.loads(lines[-1][len("RESULT ") :])


def _worker_main(kind: str, spec: str) -> None:
    s = json.loads(spec)
    if kind == "field":
        out = field_worker(s["path"], s["n"], s["voxel"])
    else:
        out = big_worker(s["path"], s["target"], s["quick"])
    print("RESULT " + json.dumps(common._jsonable(out)), flush=True)


# ---------------------------------------------------------------------- the sweeps


def sample_points(n: int, path: Path) -> Path:
    """``n`` points sampled uniformly on the MESH_SCENE mesh, saved as float32 .npy."""
    mesh = common.procedural(*MESH_SCENE).mesh
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    np.save(path, np.asarray(points, np.float32))
    return path


def field_sweep(path: Path, jobs, quick: bool) -> list[dict[str, Any]]:
    rows = []
    timeout = QUICK_WORKER_TIMEOUT_S if quick else WORKER_TIMEOUT_S
    for voxel, n in common.progress(jobs, "scaling: field build"):
        out = _run_worker("field", {"path": str(path), "n": n, "voxel": voxel}, timeout)
        rows.append({"part": "field", "points": n, "voxel_size": voxel, **out})
    return rows


def nq_sweep(values: Sequence[int], quick: bool) -> list[dict[str, Any]]:
    """Objective evaluations/s at batch NQ_BATCH against the number of query points."""
    voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
    scene = common.scene(*throughput.SCENE, voxel)
    problem = mj.DockingProblem(common.procedural(*throughput.SCENE).targets[0])
    config = common.full_solver_config()
    rows = []
    for nq in common.progress(values, "scaling: N_q"):
        robot = common.robot("stretch", nq)
        objective = baselines.batched_objective(robot, scene, problem, config)
        q = jax.device_put(throughput.search_box_samples(robot, problem, config, NQ_BATCH))
        t = common.time_call(lambda o=objective, q=q: o(q), repeats=3 if quick else 7)
        rows.append({"part": "num_query_points", "num_query_points": nq, "batch": NQ_BATCH,
                     "evals_per_s": NQ_BATCH / t["median_s"], "median_s": t["median_s"],
                     "spread": t["spread"]})  # fmt: skip
    return rows


def _sweep_config(**kwargs) -> mj.SolverConfig:
    anneal = dataclasses.replace(mj.SolverConfig().anneal, local_steps=0)
    base = {"max_steps": SWEEP_STEPS, "patience": SWEEP_STEPS, "anneal": anneal}
    return mj.SolverConfig(**{**base, **kwargs})


def _solve_row(part: str, config: mj.SolverConfig, quick: bool) -> dict[str, Any]:
    """Solve one problem (compiling if needed), then time repeated solves of it (median)."""
    voxel = common.QUICK_VOXEL if quick else common.FULL_VOXEL
    scene = common.scene(*throughput.SCENE, voxel)
    problem = mj.DockingProblem(common.procedural(*throughput.SCENE).targets[0])
    robot = common.robot("stretch")
    first = mj.solve(robot, scene, problem, config, seed=0)
    runs = [mj.solve(robot, scene, problem, config, seed=0) for _ in range(2 if quick else 5)]
    timing = common.summarize([r.stats["seconds"] for r in runs])
    res = runs[0]
    steps = max(res.stats["annealing_steps"], 1)
    seconds = timing["median_s"]
    return {
        "part": part,
        "num_chains": config.num_chains,
        "proposals_per_chain": config.proposals_per_chain,
        "proposals_per_step": config.num_chains * config.proposals_per_chain,
        "trajectory_steps": config.trajectory_steps,
        "annealing_steps": res.stats["annealing_steps"],
        "evaluations": res.stats["evaluations"],
        "solve_s": seconds,
        "spread": timing["spread"],
        "s_per_step": seconds / steps,
        "evals_per_s": res.stats["evaluations"] / seconds,
        "compile_s": first.stats["compile_seconds"],
    }


def solve_sweeps(quick: bool) -> list[dict[str, Any]]:
    if quick:  # one point each: the quick suite's program, already compiled
        cfg = common.quick_solver_config()
        return [_solve_row("proposals", cfg, True), _solve_row("trajectory", cfg, True)]
    rows = []
    for c, p in common.progress(PROPOSALS, "scaling: proposals"):
        cfg = _sweep_config(num_chains=c, proposals_per_chain=p)
        rows.append(_solve_row("proposals", cfg, False))
    for t in common.progress(TRAJECTORY, "scaling: trajectory"):
        rows.append(_solve_row("trajectory", _sweep_config(trajectory_steps=t), False))
    return rows


def big_check(path: Path, quick: bool) -> dict[str, Any]:
    target = common.procedural(*MESH_SCENE).targets[0].tolist()
    timeout = QUICK_WORKER_TIMEOUT_S if quick else WORKER_TIMEOUT_S
    out = _run_worker("big", {"path": str(path), "target": target, "quick": quick}, timeout)
    n = QUICK_BIG_POINTS if quick else BIG_POINTS
    return {"part": "issue7_big_scene", "points": n, "crop_radius": BIG_CROP_RADIUS, **out}


# ---------------------------------------------------------------------- summary


def _exponent(rows, part: str, x: str, y: str, **where) -> float | None:
    sel = [r for r in rows if r["part"] == part and all(r.get(k) == v for k, v in where.items())]
    sel = [r for r in sel if r.get(y) is not None]
    return common.fit_exponent([r[x] for r in sel], [r[y] for r in sel])


def summarize(rows: list[dict[str, Any]], voxels: Sequence[float]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    fields = [r for r in rows if r["part"] == "field" and "build_s" in r]
    for v in voxels:
        key = f"field_build_exponent_points_{round(v * 100)}cm"
        out[key] = _exponent(rows, "field", "points", "build_s", voxel_size=v)
    common_n = [
        n
        for n in {r["points"] for r in fields}
        if len({r["voxel_size"] for r in fields if r["points"] == n}) == len(voxels)
    ]
    largest = max(common_n, default=None)
    out["field_build_exponent_voxel"] = _exponent(rows, "field", "voxel_size", "build_s",
                                                  points=largest)  # fmt: skip
    out["field_build_exponent_voxel_at_points"] = largest
    out["field_build_s_max"] = max((r["build_s"] for r in fields), default=None)
    out["field_peak_rss_gb_max"] = max((r["peak_rss_mb"] for r in fields), default=0) / 1024
    nq = [r for r in rows if r["part"] == "num_query_points"]
    out["evals_per_s_by_nq"] = {r["num_query_points"]: r["evals_per_s"] for r in nq}
    out["nq_time_exponent"] = _exponent(rows, "num_query_points", "num_query_points",
                                        "median_s")  # fmt: skip
    upper = [r for r in nq if r["num_query_points"] >= 128]
    out["nq_time_exponent_from_128"] = common.fit_exponent(
        [r["num_query_points"] for r in upper], [r["median_s"] for r in upper]
    )
    props = [r for r in rows if r["part"] == "proposals"]
    out["s_per_step_by_proposals"] = {r["proposals_per_step"]: r["s_per_step"] for r in props}
    out["proposals_time_exponent"] = _exponent(rows, "proposals", "proposals_per_step",
                                               "s_per_step")  # fmt: skip
    traj = [r for r in rows if r["part"] == "trajectory"]
    out["solve_s_by_trajectory_steps"] = {r["trajectory_steps"]: r["solve_s"] for r in traj}
    if len(traj) >= 2:
        slope = np.polyfit([r["trajectory_steps"] for r in traj], [r["solve_s"] for r in traj], 1)
        out["trajectory_s_per_waypoint"] = float(slope[0])
    out["trajectory_time_exponent"] = _exponent(rows, "trajectory", "trajectory_steps", "solve_s")
    big = next(r for r in rows if r["part"] == "issue7_big_scene")
    peak = big.get("peak_rss_mb")
    out["peak_rss_10m_gb"] = None if peak is None else peak / 1024
    out["big_scene_points"] = big["points"]
    out["big_scene_ok"] = peak is not None and peak / 1024 < RSS_LIMIT_GB and "error" not in big
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--worker"]:
        _worker_main(argv[1], argv[2])
        return {}
    args = common.parse_args(__doc__, argv)
    quick = args.quick
    jobs = QUICK_FIELD_JOBS if quick else FIELD_JOBS
    voxels = sorted({v for v, _ in jobs})
    big_n = QUICK_BIG_POINTS if quick else BIG_POINTS
    with tempfile.TemporaryDirectory(prefix="motojax-scaling-") as tmp:
        path = sample_points(max(big_n, max(n for _, n in jobs)), Path(tmp) / "points.npy")
        rows = field_sweep(path, jobs, quick)
        rows += nq_sweep(QUICK_NQ if quick else NQ, quick)
        rows += solve_sweeps(quick)
        rows.append(big_check(path, quick))
    config = {
        "mesh_scene": f"{MESH_SCENE[0]} seed {MESH_SCENE[1]}",
        "field_jobs_voxel_points": [list(j) for j in jobs],
        "field": "Scene.from_points(points, voxel_size, max_voxels=1e8) over the points' box, "
        "one subprocess each; peak RSS = VmHWM of that subprocess (imports and the loaded points "
        "included: see rss_before_mb)",
        "num_query_points": list(QUICK_NQ if quick else NQ),
        "nq_batch": NQ_BATCH,
        "solve_sweeps": "local_steps=0, max_steps=patience=20; median seconds of 5 solves after "
        "a compiling one (2 in quick runs)",
        "proposals": [list(p) for p in PROPOSALS] if not quick else "quick config only",
        "trajectory_steps": list(TRAJECTORY) if not quick else "quick config only",
        "big_scene": f"{big_n:,} points from .npy, crop radius {BIG_CROP_RADIUS} m around a "
        f"{MESH_SCENE[0]} target, solve once; limit {RSS_LIMIT_GB} GB",
    }
    return common.write_results(
        "scaling", args, config, rows, summarize(rows, voxels), sections=_sections(rows)
    )


def _sections(rows: list[dict[str, Any]]) -> list[tuple[str, list, list[str]]]:
    def part(*names):
        return [r for r in rows if r["part"] in names]

    return [
        ("Distance-field build", part("field"),
         ["points", "voxel_size", "build_s", "peak_rss_mb", "rss_before_mb", "grid", "voxels",
          "field_mb", "error"]),
        ("Query points", part("num_query_points"),
         ["num_query_points", "batch", "evals_per_s", "median_s", "spread"]),
        ("Solve sweeps", part("proposals", "trajectory"),
         ["part", "num_chains", "proposals_per_chain", "proposals_per_step", "trajectory_steps",
          "annealing_steps", "evaluations", "solve_s", "spread", "s_per_step", "evals_per_s",
          "compile_s"]),
        ("Issue 7: big scene", part("issue7_big_scene"),
         ["points", "crop_radius", "scene_points", "grid", "scene_s", "compile_s", "solve_s",
          "feasible", "peak_rss_mb", "error"]),
    ]  # fmt: skip


if __name__ == "__main__":
    main()
