"""motojax's on-disk caches, on by default: what lets a new process start in seconds.

Folders under the cache directory (``$XDG_CACHE_HOME/motojax``, else ``~/.cache/motojax``;
``MOTOJAX_CACHE_DIR`` moves it, ``off``/``0``/empty disables all of them):

- ``jax/``: JAX's persistent XLA compilation cache (a cache folder the user set in JAX is kept).
- ``programs/``: whole compiled docking programs. JAX's own cache still traces and lowers a
  program to find its key (seconds for the solver); a program stored here is found from a key
  of everything that fixes it (the motojax sources, library versions, devices and CPU, the
  robot's model arrays, the static settings, the argument shapes) and loaded without tracing.
- ``fields/``: scene distance fields, keyed by the points and the grid they were built on.
- ``robots/``: built-in robots as built by ``load_robot`` (used by the command line).

An entry that cannot be read or does not match is ignored with a logged warning (the caller
compiles or builds instead). Entries are read with pickle: like JAX's own cache, only point the
cache at a folder you trust.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import pickle
import platform
import sys
import threading
import time
import weakref
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import cache
from pathlib import Path
from typing import Any

import jax
import numpy as np

log = logging.getLogger("motojax")

_OFF = {"", "0", "off", "false", "no"}
_FORMAT = b"motojax-program-1\n"
_MAX_PROGRAM_BYTES = 1 << 30  # newest entries kept (a kitchen-sized program is ~2 MB)
_MAX_ROBOTS = 32
_MAX_FIELD_BYTES = 1 << 30
_MIN_FIELD_SECONDS = 0.5  # faster builds are not worth a file


# ---------------------------------------------------------------------- folders


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/motojax`` (``~/.cache/motojax`` when XDG_CACHE_HOME is unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "motojax"


def cache_root() -> Path | None:
    """The motojax cache folder from ``MOTOJAX_CACHE_DIR`` (None when it disables caching)."""
    setting = os.environ.get("MOTOJAX_CACHE_DIR")
    if setting is not None and setting.strip().lower() in _OFF:
        return None
    return Path(setting) if setting else default_cache_dir()


def _folder(name: str) -> Path | None:
    """``<root>/<name>``, created; None when caching is off or the folder cannot be made."""
    root = cache_root()
    if root is None:
        return None
    path = root / name
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # a read-only home must not stop the solver
        log.warning("cache disabled: cannot create %s (%s)", path, err)
        return None
    return path


def enable_persistent_cache() -> str | None:
    """Point JAX's compilation cache at ``<root>/jax``; returns it (None when disabled)."""
    if cache_root() is None:
        return None
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = _folder("jax")
    if path is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return str(path)


CACHE_DIR = enable_persistent_cache()


# ---------------------------------------------------------------------- fingerprints


class Uncacheable(TypeError):
    """A value with no stable fingerprint (a user function, an unknown object)."""


def digest(*parts: Any) -> str:
    """A hex SHA-256 of values: arrays by dtype, shape and bytes, containers recursively."""
    h = hashlib.sha256()
    for part in parts:
        _feed(h, part)
    return h.hexdigest()


def _feed(h, value: Any) -> None:
    if value is None or isinstance(value, bool | int | float | complex | str | bytes):
        h.update(f"{type(value).__name__}:{value!r};".encode())
    elif isinstance(value, np.ndarray | np.generic | jax.Array):
        a = np.ascontiguousarray(np.asarray(value))
        h.update(f"array:{a.dtype.str}{a.shape};".encode())
        h.update(a.tobytes())
    elif isinstance(value, tuple | list):
        h.update(f"{type(value).__qualname__}[{len(value)}](".encode())
        for item in value:
            _feed(h, item)
        h.update(b")")
    elif isinstance(value, dict):
        h.update(f"dict[{len(value)}](".encode())
        for k in sorted(value, key=repr):
            _feed(h, k)
            _feed(h, value[k])
        h.update(b")")
    elif type(value).__name__ == "MjModel":
        _feed(h, _mjmodel_bytes(value))
    elif hasattr(value, "__dataclass_fields__"):
        h.update(f"{type(value).__module__}.{type(value).__qualname__}(".encode())
        for name in value.__dataclass_fields__:
            _feed(h, name)
            _feed(h, getattr(value, name))
        h.update(b")")
    else:
        raise Uncacheable(f"no stable fingerprint for a {type(value).__qualname__}")


def _mjmodel_bytes(model) -> np.ndarray:
    import mujoco

    buf = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf


_ROBOTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def robot_fingerprint(robot) -> str:
    """A digest of every attribute of ``robot`` (its model, joint layout, query points...).

    Values memoised by a ``cached_property`` are derived from the rest and left out (so the
    digest does not depend on which were used); any other attribute without a fingerprint
    raises Uncacheable.
    """
    if robot not in _ROBOTS:
        lazy = {n for n, v in vars(type(robot)).items() if type(v).__name__ == "cached_property"}
        state = {k: v for k, v in vars(robot).items() if k not in lazy}
        _ROBOTS[robot] = digest(type(robot).__qualname__, state)
    return _ROBOTS[robot]


# modules whose code no compiled program runs (_cache.py versions its entries with _FORMAT)
_HOST_ONLY = {
    "__init__.py",
    "_cache.py",
    "_progress.py",
    "_scene_io.py",
    "_serve_http.py",
    "serve.py",
    "urdf.py",
    "baselines.py",
    "cli.py",
    "_checks.py",
    "frames.py",
    "geometry.py",
    "proposals.py",
    "selection.py",
    "pipeline.py",
    "report.py",
    "timing.py",
    "scenes.py",
    "_common.py",
    "export.py",
    "heatmap.py",
    "plots.py",
}


@cache
def source_digest() -> str:
    """A digest of the motojax and motojax.kernels source files (their paths and bytes) that
    can shape a compiled program: all but ``_HOST_ONLY`` (a new module counts)."""
    import motojax.kernels

    here = Path(__file__).resolve().parent
    files = [p for p in here.rglob("*.py") if p.name not in _HOST_ONLY]
    files += Path(motojax.kernels.__file__).resolve().parent.glob("*.py")
    return digest([(p.parent.name + "/" + p.name, p.read_bytes()) for p in sorted(set(files))])


@cache
def file_digest(path: str | os.PathLike) -> str:
    """A digest of one source file's bytes and the numpy/scipy versions (what a host-side
    computation defined in that file depends on)."""
    import scipy

    return digest(Path(path).read_bytes(), np.__version__, scipy.__version__)


@cache
def _cpu() -> str:
    """The host CPU's model and feature flags (an executable may use any of them)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor()
    fields = dict(
        line.split(":", 1) for line in text.split("\n\n", 1)[0].splitlines() if ":" in line
    )
    return " ".join(fields.get(k, "").strip() for k in ("model name", "flags"))


def environment() -> dict[str, Any]:
    """Everything outside the program's own inputs that changes what XLA builds."""
    import jaxlib

    devices = jax.local_devices()
    return {
        "versions": (sys.version, jax.__version__, jaxlib.__version__, np.__version__),
        "backend": (jax.default_backend(), devices[0].client.platform_version),
        "devices": [(d.id, d.device_kind) for d in devices],
        "processes": jax.process_count(),
        "cpu": _cpu(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "config": [
            str(jax.config.values.get(k))
            for k in (
                "jax_enable_x64",
                "jax_default_matmul_precision",
                "jax_numpy_dtype_promotion",
                "jax_default_prng_impl",
                "jax_threefry_partitionable",
            )
        ],
    }


def _arguments(args) -> list:
    """The treedef, shapes, dtypes, weak types and placements of ``args``."""
    leaves, tree = jax.tree.flatten(args)
    described = [str(tree)]
    for a in leaves:
        sharding = getattr(a, "sharding", None)
        ids = sorted(d.id for d in sharding.device_set) if sharding is not None else []
        described.append(
            (tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False)), repr(sharding))
        )
        described.append(ids)
    return described


# ---------------------------------------------------------------------- compiled programs

_LOADED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> {key: Compiled}
_LOADS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> programs read


def program_key(name: str, robot, static, args) -> str | None:
    """The disk key of program ``name`` for these inputs; None when one has no fingerprint."""
    try:
        return digest(
            _FORMAT,
            name,
            source_digest(),
            environment(),
            robot_fingerprint(robot),
            static,
            _arguments(args),
        )
    except Uncacheable as err:
        log.info("compiled program not cached on disk: %s", err)
        return None


def load_programs(name: str, robot, static, args) -> tuple[tuple, str] | None:
    """``(compiled, how)`` for entry ``name``: its compiled programs (a tuple, in the order
    ``compile_programs`` was given them) and ``how``: "memory" (loaded before in this process)
    or "loaded" (read from the disk cache). None when there is no usable entry."""
    key = program_key(name, robot, static, args)
    folder = _folder("programs")
    if key is None or folder is None:
        return None
    memo = _LOADED.setdefault(robot, {})
    if key in memo:
        return memo[key], "memory"
    path = folder / f"{name}-{key[:32]}.bin"
    if not path.exists():
        return None
    t0 = time.perf_counter()
    try:
        compiled = _read_programs(path, key)
        os.utime(path)  # most recently used
    except Exception as err:  # any unreadable entry: compile instead
        log.warning("ignoring cached program %s (%s: %s); compiling", path, type(err).__name__, err)
        return None
    log.info("loaded %s from %s in %.2f s", name, path, time.perf_counter() - t0)
    memo[key] = compiled
    _LOADS[robot] = _LOADS.get(robot, 0) + 1
    return compiled, "loaded"


def loaded_count(robot) -> int:
    """How many programs for ``robot`` this process read from the disk cache."""
    return _LOADS.get(robot, 0)


def forget_programs() -> None:
    """Drop the programs read in this process (they are read again when next needed)."""
    _LOADED.clear()


# Whether compile_programs stores what it compiles (the test process turns it off: see conftest).
SAVE_PROGRAMS = True


def compile_programs(name: str, programs, robot, static, args, options=None) -> tuple:
    """Each ``(jitted, more)`` of ``programs`` lowered at ``(robot, static, *args, *more(lowered))``
    (``more``: None, or the extra arguments given the Lowered programs before it) and compiled
    with XLA ``options``; returns the compiled programs, stored together in the program cache
    as entry ``name``. Each compiles in a thread of its own as soon as it is lowered: XLA
    compiles without Python's lock, so one program compiles while the next one traces.

    The compile goes past JAX's persistent cache: an executable JAX read from there serialises
    without parts of its code (XLA:CPU, jax 0.10: "Function ... not found" when the copy runs),
    so the program cache must hold a fresh compile, and JAX's cache gets no copy of it. Should
    JAX still read an old entry of these programs, nothing is stored and their old entries are
    removed, so that the next process compiles them afresh. Where this XLA has no option of a
    name in ``options``, the programs compile with its defaults (logged).
    """
    if not SAVE_PROGRAMS or program_key(name, robot, static, args) is None:
        return _compile_all(programs, robot, static, args, options)
    if _folder("programs") is None:
        return _compile_all(programs, robot, static, args, options)
    hits = _XLA_HITS[0]
    with _no_xla_cache_writes():
        compiled = _compile_all(programs, robot, static, args, options)
    if _XLA_HITS[0] != hits:
        for jitted, _ in programs:
            _drop_xla_entries(f"jit_{jitted.__name__}")
    else:
        save_programs(name, robot, static, args, compiled)
    return compiled


def _compile_all(programs, robot, static, args, options) -> tuple:
    lowered, futures = [], []
    with ThreadPoolExecutor(max_workers=len(programs), thread_name_prefix="compile") as pool:
        for jitted, more in programs:
            extra = more(lowered) if more is not None else ()
            lowered.append(jitted.lower(robot, static, *args, *extra))
            futures.append(pool.submit(_compile, lowered[-1], options))
        return tuple(f.result() for f in futures)


def _compile(lowered, options):
    if not options:
        return lowered.compile()
    try:
        return lowered.compile(compiler_options=options)
    except jax.errors.JaxRuntimeError as err:
        if "No such compile option" not in str(err):
            raise
        log.warning("compiling with XLA's defaults: this XLA has no option of %s", sorted(options))
        return lowered.compile()


_XLA_HITS = [0]  # reads from JAX's persistent cache in this process
_WRITES_OFF = {"depth": 0, "saved": None}  # compile_programs calls in flight (any thread)
_WRITES_LOCK = threading.Lock()


@contextlib.contextmanager
def _no_xla_cache_writes():
    """JAX writes no persistent-cache entry while any thread is inside (the setting is
    process-wide: nested and concurrent uses restore it once the last one leaves)."""
    name = "jax_persistent_cache_min_compile_time_secs"
    with _WRITES_LOCK:
        if _WRITES_OFF["depth"] == 0:
            _WRITES_OFF["saved"] = jax.config.values[name]
            jax.config.update(name, float("inf"))
        _WRITES_OFF["depth"] += 1
    try:
        yield
    finally:
        with _WRITES_LOCK:
            _WRITES_OFF["depth"] -= 1
            if _WRITES_OFF["depth"] == 0:
                jax.config.update(name, _WRITES_OFF["saved"])


def _count_xla_hits(event: str, **_: Any) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _XLA_HITS[0] += 1


jax.monitoring.register_event_listener(_count_xla_hits)


def _drop_xla_entries(module: str) -> None:
    """Remove JAX persistent-cache entries of ``module`` (written by older motojax versions)."""
    folder = jax.config.jax_compilation_cache_dir
    removed = 0
    for p in Path(folder).glob(f"{module}-*") if folder else ():
        p.unlink(missing_ok=True)
        removed += 1
    log.info("%s came from JAX's cache: not stored; removed %d old entries", module, removed)


def save_programs(name: str, robot, static, args, compiled: tuple) -> None:
    """Store freshly compiled programs as one entry (before their first run: XLA:CPU cannot
    serialise some executables once they have run). Failures are logged, never raised."""
    key = program_key(name, robot, static, args)
    folder = _folder("programs")
    if key is None or folder is None:
        return
    from jax.experimental import serialize_executable

    try:
        parts = [serialize_executable.serialize(c) for c in compiled]
        devices = [d.id for d in compiled[0]._executable.xla_executable.local_devices()]
        payload = pickle.dumps((key, parts, devices), protocol=5)
        _write_atomic(folder / f"{name}-{key[:32]}.bin", _FORMAT + zlib.compress(payload, 1))
    except Exception as err:  # an unserialisable program still solves; it just is not cached
        log.warning("could not cache the compiled %s (%s: %s)", name, type(err).__name__, err)
        return
    _evict(folder.glob("*.bin"), lambda sizes: sum(sizes) > _MAX_PROGRAM_BYTES)


def _read_programs(path: Path, key: str) -> tuple:
    from jax.experimental import serialize_executable

    data = path.read_bytes()
    if not data.startswith(_FORMAT):
        raise ValueError("not a motojax program file")
    stored, parts, ids = pickle.loads(zlib.decompress(data[len(_FORMAT) :]))
    if stored != key:
        raise ValueError("the entry was written for other inputs")
    by_id = {d.id: d for d in jax.local_devices()}
    devices = [by_id[i] for i in ids]
    return tuple(
        serialize_executable.deserialize_and_load(blob, ins, outs, execution_devices=devices)
        for blob, ins, outs in parts
    )


# ---------------------------------------------------------------------- distance fields


def cached_array(
    parts: tuple, build: Callable[[], np.ndarray], shape: tuple[int, ...], dtype
) -> np.ndarray:
    """``build()`` (an array of ``shape`` and ``dtype``), kept in ``<root>/fields`` under a
    digest of ``parts`` when it took at least ``_MIN_FIELD_SECONDS``; later calls with equal
    parts read the file instead."""
    folder = _folder("fields")
    if folder is None:
        return build()
    path = folder / f"{digest(_FORMAT, parts)[:40]}.npy"
    if path.exists():
        try:
            values = np.load(path, allow_pickle=False)
            if values.shape != tuple(shape) or values.dtype != dtype:
                raise ValueError(f"holds {values.dtype}{values.shape}")
            os.utime(path)
            return values
        except (OSError, ValueError) as err:
            log.warning("ignoring cached field %s (%s); rebuilding", path, err)
    t0 = time.perf_counter()
    values = build()
    if time.perf_counter() - t0 >= _MIN_FIELD_SECONDS:
        buf = io.BytesIO()
        np.save(buf, values, allow_pickle=False)
        try:
            _write_atomic(path, buf.getvalue())
        except OSError as err:
            log.warning("could not cache the field in %s (%s)", path, err)
        _evict(folder.glob("*.npy"), lambda sizes: sum(sizes) > _MAX_FIELD_BYTES)
    return values


# ---------------------------------------------------------------------- built robots


def cached_robot(name: str):
    """``load_robot(name)`` for a built-in robot, pickled in ``<root>/robots`` (building
    samples its surface points with trimesh and puts the MJX model on device: ~0.8 s with the
    imports; unpickling: ~0.02 s). Keyed by the robot's asset file, the sources and versions."""
    from motojax.robot import BUILTINS, load_robot

    folder = _folder("robots")
    if folder is None or name not in BUILTINS:
        return load_robot(name)
    from importlib import metadata, resources

    import mujoco

    asset = resources.files("motojax.assets").joinpath(BUILTINS[name][0]).read_bytes()
    versions = [mujoco.__version__, np.__version__, metadata.version("trimesh")]
    path = folder / f"{name}-{digest(_FORMAT, asset, source_digest(), versions)[:32]}.pkl"
    if path.exists():
        try:
            robot = pickle.loads(path.read_bytes())
            os.utime(path)
            return robot
        except Exception as err:  # any unreadable entry: build instead
            log.warning("ignoring cached robot %s (%s: %s)", path, type(err).__name__, err)
    robot = load_robot(name)
    try:
        _write_atomic(path, pickle.dumps(robot, protocol=5))
    except (OSError, pickle.PicklingError, TypeError) as err:
        log.warning("could not cache the robot in %s (%s)", path, err)
    _evict(folder.glob("*.pkl"), lambda sizes: len(sizes) > _MAX_ROBOTS)
    return robot


# ---------------------------------------------------------------------- files


def _write_atomic(path: Path, data: bytes) -> None:
    """Write via a temporary file and a rename, so a reader never sees half an entry."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _evict(paths, too_many: Callable[[list[int]], bool]) -> None:
    """Delete the least recently used files while ``too_many(sizes of those left)``."""
    entries = []
    for p in paths:
        try:
            st = p.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, p))
    entries.sort(key=lambda e: e[0])
    while entries and too_many([size for _, size, _ in entries]):
        _, _, p = entries.pop(0)
        p.unlink(missing_ok=True)
