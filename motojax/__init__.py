"""motojax: a JAX-accelerated batch docking solver for mobile manipulation.

The MoTo optimisation (CoRL 2025) as pure, batched JAX: find a base pose and arm joints such that
the arm keypoint touches the target keypoint, the robot clears the scene, keeps its arm margin and
moves smoothly from where it starts.
"""

from motojax import _cache, costs, keypoints, scenes  # noqa: F401 (_cache: on import)
from motojax.problem import DockingProblem, DockingResult, SolverConfig
from motojax.robot import Robot, load_robot
from motojax.scene import Scene
from motojax.solver import evaluate, solve, solve_batch, solve_sequence

__all__ = [
    "DockingProblem",
    "DockingResult",
    "Robot",
    "Scene",
    "SolverConfig",
    "costs",
    "evaluate",
    "keypoints",
    "load_robot",
    "scenes",
    "solve",
    "solve_batch",
    "solve_sequence",
]
