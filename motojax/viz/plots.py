"""Top-down and side views of a docking answer: scene, robot footprints, trajectory, target."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure

from motojax.problem import DockingResult, SolverConfig
from motojax.robot import Robot
from motojax.viz._common import (
    _LINK_COLOURS,
    _PAD,
    _SIDE_SLAB,
    _draw_annulus,
    _draw_robot,
    _draw_scene,
    _draw_trajectory,
    _figure,
    _finish,
    _scene_points,
    _subsample,
    _title,
    _window,
    robot_pose,
)


def plot_topdown(
    robot: Robot,
    scene: Any,
    result: DockingResult,
    path: str | os.PathLike | None = None,
    start: Any = None,
    *,
    config: SolverConfig | None = None,
) -> Figure:
    """Top-down view of a docking result.

    Scene points (``scene``: a Scene, a ProceduralScene or (N, 3) points; at most 30k drawn,
    coloured by height; a ProceduralScene's objects are named), the target, the robot's base
    footprint and its arm direction (a line from the base centre to the arm keypoint) at
    ``start`` (dof,) (default: the first trajectory waypoint) and at the docking pose, the base
    path with heading (yaw) arrows and one arrow at the docking pose, and the reach annulus
    ``config.margin_bounds(robot)`` around the docking base centre. Returns the Figure; saves
    it to ``path`` when given.
    """
    config = config or SolverConfig()
    start = result.trajectory[0] if start is None else np.asarray(start, dtype=np.float64)
    arm = robot.arm_names.index(result.arm_name)
    at_start, docked = robot_pose(robot, start), robot_pose(robot, result.q)
    r_min, r_max = config.margin_bounds(robot)
    lo, hi = _window(
        result.trajectory[:, :2], result.target[:2], at_start.footprint, pad=max(_PAD, r_max)
    )
    fig, ax = _figure(7.0, 7.4)
    _draw_scene(fig, ax, scene, lo, hi)
    _draw_annulus(ax, docked.base, r_min, r_max)
    colour = "tab:blue" if result.feasible else "tab:red"
    _draw_trajectory(ax, result.trajectory, colour)
    _draw_robot(ax, at_start, arm, "0.45", "start: footprint, arm direction", dashed=True)
    _draw_robot(ax, docked, arm, colour, "docking pose: footprint, arm direction")
    ax.plot(*result.target[:2], "*", color="red", ms=16, mec="k", label="target", zorder=5)
    for i, alt in enumerate(result.alternatives):  # other feasible docking poses
        ax.plot(
            *alt.base[:2],
            "D",
            color="tab:orange",
            ms=7,
            mec="k",
            zorder=5,
            label="alternatives" if i == 0 else None,
        )
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x (m)", ylabel="y (m)")
    ax.set_aspect("equal")
    ax.set_title(_title(result), fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize=7, frameon=False)
    return _finish(fig, path)


def plot_side(
    robot: Robot,
    result: DockingResult,
    scene: Any = None,
    path: str | os.PathLike | None = None,
) -> Figure:
    """Side view of the docking pose in the vertical plane through the base centre along the
    arm (base centre to keypoint, horizontally).

    Robot check points are drawn by their distance along that direction (s) and height (z),
    coloured by the robot link (body) they lie on; the scene points within 0.15 m of that plane
    (a slab of the scene, so objects beside the arm do not hide it) are drawn behind them in
    grey. Returns the Figure.
    """
    pose = robot_pose(robot, result.q)
    arm = robot.arm_names.index(result.arm_name)
    u = pose.keypoints[arm, :2] - pose.base[:2]
    norm = np.linalg.norm(u)
    u = u / norm if norm > 1e-9 else np.array([np.cos(result.q[2]), np.sin(result.q[2])])
    n = np.array([-u[1], u[0]])

    def project(p: np.ndarray) -> np.ndarray:
        rel = p[..., :2] - pose.base[:2]
        return np.stack([rel @ u, p[..., 2]], axis=-1)

    robot_sz = project(pose.points)
    fig, ax = _figure(7.0, 5.0)
    if scene is not None:
        pts = _scene_points(scene)
        near = np.abs((pts[:, :2] - pose.base[:2]) @ n) < _SIDE_SLAB
        s_lo, s_hi = robot_sz[:, 0].min() - _PAD, robot_sz[:, 0].max() + _PAD
        sz = project(pts[near])
        sz = _subsample(sz[(sz[:, 0] > s_lo) & (sz[:, 0] < s_hi)])
        slab = f"scene within {_SIDE_SLAB:.2f} m of this plane"
        ax.scatter(sz[:, 0], sz[:, 1], s=2, color="0.55", linewidths=0, label=slab)
    _draw_links(ax, robot, robot_sz)
    ax.axhline(0.0, color="k", lw=1)
    ax.plot(*project(result.target), "*", color="red", ms=16, mec="k", label="target")
    ax.plot(*project(pose.keypoints[arm]), "o", color="tab:blue", ms=6, label="arm keypoint")
    ax.set(xlabel="along the arm from the base centre (m)", ylabel="z (m)")
    ax.set_aspect("equal")
    ax.set_title(_title(result), fontsize=10)
    legend = ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    for handle in legend.legend_handles:  # scatter dots legible in the legend
        if isinstance(handle, PathCollection):
            handle.set_sizes([12.0])
    return _finish(fig, path)


def _draw_links(ax, robot: Robot, robot_sz: np.ndarray) -> None:
    """The robot's check points (N, 2) in the side plane, one colour and legend entry per link
    (the body carrying the geom)."""
    model = robot.model
    bodies = model.geom_bodyid[robot.check_geom]
    for i, body in enumerate(np.unique(bodies)):
        on = bodies == body
        name = model.body(int(body)).name or f"body {body}"
        colour = _LINK_COLOURS[i % len(_LINK_COLOURS)]
        ax.scatter(*robot_sz[on].T, s=3, color=colour, linewidths=0, label=f"link {name}")
