"""Process start to printed result: ``motojax solve`` on the demo kitchen in a fresh process,
with an empty compilation cache (cold) and again with the cache it left (warm).

    python -m benchmarks.startup [--quick] [--out DIR]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from benchmarks import common
from motojax import scenes


def _run_cli(scene: Path, target: np.ndarray, cache: Path, out: Path) -> float:
    env = dict(os.environ, MOTOJAX_CACHE_DIR=str(cache))
    cmd = [
        sys.executable,
        "-m",
        "motojax.cli",
        "solve",
        str(scene),
        "--target",
        ",".join(f"{v:.4f}" for v in target),
        "--out",
        str(out),
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    ps = scenes.generate("kitchen", 0)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = tmp / "kitchen.npy"
        np.save(scene, ps.points)
        cache = tmp / "cache"
        runs = [
            ("cold", ps.targets[0]),
            ("warm", ps.targets[0]),
            ("warm, new target", ps.targets[1]),
        ]
        for label, target in common.progress(runs, "startup"):
            seconds = _run_cli(scene, target, cache, tmp / f"{len(rows)}.json")
            rows.append({"run": label, "seconds": seconds})
    summary = {
        "cold_s": rows[0]["seconds"],
        "warm_s": rows[1]["seconds"],
        "warm_new_target_s": rows[2]["seconds"],
        "goal_warm_s": 3.0,
        "meets_goal": rows[1]["seconds"] <= 3.0,
    }
    config = {"command": "motojax solve kitchen.npy --target X,Y,Z", "scene": "kitchen seed 0"}
    return common.write_results("startup", args, config, rows, summary)


if __name__ == "__main__":
    main()
