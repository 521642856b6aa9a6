"""What the levers on the docking program's cold compile are worth, in seconds.

``compile_breakdown`` counts kernels, which do not vary between runs; this times them. The
built-in Stretch's program is compiled cold (``MOTOJAX_CACHE_DIR=off``) in a fresh subprocess
per variant and repeat, the variants taken in turn so that the shared VM's drift reaches each
alike: the defaults (the polish's and the repair's gradients by central differences, XLA:CPU's
older loop emitter); reverse-mode gradients (``gradients="reverse"``), XLA's MLIR fusion
emitters (``fast_compile=False``) and both (the defaults until 2026-12-22); the polish, the
repair or both off (``polish_steps=0``, ``repair_steps=0``: other answers); LLVM at -O1 and
-O0, and without its expensive passes (``XLA_FLAGS``). Each row, from its fastest run (load
only adds to a compile; the median beside it): the compile's wall seconds; of them, tracing
and lowering (``lower_seconds``: Python, one core, until the last of the program's two halves
is lowered, while the first compiles in its own thread); XLA's compiles of the halves, summed
(``xla_seconds``: more than the wall seconds left where the halves overlap); the process's CPU
seconds over it (all threads), and, after it, the median warm solve and the answers of four
problems (feasible count, mean cost): what each lever costs the solves.

    python -m benchmarks.compile_levers [--quick] [--out DIR]
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence

import numpy as np

from benchmarks import common

# (name, SolverConfig fields, XLA_FLAGS)
VARIANTS = (
    ("default", {}, ""),
    ("reverse-mode gradients", {"gradients": "reverse"}, ""),
    ("fusion emitters", {"fast_compile": False}, ""),
    ("reverse-mode, fusion emitters", {"gradients": "reverse", "fast_compile": False}, ""),
    ("polish off", {"polish_steps": 0}, ""),
    ("repair off", {"repair_steps": 0}, ""),
    ("polish and repair off", {"polish_steps": 0, "repair_steps": 0}, ""),
    ("LLVM -O1", {}, "--xla_backend_optimization_level=1"),
    ("LLVM -O0", {}, "--xla_backend_optimization_level=0"),
    ("LLVM expensive passes off", {}, "--xla_llvm_disable_expensive_passes=true"),
)
PROBLEMS = 4  # targets of the kitchen scene solved warm after the compile

CHILD = r"""
import json, sys, time
import numpy as np
import motojax as mj
from motojax import _cache

marks = {"xla": []}
compile_, programs_ = _cache._compile, _cache.compile_programs


def started(*args, **kwargs):
    marks["start"] = time.perf_counter()
    return programs_(*args, **kwargs)


def timed(lowered, options):  # a half's XLA compile, in its thread, apart from its lowering
    t0 = time.perf_counter()
    out = compile_(lowered, options)
    marks["xla"].append((t0, time.perf_counter()))
    return out


_cache._compile, _cache.compile_programs = timed, started
fields, quick, problems = json.loads(sys.argv[1]), sys.argv[2] == "1", int(sys.argv[3])
budget = dict(num_chains=16, proposals_per_chain=32, max_steps=10) if quick else {}
config = mj.SolverConfig(**budget, **fields)
robot = mj.load_robot("stretch")
ps = mj.scenes.generate("kitchen", seed=0)
scene = mj.Scene.from_points(ps.points, voxel_size=0.02)
targets = list(ps.targets[:problems])
cpu = time.process_time()
first = mj.solve_batch(robot, scene, targets[:1], config=config, verbose=False)[0]
cpu = time.process_time() - cpu
warm, answers = [], []
for i, t in enumerate(targets):
    t0 = time.perf_counter()
    answers.append(mj.solve_batch(robot, scene, [t], config=config, seed=i, verbose=False)[0])
    warm.append(time.perf_counter() - t0)
seconds = first.stats["compile_seconds"]
print(json.dumps({
    "seconds": seconds,
    "lower_seconds": max(t0 for t0, _ in marks["xla"]) - marks["start"],
    "xla_seconds": sum(t1 - t0 for t0, t1 in marks["xla"]),
    "cpu_seconds": cpu, "warm_solve_seconds": float(np.median(warm)),
    "feasible": int(sum(r.feasible for r in answers)),
    "mean_cost": float(np.mean([r.cost for r in answers])),
}))
"""


def measure(fields: dict, flags: str, quick: bool) -> dict:
    env = common.subprocess_env() | {"MOTOJAX_CACHE_DIR": "off", "JAX_PLATFORMS": "cpu"}
    env["XLA_FLAGS"] = " ".join(f for f in (env.get("XLA_FLAGS", ""), flags) if f)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(fields), "1" if quick else "0", str(PROBLEMS)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    repeats = 1 if args.quick else 3
    runs = [v for _ in range(repeats) for v in VARIANTS]  # in turn: drift reaches each alike
    got: dict[str, list[dict]] = {name: [] for name, _, _ in VARIANTS}
    for name, fields, flags in common.progress(runs, "compile levers"):
        got[name].append(measure(fields, flags, args.quick))
    rows = []
    for name, fields, flags in VARIANTS:
        runs_ = got[name]
        row = {"variant": name, "config": json.dumps(fields), "xla_flags": flags}
        # the least disturbed run: the VM's load only ever adds to a compile's seconds
        least = min(runs_, key=lambda r: r["seconds"])
        for key in ("seconds", "lower_seconds", "xla_seconds", "cpu_seconds"):
            row[key] = least[key]
        row["seconds_median"] = float(np.median([r["seconds"] for r in runs_]))
        row["seconds_runs"] = [round(r["seconds"], 2) for r in runs_]
        row["warm_solve_seconds"] = float(np.median([r["warm_solve_seconds"] for r in runs_]))
        row["feasible"] = f"{runs_[-1]['feasible']}/{PROBLEMS}"
        row["mean_cost"] = runs_[-1]["mean_cost"]
        rows.append(row)
    base = rows[0]
    summary = {"default_seconds": base["seconds"], "default_cpu_seconds": base["cpu_seconds"]}
    for r in rows[1:]:
        summary[f"saved_seconds[{r['variant']}]"] = round(base["seconds"] - r["seconds"], 2)
    config = {
        "robot": "stretch",
        "solver": "defaults" if not args.quick else "quick (16 x 32, 10 steps)",
        "repeats": repeats,
        "cache": "off (fresh subprocess per run)",
    }
    columns = ["variant", "xla_flags", "config", "seconds", "lower_seconds", "xla_seconds"]
    columns += ["cpu_seconds", "seconds_median", "seconds_runs", "warm_solve_seconds"]
    columns += ["feasible", "mean_cost"]
    return common.write_results("compile_levers", args, config, rows, summary, columns=columns)


if __name__ == "__main__":
    main()
