"""Determinism across processes, no recompilation, float64 mode, threads, impossible problems,
and every host-boundary error naming the argument and the value.

Compile budget: the in-process tests share the default program on test_solver's grid (so the
full suite compiles it once); three subprocesses (two float32, one float64) run the small
config and are started before that compile, so they overlap with it.
"""

import concurrent.futures
import dataclasses
import json
import logging
import os
import re
import subprocess
import sys
import textwrap
import threading
from typing import NamedTuple

import jax
import numpy as np
import pytest
from conftest import SMALL

import motojax as mj
from motojax import _cache, scenes, solver
from motojax.kernels.field import Field
from motojax.solver import batching
from motojax.solver.inputs import Answer

BOUNDS = np.array([[-2.6, -2.6, 0.0], [2.6, 2.6, 2.0]])  # test_solver's grid: one program
VOXEL = 0.02
SUBPROCESS_TIMEOUT = 560
BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"

# One small solve, run as its own process: argv = out.npz, config JSON, seed, reference.npz
# (an answer of another process whose q this process evaluates in its own precision, or "").
SCRIPT = textwrap.dedent(
    """
    import json, os, sys, time
    import jax
    import numpy as np
    import motojax as mj
    from motojax import scenes

    out, config, seed, reference = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3], sys.argv[4]
    robot = mj.load_robot("stretch")
    ps = scenes.generate("table_room", 0)
    bounds = [[-2.2, -2.2, 0.0], [2.2, 2.2, 2.0]]
    scene = mj.Scene.from_points(ps.points, voxel_size=0.05, bounds=bounds)
    problem = mj.DockingProblem(ps.targets[0])
    config = mj.SolverConfig(**config)
    result = {"x64": np.bool_(jax.config.jax_enable_x64)}
    try:
        res = mj.solve(robot, scene, problem, config, seed=int(seed))
        result.update(q=res.q, trajectory=res.trajectory, cost=np.float64(res.cost))
    except Exception as e:
        result["error"] = np.str_(f"{type(e).__name__}: {e}")
    if reference:
        deadline = time.time() + 480
        while not os.path.exists(reference) and time.time() < deadline:
            time.sleep(0.5)
        q = np.load(reference)["q"]
        result["reference_cost"] = np.float64(mj.evaluate(robot, scene, problem, q, config)[0])
    np.savez(out + ".part.npz", **result)
    os.replace(out + ".part.npz", out)
    """
)


class Process:
    """A running SCRIPT; ``result()`` waits for it and loads what it saved."""

    def __init__(self, out, seed=7, x64=False, reference=""):
        env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
        env["MOTOJAX_CACHE_DIR"] = "off"  # each process compiles for itself, none loads a cache
        if x64:
            env["JAX_ENABLE_X64"] = "1"
        args = [str(out), json.dumps(SMALL), str(seed), str(reference)]
        self.out, self.log = out, out.with_suffix(".log")
        with open(self.log, "w") as log:  # a file, not a pipe: a full pipe would block it
            self.popen = subprocess.Popen(
                [sys.executable, "-c", SCRIPT, *args], env=env, stdout=log, stderr=log
            )
        self._result = None

    def result(self) -> dict:
        if self._result is None:
            try:
                self.popen.wait(timeout=SUBPROCESS_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
            log = self.log.read_text()
            assert self.popen.returncode == 0 and self.out.exists(), log[-3000:]
            with np.load(self.out) as data:
                self._result = {k: data[k] for k in data.files}
        return self._result


@pytest.fixture(scope="module")
def processes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("processes")
    first = Process(tmp / "f32_a.npz")
    procs = {
        "f32_a": first,
        "f32_b": Process(tmp / "f32_b.npz"),
        "f64": Process(tmp / "f64.npz", x64=True, reference=first.out),
    }
    yield procs
    for p in procs.values():
        if p.popen.poll() is None:
            p.popen.kill()
            p.popen.wait()


def build(points):
    return mj.Scene.from_points(points, voxel_size=VOXEL, bounds=BOUNDS)


def solid_cube(center, edge=0.4, spacing=0.02):
    axis = np.arange(-edge / 2, edge / 2 + 1e-9, spacing)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid + center


CUBE_CENTER = np.array([0.8, -0.4, 0.6])


@pytest.fixture(scope="module")
def table():
    ps = scenes.generate("table_room", 1)
    return ps, build(ps.points)


@pytest.fixture(scope="module")
def cube_scene():
    return build(solid_cube(CUBE_CENTER))


@pytest.fixture(scope="module")
def default_program(stretch, processes, table):
    """The default docking program on the shared grid, compiled once (subprocesses started
    first, so they compile alongside)."""
    ps, scene = table
    res = mj.solve(stretch, scene, mj.DockingProblem(ps.targets[0]), mj.SolverConfig(), seed=0)
    assert solver.compile_count(stretch) + _cache.loaded_count(stretch) >= 1  # or from disk
    return res


def hexes(a) -> list[str]:
    return [float(x).hex() for x in np.ravel(np.asarray(a, np.float64))]


def assert_bit_identical(a, b, what=""):
    for key in ("q", "trajectory", "cost"):
        assert hexes(a[key]) == hexes(b[key]), (what, key)


def as_dict(res: mj.DockingResult) -> dict:
    return {"q": res.q, "trajectory": res.trajectory, "cost": res.cost}


# ---------------------------------------------------------------------- recompilation


class CompileCounter:
    """Backend compilations seen through ``jax.monitoring`` while active."""

    def __init__(self):
        self.count = 0

    def __call__(self, event, duration, **kwargs):
        if event == BACKEND_COMPILE:
            self.count += 1

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self)


def test_second_solve_of_the_same_shapes_does_not_recompile(
    stretch, default_program, table, cube_scene, caplog
):
    ps, scene = table
    assert cube_scene.grid_shape == scene.grid_shape  # same bounds and voxel: same shapes
    count = solver.compile_count(stretch)
    start = stretch.home()
    start[:4] = [-1.2, 0.8, 0.5, 0.4]
    changed = mj.SolverConfig(
        eps0=0.04,
        reach_tol=0.03,
        r_min=0.4,
        r_max=0.9,
        weights={"keypoint": 5.0, "collision": 20.0, "smoothness": 0.1, "margin": 2.0},
        max_base_step=0.1,
    )
    problem = mj.DockingProblem(CUBE_CENTER + [0.0, 0.0, 0.3], start=start)
    with CompileCounter() as counter, jax.log_compiles(True), caplog.at_level(logging.WARNING):
        res = mj.solve(stretch, cube_scene, problem, changed, seed=1)
        solve_compiles, solve_logs = counter.count, caplog.text
        jax.jit(lambda x: 3.0 * x + 1.0)(np.arange(7.0))  # the counters do see a compile
    assert counter.count > solve_compiles and "Compiling" in caplog.text
    assert solve_compiles == 0, solve_logs
    assert "Compiling" not in solve_logs and "XLA compilation" not in solve_logs
    assert solver.compile_count(stretch) == count
    assert res.stats["compile_seconds"] == 0.0
    assert not np.array_equal(res.q, default_program.q)
    np.testing.assert_allclose(res.trajectory[0], start, atol=1e-6)  # the new start was used


# ---------------------------------------------------------------------- threads


def test_four_threads_get_the_serial_answers(stretch, default_program, table):
    ps, scene = table
    targets = [*ps.targets, ps.targets[0] + [0.0, 0.0, 0.08]][:4]
    assert len(targets) == 4
    config = mj.SolverConfig()

    def one(target):
        return mj.solve(stretch, scene, mj.DockingProblem(target), config, seed=0)

    serial = [default_program] + [one(t) for t in targets[1:]]  # the first: the same call
    barrier = threading.Barrier(len(targets))

    def together(target):
        barrier.wait()  # all four enter solve at once
        return one(target)

    count = solver.compile_count(stretch)
    with concurrent.futures.ThreadPoolExecutor(len(targets)) as pool:
        threaded = list(pool.map(together, targets))
    assert solver.compile_count(stretch) == count
    for i, (s, t) in enumerate(zip(serial, threaded, strict=True)):
        assert_bit_identical(as_dict(s), as_dict(t), f"target {i}")
        assert s.feasible == t.feasible and s.reason == t.reason
    assert len({tuple(hexes(r.q)) for r in serial}) == 4  # four different problems


# ---------------------------------------------------------------------- impossible problems

IMPOSSIBLE = ["above_reach", "inside_solid_block", "enclosed_box", "dense_clutter"]
NEW_PROGRAMS: dict[str, int] = {}  # docking programs each impossible case compiled


@pytest.fixture(scope="module")
def impossible_scenes(cube_scene):
    out = {
        "above_reach": (cube_scene, np.array([-0.5, 0.5, 2.5]), "reach error"),
        "inside_solid_block": (cube_scene, CUBE_CENTER, ""),
    }
    for family in ("enclosed_box", "dense_clutter"):
        ps = scenes.generate(family, 0)
        out[family] = (build(ps.points), ps.targets[0], "")
    return out


@pytest.mark.parametrize("case", IMPOSSIBLE)
def test_impossible_problem_is_infeasible_with_a_reason_and_finite_numbers(
    case, stretch, default_program, impossible_scenes
):
    scene, target, expect = impossible_scenes[case]
    count = solver.compile_count(stretch)
    config = mj.SolverConfig()
    res = mj.solve(stretch, scene, mj.DockingProblem(target), config, seed=0)
    NEW_PROGRAMS[case] = solver.compile_count(stretch) - count
    assert res.feasible is False and res.reason and expect in res.reason, res.reason
    assert any(k in res.reason for k in ("reach error", "clearance", "radius"))
    if jax.default_backend() == "cpu":  # solved again with another seed (retries=None: 1)
        assert res.stats["attempts"] == 2
    numbers = [res.reach_error, res.clearance, res.radius, res.cost, *res.terms.values()]
    assert all(np.isfinite(v) for v in numbers), res
    for a in (res.q, res.trajectory, res.keypoint):
        assert np.all(np.isfinite(a))
    # the reported reach error is the real distance from the keypoint at q to the target
    kp = np.asarray(stretch.keypoints(res.q.astype(np.float32)))[0]
    assert res.reach_error == pytest.approx(np.linalg.norm(kp - target), abs=1e-4)
    if case == "inside_solid_block":  # reaching the centre means going through the block
        assert res.reach_error > config.reach_tol or res.clearance < config.min_clearance


def _answers(n, feasible, cost, evaluations):
    """Host answers of n problems with the given verdicts, costs and evaluation counts."""
    zeros = [np.zeros(n)] * (len(Answer._fields) - 1)
    return Answer(*zeros, chains=None)._replace(
        q=np.tile(np.asarray(cost, float)[:, None], (1, 3)),
        feasible=np.asarray(feasible),
        cost=np.asarray(cost, float),
        evaluations=np.asarray(evaluations),
    )


class _Rows(NamedTuple):  # a stand-in batch of problems: each row knows which problem it is
    row: np.ndarray


def test_a_retry_replaces_only_infeasible_answers_by_their_best_feasible_copy():
    """``batching.retry`` on a stand-in program whose verdict and cost follow the seed: every
    row of the retry run is a copy of an infeasible problem with its own seed, the feasible
    copy of lowest cost replaces the infeasible answer, feasible answers stay as they were."""
    seen = []

    def program(seeds, fld, batch):
        seeds = np.asarray(seeds)
        seen.append((seeds.copy(), np.asarray(batch.row).copy()))
        cost = (seeds % 1000) / 1000.0
        return _answers(len(seeds), seeds % 3 == 0, cost, np.full(len(seeds), 10))

    size, bad = 8, np.array([1, 2])
    out = _answers(4, [True, False, False, True], [0.5, 9.0, 9.0, 0.5], [100] * 4)
    shared = Field(np.zeros((2, 2, 2), np.float32), np.zeros(3, np.float32), 0.1, 1.0)
    given = np.array([11, 12, 13, 14], np.uint32)

    def retry():
        def inputs(idx, seeds):  # the stand-in program's inputs: seeds and which problem
            return seeds, shared, _Rows(np.asarray(idx))

        return batching.retry(program, out, bad, given, 0, inputs, size)

    new = retry()
    seeds, picked = seen[0]
    np.testing.assert_array_equal(picked, [1, 2] * 4)  # rows copy the infeasible problems
    assert len(set(seeds.tolist())) == size  # each copy its own seed
    for i in (0, 3):  # feasible answers untouched
        assert new.feasible[i] and new.cost[i] == 0.5 and new.evaluations[i] == 100
    for i in (1, 2):
        costs = [
            (s % 1000) / 1000.0 for s, r in zip(seeds, picked, strict=True) if r == i and s % 3 == 0
        ]
        assert new.feasible[i] == bool(costs)
        if costs:  # every field of the answer comes from that copy
            assert new.cost[i] == min(costs) and new.q[i, 0] == min(costs)
        assert new.evaluations[i] == 100 + 10 * 4  # the copies' evaluations are counted
    assert any(new.feasible[1:3]) and not all(out.feasible[1:3])
    np.testing.assert_array_equal(retry().cost, new.cost)  # same seeds, same answer
    np.testing.assert_array_equal(seen[1][0], seeds)


@pytest.mark.slow  # a batch program and a retry round: ~85 s (the retry has a unit test)
def test_a_batch_solves_its_infeasible_problem_again_alone(stretch, default_program, table):
    """On a CPU (one problem a pass) a batch's infeasible answer is solved again on the
    single-problem program with another seed; its feasible answers are not touched."""
    if jax.default_backend() != "cpu":
        pytest.skip("the single-problem retry is the CPU's (one problem a pass)")
    ps, scene = table
    targets = [ps.targets[0], np.array([-0.5, 0.5, 2.6])]  # the second is out of reach
    config = mj.SolverConfig()
    once = mj.solve_batch(stretch, scene, targets, config=dataclasses.replace(config, retries=0))
    again = mj.solve_batch(stretch, scene, targets, config=config)  # + the single program
    count = solver.compile_count(stretch)
    twice = mj.solve_batch(stretch, scene, targets, config=config)
    assert solver.compile_count(stretch) == count  # retries compile nothing more
    for a, b in zip(again, twice, strict=True):  # same seeds, same answers
        np.testing.assert_array_equal(a.q, b.q)
    assert [r.feasible for r in again] == [True, False]
    assert [r.stats["attempts"] for r in again] == [1, 2]
    assert [r.stats["attempts"] for r in once] == [1, 1]
    np.testing.assert_array_equal(again[0].q, once[0].q)
    assert again[1].stats["evaluations"] > once[1].stats["evaluations"]  # both runs counted
    assert "reach error" in again[1].reason


def test_impossible_problems_share_one_compiled_program(stretch):
    if set(NEW_PROGRAMS) != set(IMPOSSIBLE):
        pytest.skip("needs the four impossible-problem solves of this module first")
    assert NEW_PROGRAMS == dict.fromkeys(IMPOSSIBLE, 0)


# ---------------------------------------------------------------------- host boundary


@pytest.fixture(scope="module")
def tiny_scene():
    pts = np.random.default_rng(0).uniform([-0.5, -0.5, 0.1], [0.5, 0.5, 1.0], (300, 3))
    return mj.Scene.from_points(pts, voxel_size=0.1)


ARM_XML = """
<mujoco model="arm">
  <worldbody>
    <body name="chassis">
      <freejoint name="root"/>
      <geom type="box" size="0.2 0.2 0.05"/>
      <body name="link" pos="0 0 0.1">
        <joint name="elbow" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <site name="tip" pos="0.3 0 0"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
NO_BASE_XML = (
    "<mujoco><worldbody><body><joint name='j'/><geom size='.1'/></body></worldbody></mujoco>"
)


def _cloud(n=300):
    return np.random.default_rng(1).uniform([-0.5, -0.5, 0.1], [0.5, 0.5, 1.0], (n, 3))


def _partly_nan():
    p = _cloud()
    p[[4, 9], [0, 2]] = [np.nan, np.inf]
    return p


def _file(name, content):
    def make(tmp_path):
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        return path

    return make


def _start(stretch, changes):
    """The home configuration with ``changes`` {index: value} applied."""
    s = stretch.home()
    for i, v in changes.items():
        s[i] = v
    return s


# (category, call(ctx) -> None, expected exception or "log", substrings the message must hold)
# ctx: {"stretch", "scene", "tmp_path"}. Each category of issue 7 appears once.
BOUNDARY = [
    ("points: wrong shape", lambda c: mj.Scene.from_points(np.zeros((5, 2))), ValueError,
     ["points", "(5, 2)"]),
    ("points: empty", lambda c: mj.Scene.from_points(np.zeros((0, 3))), ValueError,
     ["points", "(0, 3)"]),
    ("points: all non-finite", lambda c: mj.Scene.from_points(np.full((4, 3), np.nan)),
     ValueError, ["points", "all 4 rows", "NaN"]),
    ("points: partly non-finite (cleaned, logged)",
     lambda c: mj.Scene.from_points(_partly_nan(), voxel_size=0.1), "log",
     ["points", "dropped 2 of 300 rows"]),
    ("voxel_size <= 0", lambda c: mj.Scene.from_points(_cloud(), voxel_size=-0.02), ValueError,
     ["voxel_size", "-0.02"]),
    ("voxel_size nan", lambda c: mj.Scene.from_points(_cloud(), voxel_size=float("nan")),
     ValueError, ["voxel_size", "nan"]),
    ("grid too large", lambda c: mj.Scene.from_points(_cloud(), voxel_size=0.01,
                                                      max_voxels=100_000),
     ValueError, ["voxel_size=0.01", "max_voxels=100,000", " MB", "voxel_size>=", "crop"]),
    ("file: missing", lambda c: mj.Scene.from_file(_file("missing.ply", None)(c["tmp_path"])),
     ValueError, ["missing.ply", "no such file"]),
    ("file: empty", lambda c: mj.Scene.from_file(_file("empty.xyz", b"")(c["tmp_path"])),
     ValueError, ["empty.xyz", "empty"]),
    ("file: corrupt", lambda c: mj.Scene.from_file(_file("bad.npy", b"junk")(c["tmp_path"])),
     ValueError, ["bad.npy", "could not read"]),
    ("file: unknown extension",
     lambda c: mj.Scene.from_file(_file("cloud.las", b"x")(c["tmp_path"])), ValueError,
     ["cloud.las", "'.las'", ".ply"]),
    ("robot: unknown built-in", lambda c: mj.load_robot("walle"), ValueError,
     ["'walle'", "'dual_piper'", "'stretch'"]),
    ("robot: broken MJCF", lambda c: mj.Robot.from_mjcf("<mujoco><worldbody><body"),
     ValueError, ["mjcf", "MuJoCo", "XML", "body"]),
    ("robot: no base joints", lambda c: mj.Robot.from_mjcf(NO_BASE_XML, keypoint_sites=["s"]),
     ValueError, ["base joints", "'base_x'", "freejoint", "['j']"]),
    ("robot: ball joint", lambda c: mj.Robot.from_mjcf(
        ARM_XML.replace('type="hinge" axis="0 1 0" range="-2 2"', 'type="ball"'),
        keypoint_sites=["tip"]), NotImplementedError, ["'elbow'", "mjJNT_BALL"]),
    ("robot: keypoint site not found",
     lambda c: mj.Robot.from_mjcf(ARM_XML, keypoint_sites=["nope"]), ValueError,
     ["keypoint_sites", "'nope'", "'tip'"]),
    ("robot: arm joint not found",
     lambda c: mj.Robot.from_mjcf(ARM_XML, arm_joints=["knee"], keypoint_sites=["tip"]),
     ValueError, ["arm_joints", "'knee'", "'elbow'"]),
    ("robot: margin out of order",
     lambda c: mj.Robot.from_mjcf(ARM_XML, keypoint_sites=["tip"], margin=(1.0, 0.5)),
     ValueError, ["margin", "(1.0, 0.5)"]),
    ("target: not finite", lambda c: mj.DockingProblem((1.0, np.nan, 2.0)), ValueError,
     ["target", "nan"]),
    ("target: not 3 numbers", lambda c: mj.DockingProblem((1.0, 2.0)), ValueError,
     ["target", "(1.0, 2.0)"]),
    ("arm_offset: not 3 numbers", lambda c: mj.DockingProblem((0, 0, 1), arm_offset=(1, 2)),
     ValueError, ["arm_offset", "(1, 2)"]),
    ("problem start: not finite",
     lambda c: mj.DockingProblem((0, 0, 1), start=[0, 0, 0, np.nan, 0, 0]), ValueError,
     ["start", "nan"]),
    ("start: wrong length",
     lambda c: mj.solve(c["stretch"], c["scene"], mj.DockingProblem((0, 0, 1), start=np.zeros(4))),
     ValueError, ["start", "6", "(4,)"]),
    ("start: outside joint limits",
     lambda c: mj.solve(c["stretch"], c["scene"],
                        mj.DockingProblem((0, 0, 1), start=_start(c["stretch"], {3: 2.0}))),
     ValueError, ["start", "'joint_lift'", "= 2", "[0, 1.1]"]),
    pytest.param("starts: NaN in a batch start",
                 lambda c: mj.solve_batch(c["stretch"], c["scene"], [[0, 0, 1]],
                                          starts=[_start(c["stretch"], {4: np.nan})]),
                 ValueError, ["start", "nan"]),
    ("starts: one per target",
     lambda c: mj.solve_batch(c["stretch"], c["scene"], [[0, 0, 1]],
                              starts=[c["stretch"].home()] * 2),
     ValueError, ["starts", "1 rows", "got 2"]),
    ("targets: wrong shape", lambda c: mj.solve_batch(c["stretch"], c["scene"], np.zeros((2, 2))),
     ValueError, ["targets", "(B, 3)", "(2, 2)"]),
    ("targets: empty", lambda c: mj.solve_batch(c["stretch"], c["scene"], np.zeros((0, 3))),
     ValueError, ["targets", "(0, 3)"]),
    ("targets: a non-finite row",
     lambda c: mj.solve_batch(c["stretch"], c["scene"], [[0, 0, 1], [0, np.inf, 1]]),
     ValueError, ["targets", "finite", "[1]"]),
    ("weights: negative", lambda c: mj.SolverConfig(weights={"keypoint": -1.0}), ValueError,
     ["weights['keypoint']", "-1.0"]),
    ("weights: unknown term", lambda c: mj.SolverConfig(weights={"speed": 1.0}), ValueError,
     ["weights", "'speed'", "'keypoint'"]),
    pytest.param("weights: not a mapping", lambda c: mj.SolverConfig(weights=5), ValueError,
                 ["weights", "5"]),
    ("r_min > r_max", lambda c: mj.SolverConfig(r_min=0.9, r_max=0.5), ValueError,
     ["r_min=0.9", "r_max=0.5"]),
    ("r_min above the robot's own r_max",
     lambda c: mj.solve(c["stretch"], c["scene"], mj.DockingProblem((0, 0, 1)),
                        mj.SolverConfig(r_min=1.5)),
     ValueError, ["r_min=1.5", "r_max=1.0"]),
    ("config: count not an int", lambda c: mj.SolverConfig(max_steps=10.0), ValueError,
     ["max_steps", "10.0"]),
    ("config: local_chains > num_chains",
     lambda c: mj.SolverConfig(anneal=mj.AnnealConfig(num_chains=4, local_chains=8)), ValueError,
     ["local_chains", "(4)", "8"]),
    ("evaluate: q wrong shape",
     lambda c: mj.evaluate(c["stretch"], c["scene"], mj.DockingProblem((0, 0, 1)), np.zeros(4)),
     ValueError, ["q", "(..., 6)", "(4,)"]),
    ("vote: tau <= 0", lambda c: mj.keypoints.vote(np.zeros((3, 3)), np.zeros((5, 3)), -0.1),
     ValueError, ["tau", "-0.1"]),
    ("vote: no scene points",
     lambda c: mj.keypoints.vote(np.zeros((3, 3)), np.zeros((0, 3)), 0.1), ValueError,
     ["points", "non-empty"]),
]  # fmt: skip


@pytest.mark.parametrize(
    "category, call, error, needles",
    BOUNDARY,
    ids=[(r.values[0] if hasattr(r, "values") else r[0]) for r in BOUNDARY],
)
def test_every_boundary_error_names_the_value(
    category, call, error, needles, stretch, tiny_scene, tmp_path, caplog
):
    ctx = {"stretch": stretch, "scene": tiny_scene, "tmp_path": tmp_path}
    count = solver.compile_count(stretch)
    if error == "log":
        with caplog.at_level(logging.WARNING, logger="motojax"):
            call(ctx)
        message = caplog.text
    else:
        with pytest.raises(error) as info:
            call(ctx)
        assert type(info.value) is error, info.value  # not a subclass that slipped through
        message = str(info.value)
    missing = [n for n in needles if n not in message]
    assert not missing, (category, missing, message)
    assert solver.compile_count(stretch) == count  # rejected before anything compiled


def test_any_int_seed_solves_or_is_rejected_by_name(stretch, default_program, table):
    ps, scene = table
    problem = mj.DockingProblem(ps.targets[0])
    for seed in (-1, 2**40):
        try:
            a = mj.solve(stretch, scene, problem, mj.SolverConfig(), seed=seed)
        except ValueError as e:
            assert "seed" in str(e) and str(seed) in str(e)
            continue
        b = mj.solve(stretch, scene, problem, mj.SolverConfig(), seed=seed)
        assert_bit_identical(as_dict(a), as_dict(b), f"seed {seed}")


def test_partly_non_finite_points_are_dropped_exactly(caplog):
    p = _partly_nan()
    with caplog.at_level(logging.WARNING, logger="motojax"):
        scene = mj.Scene.from_points(p, voxel_size=0.1)
    keep = np.isfinite(p).all(axis=1)
    np.testing.assert_array_equal(scene.points, p[keep].astype(np.float32))
    assert caplog.text.count("dropped") == 1


def test_grid_too_large_suggests_only_a_voxel_size_that_fits():
    pts = _cloud()
    with pytest.raises(ValueError) as info:
        mj.Scene.from_points(pts, voxel_size=0.05, max_voxels=1000)
    msg = str(info.value)
    assert "max_voxels=1,000" in msg
    fit = re.search(r"voxel_size>=([0-9.e+]+)", msg)
    if fit:  # a suggested voxel size must give a grid within max_voxels
        scene = mj.Scene.from_points(pts, voxel_size=float(fit.group(1)), max_voxels=1000)
        assert np.prod(scene.grid_shape) <= 1000


# ---------------------------------------------------------------------- across processes


def test_same_seed_is_bit_identical_across_processes(processes):
    a, b = processes["f32_a"].result(), processes["f32_b"].result()
    assert "error" not in a and "error" not in b, (a.get("error"), b.get("error"))
    assert not a["x64"] and not b["x64"]
    assert_bit_identical(a, b, "two processes, seed 7")


def test_float64_evaluates_the_float32_answer_to_the_same_cost(processes):
    f32, f64 = processes["f32_a"].result(), processes["f64"].result()
    assert f64["x64"]  # the subprocess really ran with JAX_ENABLE_X64=1
    assert abs(float(f64["reference_cost"]) - float(f32["cost"])) <= 1e-4


def test_float64_solve_docks_where_float32_does(processes):
    f32, f64 = processes["f32_a"].result(), processes["f64"].result()
    assert "error" not in f64, str(f64.get("error"))[:500]
    if np.linalg.norm(f64["q"][:2] - f32["q"][:2]) > 1e-3:
        # a stochastic optimiser may land elsewhere; then the objective must still agree
        assert abs(float(f64["reference_cost"]) - float(f32["cost"])) <= 1e-4


def test_a_batch_too_large_for_the_device_is_refused_clearly():
    """The memory check before a run: the program's own memory analysis against the device's
    limit, with the number of problems that would fit (GPU memory is not simulated here)."""
    from types import SimpleNamespace

    need = SimpleNamespace(
        temp_size_in_bytes=3 << 30, argument_size_in_bytes=1 << 30, output_size_in_bytes=0
    )
    fn = SimpleNamespace(memory_analysis=lambda: need)
    with pytest.raises(MemoryError, match=r"1024 problems needs 4\.0 GiB.*at most about 512"):
        batching.check_memory(fn, 1024, {"bytes_limit": 2 << 30, "bytes_in_use": 0})
    batching.check_memory(fn, 1024, {"bytes_limit": 8 << 30, "bytes_in_use": 0})  # fits
    batching.check_memory(fn, 1024, {})  # no limit reported (the CPU): nothing to check
    # what solve_batch reads to shrink its default passes: about how many fit, need, limit
    assert batching.fitting(fn, 1024, {"bytes_limit": 2 << 30, "bytes_in_use": 0}) == (
        512,
        4.0,
        2.0,
    )
    assert batching.fitting(fn, 1024, {"bytes_limit": 8 << 30, "bytes_in_use": 4 << 30}) is None

    class Program:  # a compiled program stands in: XLA is asked for its memory once
        asked = 0

        def memory_analysis(self):
            Program.asked += 1
            return need

    program = Program()
    for _ in range(3):
        assert batching.fitting(program, 1024, {"bytes_limit": 2 << 30})[0] == 512
    assert Program.asked == 1


def test_the_docking_program_needs_the_memory_of_its_larger_half():
    """The memory check of the two-program solver asks for its larger half (the search's
    answers are the drive's arguments), outputs counted; none is known if either half has none."""
    from types import SimpleNamespace

    def half(temp, args, out):
        mem = SimpleNamespace(
            temp_size_in_bytes=temp, argument_size_in_bytes=args, output_size_in_bytes=out
        )
        return SimpleNamespace(memory_analysis=lambda: mem)

    search, drive = half(3 << 30, 0, 0), half(2 << 30, 1 << 30, 1 << 30)  # 3 GiB and 4 GiB
    program = batching.Program(search, drive)
    assert batching.fitting(program, 1024, {"bytes_limit": 2 << 30, "bytes_in_use": 0}) == (
        512,
        4.0,
        2.0,
    )
    blind = batching.Program(search, SimpleNamespace(memory_analysis=lambda: None))
    assert blind.memory_analysis() is None
