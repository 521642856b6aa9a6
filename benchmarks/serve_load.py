"""Load on ``motojax serve``: requests/s and latency of 1, 8 and 64 concurrent clients, against
a plain loop of ``mj.solve`` calls on the same problems in the same run.

The problems are the targets of procedural scenes (several families and seeds). The loop runs
in this process before the service starts and again after it stops (its throughput is the mean
of the two, so a change of the machine's load during the run shows in both). The service runs
in a subprocess (Ray started locally, as ``motojax serve`` does) with the same solver settings;
each client is a thread with a :class:`motojax.client.DockingClient`, sending requests one
after another without a seed (the service numbers the seeds of a batch itself, so concurrent
requests can share one ``solve_batch`` call). Every scene is used once before the clock starts,
on both sides, so neither times building a distance field.

    python -m benchmarks.serve_load [--quick] [--out DIR]
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

import motojax as mj
from benchmarks import common

FAMILIES = ("kitchen", "table_room", "shelf", "cluttered_table")
CLIENTS = (1, 8, 64)
VOXEL = 0.02
BATCH_WAIT_MS = 20.0
# requests per client count; scenes per family; loop solves (before and after the service)
FULL = {"requests": {1: 24, 8: 96, 64: 192}, "seeds": 2, "loop": 32, "max_batch": 64}
QUICK = {"requests": {1: 4, 8: 16, 64: 64}, "seeds": 1, "loop": 8, "max_batch": 8}

_SERVER = r"""
import os, sys, time
import ray
from ray import serve
from benchmarks import common
from motojax import serve as service
quick, port, max_batch = sys.argv[1] == "1", int(sys.argv[2]), int(sys.argv[3])
voxel, wait_ms = float(sys.argv[4]), float(sys.argv[5])
ray.init(num_cpus=os.cpu_count(), include_dashboard=False)
try:
    serve.start(http_options={"host": "127.0.0.1", "port": port})
    app = service.build_app("stretch", common.solver_config(quick), voxel, max_batch=max_batch,
                            batch_wait_ms=wait_ms)
    serve.run(app, name="motojax", route_prefix="/")
    while True:
        time.sleep(1)
except KeyboardInterrupt:
    pass
finally:
    serve.shutdown()
    ray.shutdown()
"""


def problems(seeds: int) -> list[dict[str, Any]]:
    """Every target of ``seeds`` scenes of each family: {name, points (N, 3), target (3,)}."""
    out = []
    for family, seed in itertools.product(FAMILIES, range(seeds)):
        ps = common.procedural(family, seed)
        for target in ps.targets:
            out.append({"scene": f"{family}-{seed}", "points": ps.points, "target": target})
    return out


def loop(robot, config, todo: list[dict], scenes: dict, count: int) -> dict[str, Any]:
    """``count`` ``mj.solve`` calls in turn over ``todo``: throughput and latency."""
    for name, scene in scenes.items():  # compile, and warm every scene, untimed
        job = next(j for j in todo if j["scene"] == name)
        mj.solve(robot, scene, mj.DockingProblem(job["target"]), config, verbose=False)
    times, feasible = [], []
    t0 = time.perf_counter()
    for i in range(count):
        job = todo[i % len(todo)]
        t = time.perf_counter()
        res = mj.solve(robot, scenes[job["scene"]], mj.DockingProblem(job["target"]), config,
                       seed=i, verbose=False)  # fmt: skip
        times.append(time.perf_counter() - t)
        feasible.append(res.feasible)
    return _row("loop", None, time.perf_counter() - t0, times, feasible, [], [], 0)


def clients(url: str, todo: list[dict], ids: dict, n: int, count: int) -> dict[str, Any]:
    """``count`` requests from ``n`` concurrent clients (threads) over ``todo``."""
    client = mj.DockingClient(url, timeout=1800)
    jobs = iter(range(count))
    lock = threading.Lock()
    times, feasible, sizes, batches, errors = [], [], [], set(), [0]

    def work() -> None:
        while True:
            with lock:
                i = next(jobs, None)
            if i is None:
                return
            job = todo[i % len(todo)]
            t = time.perf_counter()
            try:
                out = client.dock(ids[job["scene"]], job["target"].tolist())
            except (mj.DockingServiceError, OSError):  # counted; a lost request shows here
                with lock:
                    errors[0] += 1
                continue
            with lock:
                times.append(time.perf_counter() - t)
                feasible.append(out["feasible"])
                sizes.append(out["timing"]["batch_size"])
                batches.add(out["timing"]["batch_id"])

    threads = [threading.Thread(target=work, daemon=True) for _ in range(n)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return _row("service", n, time.perf_counter() - t0, times, feasible, sizes, batches, errors[0])


def _row(mode, n, seconds, times, feasible, sizes, batches, errors) -> dict[str, Any]:
    p50, p95, p99 = np.percentile(times, [50, 95, 99]) if times else (np.nan,) * 3
    return {
        "mode": mode,
        "clients": n,
        "requests": len(times),
        "errors": errors,
        "seconds": seconds,
        "requests_per_s": len(times) / seconds,
        "p50_s": p50,
        "p95_s": p95,
        "p99_s": p99,
        "mean_batch_size": float(np.mean(sizes)) if sizes else None,
        "batches": len(batches),
        "feasible_rate": float(np.mean(feasible)) if feasible else None,
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


@contextlib.contextmanager
def service(quick: bool, max_batch: int):
    """The docking service in a subprocess of its own session, ready: its URL."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["1" if quick else "0", str(port), str(max_batch), str(VOXEL), str(BATCH_WAIT_MS)]
    proc = subprocess.Popen(
        [sys.executable, "-c", _SERVER, *args], cwd=common.ROOT, env=common.subprocess_env(),
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        t0 = time.perf_counter()
        mj.DockingClient(url, timeout=30).wait_ready(timeout=3600)
        yield url, time.perf_counter() - t0
    finally:
        for sig, wait in ((signal.SIGINT, 60), (signal.SIGKILL, 10)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(wait)
                break


def main(argv: Sequence[str] | None = None) -> dict:
    args = common.parse_args(__doc__, argv)
    plan = QUICK if args.quick else FULL
    config = common.solver_config(args.quick)
    robot = common.robot("stretch")
    todo = problems(plan["seeds"])
    points = {j["scene"]: j["points"] for j in todo}
    scenes = {k: mj.Scene.from_points(p, voxel_size=VOXEL) for k, p in points.items()}
    rows = [loop(robot, config, todo, scenes, plan["loop"]) | {"when": "before"}]
    with service(args.quick, plan["max_batch"]) as (url, ready_s):
        client = mj.DockingClient(url, timeout=1800)
        ids = {k: client.upload(p, voxel_size=VOXEL) for k, p in points.items()}
        for k in ids:  # the Solver builds each scene's field on its first request
            client.dock(ids[k], next(j for j in todo if j["scene"] == k)["target"].tolist())
        for n in common.progress(CLIENTS, "serve_load clients"):
            rows.append(clients(url, todo, ids, n, plan["requests"][n]))
        metrics = client.metrics()
    rows.append(loop(robot, config, todo, scenes, plan["loop"]) | {"when": "after"})
    loop_rps = float(np.mean([r["requests_per_s"] for r in rows if r["mode"] == "loop"]))
    by_n = {r["clients"]: r for r in rows if r["mode"] == "service"}
    summary = {
        "loop_requests_per_s": loop_rps,
        **{f"requests_per_s_{n}_clients": by_n[n]["requests_per_s"] for n in CLIENTS},
        **{f"ratio_{n}_clients_vs_loop": by_n[n]["requests_per_s"] / loop_rps for n in CLIENTS},
        **{f"p95_s_{n}_clients": by_n[n]["p95_s"] for n in CLIENTS},
        **{f"mean_batch_size_{n}_clients": by_n[n]["mean_batch_size"] for n in CLIENTS},
        "errors": sum(r["errors"] for r in by_n.values()),
        "service_ready_s": ready_s,
    }
    conf = {
        "robot": "stretch",
        "solver": "quick" if args.quick else "defaults",
        "voxel": VOXEL,
        "max_batch": plan["max_batch"],
        "batch_wait_ms": BATCH_WAIT_MS,
        "scenes": len(scenes),
        "problems": len(todo),
        "families": FAMILIES,
        "requests": plan["requests"],
    }
    columns = ["mode", "when", "clients", "requests", "errors", "seconds", "requests_per_s",
               "p50_s", "p95_s", "p99_s", "mean_batch_size", "batches", "feasible_rate",
               "load_average"]  # fmt: skip
    notes = (
        "Service and clients share the machine: the clients' HTTP and JSON work competes with "
        "the solver for the same cores. The loop is measured before the service starts and "
        "after it stops; its throughput is their mean. mean_batch_size: the batch size each "
        "answer reports (timing.batch_size), averaged over requests."
    )
    return common.write_results(
        "serve_load", args, conf, rows, summary, columns=columns, notes=notes,
        extra={"service_metrics": metrics},
    )  # fmt: skip


if __name__ == "__main__":
    main()
