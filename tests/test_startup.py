"""The start-up caches of ``motojax._cache`` in one process: compiled programs (on a tiny
program, so nothing here waits for the solver to compile), distance fields and robots."""

import logging
import os
import subprocess
import sys
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import motojax as mj
from motojax import _cache, scene
from motojax import robot as robot_module
from motojax.solver import batching, build


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("MOTOJAX_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(_cache, "SAVE_PROGRAMS", True)  # these tests store tiny programs
    return tmp_path


class _Model:
    """Stands in for a Robot: the program's constants live in its attributes."""

    def __init__(self, scale: float):
        self.scale = np.array([scale, 2 * scale], dtype=np.float32)


@dataclass(frozen=True)
class _Settings:
    power: int


TRACES = []


@partial(jax.jit, static_argnums=(0, 1))
def _program(model, settings, x):
    TRACES.append(settings)  # runs only while JAX traces
    return jnp.sum((x * model.scale) ** settings.power, axis=-1)


def _args(n=3, dtype=np.float32):
    return (jnp.asarray(np.arange(2 * n, dtype=dtype).reshape(n, 2)),)


def _compile(model, settings, args):
    (compiled,) = _cache.compile_programs("tiny", [(_program, None)], model, settings, args)
    return compiled


def _load(model, settings, args):
    loaded = _cache.load_programs("tiny", model, settings, args)
    return None if loaded is None else loaded[0][0]


def test_a_stored_program_loads_untraced_for_equal_inputs(cache_dir):
    settings, args = _Settings(2), _args()
    compiled = _compile(_Model(1.5), settings, args)
    assert len(list((cache_dir / "programs").glob("tiny-*.bin"))) == 1
    traces = len(TRACES)
    twin = _Model(1.5)  # a new object with the same arrays: as in a new process
    (loaded,), how = _cache.load_programs("tiny", twin, settings, args)
    assert how == "loaded" and _cache.loaded_count(twin) == 1
    assert len(TRACES) == traces  # nothing was traced
    np.testing.assert_array_equal(loaded(*args), compiled(*args))
    assert _cache.load_programs("tiny", twin, settings, args)[1] == "memory"


@partial(jax.jit, static_argnums=(0, 1))
def _then(model, settings, x, y):  # a second program, of the first one's output
    return x[:, 0] * y + model.scale[1]


def test_a_chain_of_programs_is_one_entry_of_programs_lowered_in_turn(cache_dir):
    settings, args, model = _Settings(2), _args(), _Model(1.5)
    seen = []

    def outputs(lowered):  # the second program lowers at the first one's output shapes
        seen.append(len(lowered))
        return (jax.ShapeDtypeStruct(lowered[0].out_info.shape, lowered[0].out_info.dtype),)

    first, then = _cache.compile_programs(
        "chain", [(_program, None), (_then, outputs)], model, settings, args
    )
    assert seen == [1] and len(list((cache_dir / "programs").glob("chain-*.bin"))) == 1
    y = first(*args)
    expected = np.asarray(_then(model, settings, *args, _program(model, settings, *args)))
    np.testing.assert_allclose(np.asarray(then(*args, y)), expected)
    (a, b), how = _cache.load_programs("chain", _Model(1.5), settings, args)
    assert how == "loaded"
    np.testing.assert_array_equal(np.asarray(b(*args, a(*args))), np.asarray(then(*args, y)))


@pytest.mark.parametrize(
    "change",
    ["settings", "shape", "dtype", "model"],
)
def test_a_changed_input_does_not_load_the_stored_program(cache_dir, change):
    settings, args, model = _Settings(2), _args(), _Model(1.5)
    _compile(model, settings, args)
    if change == "settings":
        settings = _Settings(3)
    elif change == "shape":
        args = _args(n=4)
    elif change == "dtype":
        args = (args[0].astype(jnp.int32),)
    else:
        model = _Model(1.25)
    assert _load(model, settings, args) is None


@pytest.mark.parametrize("damage", ["garbage", "truncated", "other_inputs"])
def test_a_damaged_entry_is_ignored_with_a_warning(cache_dir, caplog, damage):
    settings, args = _Settings(2), _args()
    expected = np.asarray(_program(_Model(1.5), settings, *args))
    _compile(_Model(1.5), settings, args)
    (path,) = (cache_dir / "programs").glob("tiny-*.bin")
    if damage == "garbage":
        path.write_bytes(os.urandom(2000))
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:  # a valid entry of another program under this one's name
        _compile(_Model(1.5), _Settings(3), args)
        other = next(p for p in (cache_dir / "programs").glob("tiny-*.bin") if p != path)
        other.replace(path)
    with caplog.at_level(logging.WARNING, logger="motojax"):
        assert _load(_Model(1.5), settings, args) is None
    assert "ignoring cached program" in caplog.text
    again = _compile(_Model(1.5), settings, args)  # rewrites it
    np.testing.assert_array_equal(again(*args), expected)
    np.testing.assert_array_equal(_load(_Model(1.5), settings, args)(*args), expected)


def test_overlapping_compiles_restore_the_xla_cache_setting():
    name = "jax_persistent_cache_min_compile_time_secs"
    before = jax.config.values[name]
    first, second = _cache._no_xla_cache_writes(), _cache._no_xla_cache_writes()
    first.__enter__()
    second.__enter__()  # another thread's compile starts before the first ends
    first.__exit__(None, None, None)
    assert jax.config.values[name] == float("inf")  # the second is still compiling
    second.__exit__(None, None, None)
    assert jax.config.values[name] == before


def test_an_unfingerprintable_setting_compiles_without_the_disk(cache_dir):
    settings = _Settings(2)
    unhashable = (settings, lambda q: q)  # a user function: no stable fingerprint
    assert _cache.program_key("tiny", _Model(1.0), unhashable, _args()) is None
    assert _cache.program_key("tiny", _Model(1.0), settings, _args()) is not None


def test_the_docking_key_follows_static_settings_and_shapes(stretch):
    fridge = mj.scenes.generate("fridge", 0)
    coarse = mj.Scene.from_points(fridge.points, voxel_size=0.04)
    fine = mj.Scene.from_points(fridge.points, voxel_size=0.03)
    assert coarse.grid_shape != fine.grid_shape
    a = build.static_settings(stretch, mj.SolverConfig(max_steps=20), None)
    b = build.static_settings(stretch, mj.SolverConfig(max_steps=21), None)
    key = partial(_cache.program_key, batching.PROGRAM, stretch)
    assert key(a, (coarse.field,)) == key(a, (coarse.field,))
    assert key(a, (coarse.field,)) != key(b, (coarse.field,))
    assert key(a, (coarse.field,)) != key(a, (fine.field,))


# ---------------------------------------------------------------------- fields and robots


def test_a_built_field_is_reused_and_a_damaged_one_rebuilt(cache_dir, monkeypatch, caplog):
    monkeypatch.setattr(_cache, "_MIN_FIELD_SECONDS", 0.0)
    points = mj.scenes.generate("fridge", 0).points
    first = mj.Scene.from_points(points, voxel_size=0.04)
    (path,) = (cache_dir / "fields").glob("*.npy")
    build = scene._distance_grid
    monkeypatch.setattr(scene, "_distance_grid", pytest.fail)  # must come from the file
    again = mj.Scene.from_points(points, voxel_size=0.04)
    np.testing.assert_array_equal(again.field.values, first.field.values)
    path.write_bytes(path.read_bytes()[:1000])
    monkeypatch.setattr(scene, "_distance_grid", build)
    with caplog.at_level(logging.WARNING, logger="motojax"):
        rebuilt = mj.Scene.from_points(points, voxel_size=0.04)
    assert "ignoring cached field" in caplog.text
    np.testing.assert_array_equal(rebuilt.field.values, first.field.values)
    moved = mj.Scene.from_points(points + [0.01, 0.0, 0.0], voxel_size=0.04)
    assert len(list((cache_dir / "fields").glob("*.npy"))) == 2  # other points, other entry
    assert not np.array_equal(moved.field.values, first.field.values)


def test_a_cached_robot_matches_a_built_one(cache_dir, monkeypatch, stretch):
    first = _cache.cached_robot("stretch")
    monkeypatch.setattr(robot_module, "load_robot", pytest.fail)  # must come from the file
    again = _cache.cached_robot("stretch")
    assert _cache.robot_fingerprint(again) == _cache.robot_fingerprint(stretch)
    assert _cache.robot_fingerprint(first) == _cache.robot_fingerprint(stretch)
    q = stretch.home()[None]
    np.testing.assert_array_equal(again.query_points(q), stretch.query_points(q))


def test_the_robot_fingerprint_sees_its_query_points(stretch):
    fewer = mj.load_robot("stretch", num_query_points=64)
    assert _cache.robot_fingerprint(fewer) != _cache.robot_fingerprint(stretch)


OFF_SCRIPT = """
import jax, numpy as np
import motojax as mj
from motojax import _cache
from tests.test_startup import _Model, _Settings, _args, _compile
_cache._MIN_FIELD_SECONDS = 0.0
_cache.cached_robot("stretch")
mj.Scene.from_points(mj.scenes.generate("fridge", 0).points, voxel_size=0.04)
out = _compile(_Model(1.0), _Settings(2), _args())(*_args())
print(jax.config.jax_compilation_cache_dir, _cache.cache_root(), out.sum())
"""


def test_cache_dir_off_writes_nothing(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = dict(os.environ, MOTOJAX_CACHE_DIR="off", HOME=str(home), XDG_CACHE_HOME=str(home))
    env["MPLCONFIGDIR"] = str(tmp_path / "matplotlib")  # not motojax's to write
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [root, env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-c", OFF_SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[:2] == ["None", "None"]
    assert not any(home.rglob("*")), sorted(home.rglob("*"))
