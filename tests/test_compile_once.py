"""Compile once: the persistent cache across processes, shape buckets, many worlds per call."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import SMALL  # voxel 0.04: test_pipeline's program

import motojax as mj
from motojax import _cache, scenes, solver
from motojax.scene import bucket

QUICK = dict(  # JSON-ready: passed to a subprocess
    num_chains=8,
    proposals_per_chain=16,
    max_steps=12,
    trajectory_steps=4,
    waypoint_proposals=16,
)

SOLVE_SCRIPT = """
import json, logging, sys
import jax
jax.config.update("jax_log_compiles", True)  # JAX logs each function it traces and compiles
import motojax as mj
from motojax import _cache, scenes, solver
ps = scenes.generate("fridge", 0)
scene = mj.Scene.from_points(ps.points, voxel_size=0.04)
robot = mj.load_robot("stretch")
res = mj.solve(robot, scene, mj.DockingProblem(ps.targets[0]),
               mj.SolverConfig(**json.loads(sys.argv[1])), seed=0)
print(json.dumps({"compiled": solver.compile_count(robot), "loaded": _cache.loaded_count(robot),
                  "compile": res.stats["compile_seconds"], "q": res.q.tolist()}))
"""


def _solve_in_fresh_process(cache_dir):
    env = dict(os.environ, MOTOJAX_CACHE_DIR=str(cache_dir))
    out = subprocess.run(
        [sys.executable, "-c", SOLVE_SCRIPT, json.dumps(QUICK)],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def _traced(stderr: str, name: str) -> bool:
    return any("tracing" in line and name in line for line in stderr.splitlines())


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory):
    """The quick solve in a process with an empty cache, then in a second one."""
    cache = tmp_path_factory.mktemp("cache")
    cold, cold_log = _solve_in_fresh_process(cache)
    warm, warm_log = _solve_in_fresh_process(cache)
    return cache, (cold, cold_log), (warm, warm_log)


def test_second_process_loads_the_solver_untraced(two_processes):
    cache, (cold, cold_log), (warm, warm_log) = two_processes
    halves = ("search_many", "drive_many")  # the docking program's two halves: one entry
    assert (cold["compiled"], cold["loaded"]) == (1, 0)
    assert all(_traced(cold_log, name) for name in halves)
    assert len(list((cache / "programs").glob("docking-*.bin"))) == 1
    assert (warm["compiled"], warm["loaded"]) == (0, 1)
    assert not any(_traced(warm_log, name) for name in halves), warm_log
    assert not any(f"Compiling jit({name})" in warm_log for name in halves)
    assert warm["q"] == cold["q"]
    assert warm["compile"] < 0.25 * cold["compile"], (cold["compile"], warm["compile"])


@pytest.mark.slow  # a fresh compile in a subprocess: ~35 s
def test_corrupt_program_entry_falls_back_to_compiling(two_processes):
    cache, (cold, _), _ = two_processes
    (entry,) = (cache / "programs").glob("docking-*.bin")
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 3])
    fresh, log = _solve_in_fresh_process(cache)
    assert "ignoring cached program" in log
    assert (fresh["compiled"], fresh["loaded"]) == (1, 0)
    assert fresh["q"] == cold["q"]  # the same answer as the first compile, same seed
    again, _ = _solve_in_fresh_process(cache)  # the entry was rewritten
    assert (again["compiled"], again["loaded"]) == (0, 1) and again["q"] == cold["q"]


def test_cache_can_be_disabled(tmp_path):
    env = dict(os.environ, MOTOJAX_CACHE_DIR="off")
    code = (
        "import jax, motojax; print(motojax._cache.CACHE_DIR, jax.config.jax_compilation_cache_dir)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split()[0] == "None"


def test_grid_shapes_fall_in_buckets():
    assert [bucket(n) for n in (1, 16, 17, 250, 257, 300)] == [16, 16, 32, 256, 320, 320]
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0.0, 1.0, size=(2000, 3))
    a = mj.Scene.from_points(cloud, voxel_size=0.04, floor_height=None)
    b = mj.Scene.from_points(cloud * 1.1, voxel_size=0.04, floor_height=None)
    assert a.grid_shape == b.grid_shape == (48, 48, 48)  # nearby sizes share one program
    assert solver.batch_bucket(3) == 4 and solver.batch_bucket(5) == 8


@pytest.fixture(scope="module")
def worlds():
    out = []
    for fam in ("fridge", "shelf", "counter_wall"):
        ps = scenes.generate(fam, 2)
        out.append((mj.Scene.from_points(ps.points, voxel_size=0.04), ps.targets[0]))
    return out


@pytest.mark.slow  # compiles the many-worlds program: ~35 s
def test_many_worlds_match_one_by_one(stretch, worlds):
    config = mj.SolverConfig(**SMALL)
    scenes_, targets = zip(*worlds, strict=True)
    batch = mj.solve_batch(stretch, list(scenes_), np.array(targets), config=config, seed=5)
    count = solver.compile_count(stretch) + _cache.loaded_count(stretch)
    for i, (scene, target) in enumerate(worlds):
        alone = mj.solve_batch(stretch, [scene], [target], config=config, seed=5 + i)[0]
        np.testing.assert_allclose(batch[i].q, alone.q, atol=1e-4)
        assert batch[i].feasible == alone.feasible
    programs = solver.compile_count(stretch) + _cache.loaded_count(stretch)
    # the B=1 program, once (compiled, or loaded from the cache); on one CPU device the batch
    # itself ran its problems one by one on that program
    one_by_one = jax.default_backend() == "cpu" and jax.local_device_count() == 1
    assert programs == count + (0 if one_by_one else 1)
    with pytest.raises(ValueError, match="sequence of 3 Scenes"):
        mj.solve_batch(stretch, list(scenes_)[:2], np.array(targets), config=config)


def test_world_field_is_a_window_of_the_scene_field(stretch, worlds):
    """Many-worlds crops keep every voxel's value: inside the box they read as the scene's own
    field, and where the box leaves the scene's grid they read far; one shape for every target."""
    from motojax.kernels import field as field_lib

    config = mj.SolverConfig()
    scene, target = worlds[0]
    edge = np.asarray(scene.grid_bounds)[1] - [0.2, 0.2, 0.0]  # box mostly outside the grid
    crops = [solver.world_field(stretch, scene, t, config) for t in (target, edge)]
    assert crops[0].values.shape == crops[1].values.shape
    rng = np.random.default_rng(0)
    for crop in crops:
        low = np.asarray(crop.origin)
        high = low + (np.array(crop.values.shape) - 1) * float(crop.voxel_size)
        p = rng.uniform(low, high, (5000, 3))
        got = np.asarray(field_lib.sample(crop, p))
        np.testing.assert_allclose(got, np.asarray(scene.distance(p)), atol=1e-5)


def test_a_new_scene_does_not_compile_again(stretch):
    """The program's shapes follow the robot, the config and the voxel size, not the scene's
    extent: single solves in five scenes of different sizes share one program."""
    config = mj.SolverConfig(**SMALL)
    extents, before = set(), None
    for i, fam in enumerate(("kitchen", "fridge", "shelf", "counter_wall", "table_room")):
        ps = scenes.generate(fam, 10 + i)
        scene = mj.Scene.from_points(ps.points, voxel_size=0.04)
        extents.add(scene.grid_shape)
        mj.solve(stretch, scene, mj.DockingProblem(ps.targets[0]), config, seed=i)
        count = solver.compile_count(stretch) + _cache.loaded_count(stretch)
        before = count if before is None else before
        assert count == before, (fam, scene.grid_shape)
    assert len(extents) >= 3  # the scenes' own grids really differ


RELEASE = r"""
import os, sys, warnings
import jax, jax.numpy as jnp
import motojax as mj
from motojax.solver import batching

def maps():
    with open("/proc/self/maps") as f:
        return sum(1 for _ in f)

robot = mj.load_robot("stretch")
batching._COMPILED[robot] = {"a program": object()}
before = maps()
fns = [jax.jit(lambda x, k=k: jnp.sin(x * k) @ x + jnp.cumsum(x, 0)) for k in range(8)]
for f in fns:
    f(jnp.ones((32, 32))).block_until_ready()
held = maps()
limit = sys.argv[1]
with open(limit, "w") as f:
    f.write(str(10**9))
assert not batching.release_if_crowded(limit)  # far from the limit: nothing let go
assert batching._COMPILED[robot]
with open(limit, "w") as f:
    f.write(str(held))  # this process is at the limit
del fns, f
with warnings.catch_warnings(record=True) as seen:
    warnings.simplefilter("always")
    assert batching.release_if_crowded(limit)
assert "vm.max_map_count" in str(seen[0].message)
assert robot not in batching._COMPILED
print(before, held, maps())
"""


def test_fast_compile_passes_its_options_to_xla_and_still_docks(stretch, monkeypatch, caplog):
    """SolverConfig(fast_compile=True) compiles with build.FAST_COMPILE, which this XLA accepts
    (no fallback to its defaults is logged), and its answer passes the reference verdict
    (MuJoCo C kinematics, exact distances to the cloud) within the verdict's stated accuracy.
    It is the default on a CPU; fast_compile=False compiles with XLA's defaults."""
    from benchmarks import reference
    from motojax.solver import build

    seen = []
    compile_ = _cache._compile

    def spy(lowered, options):
        seen.append(options)
        return compile_(lowered, options)

    monkeypatch.setattr(_cache, "_compile", spy)
    voxel = 0.02
    ps = scenes.generate("fridge", 1)
    scene = mj.Scene.from_points(ps.points, voxel_size=voxel)
    config = mj.SolverConfig(**SMALL, fast_compile=True)
    with caplog.at_level("WARNING", logger="motojax"):
        res = mj.solve(stretch, scene, mj.DockingProblem(ps.targets[0]), config, seed=0)
    assert seen == [build.FAST_COMPILE] * 2  # the two halves of the docking program
    assert not [r for r in caplog.records if "XLA's defaults" in r.getMessage()]
    assert res.stats["program"] == "compiled"
    judge = reference.Judge(
        stretch,
        ps.points,
        ps.targets[0],
        min_clearance=config.min_clearance - voxel / 2 - 0.002,
        contact_radius=config.contact_radius,
    )
    assert res.feasible, res.reason
    assert judge(res.q)["feasible"], judge(res.q)["reason"]
    default = build.static_settings(stretch, mj.SolverConfig(**SMALL), None)
    assert build.compiler_options(default) == build.FAST_COMPILE  # the default on a CPU
    fusion = build.static_settings(stretch, mj.SolverConfig(**SMALL, fast_compile=False), None)
    assert build.compiler_options(fusion) is None


def test_gradients_default_to_differences_on_a_cpu_and_reverse_mode_elsewhere(stretch, monkeypatch):
    """SolverConfig(gradients=None), the default, compiles central differences on a CPU (the
    smaller program) and reverse-mode gradients on an accelerator; a value given wins."""
    from motojax.solver import build

    def static(**kw):
        return build.static_settings(stretch, mj.SolverConfig(**SMALL, **kw), None).gradients

    assert mj.SolverConfig().gradients is None
    assert (static(), static(gradients="reverse")) == ("differences", "reverse")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert (static(), static(gradients="differences")) == ("reverse", "differences")
    with pytest.raises(ValueError, match="gradients must be one of .*'forward'"):
        mj.SolverConfig(gradients="forward")


def test_a_gpu_records_loops_as_cuda_graphs_unless_xla_flags_say_otherwise(stretch, monkeypatch):
    """On a GPU the program compiles with XLA's default command types plus WHILE and
    CONDITIONAL, as one compile option that this XLA parses (its "+WHILE" form is refused
    there); a command-buffer setting in XLA_FLAGS is the user's and wins."""
    from motojax.solver import build

    static = build.static_settings(stretch, mj.SolverConfig(**SMALL), None)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
    options = build.compiler_options(static)
    assert {"FUSION", "CUBLAS", "WHILE", "CONDITIONAL"} <= set(
        options["xla_gpu_enable_command_buffer"].split(",")
    )
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_enable_command_buffer=")
    assert build.compiler_options(static) is None
    monkeypatch.undo()
    lowered = jax.jit(lambda x: 2.0 * x).lower(np.float32(1.5))
    assert float(lowered.compile(compiler_options=options)(np.float32(1.5))) == 3.0
    with pytest.raises(jax.errors.JaxRuntimeError, match="not a valid enum value"):
        lowered.compile(compiler_options={"xla_gpu_enable_command_buffer": "+WHILE"})


def test_an_option_this_xla_lacks_compiles_with_its_defaults(caplog):
    """An XLA without one of the options asked for compiles the program with its defaults and
    says so, instead of failing the solve."""
    lowered = jax.jit(lambda x: 2.0 * x).lower(np.float32(1.5))
    with caplog.at_level("WARNING", logger="motojax"):
        compiled = _cache._compile(lowered, {"xla_motojax_no_such_option": True})
    assert float(compiled(np.float32(1.5))) == 3.0
    assert any("xla_motojax_no_such_option" in r.getMessage() for r in caplog.records)


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="Linux /proc only")
def test_programs_are_let_go_near_the_memory_map_limit(tmp_path):
    """XLA:CPU programs hold memory maps; near vm.max_map_count they are released (a long
    process would otherwise segfault in its next compile), and the maps go back."""
    out = subprocess.run(
        [sys.executable, "-c", RELEASE, str(tmp_path / "limit")],
        capture_output=True,
        text=True,
        timeout=300,
        env=os.environ | {"MOTOJAX_CACHE_DIR": "off"},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    before, held, after = map(int, out.stdout.split())
    assert held > before + 100  # the compiled functions did hold maps
    assert after < held - 100  # and releasing them gave most back
