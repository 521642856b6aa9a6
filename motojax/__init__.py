"""motojax: a JAX-accelerated batch docking solver for mobile manipulation.

The MoTo optimisation (CoRL 2025) as pure, batched JAX: find a base pose and arm joints such that
the arm keypoint touches the target keypoint, the robot clears the scene, keeps its arm margin and
moves smoothly from where it starts.
"""

from motojax import (
    _cache,  # noqa: F401 (on import: JAX's persistent cache)
    anneal,
    costs,
    keypoints,
    region,
    scenes,
)
from motojax.anneal import AnnealConfig
from motojax.client import DockingClient, DockingServiceError
from motojax.pipeline import dock_from_views
from motojax.problem import DockingProblem, DockingResult, SolverConfig
from motojax.robot import Robot, load_robot
from motojax.scene import Scene
from motojax.solver import (
    Prepared,
    evaluate,
    prepare,
    solve,
    solve_batch,
    solve_sequence,
    verify,
)

__all__ = [
    "AnnealConfig",
    "DockingClient",
    "DockingProblem",
    "DockingResult",
    "DockingServiceError",
    "Prepared",
    "Robot",
    "Scene",
    "SolverConfig",
    "anneal",
    "costs",
    "dock_from_views",
    "evaluate",
    "keypoints",
    "load_robot",
    "prepare",
    "region",
    "scenes",
    "solve",
    "solve_batch",
    "solve_sequence",
    "verify",
]
