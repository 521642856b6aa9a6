"""Running the compiled docking program on many problems: padding to bucketed batch sizes,
passes, sharding over devices, the compile cache and the device-memory check."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import time
import warnings
import weakref
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from motojax import _cache
from motojax._progress import progress
from motojax.problem import SolverConfig
from motojax.robot import Robot
from motojax.solver import stages
from motojax.solver.build import compiler_options, stack, static_settings
from motojax.solver.inputs import Answer, Inputs, Static
from motojax.solver.objective import coarsen_factor
from motojax.solver.stages import Found


def each(stage, robot: Robot, static: Static, seeds, fld, problems: Inputs, *rows):
    """``stage(robot, static, key, fld, p, *row)`` (a ``stages.dock_*`` half) over a leading
    batch axis of seeds (uint32), problems and ``rows`` (the first half's answers), in one
    program. The keys are made inside the program: made outside, they would cost a small
    compile of their own in every new process.

    ``fld`` is one field shared by every problem, or (many worlds) fields stacked along a
    leading batch axis, one per problem; the problems' region grid likewise (``build.stack``:
    one unstacked grid where every problem has the same, which a batch of 1,024 would otherwise
    copy 1,024 times). With ``static.per_pass`` set, the B problems run as
    B / per_pass passes of ``per_pass`` vmapped problems, one pass after another (``lax.map``):
    pass j holds problems j, j + B/per_pass, ..., so that problems sharded over devices in
    contiguous blocks give every device its share of every pass.
    """
    batched = fld.values.ndim == 4
    region = problems.region
    if region.values.ndim == 2:  # one grid for every problem, like a shared field
        problems = problems._replace(region=None)

    def own(p: Inputs) -> Inputs:
        return p if region.values.ndim == 3 else p._replace(region=region)

    def many(seeds, fld, problems, *rows):
        keys = jax.vmap(jax.random.key)(seeds)
        one = partial(stage, robot, dataclasses.replace(static, alone=False))
        in_axes = (0, 0 if batched else None, 0) + (0,) * len(rows)
        return jax.vmap(lambda k, f, p, *r: one(k, f, own(p), *r), in_axes=in_axes)(
            keys, fld, problems, *rows
        )

    def with_field(xs):  # a problem's inputs, the shared field put back where there is one
        return xs if batched else (xs[0], fld, *xs[1:])

    def alone(xs):  # one problem unbatched: its conditional stages really branch
        seed, f, problem, *r = with_field(xs)
        return stage(robot, static, jax.random.key(seed), f, own(problem), *r)

    per_problem = (seeds, fld, problems, *rows) if batched else (seeds, problems, *rows)
    n, c = seeds.shape[0], static.per_pass
    if n == 1 or c == 1:
        return jax.lax.map(alone, per_problem)
    if not c or c >= n:
        return many(seeds, fld, problems, *rows)

    def split(a):  # (n, ...) -> (n / c passes, c, ...), interleaved
        return a.reshape(c, n // c, *a.shape[1:]).swapaxes(0, 1)

    def merge(a):
        return a.swapaxes(0, 1).reshape(n, *a.shape[2:])

    out = jax.lax.map(lambda xs: many(*with_field(xs)), jax.tree.map(split, per_problem))
    return jax.tree.map(merge, out)


def search_many(robot: Robot, static: Static, seeds, fld, problems: Inputs) -> Found:
    """``stages.dock_search`` of a batch (``each``)."""
    return each(stages.dock_search, robot, static, seeds, fld, problems)


def drive_many(robot: Robot, static: Static, seeds, fld, problems: Inputs, found: Found):
    """``stages.dock_drive`` of a batch (``each``), from ``search_many``'s answers."""
    return each(stages.dock_drive, robot, static, seeds, fld, problems, found)


class Program:
    """The compiled docking program of one shape: its two halves (``search_many`` and
    ``drive_many``), compiled side by side and called as one."""

    def __init__(self, search, drive):
        self.search, self.drive = search, drive

    def __call__(self, seeds, fld, problems: Inputs) -> Answer:
        return self.drive(seeds, fld, problems, self.search(seeds, fld, problems))

    def memory_analysis(self):
        """XLA's memory analysis of the half that needs more device memory (the search's
        answers are arguments of the drive)."""
        parts = [half.memory_analysis() for half in (self.search, self.drive)]
        if any(m is None for m in parts):
            return None
        return max(parts, key=lambda m: sum(_sizes(m)))


def programs(rows):
    """``_cache.compile_programs``'s list for the docking program: the search, its answers
    placed as ``rows`` (the seeds' sharding: every answer has the batch axis first), and the
    drive, lowered at those answers' shapes and placement while the search compiles (so the
    compiled drive takes the search's answers as they come)."""
    static = ("robot", "static")
    search = jax.jit(search_many, static_argnames=static, out_shardings=rows)
    drive = jax.jit(drive_many, static_argnames=static)

    def answers(lowered):
        specs = lowered[0].out_info
        return (
            jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=rows), specs),
        )

    return [(search, None), (drive, answers)]


def batch_bucket(n: int) -> int:
    """Batch sizes are padded to a power of two, so nearby sizes share one compiled program."""
    return 1 << max(0, (n - 1).bit_length())


PROGRAM = "docking"  # the program cache's name for its entries
_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_COUNTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # robot -> programs compiled


def compiled(robot: Robot, static: Static, *args, verbose: bool = True):
    """The compiled docking ``Program`` for these static settings and argument shapes, the seconds
    spent getting it now and where it came from: "compiled", "loaded" (untraced, from
    motojax's program cache in ``_cache``; not counted by ``compile_count``) or "memory"
    (this process had it: 0.0 s)."""
    shapes = tuple((a.shape, a.dtype, getattr(a, "sharding", None)) for a in jax.tree.leaves(args))
    per_robot = _COMPILED.setdefault(robot, {})
    key = (static, jax.tree.structure(args), shapes)
    if key in per_robot:
        return per_robot[key], 0.0, "memory"
    t0 = time.perf_counter()
    loaded = _cache.load_programs(PROGRAM, robot, static, args)
    if loaded is not None:
        halves, how = loaded
        per_robot[key] = Program(*halves)
        return per_robot[key], (0.0 if how == "memory" else time.perf_counter() - t0), how
    release_if_crowded()
    per_robot = _COMPILED.setdefault(robot, {})
    what = f"compiling the docking program for {robot.name} (once per shape; tens of seconds)"
    with progress(what, verbose):
        options = compiler_options(static)
        halves = _cache.compile_programs(
            PROGRAM, programs(args[0].sharding), robot, static, args, options
        )
        per_robot[key] = Program(*halves)
    _COUNTS[robot] = _COUNTS.get(robot, 0) + 1
    return per_robot[key], time.perf_counter() - t0, "compiled"


def compile_count(robot: Robot) -> int:
    """How many docking programs have been compiled for ``robot`` in this process."""
    return _COUNTS.get(robot, 0)


# XLA:CPU maps one to two thousand memory regions per compiled docking program, and Linux ends
# a process that holds vm.max_map_count of them (65,530 by default) with a segfault in the next
# compile. Past this share of the limit, the compiled programs are let go before a new compile.
CROWDED = 0.6


def release_if_crowded(limit_path: str = "/proc/sys/vm/max_map_count") -> bool:
    """Forget every compiled program (motojax's and JAX's caches: they compile again when next
    needed) when this process holds more than ``CROWDED`` of the kernel's memory-map limit.
    Returns whether it did. Only where /proc tells (Linux)."""
    try:
        with open(limit_path) as f:
            limit = int(f.read())
        with open("/proc/self/maps", "rb") as f:
            held = sum(1 for _ in f)
    except (OSError, ValueError):
        return False
    if held < CROWDED * limit:
        return False
    warnings.warn(
        f"this process holds {held} of the kernel's {limit} memory maps (vm.max_map_count), "
        f"mostly compiled programs: releasing them; they compile again when next used",
        RuntimeWarning,
        stacklevel=3,
    )
    _COMPILED.clear()
    _cache.forget_programs()
    jax.clear_caches()
    gc.collect()
    return True


def check_seed(seed, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**31:
        raise ValueError(f"{name} must be an int in [0, 2**31), got {seed!r}")
    return int(seed)


def problem_seeds(seed, n: int) -> np.ndarray:
    """(n,) uint32 seeds: ``seed + i`` for an int, or the n given ints, each checked."""
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        return check_seed(seed) + np.arange(n, dtype=np.uint32)
    seeds = list(seed) if isinstance(seed, list | tuple | np.ndarray) else None
    if seeds is None or len(seeds) != n:
        raise ValueError(f"seed must be an int or {n} ints (one per problem), got {seed!r}")
    return np.array([check_seed(s, f"seed[{i}]") for i, s in enumerate(seeds)], np.uint32)


def run(
    robot,
    fld,
    config: SolverConfig,
    problems: list[Inputs],
    seed: int,
    extra_terms,
    verbose: bool = True,
):
    """Solve a list of problems with one compiled program; returns host arrays and the stats
    (seconds, compile_seconds, program: "compiled" / "loaded" / "memory", batch, per_pass,
    attempts: (n,) runs of each problem, retries of infeasible answers included).

    Problem i draws its randomness from ``seed + i`` (``seed`` an int) or ``seed[i]`` (a
    sequence of ints). ``fld``: a shared field, or a list of fields of one shape, one per
    problem (many worlds). ``verbose``: progress lines on stderr while a program compiles and
    while a batch of several problems runs.

    With one problem a pass on one device (a CPU), the problems run one after another on the
    single-problem program (``mj.solve``'s): no padded rows are solved, and every batch size
    shares that one program. Otherwise they run in one call of a program for the batch padded
    to ``batch_bucket`` (padded rows are discarded).
    """
    given = problem_seeds(seed, len(problems))
    static = static_settings(robot, config, extra_terms)
    fields = fld if isinstance(fld, list) else None
    voxel = float(np.asarray((fields[0] if fields else fld).voxel_size))
    n = len(problems)
    devices = jax.local_devices()
    size = -(-batch_bucket(n) // len(devices)) * len(devices)  # a multiple of the devices
    per_pass = passes(config, size, len(devices), devices[0].platform)
    one_by_one = per_pass == 1 and len(devices) == 1
    rows = 1 if one_by_one else size
    static = dataclasses.replace(
        static,
        voxel=voxel,
        coarsen=coarsen_factor(voxel),
        per_pass=0 if per_pass == rows else per_pass,
    )

    if fields is None and len(devices) == 1:  # a shared field goes to the device once
        fld = jax.device_put(as_default_float(fld), devices[0])

    def inputs(idx, seeds):
        """The program's inputs for problems ``idx`` (rows of the batch) with ``seeds``."""
        batch = as_default_float(stack([problems[i] for i in idx]))
        if fields is None:
            f = fld
        elif one_by_one:  # a problem's own field, unstacked: mj.solve's program
            f = fields[idx[0]]
        else:
            f = jax.tree.map(lambda *a: jnp.stack(a), *[fields[i] for i in idx])
        f = as_default_float(f)
        seeds = np.asarray(seeds, np.uint32)
        if len(devices) > 1:
            return shard(devices, seeds, f, batch)
        # host or device arrays alike (a field window may be either): one program key
        return jax.device_put((seeds, f, batch), devices[0])

    order = [[i] for i in range(n)] if one_by_one else [list(range(n)) + [n - 1] * (size - n)]
    first = inputs(order[0], given[order[0]])
    fn, compile_seconds, program = compiled(robot, static, *first, verbose=verbose)
    short = None if one_by_one or config.problems_per_pass else fitting(fn, per_pass)
    if short is not None:  # passes of the default size do not fit this device: smaller ones
        smaller = dataclasses.replace(config, problems_per_pass=max(short[0], len(devices)))
        per_pass = passes(smaller, size, len(devices), devices[0].platform)
        static = dataclasses.replace(static, per_pass=0 if per_pass == rows else per_pass)
        fn, more_seconds, program = compiled(robot, static, *first, verbose=verbose)
        compile_seconds += more_seconds
    check_memory(fn, rows)
    t0 = time.perf_counter()
    what = f"solving {n} problems" + ("" if one_by_one else f" in passes of {per_pass}")
    try:
        with progress(what, verbose and n > 1):
            outs = [
                fn(*(first if k == 0 else inputs(idx, given[idx]))) for k, idx in enumerate(order)
            ]
            outs = jax.device_get(outs)
        out = jax.tree.map(lambda *a: np.concatenate(a)[:n], *outs)
        attempts = np.ones(n, np.int64)
        retries = config.retries
        if retries is None:  # a CPU re-runs only the infeasible problems, an accelerator a pass
            retries = 1 if devices[0].platform == "cpu" else 0
        for r in range(retries):
            bad = np.flatnonzero(~np.asarray(out.feasible))
            if not bad.size:
                break
            with progress(f"solving {bad.size} infeasible problem(s) again", verbose and n > 1):
                for group in np.split(bad, bad.size) if one_by_one else [bad]:
                    out = retry(fn, out, group, given, r, inputs, rows)
            attempts[bad] += -(-(rows - np.arange(bad.size)) // bad.size) if not one_by_one else 1
    except jax.errors.JaxRuntimeError as err:
        if "RESOURCE_EXHAUSTED" not in str(err):
            raise
        raise MemoryError(
            f"solve_batch of {size} problems ran out of device memory; solve fewer problems per "
            f"call or use a coarser voxel_size / a cropped scene"
        ) from None
    timing = {"seconds": time.perf_counter() - t0, "compile_seconds": compile_seconds}
    stats = {"program": program, "batch": n, "per_pass": per_pass, "attempts": attempts}
    return out, timing | stats


def retry(fn, out: Answer, bad, given, round_: int, inputs, rows: int) -> Answer:
    """One more run of the program ``fn`` on ``rows`` rows, copies of the infeasible problems
    ``bad``, each copy with its own seed; each problem takes its best feasible copy (lowest
    cost), if any. ``out``: host answers of the n problems; ``inputs(idx, seeds)``: the
    program's inputs for those problems."""
    pick = bad[np.arange(rows) % bad.size]
    copy = np.arange(rows) // bad.size
    mixed = given[pick].astype(np.uint64) + 0x9E3779B1 * (1 + round_ * rows + copy)
    again = jax.device_get(fn(*inputs(list(pick), (mixed % 2**31).astype(np.uint32))))
    total = np.zeros(len(out.feasible), np.int64)
    np.add.at(total, pick, again.evaluations)
    best = {}
    for row, i in enumerate(pick):
        if again.feasible[row] and (i not in best or again.cost[row] < again.cost[best[i]]):
            best[i] = row
    mine = np.array(list(best), dtype=np.int64)
    theirs = np.array([best[i] for i in mine], dtype=np.int64)

    def take(a, b):
        a = np.array(a)
        if mine.size:
            a[mine] = b[theirs]
        return a

    spent = out.evaluations + total  # the problem's own run and all its copies
    return jax.tree.map(take, out, again)._replace(evaluations=spent)


# An accelerator's pass holds enough problems for 2**20 proposals per annealing step, which fills
# it (benchmarks/results/throughput-gpu.json), and at most 1,024 problems, whose verdicts bound
# the memory (benchmarks/results/solve_batch-gpu.json). A CPU runs one problem a pass per
# device: one already keeps both cores busy, and each then stops at its own patience.
PROPOSALS_PER_PASS = 2**20
PROBLEMS_PER_PASS = 1024


def passes(config: SolverConfig, size: int, devices: int, platform: str) -> int:
    """Problems per pass for a padded batch of ``size`` on ``devices`` devices of ``platform``:
    the largest divisor of ``size`` that is a multiple of ``devices`` and at most
    ``config.problems_per_pass`` (default: one per device on a CPU, else ``PROPOSALS_PER_PASS``
    proposals and at most ``PROBLEMS_PER_PASS`` problems), never fewer than one per device."""
    per_problem = config.num_chains * config.proposals_per_chain
    default = 1 if platform == "cpu" else min(PROPOSALS_PER_PASS // per_problem, PROBLEMS_PER_PASS)
    want = max(config.problems_per_pass or default, devices)
    return max(c for c in range(devices, min(size, want) + 1, devices) if size % c == 0)


def shard(devices, seeds, fld, batch):
    """Problems spread over all local devices along a 1-D mesh; a shared field and a shared
    region grid replicated."""
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    fld = jax.device_put(fld, split if fld.values.ndim == 4 else whole)
    region = jax.device_put(batch.region, split if batch.region.values.ndim == 3 else whole)
    batch = jax.device_put(batch._replace(region=None), split)._replace(region=region)
    return jax.device_put(seeds, split), fld, batch


def as_default_float(tree):
    """Floating leaves in JAX's default float (float64 under ``jax_enable_x64``), so that a
    float64 session solves in float64 throughout instead of mixing precisions."""
    dtype = jax.dtypes.canonicalize_dtype(jnp.float64)  # read without dispatching to the device

    def cast(a):  # no copy where the dtype is already right (a field window is tens of MB)
        floating = jnp.issubdtype(a.dtype, jnp.floating)
        return a.astype(dtype) if floating and a.dtype != dtype else a

    return jax.tree.map(cast, tree)


_NEEDS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # program -> bytes it needs


def _need(fn) -> int | None:
    """The device memory (bytes) the compiled program ``fn`` needs to run, None where XLA does
    not say; asked of XLA once per program (a GPU's answer takes longer than a single solve)."""
    if fn in _NEEDS:
        return _NEEDS[fn]
    try:
        mem = fn.memory_analysis()
    except (AttributeError, NotImplementedError, TypeError):
        return None
    need = sum(_sizes(mem))
    with contextlib.suppress(TypeError):  # an object without weak references is asked again
        _NEEDS[fn] = need
    return need


def _sizes(mem) -> tuple[int, int, int]:
    """The temporary, argument and output bytes of an XLA memory analysis."""
    return mem.temp_size_in_bytes, mem.argument_size_in_bytes, mem.output_size_in_bytes


def fitting(fn, size: int, stats: dict | None = None) -> tuple[int, float, float] | None:
    """When the compiled program ``fn`` of ``size`` problems cannot fit the device memory:
    (about how many problems would, GiB it needs, GiB there are); None when it fits or the
    device reports no limit (the host CPU). ``stats``: the device's ``memory_stats()``, read
    when None."""
    if stats is None:
        stats = jax.local_devices()[0].memory_stats() or {}
    limit = stats.get("bytes_limit")
    if not limit:
        return None
    need = _need(fn)
    if need is None:
        return None
    free = limit - stats.get("bytes_in_use", 0)
    if need <= free:
        return None
    return max(1, int(size * free / need)), need / 2**30, limit / 2**30


def check_memory(fn, size: int, stats: dict | None = None) -> None:
    """A clear error before the run when the compiled program cannot fit the device memory."""
    short = fitting(fn, size, stats)
    if short is not None:
        fits, need, limit = short
        raise MemoryError(
            f"solve_batch of {size} problems needs {need:.1f} GiB of device memory; "
            f"{limit:.1f} GiB is available. Solve at most about {fits} problems per call "
            f"(or per pass: SolverConfig.problems_per_pass) or use a coarser voxel_size / a "
            f"cropped scene"
        )
