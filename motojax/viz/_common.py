"""Host-side kinematics for plots (MuJoCo C) and the drawing pieces the plots share."""

from __future__ import annotations

import logging
import os
from typing import Any, NamedTuple

import matplotlib
import mujoco
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Wedge
from scipy.spatial import ConvexHull, QhullError

from motojax.problem import DockingResult
from motojax.robot import Robot

log = logging.getLogger("motojax")

MAX_PLOT_POINTS = 30_000


_DPI = 120


_PAD = 0.8  # metres of scene shown around the robot, target and trajectory


_LINK_COLOURS = (
    "tab:purple",
    "tab:green",
    "tab:orange",
    "tab:brown",
    "tab:olive",
    "tab:cyan",
    "tab:pink",
    "gold",
    "navy",
    "lime",
)  # not the target's red or the scene's grey


_POSITION_WORDS = {"low", "mid", "high", "side", "top", "front", "back"}  # target-name suffixes


_SIDE_SLAB = 0.15  # scene points within this distance of the side-view plane are drawn


_GEOM = {
    name: int(getattr(mujoco.mjtGeom, f"mjGEOM_{name.upper()}"))
    for name in ("box", "sphere", "ellipsoid", "capsule", "cylinder", "mesh")
}


class Pose(NamedTuple):
    """One configuration of the robot, from MuJoCo C kinematics (world frame).

    base: (3,) base centre (origin of the body carrying the yaw joint).
    keypoints: (K, 3) arm keypoint sites.
    points: (N_check, 3) the robot's dense check points on its collision geoms.
    footprint: (M, 2) convex outline of the base body's geoms projected on the floor.
    geom_xpos: (ngeom, 3) and geom_xmat: (ngeom, 3, 3) every geom's pose.
    """

    base: np.ndarray
    keypoints: np.ndarray
    points: np.ndarray
    footprint: np.ndarray
    geom_xpos: np.ndarray
    geom_xmat: np.ndarray


def robot_pose(robot: Robot, q: Any) -> Pose:
    """The :class:`Pose` of ``robot`` at configuration ``q`` (dof,), via ``mj_kinematics``."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (robot.dof,):
        raise ValueError(f"q must have shape ({robot.dof},), got {q.shape}")
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    for name, value in zip(robot.joint_names, q, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
    mujoco.mj_kinematics(model, data)
    xmat = data.geom_xmat.reshape(-1, 3, 3).copy()
    points = _geom_points(data.geom_xpos, xmat, robot.check_geom, robot.check_local)
    base_body = int(model.jnt_bodyid[model.joint(robot.base_joint_names[2]).id])
    on_base = model.geom_bodyid[robot.check_geom] == base_body
    sites = [model.site(s).id for s in robot.keypoint_sites]
    return Pose(
        base=data.xpos[base_body].copy(),
        keypoints=data.site_xpos[sites].copy(),
        points=points,
        footprint=_outline(points[on_base if on_base.any() else slice(None), :2]),
        geom_xpos=data.geom_xpos.copy(),
        geom_xmat=xmat,
    )


def _geom_points(xpos: np.ndarray, xmat: np.ndarray, geom: np.ndarray, local: np.ndarray):
    """(N, 3) world points p = x_geom + R_geom p_local for points fixed in geom frames."""
    return xpos[geom] + np.einsum("nij,nj->ni", xmat[geom], local)


def _outline(xy: np.ndarray) -> np.ndarray:
    """(M, 2) convex hull of points ``xy`` (N, 2), in order; the points themselves if flat."""
    try:
        return xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        return xy


def _scene_points(scene: Any) -> np.ndarray:
    """(N, 3) points of a motojax Scene, a ProceduralScene or an (N, 3) array."""
    points = getattr(scene, "points", scene)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"scene must be a Scene or (N, 3) points, got shape {points.shape}")
    return points


def _in_window(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    inside = np.all((points[:, :2] >= lo) & (points[:, :2] <= hi), axis=1)
    return points[inside]


def _subsample(points: np.ndarray, limit: int = MAX_PLOT_POINTS, seed: int = 0) -> np.ndarray:
    """At most ``limit`` rows of ``points`` (N, d), chosen with a fixed seed, sorted by the last
    column (height: the highest are drawn last, on top)."""
    if len(points) > limit:
        points = points[np.random.default_rng(seed).choice(len(points), limit, replace=False)]
    return points[np.argsort(points[:, -1])]


def _window(*xy: np.ndarray, pad: float) -> tuple[np.ndarray, np.ndarray]:
    """(2,) lower and upper corners of a square window around all the given (..., 2) points."""
    allxy = np.concatenate([np.reshape(p, (-1, 2)) for p in xy], axis=0)
    lo, hi = allxy.min(axis=0) - pad, allxy.max(axis=0) + pad
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    return centre - half, centre + half


def _figure(width: float = 7.0, height: float = 6.0) -> tuple[Figure, Any]:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    return fig, fig.add_subplot()


def _finish(fig: Figure, path: str | os.PathLike | None) -> Figure:
    if path is not None:
        fig.savefig(os.fspath(path))
        log.info("wrote %s", os.fspath(path))
    return fig


def _draw_robot(ax, pose: Pose, arm: int, colour: str, label: str, dashed: bool = False) -> None:
    """Footprint outline, base centre and the base-to-keypoint line (the arm direction) of one
    pose; ``label`` names the footprint and the line in the legend."""
    style = "--" if dashed else "-"
    ax.add_patch(
        Polygon(pose.footprint, closed=True, fill=not dashed, facecolor=colour, alpha=0.25)
    )
    ax.add_patch(Polygon(pose.footprint, closed=True, fill=False, edgecolor=colour, ls=style))
    kp = pose.keypoints[arm]
    ax.plot(*zip(pose.base[:2], kp[:2], strict=True), style, color=colour, lw=2, label=label)
    ax.plot(*kp[:2], "o", color=colour, ms=5)


def _draw_scene(fig, ax, scene: Any, lo: np.ndarray, hi: np.ndarray) -> None:
    """Scene points in the window coloured by height, and the names of the scene's objects
    where it has them (a ProceduralScene's target names)."""
    pts = _subsample(_in_window(_scene_points(scene), lo, hi))
    sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=1, cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, label="scene height z (m)", shrink=0.8)
    ax.scatter([], [], s=8, color=matplotlib.colormaps["viridis"](0.6), label="scene points")
    labels = {n: xy for n, xy in _object_labels(scene).items() if np.all((xy >= lo) & (xy <= hi))}
    placed: list[np.ndarray] = []
    span = float(np.max(hi - lo))
    for name, xy in labels.items():
        ax.plot(*xy, ".", color="0.1", ms=3, zorder=6)
        lift = 0  # lines of text this label moves down so it does not cover a neighbour
        while any(
            abs(xy[0] - p[0]) < 0.16 * span and abs(xy[1] - 0.03 * span * lift - p[1]) < 0.03 * span
            for p in placed
        ):
            lift += 1
        placed.append(xy - [0.0, 0.03 * span * lift])
        ax.annotate(
            name.replace("_", " "),
            xy,
            xytext=(0, 5 - 9 * lift),
            textcoords="offset points",
            fontsize=7,
            color="0.1",
            ha="center",
            va="bottom",
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75},
            zorder=6,
        )


def _object_labels(scene: Any) -> dict[str, np.ndarray]:
    """{object name: (2,) xy} from the scene's named targets (``fridge_handle_low`` and
    ``fridge_handle_high`` are both on ``fridge_handle``); {} when the scene names none."""
    names, targets = getattr(scene, "target_names", None), getattr(scene, "targets", None)
    if not names or targets is None:
        return {}
    groups: dict[str, list[np.ndarray]] = {}
    for name, p in zip(names, np.asarray(targets, dtype=np.float64), strict=True):
        head, _, tail = name.rpartition("_")
        groups.setdefault(head if head and tail in _POSITION_WORDS else name, []).append(p[:2])
    return {name: np.mean(xy, axis=0) for name, xy in groups.items()}


def _draw_annulus(ax, centre: np.ndarray, r_min: float, r_max: float) -> None:
    """The arm's reach annulus r_min..r_max (Eq. 9) around the base centre."""
    ax.add_patch(
        Wedge(centre[:2], r_max, 0, 360, width=r_max - r_min, color="tab:green", alpha=0.12)
    )
    for r in (r_min, r_max):
        ax.add_patch(Circle(centre[:2], r, fill=False, ec="tab:green", ls=":", lw=1))
    ax.plot([], [], ":", color="tab:green", label=f"reach {r_min:.2f}-{r_max:.2f} m")


def _title(result: DockingResult) -> str:
    if result.feasible:
        return f"docked: reach error {result.reach_error * 100:.1f} cm, feasible"
    reason = result.reason if len(result.reason) <= 60 else result.reason[:57] + "..."
    return f"not feasible: {reason}"
