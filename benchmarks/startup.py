"""Process start to printed result: ``motojax solve`` on the demo kitchen in a fresh process,
with an empty motojax cache (cold) and again with the cache it left (warm).

Each run records the seconds from process start to the printed summary table (the goal: at
most 3 s warm), to process exit, and the phases the command reports: the robot and scene
loads and the solve call (stderr status lines), and within the solve the program's compile or
cache load and the run (``stats``). ``start_s`` is what is left: the interpreter and imports.

    python -m benchmarks.startup [--quick] [--out DIR]
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from benchmarks import common
from motojax import scenes

_STATUS = re.compile(r"^(?P<what>.*?)\.\.\. done \((?P<s>[\d.]+) s\)$")
_LAST_ROW = "compile time"  # the summary table's last row


def _run_cli(scene: Path, target: np.ndarray, cache: Path, out: Path) -> dict:
    env = dict(common.subprocess_env(), MOTOJAX_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "motojax.cli", "solve", str(scene), "--target"]
    cmd += [",".join(f"{v:.4f}" for v in target), "--out", str(out)]
    with tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=err, text=True)
        printed = None
        for line in proc.stdout:
            if printed is None and line.startswith(_LAST_ROW):
                printed = time.perf_counter() - t0
        code = proc.wait()
        exited = time.perf_counter() - t0
        err.seek(0)
        stderr = err.read()
    if code != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{stderr}")
    phases = _phases(stderr)
    stats = json.loads(out.read_text())["stats"]
    return {
        "printed_s": printed,
        "exit_s": exited,
        **phases,
        "program_s": stats["compile_seconds"],
        "run_s": stats["seconds"],
        "start_s": printed - sum(phases.values()),
    }


def _phases(stderr: str) -> dict[str, float]:
    """Seconds of the robot load, the scene load and the solve call, from the status lines."""
    out = {"robot_s": 0.0, "scene_s": 0.0, "solve_call_s": 0.0}
    for line in stderr.splitlines():
        if m := _STATUS.match(line.strip()):
            what = m["what"]
            key = "robot_s" if "robot" in what else "scene_s" if "loading" in what else None
            out[key or "solve_call_s"] += float(m["s"])
    return out


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    ps = scenes.generate("kitchen", 0)
    warm_repeats = 1 if args.quick else 3
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = tmp / "kitchen.npy"
        np.save(scene, ps.points)
        cache = tmp / "cache"
        runs = [("cold", ps.targets[0])]
        runs += [("warm", ps.targets[0])] * warm_repeats + [("warm, new target", ps.targets[1])]
        for label, target in common.progress(runs, "startup"):
            timing = _run_cli(scene, target, cache, tmp / f"{len(rows)}.json")
            rows.append({"run": label, **timing, "loadavg_1min": round(os.getloadavg()[0], 2)})
    warm = [r["printed_s"] for r in rows if r["run"] == "warm"]
    summary = {
        "cold_printed_s": rows[0]["printed_s"],
        "warm_printed_s": statistics.median(warm),
        "warm_printed_min_s": min(warm),
        "warm_exit_s": statistics.median(r["exit_s"] for r in rows if r["run"] == "warm"),
        "warm_new_target_printed_s": rows[-1]["printed_s"],
        "goal_warm_s": 3.0,
        "meets_goal": statistics.median(warm) <= 3.0,
    }
    config = {
        "command": "motojax solve kitchen.npy --target X,Y,Z",
        "scene": "kitchen seed 0 (60,000 points, 2 cm voxels)",
        "cache": "MOTOJAX_CACHE_DIR: an empty folder for the cold run, kept for the warm ones",
        "warm_repeats": warm_repeats,
    }
    return common.write_results("startup", args, config, rows, summary)


if __name__ == "__main__":
    main()
