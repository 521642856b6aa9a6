"""Top-down and side views of a docking answer: scene, robot footprints, the driven path with
its time, the arm along the path, target; and both views side by side."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure

from motojax.problem import DockingResult, SolverConfig
from motojax.robot import Robot
from motojax.viz._common import (
    _DPI,
    _LINK_COLOURS,
    _PAD,
    _SIDE_SLAB,
    Pose,
    _draw_annulus,
    _draw_robot,
    _draw_scene,
    _figure,
    _finish,
    _scene_points,
    _subsample,
    _title,
    _window,
    robot_pose,
)
from motojax.viz._path import _draw_trajectory, _path_note, _times, _unfold_waypoints

_GHOST_ALPHA = (0.08, 0.3)  # earliest and latest ghost: the later the darker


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
    path through its waypoints with time labels (``result.trajectory_time``, about one a second,
    at most 8), heading (yaw) arrows and one arrow at the docking pose, drawn red and dashed
    with the check's note in the title when ``stats["trajectory_ok"]`` is False, and the reach
    annulus ``config.margin_bounds(robot)`` around the docking base centre. Returns the Figure;
    saves it to ``path`` when given.
    """
    fig, ax = _figure(7.0, 7.4)
    _topdown(fig, ax, robot, scene, result, start, config or SolverConfig())
    ax.set_title(_title(result) + _path_note(result), fontsize=10)
    return _finish(fig, path)


def plot_side(
    robot: Robot,
    result: DockingResult,
    scene: Any = None,
    path: str | os.PathLike | None = None,
    *,
    along_path: int = 0,
) -> Figure:
    """Side view of the docking pose in the vertical plane through the base centre along the
    arm (base centre to keypoint, horizontally).

    Robot check points are drawn by their distance along that direction (s) and height (z),
    coloured by the robot link (body) they lie on; the scene points within 0.15 m of that plane
    (a slab of the scene, so objects beside the arm do not hide it) are drawn behind them in
    grey. ``along_path`` > 0 also draws the robot ghosted (faint, in the same plane) at up to
    that many waypoints of the trajectory's last stretch, where the arm unfolds, with the arm
    keypoint's way to the target. Returns the Figure; saves it to ``path`` when given.
    """
    fig, ax = _figure(7.0, 5.0)
    _side(ax, robot, result, scene, along_path)
    ax.set_title(_title(result), fontsize=10)
    return _finish(fig, path)


def plot_docking(
    robot: Robot,
    scene: Any,
    result: DockingResult,
    path: str | os.PathLike | None = None,
    start: Any = None,
    *,
    config: SolverConfig | None = None,
    along_path: int = 4,
) -> Figure:
    """The top-down view (left, as :func:`plot_topdown`) and the side view with the arm at
    ``along_path`` waypoints (right, as :func:`plot_side`) of one docking result in one figure,
    the verdict and the trajectory check's note above both. Returns the Figure; saves it to
    ``path`` when given (``motojax solve --plot``)."""
    fig = Figure(figsize=(15.0, 8.0), dpi=_DPI, layout="constrained")
    top, side = fig.subplots(1, 2, width_ratios=(1.25, 1.0))
    _topdown(fig, top, robot, scene, result, start, config or SolverConfig())
    _side(side, robot, result, scene, along_path)
    top.set_title("from above: the driven path", fontsize=10)
    side.set_title("from the side: the arm along the path", fontsize=10)
    fig.suptitle(_title(result) + _path_note(result), fontsize=11)
    return _finish(fig, path)


def _topdown(fig, ax, robot, scene, result: DockingResult, start, config: SolverConfig) -> None:
    """Draws :func:`plot_topdown`'s view, but its title, on ``ax`` of ``fig``."""
    start = result.trajectory[0] if start is None else np.asarray(start, dtype=np.float64)
    arm = robot.arm_names.index(result.arm_name)
    at_start, docked = robot_pose(robot, start), robot_pose(robot, result.q)
    r_min, r_max = config.margin_bounds(robot)
    lo, hi = _window(
        result.trajectory[:, :2], result.target[:2], at_start.footprint, pad=max(_PAD, r_max)
    )
    _draw_scene(fig, ax, scene, lo, hi)
    _draw_annulus(ax, docked.base, r_min, r_max)
    colour = "tab:blue" if result.feasible else "tab:red"
    _draw_trajectory(ax, result, colour)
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
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=2, fontsize=7, frameon=False)


def _side(ax, robot: Robot, result: DockingResult, scene: Any, along_path: int) -> None:
    """Draws :func:`plot_side`'s view, but its title, on ``ax``."""
    pose = robot_pose(robot, result.q)
    arm = robot.arm_names.index(result.arm_name)
    origin, u = _side_plane(pose, arm, result.q)
    robot_sz = _project(pose.points, origin, u)
    picked = _unfold_waypoints(result.trajectory, along_path)
    ghosts = [robot_pose(robot, result.trajectory[i]) for i in picked]
    ghost_sz = [_project(g.points, origin, u) for g in ghosts]
    if scene is not None:
        s = np.concatenate([robot_sz[:, 0], *(g[:, 0] for g in ghost_sz)])
        _draw_slab(ax, scene, origin, u, s.min() - _PAD, s.max() + _PAD)
    if ghosts:
        way = np.stack([g.keypoints[arm] for g in ghosts] + [pose.keypoints[arm]])
        _draw_ghosts(ax, ghost_sz, picked, _times(result), _project(way, origin, u))
    _draw_links(ax, robot, robot_sz)
    ax.axhline(0.0, color="k", lw=1)
    ax.plot(*_project(result.target, origin, u), "*", color="red", ms=16, mec="k", label="target")
    kp = _project(pose.keypoints[arm], origin, u)
    ax.plot(*kp, "o", color="tab:blue", ms=6, label="arm keypoint")
    ax.set(xlabel="along the arm from the base centre (m)", ylabel="z (m)")
    ax.set_aspect("equal")
    legend = ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    for handle in legend.legend_handles:  # scatter dots legible in the legend
        if isinstance(handle, PathCollection):
            handle.set_sizes([12.0])
            handle.set_alpha(max(handle.get_alpha() or 1.0, 0.5))


def _side_plane(pose: Pose, arm: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(2,) origin (the base centre) and (2,) unit direction u of the side plane: base centre
    to arm keypoint, the base heading (yaw) when the keypoint is over the centre."""
    u = pose.keypoints[arm, :2] - pose.base[:2]
    norm = np.linalg.norm(u)
    u = u / norm if norm > 1e-9 else np.array([np.cos(q[2]), np.sin(q[2])])
    return pose.base[:2], u


def _project(p: np.ndarray, origin: np.ndarray, u: np.ndarray) -> np.ndarray:
    """(..., 2) side-plane coordinates (s along u from origin, z) of world points p (..., 3)."""
    return np.stack([(p[..., :2] - origin) @ u, p[..., 2]], axis=-1)


def _draw_slab(ax, scene: Any, origin: np.ndarray, u: np.ndarray, s_lo: float, s_hi: float) -> None:
    """Scene points within ``_SIDE_SLAB`` of the side plane and between s_lo and s_hi, grey."""
    pts = _scene_points(scene)
    near = np.abs((pts[:, :2] - origin) @ np.array([-u[1], u[0]])) < _SIDE_SLAB
    sz = _project(pts[near], origin, u)
    sz = _subsample(sz[(sz[:, 0] > s_lo) & (sz[:, 0] < s_hi)])
    slab = f"scene within {_SIDE_SLAB:.2f} m of this plane"
    ax.scatter(sz[:, 0], sz[:, 1], s=2, color="0.55", linewidths=0, label=slab)


def _draw_ghosts(
    ax, ghost_sz: list[np.ndarray], picked: np.ndarray, times: np.ndarray, way_sz: np.ndarray
) -> None:
    """The robot's check points (N, 2) in the side plane at each of the ``picked`` waypoints,
    faint blue (one collection each, gid ``ghost``), earlier ones fainter, one legend entry
    naming the waypoints and their span of time; and the keypoint's way ``way_sz`` (k + 1, 2)
    through them to the docking pose."""
    when = f"\n({times[picked[0]]:.1f}-{times[picked[-1]]:.1f} s)" if len(times) else ""
    alphas = np.linspace(*_GHOST_ALPHA, len(ghost_sz))
    for k, (sz, alpha) in enumerate(zip(ghost_sz, alphas, strict=True)):
        label = f"robot at waypoints {', '.join(map(str, picked))}{when}" if k == 0 else None
        ax.scatter(
            *sz.T, s=3, color="tab:blue", alpha=alpha, linewidths=0, gid="ghost", label=label
        )
    ax.plot(*way_sz.T, ":", color="tab:blue", lw=1, label="arm keypoint along the path")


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
