"""Host-side preparation of docking problems: checked inputs, the search box, the base region
on the field's grid, cropped fields for many worlds, and the static program settings."""

from __future__ import annotations

import os
import weakref
from collections.abc import Sequence
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels import costs
from motojax.kernels import field as field_lib
from motojax.kernels import region as region_lib
from motojax.problem import SolverConfig
from motojax.region import BaseRegion, footprint_points
from motojax.robot import Robot
from motojax.scene import Scene
from motojax.solver import touch
from motojax.solver.inputs import Inputs, Static

# Chain ends judged at least, whatever the alternatives asked: the answer falls back on the
# cheapest feasible one when the best pose and its repair both miss the verdict.
FALLBACK_CHAINS = 4


def static_settings(robot: Robot, config: SolverConfig, extra_terms) -> Static:
    """The hashable settings that fix the compiled program for ``config`` and user terms."""
    return Static(
        anneal=config.anneal,
        trajectory_steps=config.trajectory_steps,
        waypoint_proposals=config.waypoint_proposals,
        alternatives=min(max(2 * config.alternatives, FALLBACK_CHAINS), config.num_chains),
        polish_steps=config.polish_steps,
        polish_lr=config.polish_lr,
        repair_steps=config.repair_steps,
        footprint=tuple(map(tuple, footprint(robot).tolist())),
        extra_terms=tuple(sorted((extra_terms or {}).items())),
        search=config.search,
        lifts=touch.lifts(robot) if config.search == "touch" else (),
        fast_compile=config.fast_compile,
        gradients=config.gradients or default_gradients(),
        collision=config.collision_kernel,
    )


def default_gradients() -> str:
    """``SolverConfig(gradients=None)``: central differences on a CPU (a smaller program to
    compile), reverse-mode on an accelerator (faster descents)."""
    return "differences" if jax.default_backend() == "cpu" else "reverse"


# XLA:CPU options of ``SolverConfig(fast_compile=True)``: the older loop emitter, in place of the
# MLIR fusion emitters that build each of the program's kernels apart (compile-cpu*.json).
FAST_COMPILE = {"xla_cpu_use_fusion_emitters": False}


# XLA:GPU's command types recorded as CUDA graphs: XLA's defaults (FUSION to
# DYNAMIC_SLICE_FUSION) and the loops and conditionals, so that an annealing step or a descent
# step runs without a trip to the host (gpu_flags-gpu.json). A compile option takes the whole list.
GPU_COMMAND_BUFFER = (
    "FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL"
)


def compiler_options(static: Static) -> dict[str, Any] | None:
    """The XLA options the docking program compiles with: on a CPU, ``FAST_COMPILE`` where the
    static settings ask for it; on a GPU, ``GPU_COMMAND_BUFFER`` unless ``XLA_FLAGS`` sets the
    command buffer itself (the user's setting wins); else None (XLA's defaults)."""
    backend = jax.default_backend()
    if static.fast_compile and backend == "cpu":
        return dict(FAST_COMPILE)
    if backend == "gpu" and "xla_gpu_enable_command_buffer" not in os.environ.get("XLA_FLAGS", ""):
        return {"xla_gpu_enable_command_buffer": GPU_COMMAND_BUFFER}
    return None


def params(robot: Robot, config: SolverConfig) -> costs.Params:
    r_min, r_max = config.margin_bounds(robot)
    w = config.weights
    f32 = partial(np.asarray, dtype=np.float32)
    return costs.Params(
        weights=costs.Weights(*(f32(w[k]) for k in costs.Weights._fields)),
        eps0=f32(config.eps0),
        r_min=f32(r_min),
        r_max=f32(r_max),
        contact_radius=f32(config.contact_radius),
    )


def inputs(
    robot, config, target, start, arm, arm_offset, pin_base=None, region=None, fld=None
) -> Inputs:
    """The traced inputs of one problem (NumPy arrays); ``region`` (a BaseRegion or None) is put
    on ``fld``'s grid, or is that grid already (a RegionField, shared by a batch's problems)."""
    lower, upper = box(robot, target, config.search_radius, pin_base)
    step = np.full(robot.dof, config.max_joint_step, np.float32)
    step[:3] = config.max_base_step
    return Inputs(
        target=np.asarray(target, np.float32),
        start=np.asarray(start, np.float32),
        tuck=np.asarray(start[3:] if robot.tuck() is None else robot.tuck(), np.float32),
        arm=np.int32(arm),
        offsets=offsets(robot, arm_offset),
        lower=lower,
        upper=upper,
        params=params(robot, config),
        reach_tol=np.float32(config.reach_tol),
        min_clearance=np.float32(config.min_clearance),
        step=step,
        point_radii=(config.query_inflation * robot.query_radii).astype(np.float32),
        region=region if isinstance(region, region_lib.RegionField) else region_field(region, fld),
    )


def single(robot, scene, config, problem, fld=None) -> tuple[Inputs, int]:
    """The inputs of a DockingProblem's first arm, its region on ``fld`` (default: the scene's
    whole field), and that arm."""
    start = check_start(robot, problem.start)
    arm = arms(robot, problem.arm)[0]
    region = resolve_region(scene, problem.base_region)
    p = inputs(
        robot,
        config,
        problem.target,
        start,
        arm,
        problem.arm_offset,
        region=region,
        fld=scene.field if fld is None else fld,
    )
    return p, arm


def check_start(robot: Robot, start: Any) -> np.ndarray:
    """(dof,) start configuration (home when None), validated against the robot's limits."""
    if start is None:
        return robot.home()
    s = np.asarray(start, dtype=np.float64)
    if s.shape != (robot.dof,):
        raise ValueError(
            f"start must be {robot.dof} finite numbers {list(robot.joint_names)}, "
            f"got shape {s.shape}"
        )
    if not np.all(np.isfinite(s)):
        j = int(np.flatnonzero(~np.isfinite(s))[0])
        raise ValueError(f"start must be finite: {robot.joint_names[j]!r} = {s[j]}")
    arm = slice(3, None)
    bad = (s[arm] < robot.lower[arm] - 1e-6) | (s[arm] > robot.upper[arm] + 1e-6)
    if bad.any():
        j = 3 + int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"start: joint {robot.joint_names[j]!r} = {s[j]:.4g} is outside its limits "
            f"[{robot.lower[j]:.4g}, {robot.upper[j]:.4g}]"
        )
    return s.astype(np.float32)


def box(robot: Robot, target: np.ndarray, radius: float, pin_base: np.ndarray | None = None):
    """(dof,) lower and upper bounds: base within ``radius`` of the target (or pinned), yaw
    on the circle, arm joints within their limits."""
    lower, upper = robot.lower.copy(), robot.upper.copy()
    target = np.asarray(target)
    if pin_base is None:
        lower[:2], upper[:2] = target[:2] - radius, target[:2] + radius
    else:  # a window far below any tolerance keeps the box non-degenerate
        lower[:3], upper[:3] = pin_base - 1e-4, pin_base + 1e-4
    return lower, upper


def offsets(robot: Robot, arm_offset) -> np.ndarray:
    off = np.zeros((robot.num_arms, 3), np.float32)
    if arm_offset is not None:
        off[:] = arm_offset
    return off


def arms(robot: Robot, arm) -> list[int]:
    """The arm indices a problem solves: the one named, or every arm."""
    index = robot.arm_index(arm)
    return list(range(robot.num_arms)) if index is None else [index]


_FOOTPRINTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def footprint(robot: Robot) -> np.ndarray:
    if robot not in _FOOTPRINTS:
        _FOOTPRINTS[robot] = footprint_points(robot)
    return _FOOTPRINTS[robot]


def resolve_region(scene: Scene, region: Any, min_floor_area: float = 1.0):
    """The region a problem uses: the given BaseRegion; by default the scene's observed floor
    when its floor points cover at least ``min_floor_area`` m^2 (5 cm cells), so that a few low
    points (table feet) are not mistaken for a scanned floor; else none ("anywhere")."""
    if isinstance(region, BaseRegion):
        return region
    if region is not None or not len(scene.floor_points):
        return None
    floors = _FLOORS.setdefault(scene, {})  # a Scene does not change: read its floor once
    if min_floor_area not in floors:
        cells = np.unique(np.floor(scene.floor_points[:, :2] / 0.05).astype(np.int64), axis=0)
        scanned = len(cells) * 0.05**2 >= min_floor_area
        floors[min_floor_area] = BaseRegion.from_floor(scene.floor_points) if scanned else None
    return floors[min_floor_area]


_FLOORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # scene -> {area: region}


def region_field(region: BaseRegion | None, fld: field_lib.Field) -> region_lib.RegionField:
    """The region resampled onto the xy cells of the distance field ``fld``: its shape follows
    the field's, so a problem compiles to the same program whatever its region (none reads 0,
    allowed, everywhere)."""
    nx, ny = np.shape(fld.values)[-3:-1]
    origin = np.asarray(fld.origin, np.float32)[:2]
    cell = np.float32(fld.voxel_size)
    if region is None:
        zeros = np.zeros((nx, ny), np.float32)
        return region_lib.RegionField(zeros, origin, cell, np.float32(0.0))
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"), -1)
    values = np.asarray(region_lib.sample(region.field, origin + cell * idx), np.float32)
    return region_lib.RegionField(values, origin, cell, np.float32(region.far))


def stack(items: Sequence[Inputs]) -> Inputs:
    """Problems stacked along a new leading axis. A region grid that every problem shares (one
    object: a shared field's, ``api.solve_batch``) stays one, unstacked (``batching.each`` reads
    it so); else the grids are padded to one shape and stacked."""
    first = items[0].region
    if all(p.region is first for p in items):
        rest = jax.tree.map(lambda *a: np.stack(a), *[p._replace(region=None) for p in items])
        return rest._replace(region=first)
    shape = np.max([np.shape(p.region.values) for p in items], axis=0)

    def pad(p: Inputs) -> Inputs:
        v = np.asarray(p.region.values)
        widths = ((0, shape[0] - v.shape[0]), (0, shape[1] - v.shape[1]))
        far = float(p.region.far)
        return p._replace(region=p.region._replace(values=np.pad(v, widths, constant_values=far)))

    return jax.tree.map(lambda *a: np.stack(a), *map(pad, items))


def world_field(robot: Robot, scene: Scene, target: Any, config: SolverConfig) -> field_lib.Field:
    """The scene's field cut to a window that holds every robot pose the search around
    ``target`` can reach. Its shape depends only on the robot, the config and the voxel size,
    not on the scene's extent, so a new scene does not compile a new program (trajectory
    waypoints beyond the window are reported as unchecked, ``report.result``).

    The window is cut from the scene's own voxel grid (whole voxels, padded with the far value
    where it leaves the grid), so every voxel keeps its exact value: no field is rebuilt, and
    the field reads the same as the scene's anywhere in the window.
    """
    box = _extent(robot, config, [target])
    return _cut(scene, box, _window_shape(robot, config, _voxel(scene), box))


def _voxel(scene: Scene) -> float:
    return float(np.asarray(scene.field.voxel_size))


def _half(robot: Robot, config: SolverConfig) -> float:
    """Half-width (m) of the window around a target: the search radius plus the robot's reach."""
    return config.search_radius + robot.extent[0] + 0.05


def _extent(robot: Robot, config: SolverConfig, targets) -> np.ndarray:
    """(2, 2) lower and upper xy corners of what the field must hold for ``targets``: every base
    pose the search around each target can reach."""
    t = np.asarray(targets, np.float64).reshape(-1, 3)[:, :2]
    half = _half(robot, config)
    return np.stack([t.min(axis=0) - half, t.max(axis=0) + half])


def _window_shape(robot, config, voxel: float, box: np.ndarray) -> tuple[int, int, int]:
    """A square window: one target's window in voxels, times the smallest power of two that
    covers ``box`` along either axis (targets close together share one program), by the
    robot's height."""
    n_one = int(np.ceil(2.0 * _half(robot, config) / voxel)) + 1
    cells = np.ceil(np.max(box[1] - box[0]) / voxel - 1e-6) + 1
    n_xy = n_one * (1 << max(0, int(np.ceil(np.log2(cells / n_one) - 1e-9))))
    return n_xy, n_xy, int(np.ceil((robot.extent[1] + 0.1) / voxel)) + 1


def _cut(scene: Scene, box: np.ndarray, shape: tuple[int, int, int]) -> field_lib.Field:
    """The scene's field on a window of ``shape`` voxels centred on ``box`` (2, 2).

    The window is cut on the device from the scene's field, which goes to the device once per
    scene: the window (tens of MB at 2 cm) is not copied through the host for every solve. A
    window reaching past the grid reads the far value there."""
    fld = scene.field
    voxel = _voxel(scene)
    origin = np.asarray(fld.origin, np.float64)
    shape = np.asarray(shape)
    centre = 0.5 * (box[0] + box[1])
    low = np.array([*(centre - 0.5 * voxel * (shape[:2] - 1)), 0.0])
    start = np.floor((low - origin) / voxel).astype(np.int64)
    grid = np.shape(fld.values)
    corner = (origin + start * voxel).astype(np.float32)
    size = tuple(int(n) for n in shape)
    begin = jnp.asarray(start, jnp.int32)
    if np.all(start >= 0) and np.all(start + shape <= grid):
        values = _slice(_on_device(scene), begin, size)
    else:
        far = jnp.asarray(np.asarray(fld.far), jnp.float32)
        values = _padded_slice(_on_device(scene), begin, size, far)
    return fld._replace(values=values, origin=corner)


_DEVICE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # scene -> field values


def _on_device(scene: Scene) -> jax.Array:
    """The scene's field values on the default device, put there once per scene."""
    if scene not in _DEVICE:
        _DEVICE[scene] = jnp.asarray(scene.field.values, jnp.float32)
    return _DEVICE[scene]


@partial(jax.jit, static_argnums=2)
def _slice(values: jax.Array, start: jax.Array, shape: tuple[int, int, int]) -> jax.Array:
    return jax.lax.dynamic_slice(values, start, shape)


@partial(jax.jit, static_argnums=2)
def _padded_slice(values, start, shape: tuple[int, int, int], far) -> jax.Array:
    """``_slice`` of a window that may reach past ``values``' grid, ``far`` there (a gather:
    ``dynamic_slice`` would shift such a window back inside)."""
    idx = [start[k] + jnp.arange(n) for k, n in enumerate(shape)]
    inside = [(i >= 0) & (i < values.shape[k]) for k, i in enumerate(idx)]
    window = values[jnp.ix_(*[jnp.clip(i, 0, values.shape[k] - 1) for k, i in enumerate(idx)])]
    return jnp.where(inside[0][:, None, None] & inside[1][:, None] & inside[2], window, far)


def fields(robot, scene, targets, config):
    """One field cut to a window around every target (``scene`` a Scene), or one window per
    target, all of one shape (``scene`` a sequence of Scenes, many worlds)."""
    if isinstance(scene, Scene):
        box = _extent(robot, config, targets)
        return _cut(scene, box, _window_shape(robot, config, _voxel(scene), box))
    scenes_ = list(scene)
    if len(scenes_) != len(targets) or not all(isinstance(s, Scene) for s in scenes_):
        raise ValueError(
            f"scene must be a Scene or a sequence of {len(targets)} Scenes (one per target), "
            f"got {type(scene).__name__} of length {len(scenes_)}"
        )
    voxels = {_voxel(s) for s in scenes_}
    if len(voxels) > 1:
        raise ValueError(f"the scenes of one batch must share a voxel_size, got {sorted(voxels)}")
    boxes = [_extent(robot, config, [t]) for t in targets]
    shapes = [
        _window_shape(robot, config, _voxel(s), b) for s, b in zip(scenes_, boxes, strict=True)
    ]
    shape = tuple(np.max(shapes, axis=0))
    return [_cut(s, b, shape) for s, b in zip(scenes_, boxes, strict=True)]
