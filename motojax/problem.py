"""Typed inputs and outputs: DockingProblem, SolverConfig, DockingResult.

Validation happens here, once, on the host: a bad value raises ``ValueError`` naming the field and
the value. Inside the compiled solver nothing raises.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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


def _positive(name: str, value: Any, allow_zero: bool = False) -> float:
    ok = isinstance(value, int | float | np.floating | np.integer) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _count(name: str, value: Any, minimum: int = 1) -> int:
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class DockingProblem:
    """One docking problem.

    target: (3,) target keypoint TK (m, world frame, z up).
    start: (dof,) configuration the robot starts from; None = the robot's home at the origin.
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
        if self.start is not None:
            start = np.asarray(self.start, dtype=np.float64)
            if start.ndim != 1 or not np.all(np.isfinite(start)):
                raise ValueError(f"start must be a 1-D finite configuration, got {self.start!r}")
            object.__setattr__(self, "start", start)
        if self.arm_offset is not None:
            object.__setattr__(self, "arm_offset", as_point("arm_offset", self.arm_offset))
        check_region(self.base_region)


def check_region(region: Any) -> None:
    """ValueError unless ``region`` is None, "anywhere" or a BaseRegion."""
    from motojax.region import BaseRegion

    if region is not None and region != "anywhere" and not isinstance(region, BaseRegion):
        raise ValueError(
            f"base_region must be a BaseRegion, None or 'anywhere', got {type(region).__name__}"
        )


@dataclass(frozen=True)
class SolverConfig:
    """Solver settings. Shape-fixing fields (counts) are static; the rest are traced values, so
    changing them between solves does not recompile.

    eps0: collision safety margin (m), Eq. 7.  reach_tol: keypoint reach tolerance (m).
    contact_radius: robot points within this distance of the target are the contact region,
        left out of the collision cost and of the clearance (0 = the paper's Eq. 7 exactly).
    query_inflation: the collision cost reads each query point as a sphere of this fraction of
        its covering radius (1 = conservative for the whole surface, 0 = bare points as in the
        paper); the answer is always verified with the dense check points.
    search_radius: half-width of the base search window around the target (m).
    r_min, r_max: arm-margin bounds (m), Eq. 9; None = the robot's own.
    weights: per-term weights (keypoint, collision, smoothness, margin).
    num_chains x proposals_per_chain: proposals evaluated per annealing step.
    max_steps, patience, tol: stopping rules (the solver always ends).
    local_every, local_steps, local_chains, local_method, local_lr: the annealer's periodic
        local search on its best chains (step sizes in box widths).
    polish_steps, polish_lr: the final decaying descent from the best chains; its small first
        step (1e-3 box widths: 3 mm of base on a 3 m window) is what lets it follow the narrow
        valley of poses that touch TK (0.01 measured: no improvement in 200 steps).
    repair_steps: a descent on the criteria themselves (dense clearance, reach, radius) that
        replaces an infeasible answer when it finds a feasible one nearby (0 = off).
    trajectory_steps (T), max_base_step (m, rad), max_joint_step (rad or m): Algorithm 1.
    alternatives: up to this many other feasible docking poses, each at least
        min_separation (m) from the others in base position.
    problems_per_pass: ``solve_batch`` solves its problems in passes of at most this many
        (vmapped within a pass, passes one after another), so that device memory grows with the
        pass, not with B; None = as many as make about 2**20 proposals per annealing step
        on a GPU (256 problems at the default 64 x 64), which already fills the card, and
        2**12 on a CPU (one problem at 64 x 64: each then stops at its own patience instead of
        waiting for the slowest problem of its pass). Pass sizes of two or more give the
        answers of one pass; a pass of one can differ from them in float rounding.
    """

    eps0: float = 0.05
    contact_radius: float = 0.1
    query_inflation: float = 0.5
    reach_tol: float = 0.02
    search_radius: float = 1.5
    r_min: float | None = None
    r_max: float | None = None
    weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    num_chains: int = 64
    proposals_per_chain: int = 64
    max_steps: int = 30
    patience: int = 6
    tol: float = 1e-4
    local_every: int = 10
    local_steps: int = 30
    local_chains: int = 8
    local_method: str = "adam"
    local_lr: float = 0.01
    polish_steps: int = 200
    polish_lr: float = 0.001
    repair_steps: int = 100
    initial_temp: float = 50.0
    waypoint_proposals: int = 256
    alternatives: int = 3
    min_separation: float = 0.3
    problems_per_pass: int | None = None
    trajectory_steps: int = 24
    max_base_step: float = 0.15
    max_joint_step: float = 0.25

    def __post_init__(self):
        _positive("eps0", self.eps0, allow_zero=True)
        _positive("contact_radius", self.contact_radius, allow_zero=True)
        _positive("query_inflation", self.query_inflation, allow_zero=True)
        _positive("reach_tol", self.reach_tol)
        _positive("search_radius", self.search_radius)
        _positive("max_base_step", self.max_base_step)
        _positive("max_joint_step", self.max_joint_step)
        _positive("tol", self.tol, allow_zero=True)
        _positive("polish_lr", self.polish_lr)
        for name in ("r_min", "r_max"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name), allow_zero=True)
        if self.r_min is not None and self.r_max is not None and self.r_min > self.r_max:
            raise ValueError(f"r_min must be <= r_max, got r_min={self.r_min}, r_max={self.r_max}")
        if not isinstance(self.weights, Mapping):
            raise ValueError(
                f"weights must be a mapping of term name to weight, got {self.weights!r}"
            )
        weights = dict(DEFAULT_WEIGHTS)
        for key, value in dict(self.weights).items():
            if key not in DEFAULT_WEIGHTS:
                raise ValueError(f"weights: unknown term {key!r}; terms: {list(DEFAULT_WEIGHTS)}")
            weights[key] = _positive(f"weights[{key!r}]", value, allow_zero=True)
        object.__setattr__(self, "weights", weights)
        for name in ("num_chains", "proposals_per_chain", "max_steps", "patience"):
            _count(name, getattr(self, name))
        _positive("initial_temp", self.initial_temp)
        _positive("local_lr", self.local_lr)
        if self.local_method not in ("adam", "lbfgs"):
            raise ValueError(f"local_method must be 'adam' or 'lbfgs', got {self.local_method!r}")
        _count("local_chains", self.local_chains, minimum=0)
        for name in ("local_every", "trajectory_steps", "waypoint_proposals"):
            _count(name, getattr(self, name))
        _count("local_steps", self.local_steps, minimum=0)
        _count("polish_steps", self.polish_steps, minimum=0)
        _count("repair_steps", self.repair_steps, minimum=0)
        _count("alternatives", self.alternatives, minimum=0)
        _positive("min_separation", self.min_separation, allow_zero=True)
        if self.problems_per_pass is not None:
            _count("problems_per_pass", self.problems_per_pass)
        if self.local_chains > self.num_chains:
            raise ValueError(
                f"local_chains must be <= num_chains ({self.num_chains}), got {self.local_chains}"
            )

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
    feasible: reach_error <= reach_tol, clearance >= eps0, r_min <= radius <= r_max and the
    base footprint inside the allowed region.  reason: which criterion failed and by how much
    ("" when feasible).  report: every criterion with its value, threshold and margin.
    alternatives: other feasible docking poses (DockingResults), far apart in base position.
    terms: each cost term at ``q``.  cost: their sum.
    trajectory: (T+1, dof) from the start to ``q``.  stats: evaluations, steps, seconds,
    compile_seconds.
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
        rows = [
            ("feasible", f"{self.feasible}" + (f"  ({self.reason})" if self.reason else "")),
            ("arm", self.arm_name),
            ("base x, y, yaw", np.array2string(self.base, precision=3)),
            ("arm joints", np.array2string(self.arm, precision=3)),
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
