"""``motojax serve``: the real service on loopback (Ray Serve), no mocks.

One module fixture starts Ray (2 CPUs, no dashboard) and the service with a small solver and
``max_batch=2``, so only the programs for 1 and 2 problems compile; the direct solves the
answers are compared with load those programs from the test cache. A second service (``tight``:
batches of one, a queue of two, a 1 MiB scene store) takes the overload, a killed replica and
the scene store's eviction.
"""

import collections
import contextlib
import importlib.util
import io
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from typing import Any

import numpy as np
import pytest

import motojax as mj
from motojax.solver import batch_bucket

# Ray is only looked up here, never imported: Ray and grpc loaded into the test process have
# been followed by XLA aborts in later compiles; the service runs in its own process (SERVER).
if importlib.util.find_spec("ray") is None:
    pytest.skip("needs ray[serve] (pip install -e '.[serve]')", allow_module_level=True)
from motojax import serve as service  # noqa: E402

SMALL_KWARGS = {"num_chains": 16, "proposals_per_chain": 32, "max_steps": 10, "trajectory_steps": 4}
SMALL = mj.SolverConfig(**SMALL_KWARGS)
MAX_BATCH = 2
VOXEL = 0.02


def table(x0: float, y0: float, height: float) -> np.ndarray:
    """(N, 3) float32 points of a 0.6 m square table top centred at (x0, y0)."""
    g = np.arange(-0.3, 0.3, 0.04)
    x, y = np.meshgrid(g, g)
    top = np.stack([x.ravel() + x0, y.ravel() + y0, np.full(x.size, height)], axis=1)
    return top.astype(np.float32)


SCENES = {"a": table(1.0, 0.0, 0.7), "b": table(0.0, 1.2, 0.6)}
# Off the start's axes in x and y, as the warm-up problem is: the field window around the target
# and the start then has the shape the service compiled.
TARGETS = {"a": [0.8, 0.2, 0.8], "b": [0.2, 1.0, 0.7]}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def post(url: str, body, content_type: str = "application/json") -> tuple[int, dict]:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": content_type})
    return _send(req)


def get(url: str) -> tuple[int, dict | str]:
    return _send(urllib.request.Request(url))


def _send(req) -> tuple[int, dict | str]:
    try:
        with urllib.request.urlopen(req, timeout=600) as r:
            status, text = r.status, r.read().decode()
    except urllib.error.HTTPError as err:
        status, text = err.code, err.read().decode()
    try:
        return status, json.loads(text)
    except ValueError:
        return status, text


# The service runs in a process of its own (its own session, so its Ray processes stop with
# it): a Ray instance started and shut down inside the test process takes pytest down with it.
# SIGUSR1 kills its Solver replicas (Serve then starts new ones): a replica that dies mid-batch.
SERVER = """
import json, signal, sys, time
import ray
from ray import serve
import motojax as mj
from motojax import serve as service
small, port, kwargs = json.loads(sys.argv[1]), int(sys.argv[2]), json.loads(sys.argv[3])
ray.init(num_cpus=2, include_dashboard=False)

def kill_solver(*_):
    for actor in ray.util.list_named_actors(all_namespaces=True):
        if actor["name"].startswith("SERVE_REPLICA::") and "#Solver#" in actor["name"]:
            ray.kill(ray.get_actor(actor["name"], namespace=actor["namespace"]))

signal.signal(signal.SIGUSR1, kill_solver)
serve.start(http_options={"host": "127.0.0.1", "port": port})
app = service.build_app("stretch", mj.SolverConfig(**small), **kwargs)
serve.run(app, name="motojax-test", route_prefix="/")
while True:
    time.sleep(1)
"""


@contextlib.contextmanager
def running_service(cache_dir, **kwargs):
    """The service (build_app's ``kwargs``) on a free loopback port: (its URL, its process)."""
    port = _free_port()
    env = dict(os.environ, MOTOJAX_CACHE_DIR=str(cache_dir))
    args = [json.dumps(SMALL_KWARGS), str(port), json.dumps({"voxel": VOXEL, **kwargs})]
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, *args], env=env, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        service.wait_ready(base, timeout=900)
        yield base, proc
    finally:
        for sig, wait in ((signal.SIGINT, 30), (signal.SIGKILL, 10)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(wait)
                break


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """One program cache for the module's services (the second loads what the first stored)."""
    return tmp_path_factory.mktemp("serve-cache")


@pytest.fixture(scope="module")
def url(cache_dir):
    with running_service(cache_dir, max_batch=MAX_BATCH, batch_wait_ms=300) as (base, _):
        yield base


@pytest.fixture(scope="module")
def scene_ids(url):
    return {k: post(f"{url}/scenes", {"points": p.tolist(), "voxel_size": VOXEL})[1]["scene_id"]
            for k, p in SCENES.items()}  # fmt: skip


def test_healthz_ready_after_every_bucket(url):
    status, state = get(f"{url}/healthz")
    assert status == 200 and state["status"] == "ready"
    assert state["compiled"] == [1, 2]


def test_same_cloud_same_id(url, scene_ids):
    points = SCENES["a"]
    status, again = post(f"{url}/scenes", {"points": points.tolist()})
    assert status == 200 and again == {
        "scene_id": scene_ids["a"],
        "points": len(points),
        "voxel_size": VOXEL,
    }
    buf = io.BytesIO()
    np.save(buf, points)
    status, binary = post(f"{url}/scenes", buf.getvalue(), "application/octet-stream")
    assert status == 200 and binary["scene_id"] == scene_ids["a"]
    assert scene_ids["a"] != scene_ids["b"]


def test_concurrent_docks_batch_and_match_direct_solves(url, scene_ids, stretch):
    """Four requests at once over two scenes become batches (> 1 problem); each answer is
    the answer of solve_batch for its own scene and seed in a batch of the same size."""
    jobs = [("a", 7), ("b", 8), ("a", None), ("b", None)]
    answers: list = [None] * len(jobs)

    def ask(i: int) -> None:
        name, seed = jobs[i]
        body = {"scene_id": scene_ids[name], "target": TARGETS[name]}
        answers[i] = post(f"{url}/dock", body | ({} if seed is None else {"seed": seed}))

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(status == 200 for status, _ in answers), answers
    seeds = [a["seed"] for _, a in answers]
    assert seeds[:2] == [7, 8]
    _, metrics = get(f"{url}/metrics")
    assert metrics["requests"]["200"] >= 4 and metrics["max_batch_size"] > 1
    for (name, _), (_, answer) in zip(jobs, answers, strict=True):
        size = batch_bucket(answer["timing"]["batch_size"])
        scene = mj.Scene.from_points(SCENES[name], voxel_size=VOXEL)
        direct = mj.solve_batch(
            stretch, [scene] * size, [TARGETS[name]] * size, None, SMALL, answer["seed"]
        )[0]
        np.testing.assert_allclose(answer["q"], direct.q, atol=1e-5)
        assert answer["feasible"] == direct.feasible


def test_answer_is_ros_shaped(url, scene_ids, stretch):
    status, out = post(f"{url}/dock", {"scene_id": scene_ids["a"], "target": TARGETS["a"]})
    assert status == 200
    x, y, yaw = out["q"][:3]
    assert out["base"] == pytest.approx({"x": x, "y": y, "yaw": yaw})
    pose = out["base_pose"]
    assert pose["header"]["frame_id"] == "map"
    assert pose["pose"]["position"] == pytest.approx({"x": x, "y": y, "z": 0.0})
    q = pose["pose"]["orientation"]
    assert math.atan2(2 * q["w"] * q["z"], 1 - 2 * q["z"] ** 2) == pytest.approx(yaw, abs=1e-6)
    assert out["arm"]["name"] == list(stretch.arm_joint_names)
    assert out["arm"]["position"] == pytest.approx(out["q"][3:])
    assert set(out["timing"]) >= {"queue_s", "solve_s", "batch_size"}


BAD_DOCKS = [
    ({"scene_id": "", "target": [0.8, 0.0, 0.8]}, 422, "scene_id: expected the id"),
    ({"target": [0.8, 0.0]}, 422, "target"),
    ({"target": [0.8, 0.0, "x"]}, 422, "target"),
    (
        {"target": [0.8, 0.0, 0.8], "seed": -1},
        422,
        "seed: expected an integer in [0, 2**31), got -1",
    ),
    ({"target": [0.8, 0.0, 0.8], "start": [0.0, 1.0]}, 422, "start"),
    ({"target": [0.8, 0.0, 0.8], "arm": "left"}, 422, "arm"),
    ({"target": [0.8, 0.0, 0.8], "speed": 1}, 422, "speed"),
    ({"scene_id": "0" * 32, "target": [0.8, 0.0, 0.8]}, 404, "scene_id"),
]


@pytest.mark.parametrize("body, status, words", BAD_DOCKS)
def test_bad_dock_requests_name_the_field(url, scene_ids, body, status, words):
    body = {"scene_id": scene_ids["a"], **body}
    got, out = post(f"{url}/dock", body)
    assert got == status and words in out["error"], out


def test_bad_scenes_name_the_field(url):
    cases = [
        ({"points": [[0.0, 1.0]]}, "points: expected shape (N, 3)"),
        ({"points": [[0.0, 1.0, 2.0]], "voxel_size": 0.05}, "voxel_size"),
        ({"cloud": []}, "points: missing"),
    ]
    for body, words in cases:
        status, out = post(f"{url}/scenes", body)
        assert status == 422 and words in out["error"], out
    status, out = post(f"{url}/scenes", b"not a cloud", "application/octet-stream")
    assert status == 422 and out["error"].startswith("body"), out
    status, out = post(f"{url}/dock", b"{not json")
    assert status == 422 and out["error"].startswith("body: not valid JSON"), out


def test_metrics_as_prometheus_text(url):
    status, text = get(f"{url}/metrics?format=prometheus")
    assert status == 200 and "motojax_batches" in text and "motojax_requests_total" in text


# ---------------------------------------------------------------------- the Python client


def test_client_round_trip_equals_direct_solve(url, scene_ids, stretch):
    client = mj.DockingClient(url, timeout=600)
    assert client.healthz()
    sid = client.upload(SCENES["b"])
    assert sid == scene_ids["b"] == client.upload(SCENES["b"], binary=False)
    answer = client.dock(sid, TARGETS["b"], seed=11)
    assert answer["seed"] == 11 and answer["timing"]["batch_size"] == 1
    scene = mj.Scene.from_points(SCENES["b"], voxel_size=VOXEL)
    problem = mj.DockingProblem(TARGETS["b"])
    direct = mj.solve(stretch, scene, problem, SMALL, seed=11, verbose=False)
    assert answer["feasible"] == direct.feasible and answer["reason"] == direct.reason
    base = [answer["base"][k] for k in ("x", "y", "yaw")]
    np.testing.assert_allclose(base, direct.base, atol=1e-4)


def test_client_raises_the_service_errors(url, scene_ids):
    client = mj.DockingClient(url, timeout=60)
    with pytest.raises(mj.DockingServiceError) as err:
        client.dock(scene_ids["a"], [0.8, 0.0, 0.8], arm="left")
    assert err.value.status == 422 and err.value.message.startswith("arm: expected one of")
    with pytest.raises(mj.DockingServiceError) as err:
        client.dock("0" * 32, TARGETS["a"])
    assert err.value.status == 404 and "scene_id" in err.value.message
    assert err.value.retry_after is None
    with pytest.raises(mj.DockingServiceError) as err:
        client.upload(np.zeros((4, 3)), voxel_size=0.05)
    assert err.value.status == 422 and "voxel_size" in err.value.message


def test_client_of_no_service():
    client = mj.DockingClient(f"http://127.0.0.1:{_free_port()}", timeout=5)
    assert not client.healthz()
    with pytest.raises(ConnectionError):
        client.dock("0" * 32, TARGETS["a"])
    with pytest.raises(TimeoutError):
        client.wait_ready(timeout=1.5)


# ---------------------------------------------------------------------- overload and failures

TIGHT_QUEUE = 2  # with batches of one: 2 requests at the replica (2 x max_batch) + 2 queued


@pytest.fixture(scope="module")
def tight(cache_dir):
    """A second service: batches of one, ``TIGHT_QUEUE`` queued requests, a 1 MiB scene store.
    (its URL, its process, the id of scene "a")."""
    kwargs = {"max_batch": 1, "batch_wait_ms": 10, "max_queue": TIGHT_QUEUE, "scene_cache_mb": 1}
    with running_service(cache_dir, **kwargs) as (base, proc):
        yield base, proc, mj.DockingClient(base).upload(SCENES["a"])


def _attempt(client: mj.DockingClient, sid: str) -> tuple[int, Any]:
    """One /dock of scene ``sid``: (200, answer) or (status, the DockingServiceError)."""
    try:
        return 200, client.dock(sid, TARGETS["a"])
    except mj.DockingServiceError as err:
        return err.status, err


def test_overload_answers_503_with_retry_after(tight):
    base, _, sid = tight
    client = mj.DockingClient(base, timeout=300)
    n = 6 * (TIGHT_QUEUE + 2)
    outcomes: list = [None] * n
    start = threading.Barrier(n)

    def ask(i: int) -> None:
        start.wait()
        outcomes[i] = _attempt(client, sid)

    threads = [threading.Thread(target=ask, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=330)
    assert not any(t.is_alive() for t in threads), "a request hung"
    statuses = [status for status, _ in outcomes]
    assert set(statuses) <= {200, 503} and 200 in statuses, statuses
    busy = [err for status, err in outcomes if status == 503]
    assert len(busy) >= n - 2 * (TIGHT_QUEUE + 2), statuses
    said = {(e.retry_after, e.message) for e in busy}
    assert all(e.retry_after == service.RETRY_AFTER_S and "queued" in e.message for e in busy), said


def test_killed_replica_loses_no_request(tight):
    """Three clients keep the replica busy; it is killed; every request gets an answer or an
    error (none hangs), the ones it held fail with 503, and a new replica serves."""
    base, proc, sid = tight
    client = mj.DockingClient(base, timeout=300)
    first = client.health()["replica"]
    outcomes: list = []
    stop = threading.Event()

    def load() -> None:
        while not stop.is_set():
            outcomes.append(_attempt(client, sid))
            if outcomes[-1][0] == 503:  # as a client should: wait before retrying
                time.sleep(0.1)

    def replicas() -> set[str]:
        return {a["timing"]["batch_id"].split("-")[0] for s, a in list(outcomes) if s == 200}

    threads = [threading.Thread(target=load, daemon=True) for _ in range(3)]
    for t in threads:
        t.start()
    _wait_for(lambda: replicas() == {first}, 300, "a first answer")
    os.kill(proc.pid, signal.SIGUSR1)
    _wait_for(lambda: len(replicas()) > 1, 600, "an answer of a new replica")
    stop.set()
    for t in threads:
        t.join(timeout=330)
    assert not any(t.is_alive() for t in threads), "a request hung"
    statuses = collections.Counter(status for status, _ in outcomes)
    assert set(statuses) <= {200, 500, 503}, statuses
    lost = [e for s, e in outcomes if s == 503 and "replica stopped" in e.message]
    assert lost and all(e.retry_after == service.RETRY_AFTER_S for e in lost), statuses
    assert client.wait_ready(60)["replica"] != first


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"no {what} after {timeout} s"
        time.sleep(0.05)


def test_scene_store_evicts_under_its_bound(tight):
    """Three clouds of 480 kB in a 1 MiB store: the first uploaded is evicted (404), the
    last is served."""
    base, _, _ = tight
    client = mj.DockingClient(base, timeout=300)
    rng = np.random.default_rng(0)
    walls = [rng.uniform([2.5, -1.0, 0.0], [3.0, 1.0, 2.0], (40_000, 3)) for _ in range(3)]
    ids = [client.upload(w) for w in walls]
    with pytest.raises(mj.DockingServiceError) as err:
        client.dock(ids[0], TARGETS["a"])
    assert err.value.status == 404 and "evicted" in err.value.message
    assert client.dock(ids[2], TARGETS["a"], seed=1)["seed"] == 1


@pytest.mark.slow  # starts its own service and runs 84 requests and two loops (minutes)
def test_serve_load_quick_writes_results(tmp_path):
    from benchmarks import serve_load

    record = serve_load.main(["--quick", "--out", str(tmp_path)])
    assert (tmp_path / f"serve_load-{record['backend']}.md").exists()
    summary = record["summary"]
    assert summary["errors"] == 0 and summary["loop_requests_per_s"] > 0
    for n in serve_load.CLIENTS:
        assert summary[f"ratio_{n}_clients_vs_loop"] > 0
        assert 1 <= summary[f"mean_batch_size_{n}_clients"] <= serve_load.QUICK["max_batch"]
    served = {r["clients"]: r["requests"] for r in record["rows"] if r["mode"] == "service"}
    assert served == serve_load.QUICK["requests"]


# ---------------------------------------------------------------------- pure helpers


def _job(seed, arm=None):
    return {"seed": seed, "arm": arm}


@pytest.mark.parametrize(
    "seeds, calls",
    [
        ([None, None, None], [(None, 0, [0, 1, 2])]),
        ([5, 3, 4], [(None, 3, [1, 2, 0])]),
        ([0, 0, 1], [(None, 0, [0, 2]), (None, 0, [1])]),
        ([9, None, 2], [(None, 2, [2, 1]), (None, 9, [0])]),
    ],
)
def test_plan_calls_gives_each_job_its_seed(seeds, calls):
    jobs = [_job(s) for s in seeds]
    assert service.plan_calls(jobs) == calls
    for _, first, idx in calls:
        for k, i in enumerate(idx):
            assert seeds[i] in (None, first + k)


def test_plan_calls_splits_arms():
    jobs = [_job(1, "left"), _job(2, "right"), _job(2, "left")]
    assert service.plan_calls(jobs) == [("left", 1, [0, 2]), ("right", 2, [1])]


def test_lru_evicts_least_recently_used():
    lru = service._Lru(limit=10)
    lru.put("a", 1, 4)
    lru.put("b", 2, 4)
    assert lru.get("a") == 1
    lru.put("c", 3, 4)
    assert lru.get("b") is None and lru.get("a") == 1 and lru.get("c") == 3
