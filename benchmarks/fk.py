"""Forward kinematics per second against batch size, both built-in robots, three ways:

- MJX: ``jax.jit`` of ``robot.kinematics`` (vmapped ``mjx.kinematics``), keypoints only (XLA
  drops the unused query points) and with the N_q = 128 query points;
- pytorch-kinematics: batched ``forward_kinematics`` of the same MJCF chain (every frame);
- MuJoCo C: ``mujoco.mj_kinematics`` once per configuration in a Python loop (what a
  one-candidate-at-a-time solver calls), keypoints copied out.

pytorch-kinematics and the MuJoCo loop stop growing the batch once a call would take more than
``CAP_S`` seconds (extrapolated from the previous size).

    python -m benchmarks.fk [--quick] [--out DIR]
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from importlib import resources
from typing import Any

import jax
import mujoco
import numpy as np

import motojax as mj
from benchmarks import common

SIZES = (1, 16, 256, 4096, 65536)
QUICK_SIZES = (1, 4096)
ROBOTS = ("stretch", "dual_piper")
CAP_S = 3.0
METHODS = ("mjx_keypoints", "mjx_points", "pytorch_kinematics", "mujoco_c_loop")


def random_q(robot: mj.Robot, n: int, seed: int = 0) -> np.ndarray:
    """(n, dof) float32 configurations within the joint limits, base within +-2 m."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
    q[:, :2] = rng.uniform(-2.0, 2.0, size=(n, 2))
    return q.astype(np.float32)


def time_adaptive(fn: Callable[[], Any], quick: bool, budget_s: float = 1.0) -> dict[str, float]:
    """Time ``fn`` after a warm-up call: as many repeats as fit ``budget_s`` (3 to 50)."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    probe = time.perf_counter() - t0
    repeats = 3 if quick else int(min(50, max(3, math.ceil(budget_s / max(probe, 1e-9)))))
    return common.time_call(fn, repeats=repeats, warmup=0)


def mjx_fns(robot: mj.Robot) -> dict[str, Callable]:
    kin = jax.jit(lambda q: robot.kinematics(q).keypoints)
    pts = jax.jit(lambda q: (lambda k: (k.keypoints, k.points))(robot.kinematics(q)))
    return {"mjx_keypoints": kin, "mjx_points": pts}


def _torch_device() -> str:
    """Where pytorch-kinematics runs: on a GPU machine, the GPU (as JAX does), else the CPU."""
    import torch

    return "cuda" if jax.default_backend() == "gpu" and torch.cuda.is_available() else "cpu"


def pk_fn(robot: mj.Robot) -> Callable[[np.ndarray], Any]:
    """Batched pytorch-kinematics FK of the robot's MJCF, columns reordered to its joints."""
    import pytorch_kinematics as pk
    import pytorch_kinematics.mjcf as pk_mjcf
    import torch

    # pytorch-kinematics keys its joint map by enum members; MuJoCo 3.17 hands it ints.
    pk_mjcf.JOINT_TYPE_MAP = {int(k): v for k, v in pk_mjcf.JOINT_TYPE_MAP.items()}
    fname = mj.robot.BUILTINS[robot.name][0]
    xml = resources.files("motojax.assets").joinpath(fname).read_text()
    device = _torch_device()
    chain = pk.build_chain_from_mjcf(xml).to(dtype=torch.float32, device=device)
    cols = [robot.joint_names.index(j) for j in chain.get_joint_parameter_names()]

    def fk(q: np.ndarray):
        with torch.no_grad():
            out = chain.forward_kinematics(torch.from_numpy(q[:, cols]).to(device))
        if device == "cuda":
            torch.cuda.synchronize()
        return out

    return fk


def mujoco_fn(robot: mj.Robot) -> Callable[[np.ndarray], np.ndarray]:
    """mj_kinematics per configuration; returns the (n, K, 3) keypoints."""
    m, d = robot.model, mujoco.MjData(robot.model)
    qpos0, index, sites = robot.qpos0, robot.qpos_index, robot.site_ids

    def fk(q: np.ndarray) -> np.ndarray:
        out = np.empty((len(q), len(sites), 3))
        for i, qi in enumerate(q):
            d.qpos[:] = qpos0
            d.qpos[index] = qi
            mujoco.mj_kinematics(m, d)
            out[i] = d.site_xpos[sites]
        return out

    return fk


def _best_torch_threads(fn: Callable, q: np.ndarray, quick: bool) -> dict[str, float]:
    """pytorch-kinematics timed with 1 and with all torch threads; the faster one (on a busy
    2-core machine two threads measured 4-7x slower than one)."""
    import torch

    default = torch.get_num_threads()
    best = None
    try:
        for threads in sorted({1, default}):
            torch.set_num_threads(threads)
            t = time_adaptive(lambda: fn(q), quick) | {"threads": threads}
            if best is None or t["median_s"] < best["median_s"]:
                best = t
    finally:
        torch.set_num_threads(default)
    return best


def _too_slow(last: tuple[int, float] | None, n: int) -> bool:
    """Whether a capped method's call at batch ``n`` would exceed CAP_S, judged from its last
    size (measured, or extrapolated linearly from a batch of at least 256)."""
    if last is None:
        return False
    prev_n, prev_s = last
    return prev_s > CAP_S or (prev_n >= 256 and prev_s * n / prev_n > CAP_S)


def _time_method(method: str, fn: Callable, q: np.ndarray, quick: bool) -> dict[str, Any]:
    if method == "pytorch_kinematics":
        return _best_torch_threads(fn, q, quick)
    arg = jax.device_put(q) if method.startswith("mjx") else q
    return time_adaptive(lambda: fn(arg), quick)


def measure_robot(name: str, sizes: Sequence[int], quick: bool) -> list[dict[str, Any]]:
    """One row per (method, batch size) for the robot ``name``."""
    robot = common.robot(name)
    fns = {**mjx_fns(robot), "pytorch_kinematics": pk_fn(robot), "mujoco_c_loop": mujoco_fn(robot)}
    last: dict[str, tuple[int, float]] = {}
    rows = []
    for n in common.progress(sizes, f"fk {name}"):
        q = random_q(robot, n)
        for method in METHODS:
            row = {"robot": name, "method": method, "batch": n}
            if not method.startswith("mjx") and _too_slow(last.get(method), n):
                rows.append(row | {"skipped": f"> {CAP_S} s a call"})
                continue
            t = _time_method(method, fns[method], q, quick)
            last[method] = (n, t["median_s"])
            rows.append(row | {
                "fk_per_s": n / t["median_s"], "median_s": t["median_s"], "spread": t["spread"],
                "repeats": t["repeats"], "threads": t.get("threads"),
            })  # fmt: skip
    return rows


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per robot and method the best rate; MJX's ratio to the others at the largest batch
    where both ran."""
    out: dict[str, Any] = {}
    for name in ROBOTS:
        mine = [r for r in rows if r["robot"] == name and "fk_per_s" in r]
        rate = {(r["method"], r["batch"]): r["fk_per_s"] for r in mine}
        for method in METHODS:
            best = max((v for (m, _), v in rate.items() if m == method), default=None)
            out[f"{name}_{method}_best_per_s"] = best
        for other in ("pytorch_kinematics", "mujoco_c_loop"):
            common_n = [n for (m, n) in rate if m == other and ("mjx_keypoints", n) in rate]
            if common_n:
                n = max(common_n)
                out[f"{name}_mjx_over_{other}"] = rate[("mjx_keypoints", n)] / rate[(other, n)]
                out[f"{name}_mjx_over_{other}_batch"] = n
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.parse_args(__doc__, argv)
    sizes = QUICK_SIZES if args.quick else SIZES
    rows = [row for name in ROBOTS for row in measure_robot(name, sizes, args.quick)]
    import torch

    config = {
        "sizes": list(sizes),
        "robots": list(ROBOTS),
        "cap_seconds_per_call": CAP_S,
        "dtype": "float32 (MJX, pytorch-kinematics); float64 (MuJoCo C)",
        "pytorch_kinematics_device": _torch_device(),
        "torch_threads": f"best of 1 and {torch.get_num_threads()} (row 'threads')",
        "timing": "median of repeats after a warm-up call (repeats fill ~1 s, 3 to 50)",
        "cap": f"pytorch-kinematics / MuJoCo loop skip a size once a call exceeds {CAP_S} s "
        "(measured, or extrapolated linearly from a batch >= 256)",
    }
    columns = ["robot", "method", "batch", "fk_per_s", "median_s", "spread", "repeats", "threads",
               "skipped"]  # fmt: skip
    return common.write_results("fk", args, config, rows, summarize(rows), columns=columns)


if __name__ == "__main__":
    main()
