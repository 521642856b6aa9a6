"""``motojax serve``: a docking service for a fleet, batched on Ray Serve.

    motojax serve                          # local Ray, http://127.0.0.1:8000
    ray start --head && motojax serve --address auto

Two deployments: ``Api`` (the HTTP ingress: scene store, validation, metrics) and ``Solver``
(one robot's compiled docking program; one replica per GPU). Requests that reach a Solver
replica together become one ``mj.solve_batch`` call over many worlds (``@serve.batch``), each
request with its own scene and seed. Every batch size the batcher can form is compiled before
``GET /healthz`` turns ready, and the program's shapes do not follow the scene, so a new scene
never waits for a compile.

HTTP API (JSON):

- ``POST /scenes`` ``{"points": [[x, y, z], ...], "voxel_size": 0.02}``, or an ``.npy`` /
  point-cloud ``.ply`` body (``?voxel_size=`` in the query) -> ``{"scene_id", "points"}``; the
  id is a hash of the cloud and the voxel, so the same cloud gives the same id. Scenes live in
  a bounded store, least recently used evicted first; an evicted id answers 404.
- ``POST /dock`` ``{"scene_id", "target": [x, y, z], "start": [...]?, "seed": int?,
  "arm": str?}`` -> ``DockingResult.to_dict()`` with ``base`` as ``{"x", "y", "yaw"}``,
  ``base_pose`` laid out as ROS ``geometry_msgs/PoseStamped``, ``arm`` as
  ``sensor_msgs/JointState``, the ``seed`` used and ``timing`` ``{"queue_s", "solve_s",
  "batch_size"}``. Without a seed the service picks one (returned): a request with that seed
  gives the same answer again.
- ``GET /healthz``: 200 once every program is compiled, 503 with the progress before.
- ``GET /metrics``: requests by status, batches, mean batch size, latency (JSON;
  ``?format=prometheus`` for Prometheus text).

Bad input answers 422 naming the field and the value, an unknown scene 404, a full queue 503
with ``Retry-After``, as does a request whose Solver replica died with it (Serve starts a new
one). ``motojax.client.DockingClient`` is the Python client.
"""

import argparse
import asyncio
import collections
import json
import logging
import os
import threading
import time
from typing import Any

import numpy as np

import motojax as mj
from motojax import _cache
from motojax._serve_http import (
    MAX_SEED,
    InputError,
    check_dock,
    check_points,
    check_voxel,
    read_body,
    result_json,
    scene_id,
)
from motojax.client import DockingClient
from motojax.solver import batch_bucket

log = logging.getLogger("motojax.serve")


ROBOTS = ("stretch", "dual_piper")


RETRY_AFTER_S = 1


MEM_FRACTION = "0.75"  # JAX preallocation per GPU replica, leaving room for the rest


def plan_calls(jobs: list[dict[str, Any]]) -> list[tuple[Any, int, list[int]]]:
    """Split one batch of jobs into ``solve_batch`` calls ``(arm, first seed, job indices)``.

    ``solve_batch`` gives problem i the seed ``first + i``, so a call holds jobs whose seeds
    run consecutively; jobs without a seed extend the first run of their arm (the seeds they
    get are returned to them). Jobs of one arm and distinct consecutive seeds make one call.
    """
    calls = []
    for arm in dict.fromkeys(j["arm"] for j in jobs):
        mine = [i for i, j in enumerate(jobs) if j["arm"] == arm]
        seeded = sorted(
            (i for i in mine if jobs[i]["seed"] is not None), key=lambda i: jobs[i]["seed"]
        )
        runs: list[tuple[int, list[int]]] = []
        while seeded:
            run, rest = [seeded[0]], []
            for i in seeded[1:]:
                (run if jobs[i]["seed"] == jobs[run[-1]]["seed"] + 1 else rest).append(i)
            runs.append((jobs[run[0]]["seed"], run))
            seeded = rest
        free = [i for i in mine if jobs[i]["seed"] is None]
        if free and runs and runs[0][0] + len(runs[0][1]) + len(free) <= MAX_SEED:
            runs[0][1].extend(free)
        elif free:
            runs.append((0, free))
        calls.extend((arm, first, idx) for first, idx in runs)
    return calls


class Solver:
    """One robot's docking program behind ``@serve.batch``: ``dock(job)`` calls that arrive
    together are solved in one ``solve_batch`` call per ``plan_calls`` group."""

    def __init__(
        self,
        robot: str,
        config: mj.SolverConfig,
        voxel: float,
        max_batch: int,
        batch_wait_s: float,
        scene_cache_bytes: int = 2 << 30,
    ):
        from ray import serve

        self.robot = _cache.cached_robot(robot)
        self.config, self.voxel = config, voxel
        self.scenes = _Lru(scene_cache_bytes)
        self.replica = os.urandom(4).hex()
        self.calls = 0
        most = batch_bucket(max_batch * self.robot.num_arms)
        self.buckets = [1 << k for k in range(most.bit_length()) if 1 << k <= most]
        self.compiled: list[int] = []
        self.failed: str | None = None
        self._ready = threading.Event()
        self._batched = serve.batch(max_batch_size=max_batch, batch_wait_timeout_s=batch_wait_s)(
            self._solve_jobs
        )
        threading.Thread(target=self._warm_up, name="motojax-warm-up", daemon=True).start()

    def _warm_up(self) -> None:
        """Compile (or load) the program of every batch size the batcher can form."""
        scene, target = dummy_scene(self.voxel)
        try:
            for size in self.buckets:
                log.info("compiling the docking program for %d problems", size)
                mj.solve_batch(self.robot, [scene] * size, [target] * size, None, self.config,
                               verbose=False)  # fmt: skip
                self.compiled.append(size)
        except Exception as err:  # reported by /healthz; the replica stays up to say so
            self.failed = f"{type(err).__name__}: {err}"
            log.exception("warm-up failed")
        self._ready.set()

    def info(self) -> dict[str, Any]:
        r = self.robot
        return {
            "robot": r.name,
            "dof": r.dof,
            "joint_names": list(r.joint_names),
            "arm_names": list(r.arm_names),
            "voxel_size": self.voxel,
        }

    def ready(self) -> dict[str, Any]:
        ok = self._ready.is_set() and self.failed is None
        status = "ready" if ok else ("failed" if self.failed else "compiling")
        return {
            "status": status,
            "compiled": list(self.compiled),
            "buckets": self.buckets,
            "error": self.failed,
            "replica": self.replica,
        }

    async def dock(self, job: dict[str, Any]) -> dict[str, Any]:
        """One job (``check_dock``'s, plus ``points``: an ObjectRef of the scene cloud, and
        ``received``: its arrival time) -> the result JSON, or ``{"error", "status"}``."""
        while not self._ready.is_set():
            await asyncio.sleep(0.1)
        if self.failed:
            return {"error": f"the solver failed to start: {self.failed}", "status": 503}
        return await self._batched(job)

    async def _solve_jobs(self, jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return await asyncio.to_thread(self._solve_sync, jobs)

    def _solve_sync(self, jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        began = time.time()
        out: list[dict[str, Any] | None] = [None] * len(jobs)
        scenes, starts = {}, {}
        for i, job in enumerate(jobs):
            try:
                scenes[i] = self._scene(job)
                starts[i] = mj.solver.check_start(self.robot, job["start"])
            except ValueError as err:
                out[i] = {"error": str(err), "status": 422}
        todo = [i for i in range(len(jobs)) if out[i] is None]
        for arm, first, idx in plan_calls([jobs[i] for i in todo]):
            rows = [todo[k] for k in idx]
            for i, res in zip(
                rows, self._call(arm, first, rows, jobs, scenes, starts), strict=True
            ):
                out[i] = res
        for res, job in zip(out, jobs, strict=True):
            res.setdefault("timing", {})["queue_s"] = max(0.0, began - job["received"])
        return out

    def _call(self, arm, first, rows, jobs, scenes, starts) -> list[dict[str, Any]]:
        t0 = time.perf_counter()
        try:
            results = mj.solve_batch(
                self.robot,
                [scenes[i] for i in rows],
                [jobs[i]["target"] for i in rows],
                [starts[i] for i in rows],
                self.config,
                first,
                arm=arm,
                verbose=False,
            )
        except Exception as err:  # every job of the call gets this answer, none is lost
            log.exception("solve_batch failed")
            return [{"error": f"{type(err).__name__}: {err}", "status": 500} for _ in rows]
        self.calls += 1
        timing = {
            "solve_s": time.perf_counter() - t0,
            "batch_size": len(rows),
            "batch_id": f"{self.replica}-{self.calls}",
        }
        return [
            result_json(self.robot, res, seed=first + k, timing=dict(timing))
            for k, res in enumerate(results)
        ]

    def _scene(self, job: dict[str, Any]) -> mj.Scene:
        import ray

        sid = job["scene_id"]
        scene = self.scenes.get(sid)
        if scene is None:
            points = ray.get(job["points"][0])
            scene = mj.Scene.from_points(points, voxel_size=self.voxel)
            self.scenes.put(sid, scene, scene.nbytes)
        return scene


def dummy_scene(voxel: float) -> tuple[mj.Scene, np.ndarray]:
    """A table top in front of the origin and a target above it (the warm-up problem). The
    target is off the home base's x and y axes, so the field window around it and the start
    has the shape most problems get (one axis aligned with the start gives a narrower one)."""
    g = np.arange(-0.4, 0.4, voxel * 2)
    x, y = np.meshgrid(g, g)
    top = np.stack([x.ravel() + 1.0, y.ravel(), np.full(x.size, 0.7)], axis=1)
    return mj.Scene.from_points(top, voxel_size=voxel), np.array([0.9, 0.3, 0.8])


class _Lru:
    """A least-recently-used store bounded by the total of its entries' sizes (bytes)."""

    def __init__(self, limit: int):
        self.limit, self.used = limit, 0
        self.items: collections.OrderedDict[str, tuple[Any, int]] = collections.OrderedDict()

    def get(self, key: str) -> Any:
        if key not in self.items:
            return None
        self.items.move_to_end(key)
        return self.items[key][0]

    def put(self, key: str, value: Any, size: int) -> None:
        if key in self.items:
            self.used -= self.items.pop(key)[1]
        self.items[key] = (value, size)
        self.used += size
        while self.used > self.limit and len(self.items) > 1:
            self.used -= self.items.popitem(last=False)[1][1]


class Metrics:
    """Requests by status, batches (distinct ``solve_batch`` calls), batch sizes, latencies."""

    def __init__(self, window: int = 10_000):
        self.requests: collections.Counter[str] = collections.Counter()
        self.batches: dict[str, int] = {}
        self.latency: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=window
        )

    def record(self, status: int, seconds: float, result: dict | None = None) -> None:
        self.requests[str(status)] += 1
        timing = (result or {}).get("timing", {})
        if "batch_id" in timing:
            self.batches[timing["batch_id"]] = timing["batch_size"]
            if len(self.batches) > self.latency.maxlen:
                self.batches.pop(next(iter(self.batches)))
            self.latency.append((seconds, timing["queue_s"], timing["solve_s"]))

    def summary(self) -> dict[str, Any]:
        sizes = list(self.batches.values())
        lat = np.array(self.latency).reshape(-1, 3)

        def stats(col: int) -> dict[str, float]:
            if not len(lat):
                return {}
            p50, p95, p99 = np.percentile(lat[:, col], [50, 95, 99])
            return {"mean": float(lat[:, col].mean()), "p50": p50, "p95": p95, "p99": p99}

        return {
            "requests": dict(self.requests),
            "batches": len(sizes),
            "mean_batch_size": float(np.mean(sizes)) if sizes else 0.0,
            "max_batch_size": max(sizes, default=0),
            "latency_s": {"total": stats(0), "queue": stats(1), "solve": stats(2)},
        }

    def prometheus(self) -> str:
        s = self.summary()
        lines = [f'motojax_requests_total{{status="{k}"}} {v}' for k, v in s["requests"].items()]
        lines += [
            f"motojax_batches {s['batches']}",
            f"motojax_batch_size_mean {s['mean_batch_size']}",
        ]
        for kind, row in s["latency_s"].items():
            lines += [
                f'motojax_latency_seconds{{kind="{kind}",stat="{k}"}} {float(v)}'
                for k, v in row.items()
            ]
        return "\n".join(lines) + "\n"


def build_app(
    robot: str = "stretch",
    config: mj.SolverConfig | None = None,
    voxel: float = 0.02,
    max_batch: int = 64,
    batch_wait_ms: float = 20.0,
    max_queue: int = 1024,
    num_replicas: int = 1,
    num_gpus: float = 0,
    scene_cache_mb: int = 1024,
):
    """The Ray Serve application: ``Api`` (ingress) bound to ``num_replicas`` ``Solver``
    replicas (``num_gpus`` each; JAX preallocation limited to ``MEM_FRACTION`` on a GPU)."""
    from ray import serve

    env = {k: os.environ[k] for k in ("MOTOJAX_CACHE_DIR",) if k in os.environ}
    if num_gpus:
        env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = MEM_FRACTION
    solver = serve.deployment(
        Solver,
        name="Solver",
        num_replicas=num_replicas,
        max_ongoing_requests=2 * max_batch,
        max_queued_requests=max_queue,
        ray_actor_options={"num_cpus": 1, "num_gpus": num_gpus, "runtime_env": {"env_vars": env}},
    ).bind(robot, config or mj.SolverConfig(), voxel, max_batch, batch_wait_ms / 1000)
    api = serve.deployment(
        _api_class(),
        name="Api",
        max_ongoing_requests=max(1000, 4 * max_queue),
        ray_actor_options={"num_cpus": 0, "runtime_env": {"env_vars": {"JAX_PLATFORMS": "cpu"}}},
    )
    return api.bind(solver, voxel, scene_cache_mb << 20)


def _api_class():
    """The ingress deployment class with its FastAPI routes (fastapi imported only here)."""
    import ray
    from fastapi import FastAPI, Request
    from fastapi.responses import JSONResponse, PlainTextResponse
    from ray import serve
    from ray.exceptions import RayActorError
    from ray.serve.exceptions import BackPressureError

    app = FastAPI(title="motojax docking service")

    def error(status: int, message: str) -> JSONResponse:
        headers = {"Retry-After": str(RETRY_AFTER_S)} if status == 503 else None
        return JSONResponse({"error": message}, status_code=status, headers=headers)

    @serve.ingress(app)
    class Api:
        def __init__(self, solver, voxel: float, scene_cache_bytes: int):
            self.solver, self.voxel = solver, voxel
            self.scenes = _Lru(scene_cache_bytes)
            self.metrics = Metrics()
            self._info: asyncio.Future | None = None

        async def info(self) -> dict[str, Any]:
            # one call for the requests that arrive before the first answer: each call queues at
            # the solver like a job and would take a queue slot (and a 503) of its own
            if self._info is None:
                self._info = asyncio.ensure_future(self.solver.info.remote())
            try:
                return await asyncio.shield(self._info)
            except Exception:  # not a cancelled request: the shared call goes on for the others
                self._info = None  # a refused or lost call is asked again by the next request
                raise

        @app.post("/scenes")
        async def scenes(self, request: Request):
            body = await request.body()
            try:
                if request.headers.get("content-type", "").startswith("application/json"):
                    data = _json(body)
                    if not isinstance(data, dict) or "points" not in data:
                        raise InputError('points: missing; expected {"points": [[x, y, z], ...]}')
                    points = check_points(data["points"])
                    voxel = check_voxel(data.get("voxel_size"), self.voxel)
                else:
                    points = read_body(body)
                    voxel = check_voxel(request.query_params.get("voxel_size"), self.voxel)
            except InputError as err:
                return error(err.status, str(err))
            sid = scene_id(points, voxel)
            if self.scenes.get(sid) is None:  # the same cloud is stored once
                self.scenes.put(sid, [ray.put(points)], points.nbytes)
            return {"scene_id": sid, "points": int(points.shape[0]), "voxel_size": voxel}

        @app.post("/dock")
        async def dock(self, request: Request):
            received = time.time()
            t0 = time.perf_counter()
            status, out = await self._dock(await request.body(), received)
            self.metrics.record(status, time.perf_counter() - t0, out if status == 200 else None)
            return out if status == 200 else error(status, out["error"])

        async def _dock(self, body: bytes, received: float) -> tuple[int, dict]:
            try:
                job = check_dock(_json(body), await self.info())
                ref = self.scenes.get(job["scene_id"])
                if ref is None:
                    raise InputError(
                        f"scene_id: unknown or evicted scene {job['scene_id']!r}; upload it "
                        "with POST /scenes",
                        status=404,
                    )
                out = await self.solver.dock.remote({**job, "points": ref, "received": received})
            except InputError as err:
                return err.status, {"error": str(err)}
            except BackPressureError:
                return 503, {"error": "too many queued requests; retry later"}
            except RayActorError as err:  # the replica died with the job: say so, lose nothing
                log.warning("solver replica lost during a request: %s", err)
                return 503, {"error": "the solver replica stopped during this request; retry"}
            if "error" in out:
                return out["status"], out
            return 200, out

        @app.get("/healthz")
        async def healthz(self):
            state = await self.solver.ready.remote()
            return JSONResponse(state, status_code=200 if state["status"] == "ready" else 503)

        @app.get("/metrics")
        async def metrics(self, format: str = "json"):
            if format == "prometheus":
                return PlainTextResponse(self.metrics.prometheus())
            return self.metrics.summary()

    return Api


def _json(body: bytes) -> Any:
    try:
        return json.loads(body)
    except ValueError as err:
        raise InputError(f"body: not valid JSON ({err})") from None


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``motojax serve`` on ``subparsers`` (``run`` is its function)."""
    p = subparsers.add_parser(
        "serve",
        help="run the docking service (HTTP, batched on Ray Serve)",
        description="Serve docking over HTTP: POST /scenes, POST /dock, GET /healthz, "
        "GET /metrics. Concurrent requests are solved together in one batched call. Needs "
        "the serve extra: pip install 'motojax[serve]'.",
    )
    p.add_argument("--robot", choices=ROBOTS, default="stretch", help="built-in robot")
    p.add_argument("--host", default="127.0.0.1", help="HTTP host (default: %(default)s)")
    p.add_argument("--port", type=int, default=8000, help="HTTP port (default: %(default)s)")
    p.add_argument("--max-batch", type=int, default=64, help="most requests per batched solve")
    p.add_argument("--batch-wait-ms", type=float, default=20.0, help="wait to fill a batch")
    p.add_argument("--max-queue", type=int, default=1024, help="queued requests before 503")
    p.add_argument("--voxel", type=float, default=0.02, help="distance-field voxel (m)")
    p.add_argument("--replicas", type=int, help="solver replicas (default: one per GPU, else 1)")
    p.add_argument("--address", help="join a Ray cluster ('auto': the local one)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """``motojax serve``: start (or join) Ray, deploy, print the URL, serve until Ctrl-C."""
    for name in ("max_batch", "max_queue", "port"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.batch_wait_ms < 0 or not args.voxel > 0:
        raise ValueError(f"--batch-wait-ms >= 0 and --voxel > 0, got {args.batch_wait_ms}, "
                         f"{args.voxel}")  # fmt: skip
    try:
        import ray
        from ray import serve
    except ImportError as err:
        raise ImportError(
            f"{err}; install the service with: pip install 'motojax[serve]'"
        ) from None
    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False)
    gpus = int(ray.cluster_resources().get("GPU", 0))
    replicas = args.replicas or max(gpus, 1)
    app = build_app(
        args.robot,
        voxel=args.voxel,
        max_batch=args.max_batch,
        batch_wait_ms=args.batch_wait_ms,
        max_queue=args.max_queue,
        num_replicas=replicas,
        num_gpus=1 if gpus else 0,
    )
    url = f"http://{args.host}:{args.port}"
    try:
        serve.start(http_options={"host": args.host, "port": args.port})
        serve.run(app, name="motojax", route_prefix="/")
        print(f"motojax serve: {url} ({args.robot}, {replicas} solver replica(s))", flush=True)
        wait_ready(url, say=lambda s: print(f"motojax serve: {s}", flush=True))
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("motojax serve: stopping", flush=True)
    finally:
        serve.shutdown()
        ray.shutdown()
    return 0


def wait_ready(url: str, timeout: float = 3600.0, say=None) -> dict[str, Any]:
    """Poll ``url/healthz`` until it answers 200; its JSON. ``say(line)`` hears the progress."""
    return DockingClient(url, timeout=10).wait_ready(timeout, say)
