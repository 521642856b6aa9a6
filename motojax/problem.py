"""Typed inputs and outputs: DockingProblem, SolverConfig, DockingResult.

Validation happens here, once, on the host: a bad value raises ``ValueError`` naming the field and
the value. Inside the compiled solver nothing raises.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from motojax import _validate as V
from motojax.anneal import AnnealConfig

DEFAULT_WEIGHTS = {
    "keypoint": 10.0,
    "collision": 10.0,
    "smoothness": 0.02,
    "margin": 1.0,
    "region": 10.0,
}


def as_point(name: str, value: Any) -> np.ndarray:
    """(3,) finite float array, or ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {value!r}") from err
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {value!r}")
    return arr


@dataclass(frozen=True)
class DockingProblem:
    """One docking problem.

    target: (3,) target keypoint TK (m, world frame, z up).
    start: (dof,) configuration the robot starts from; None or "home" = the robot's home
        (its ``home`` keyframe, else its first keyframe, else qpos0) with the base at the origin.
    arm: which arm touches TK (name or index); None = try every arm, keep the best feasible one.
    arm_offset: (3,) arm keypoint offset in the keypoint-site frame (a held tool's tip, a point
        seen by a wrist camera); None = the site itself (empty gripper).
    base_region: where the base may stand, a ``motojax.region.BaseRegion`` (polygons, keep-out
        zones, a navigable mask or a scanned floor); None = the scene's observed floor when it
        was built with floor points, else anywhere; "anywhere" turns the constraint off.
    """

    target: Any
    start: Any = None
    arm: str | int | None = None
    arm_offset: Any = None
    base_region: Any = None

    def __post_init__(self):
        object.__setattr__(self, "target", as_point("target", self.target))
        if isinstance(self.start, str) and self.start == "home":
            object.__setattr__(self, "start", None)
        elif self.start is not None:
            if isinstance(self.start, str):
                raise ValueError(
                    f"start must be a configuration, None or 'home', got {self.start!r}"
                )
            start = np.asarray(self.start, dtype=np.float64)
            if start.ndim != 1 or not np.all(np.isfinite(start)):
                raise ValueError(f"start must be a 1-D finite configuration, got {self.start!r}")
            object.__setattr__(self, "start", start)
        if self.arm_offset is not None:
            object.__setattr__(self, "arm_offset", as_point("arm_offset", self.arm_offset))
        check_region(self.base_region)


def _weights(weights: Any) -> dict[str, float]:
    """The default weights updated by ``weights``, each checked; ValueError naming the term."""
    if not isinstance(weights, Mapping):
        raise ValueError(f"weights must be a mapping of term name to weight, got {weights!r}")
    out = dict(DEFAULT_WEIGHTS)
    for key, value in dict(weights).items():
        if key not in DEFAULT_WEIGHTS:
            raise ValueError(f"weights: unknown term {key!r}; terms: {list(DEFAULT_WEIGHTS)}")
        out[key] = V.positive(f"weights[{key!r}]", value, allow_zero=True)
    return out


def check_region(region: Any) -> None:
    """ValueError unless ``region`` is None, "anywhere" or a BaseRegion."""
    from motojax.region import BaseRegion

    if region is not None and region != "anywhere" and not isinstance(region, BaseRegion):
        raise ValueError(
            f"base_region must be a BaseRegion, None or 'anywhere', got {type(region).__name__}"
        )


# The docking annealer on the touch manifold: a short search that stops early once its best
# pose looks feasible (the generic AnnealConfig defaults are SciPy's, for long runs on small
# problems); see benchmarks/results/generalisation-cpu.json. No local refinements during the
# search: the polish after it descends from its best points (each gradient site compiles a copy
# of the objective; compile-cpu.json), and local_lr is the polish's wide first step.
DOCKING_ANNEAL = AnnealConfig(
    num_chains=16,
    proposals_per_chain=16,
    max_steps=40,
    patience=4,
    hard_patience=12,
    tol=1e-4,
    initial_temp=50.0,
    local_every=10,
    local_steps=10,
    local_chains=0,
    local_method="adam",
    local_lr=0.01,
)
_BUDGET = ("num_chains", "proposals_per_chain", "max_steps", "patience")


@dataclass(frozen=True)
class SolverConfig:
    """Docking settings. Shape-fixing fields (counts) are static; the rest are traced values, so
    changing them between solves does not recompile.

    eps0: the collision cost's hinge margin (m), Eq. 7: the optimiser keeps this far away.
    min_clearance: what "collision-free" means in the verdict (m): the robot's exact geometry
        outside the contact region at least this far from the scene.
    reach_tol: keypoint reach tolerance (m).
    contact_radius: robot points within this distance of the target are the contact region,
        left out of the collision cost and of the clearance (0 = the paper's Eq. 7 exactly).
    query_inflation: the collision cost reads each query point as a sphere of this fraction of
        its covering radius (1 = conservative for the whole surface, 0 = bare points as in the
        paper); the answer is always verified with the robot's exact geometry.
    search_radius: half-width of the base search window around the target (m); it also sizes
        the field window the program reads, so it is a shape-fixing setting.
    search: "touch" (default): the annealer proposes yaw and arm joints and the base follows in
        closed form so that AK touches TK (``motojax.solver.touch``); "box": it searches base
        and arm joints over the whole box, as the paper's solver does.
    r_min, r_max: arm-margin bounds (m), Eq. 9; None = the robot's own.
    weights: per-term weights (keypoint, collision, smoothness, margin, region).
    anneal: the annealer's settings (``motojax.anneal.AnnealConfig``; ``DOCKING_ANNEAL``).
    num_chains, proposals_per_chain, max_steps, patience: the annealing budget, shortcuts for
        the same fields of ``anneal`` (given here, they replace those of ``anneal``, and
        ``local_chains`` is capped at ``num_chains``; read here, they are always ``anneal``'s).
    polish_steps, polish_lr: the final decaying descent from the best chains; its small first
        step (in box widths) follows the narrow valley of poses that touch TK.
    repair_steps: a descent on the criteria themselves (clearance, reach, radius) that replaces
        an infeasible answer when it finds a feasible one nearby (0 = off).
    trajectory_steps (T), max_base_step (m, rad), max_joint_step (rad or m),
        waypoint_proposals: Algorithm 1, T waypoints each at most one step from the last, each
        searched with waypoint_proposals proposals per round (``motojax.solver.trajectory``).
    max_base_speed (m/s), max_base_accel (m/s^2), max_yaw_rate (rad/s), max_joint_speed (rad/s
        or m/s): the limits ``result.trajectory_time`` keeps between consecutive waypoints.
    alternatives: up to this many other feasible docking poses, each at least
        min_separation (m) from the others in base position.
    retries: rounds in which the problems whose answer is infeasible are solved again with
        other seeds; a feasible answer of a retry replaces the infeasible one (0 = off). None:
        1 on a CPU, where only those problems run again, and 0 on an accelerator, where a
        retry runs a whole pass again (benchmarks/results/solve_batch-gpu.json).
    problems_per_pass: ``solve_batch`` solves its problems in passes of at most this many
        (vmapped within a pass, passes one after another), so that device memory grows with the
        pass, not with B; None = one problem a pass on a CPU (each stops at its own patience),
        else 2**20 proposals per annealing step and at most 1,024 problems a pass, fewer where
        the device's memory holds fewer (one more compile). A pass of one runs its problem
        unbatched. Another pass size is another program, whose float rounding the annealing
        may carry into another pose of about the same cost.
    fast_compile: on a CPU, compile the docking program with XLA's older loop emitter (the
        default): about a quarter less compile time than XLA's MLIR fusion emitters (False),
        whose solves can be up to a quarter faster (benchmarks/results/compile-cpu.json,
        compile_levers-cpu.json). No effect on an accelerator.
    gradients: how the polish and the repair descend, and how the touch stage matches the
        keypoint's height on a robot without a lift: "differences", central (descents) and
        forward (height) differences, 2 dof + 1 and dof - 2 evaluations a step in one vmapped
        call (the program compiles the objective forward only, and the user's terms need no
        derivatives), or "reverse", reverse-mode autodiff (one evaluation a step, a larger
        program; compile_levers-cpu.json). None (the default): "differences" on a CPU, where
        the compile is what a user waits for, "reverse" on an accelerator, where the solves
        are (the polish and the repair of a pass of 1,024 took 4x and 2.3x as long with
        differences on an H100: stages-gpu-343aabb.json against stages-gpu.json).
    collision_kernel: how the annealer's proposals (and ``mj.prepare``'s objective) compute the
        collision term: "jnp" (``kernels.costs.collision``) or "pallas", the fused kernel of
        ``kernels.pallas_collision`` (query-point transform, field read and hinge in one pass):
        for large batches of ``mj.prepare``'s objective, 2.08x the jnp rate on an H100
        (benchmarks/results/throughput-gpu.json), but the solve itself is slower with it (a pass
        of 1,024 problems in 0.683 s against 0.309 s on an H200, solve_batch-gpu-c787e6d.json),
        hence the default.
        Its derivatives are the jnp term's. Pallas compiles it for NVIDIA GPUs; elsewhere it
        runs interpreted, for tests only (slow). The verdict and the waypoints, small batches,
        keep the jnp term (each Pallas call site compiles a kernel of its own).
    """

    eps0: float = 0.05
    min_clearance: float = 0.02
    contact_radius: float = 0.1
    query_inflation: float = 0.5
    reach_tol: float = 0.02
    search_radius: float = 1.5
    search: str = "touch"
    r_min: float | None = None
    r_max: float | None = None
    weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    anneal: AnnealConfig = DOCKING_ANNEAL
    num_chains: int | None = None
    proposals_per_chain: int | None = None
    max_steps: int | None = None
    patience: int | None = None
    polish_steps: int = 40
    polish_lr: float = 0.001
    repair_steps: int = 100
    waypoint_proposals: int = 32
    alternatives: int = 3
    min_separation: float = 0.3
    problems_per_pass: int | None = None
    retries: int | None = None
    trajectory_steps: int = 40
    max_base_step: float = 0.15
    max_joint_step: float = 0.25
    max_base_speed: float = 0.5
    max_base_accel: float = 0.5
    max_yaw_rate: float = 1.0
    max_joint_speed: float = 1.0
    fast_compile: bool = True
    gradients: str | None = None
    collision_kernel: str = "jnp"

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        for name in ("eps0", "min_clearance", "contact_radius", "query_inflation"):
            put(name, V.positive(name, getattr(self, name), allow_zero=True))
        limits = ("max_base_speed", "max_base_accel", "max_yaw_rate", "max_joint_speed")
        for name in ("reach_tol", "search_radius", "max_base_step", "max_joint_step", *limits):
            put(name, V.positive(name, getattr(self, name)))
        put("polish_lr", V.positive("polish_lr", self.polish_lr))
        put("min_separation", V.positive("min_separation", self.min_separation, allow_zero=True))
        for name in ("r_min", "r_max"):
            if getattr(self, name) is not None:
                put(name, V.positive(name, getattr(self, name), allow_zero=True))
        if self.r_min is not None and self.r_max is not None and self.r_min > self.r_max:
            raise ValueError(f"r_min must be <= r_max, got r_min={self.r_min}, r_max={self.r_max}")
        put("weights", _weights(self.weights))
        V.choice("search", self.search, ("touch", "box"))
        V.choice("collision_kernel", self.collision_kernel, ("jnp", "pallas"))
        V.choice("gradients", self.gradients, (None, "differences", "reverse"))
        if not isinstance(self.fast_compile, bool | np.bool_):
            raise ValueError(f"fast_compile must be True or False, got {self.fast_compile!r}")
        put("fast_compile", bool(self.fast_compile))
        if not isinstance(self.anneal, AnnealConfig):
            raise ValueError(f"anneal must be an AnnealConfig, got {type(self.anneal).__name__}")
        given = {k: getattr(self, k) for k in _BUDGET if getattr(self, k) is not None}
        if "num_chains" in given:  # fewer chains than refined ones: refine them all
            chains = V.count("num_chains", given["num_chains"])
            given["local_chains"] = min(self.anneal.local_chains, chains)
        put("anneal", dataclasses.replace(self.anneal, **given))
        for name in _BUDGET:
            put(name, getattr(self.anneal, name))
        for name in ("trajectory_steps", "waypoint_proposals"):
            put(name, V.count(name, getattr(self, name)))
        if self.retries is not None:
            put("retries", V.count("retries", self.retries, minimum=0))
        for name in ("polish_steps", "repair_steps", "alternatives"):
            put(name, V.count(name, getattr(self, name), minimum=0))
        if self.problems_per_pass is not None:
            put("problems_per_pass", V.count("problems_per_pass", self.problems_per_pass))

    def margin_bounds(self, robot) -> tuple[float, float]:
        """(r_min, r_max): the config's, else the robot's; checked for order."""
        r_min = robot.r_min if self.r_min is None else self.r_min
        r_max = robot.r_max if self.r_max is None else self.r_max
        if r_min > r_max:
            raise ValueError(f"r_min must be <= r_max, got r_min={r_min}, r_max={r_max}")
        return r_min, r_max


@dataclass
class DockingResult:
    """The answer to one docking problem (NumPy arrays and Python numbers).

    q: (dof,) docking configuration; base: (3,) x, y, yaw; arm: (dof - 3,) arm joints.
    arm_name: the arm that touches TK.  keypoint: (3,) its keypoint at ``q``.
    reach_error: ||TK - AK|| (m).  clearance: minimum scene distance over the robot's dense
    verification points (m).  radius: horizontal keypoint-to-base distance (m).
    feasible: reach_error <= reach_tol, clearance >= min_clearance, r_min <= radius <= r_max,
    the base footprint inside the allowed region, joints in range, and a way for the base from
    the start to the docking pose on the floor.  reason: which criterion failed and by how much
    ("" when feasible).  report: every criterion with its value, threshold and margin.
    alternatives: other feasible docking poses (DockingResults), far apart in base position.
    terms: each cost term at ``q``.  cost: their sum.
    trajectory: (T+1, dof) from the start to ``q`` (Algorithm 1; the arm drives at the robot's
    ``tuck`` keyframe, else at the start's pose, and unfolds over the last steps); where it
    fails, ``stats["trajectory_note"]`` says how.  trajectory_time: (T+1,) seconds at which
    each waypoint is reached within the config's speed and acceleration limits.  stats:
    evaluations, steps, seconds, compile_seconds.
    """

    q: np.ndarray
    base: np.ndarray
    arm: np.ndarray
    arm_name: str
    keypoint: np.ndarray
    target: np.ndarray
    reach_error: float
    clearance: float
    radius: float
    feasible: bool
    reason: str
    terms: dict[str, float]
    cost: float
    trajectory: np.ndarray
    stats: dict[str, Any]
    report: dict[str, Any] = field(default_factory=dict)
    alternatives: list[DockingResult] = field(default_factory=list)
    trajectory_time: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        out = {}
        for key, value in self.__dict__.items():
            if key == "alternatives":
                value = [alt.to_dict() for alt in value]
            out[key] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    def summary(self) -> str:
        """A short human-readable table."""
        x, y, yaw = (float(v) for v in self.base)
        rows = [
            ("feasible", f"{self.feasible}" + (f"  ({self.reason})" if self.reason else "")),
            ("arm", self.arm_name),
            ("base", f"x {x:.3f} m, y {y:.3f} m, yaw {np.degrees(yaw):.1f} deg"),
            ("arm joints", np.array2string(self.arm, precision=3) + "  (m slide, rad hinge)"),
            ("reach error", f"{self.reach_error * 100:.2f} cm"),
            ("clearance", f"{self.clearance * 100:.2f} cm"),
            ("radius (margin)", f"{self.radius:.3f} m"),
            ("cost", f"{self.cost:.4f}"),
            ("solve time", f"{self.stats.get('seconds', float('nan')):.3f} s"),
        ]
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def as_targets(targets: Sequence | np.ndarray) -> np.ndarray:
    """(B, 3) finite targets, or ValueError naming the shape."""
    arr = np.asarray(targets, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"targets must have shape (B, 3) with B >= 1, got shape {arr.shape}")
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        raise ValueError(f"targets must be finite; rows {np.flatnonzero(bad).tolist()} are not")
    return arr
