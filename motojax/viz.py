"""Plots and scene export for docking problems: top-down and side views, cost heat maps, GLB.

Everything here runs on the host: robot poses come from MuJoCo C (``mj_kinematics`` on
``robot.model``), drawings from matplotlib ``Figure`` objects built without pyplot, so nothing
needs a display and no global figure state is kept (the Agg canvas renders them). Every plotting
function returns its ``Figure`` and also saves it when ``path`` is given; in a notebook the
returned figure displays itself. Only :func:`docking_heatmap` runs the solver's compiled
objective (``motojax.evaluate``) once.

    fig = viz.plot_topdown(robot, scene, result, path="docking.png")
    fig, heat = viz.docking_heatmap(robot, scene, problem)   # heat.cost: (ny, nx)
    viz.export_glb(robot, procedural_scene, result.q, "docking.glb")
"""

from __future__ import annotations

import logging
import os
from typing import Any, NamedTuple

import matplotlib
import mujoco
import numpy as np
import trimesh
from matplotlib.collections import PathCollection
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch, Polygon, Wedge
from scipy.spatial import ConvexHull, QhullError

from motojax.problem import DockingProblem, DockingResult, SolverConfig
from motojax.robot import Robot
from motojax.solver import evaluate

log = logging.getLogger("motojax")

MAX_PLOT_POINTS = 30_000
_DPI = 120
_PAD = 0.8  # metres of scene shown around the robot, target and trajectory
_MAX_ARROWS = 12
_ARROW_SPACING = 0.25  # metres of base path between heading arrows (closer ones pile up)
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


# ---------------------------------------------------------------------- host-side kinematics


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


# ---------------------------------------------------------------------- shared drawing pieces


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


def _draw_trajectory(ax, trajectory: np.ndarray, dock_colour: str) -> None:
    """Base path (x, y) with heading (yaw) arrows along it, at most ``_MAX_ARROWS`` and at least
    ``_ARROW_SPACING`` apart, and one arrow at the docking pose."""
    ax.plot(trajectory[:, 0], trajectory[:, 1], ".-", color="0.2", lw=1, ms=3, label="base path")
    along = _arrow_waypoints(trajectory[:, :2])
    for t, colour, label in (
        (trajectory[along], "0.2", "base heading (yaw)"),
        (trajectory[-1:], dock_colour, "docking heading (yaw)"),
    ):
        if len(t):
            ax.quiver(
                t[:, 0],
                t[:, 1],
                np.cos(t[:, 2]),
                np.sin(t[:, 2]),
                color=colour,
                angles="xy",
                scale_units="xy",
                scale=4.0,
                width=0.005,
                zorder=4,
                label=label,
            )


def _arrow_waypoints(xy: np.ndarray) -> np.ndarray:
    """Indices of the waypoints ``xy`` (T+1, 2) that get a heading arrow: the first, then each
    one at least ``_ARROW_SPACING`` (and 1/_MAX_ARROWS of the path) past the previous arrow and
    as far from the last waypoint, which gets its own arrow."""
    length = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
    spacing = max(_ARROW_SPACING, length / _MAX_ARROWS)
    picked = []
    for i in range(len(xy) - 1):
        if np.linalg.norm(xy[i] - xy[-1]) < spacing:
            continue
        if not picked or np.linalg.norm(xy[i] - xy[picked[-1]]) >= spacing:
            picked.append(i)
    return np.asarray(picked, dtype=int)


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


# ---------------------------------------------------------------------- public plots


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


class HeatMap(NamedTuple):
    """Best objective over base positions (see :func:`docking_heatmap`).

    x: (nx,) and y: (ny,) cell centres (m). cost: (ny, nx) lowest objective over the cell's
    samples. collision: (ny, nx) the collision term of that best sample (> 0: even the best
    sample touches the scene). terms: {name: (ny, nx)} every term of the best sample.
    q: (ny, nx, dof) the best sample itself. samples: samples evaluated per cell.
    """

    x: np.ndarray
    y: np.ndarray
    cost: np.ndarray
    collision: np.ndarray
    terms: dict[str, np.ndarray]
    q: np.ndarray
    samples: int

    def best(self) -> tuple[float, float]:
        """(x, y) centre of the lowest-cost cell."""
        iy, ix = np.unravel_index(np.argmin(self.cost), self.cost.shape)
        return float(self.x[ix]), float(self.y[iy])


def heatmap_values(
    robot: Robot,
    scene: Any,
    problem: DockingProblem,
    config: SolverConfig | None = None,
    extent: float = 1.5,
    resolution: float = 0.1,
    samples: int | None = None,
    seed: int = 0,
    extra_terms: dict | None = None,
    max_evaluations: int = 100_000,
) -> HeatMap:
    """The :class:`HeatMap` values of :func:`docking_heatmap`, without drawing."""
    if not (extent > 0 and resolution > 0):
        raise ValueError(f"extent and resolution must be > 0, got {extent}, {resolution}")
    offsets = np.arange(-extent, extent + 0.5 * resolution, resolution)
    xs, ys = problem.target[0] + offsets, problem.target[1] + offsets
    cells = len(xs) * len(ys)
    if samples is None:
        samples = int(np.clip(max_evaluations // cells, 8, 512))
    q = _cell_samples(robot, xs, ys, samples, seed)  # (cells, samples, dof)
    total, terms = evaluate(robot, scene, problem, q, config, extra_terms=extra_terms)
    best = np.argmin(total, axis=1)
    rows = np.arange(cells)

    def grid(values: np.ndarray) -> np.ndarray:  # (cells, samples, ...) -> (ny, nx, ...)
        picked = values[rows, best]
        return picked.reshape((len(ys), len(xs), *picked.shape[1:]))

    picked = {name: grid(v) for name, v in terms.items()}
    return HeatMap(
        x=xs,
        y=ys,
        cost=grid(total),
        collision=picked.get("collision", np.zeros((len(ys), len(xs)))),
        terms=picked,
        q=grid(q),
        samples=samples,
    )


def _cell_samples(robot: Robot, xs: np.ndarray, ys: np.ndarray, samples: int, seed: int):
    """(cells, samples, dof) configurations: the cell's base (x, y), random yaw and arm joints.

    The same random yaw/arm samples are used in every cell (common random numbers), so
    differences between cells come from the base position, not from the draw.
    """
    rng = np.random.default_rng(seed)
    draw = rng.uniform(robot.lower, robot.upper, size=(samples, robot.dof))
    draw[:, 2] = rng.uniform(-np.pi, np.pi, size=samples)
    gx, gy = np.meshgrid(xs, ys)  # (ny, nx), row-major: cell index = iy * nx + ix
    q = np.broadcast_to(draw, (gx.size, samples, robot.dof)).copy()
    q[:, :, 0] = gx.reshape(-1, 1)
    q[:, :, 1] = gy.reshape(-1, 1)
    return q.astype(np.float32)


def docking_heatmap(
    robot: Robot,
    scene: Any,
    problem: DockingProblem,
    config: SolverConfig | None = None,
    extent: float = 1.5,
    resolution: float = 0.1,
    samples: int | None = None,
    seed: int = 0,
    path: str | os.PathLike | None = None,
    extra_terms: dict | None = None,
    *,
    max_evaluations: int = 100_000,
) -> tuple[Figure, HeatMap]:
    """Where can the robot dock? The best objective over base positions (x, y).

    The square ``target.xy ± extent`` is cut into cells ``resolution`` wide; each cell's base
    (x, y) is paired with ``samples`` random yaw + arm configurations (default: as many as keep
    cells x samples <= ``max_evaluations``) and all of them are scored with the solver's own
    objective (the four MoTo terms plus ``extra_terms``) in ONE call of ``motojax.evaluate`` on
    a (cells, samples, dof) batch. Each cell shows the lowest cost (log colour scale); hatched
    cells are those where even the best sample collides (collision term > 0), so they can be
    told apart from cells that are merely out of reach. ``scene`` must be a motojax Scene.

    Returns ``(fig, heat)``: the Figure and the :class:`HeatMap` values (``heat.cost`` (ny, nx),
    ``heat.collision``, ``heat.terms``, ``heat.q``, ``heat.best()``).
    """
    heat = heatmap_values(
        robot,
        scene,
        problem,
        config,
        extent=extent,
        resolution=resolution,
        samples=samples,
        seed=seed,
        extra_terms=extra_terms,
        max_evaluations=max_evaluations,
    )
    fig, ax = _figure()
    half = resolution / 2
    box = (heat.x[0] - half, heat.x[-1] + half, heat.y[0] - half, heat.y[-1] + half)
    positive = heat.cost[heat.cost > 0]
    vmin = max(float(positive.min()) if positive.size else 1e-3, 1e-3)
    img = ax.imshow(
        np.maximum(heat.cost, vmin),
        origin="lower",
        extent=box,
        cmap="magma_r",
        norm=LogNorm(vmin=vmin, vmax=max(float(heat.cost.max()), vmin * 10)),
        interpolation="nearest",
    )
    fig.colorbar(img, ax=ax, label=f"best cost over {heat.samples} samples (log)", shrink=0.8)
    _hatch_collisions(ax, heat)
    lo, hi = np.array(box[::2]), np.array(box[1::2])
    obstacles = _subsample(_in_window(_scene_points(scene), lo, hi), 20_000)
    ax.scatter(obstacles[:, 0], obstacles[:, 1], s=0.3, color="tab:cyan", alpha=0.4, lw=0)
    ax.plot(*problem.target[:2], "*", color="red", ms=16, mec="k", label="target")
    ax.plot(*heat.best(), "o", mfc="none", mec="tab:green", ms=12, mew=2, label="best cell")
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Patch(facecolor="none", edgecolor="0.3", hatch="///", label="collides"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.8)
    ax.set(xlim=box[:2], ylim=box[2:], xlabel="base x (m)", ylabel="base y (m)")
    ax.set_title("best docking cost per base position (scene points in cyan)", fontsize=10)
    return _finish(fig, path), heat


def _hatch_collisions(ax, heat: HeatMap) -> None:
    hit = (heat.collision > 0).astype(float)
    if hit.any() and hit.shape[0] > 1 and hit.shape[1] > 1:
        gx, gy = np.meshgrid(heat.x, heat.y)
        ax.contourf(gx, gy, hit, levels=[0.5, 1.5], colors="none", hatches=["///"])
        ax.contour(gx, gy, hit, levels=[0.5], colors="0.3", linewidths=0.8)


# ---------------------------------------------------------------------- GLB export


def export_glb(
    robot: Robot,
    scene_or_mesh: Any,
    q: Any,
    path: str | os.PathLike,
    *,
    target: Any = None,
) -> trimesh.Scene:
    """Write the scene and the robot at ``q`` (dof,) to a binary glTF (``.glb``) file.

    ``scene_or_mesh``: a ProceduralScene (its mesh is used), a trimesh Trimesh or Scene, a
    motojax Scene or (N, 3) points (a point cloud coloured by height), or None (robot only).
    The robot is drawn as its collision geoms (boxes, spheres, capsules, cylinders, ellipsoids,
    meshes) placed by MuJoCo C ``mj_kinematics``. ``target`` (3,) adds a small red sphere.
    Returns the trimesh Scene that was written.
    """
    out = trimesh.Scene()
    _add_scene(out, scene_or_mesh)
    pose = robot_pose(robot, q)
    for g in robot.collision_geoms:
        mesh = _geom_mesh(robot.model, int(g))
        if mesh is None:
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = pose.geom_xmat[g], pose.geom_xpos[g]
        mesh.apply_transform(T)
        name = robot.model.geom(int(g)).name or f"geom{g}"
        out.add_geometry(mesh, geom_name=f"robot_{name}", node_name=f"robot_{name}")
    if target is not None:
        ball = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
        ball.apply_translation(np.asarray(target, dtype=np.float64))
        ball.visual.face_colors = (230, 30, 30, 255)
        out.add_geometry(ball, geom_name="target", node_name="target")
    out.export(os.fspath(path), file_type="glb")
    log.info("wrote %s", os.fspath(path))
    return out


def _add_scene(out: trimesh.Scene, scene_or_mesh: Any) -> None:
    obj = getattr(scene_or_mesh, "mesh", scene_or_mesh)  # a ProceduralScene carries its mesh
    if obj is None:
        return
    if isinstance(obj, trimesh.Scene):
        for name, geom in obj.geometry.items():
            out.add_geometry(geom, geom_name=f"scene_{name}")
    elif isinstance(obj, trimesh.Trimesh | trimesh.PointCloud):
        out.add_geometry(obj, geom_name="scene", node_name="scene")
    else:
        pts = _scene_points(obj)
        out.add_geometry(
            trimesh.PointCloud(pts, colors=_height_colours(pts[:, 2])),
            geom_name="scene_points",
            node_name="scene_points",
        )


def _height_colours(z: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 RGBA viridis colours of heights ``z`` (N,)."""
    span = max(float(np.ptp(z)), 1e-9) if len(z) else 1.0
    rgba = matplotlib.colormaps["viridis"]((z - (z.min() if len(z) else 0.0)) / span)
    return (rgba * 255).astype(np.uint8)


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """A trimesh of geom ``g`` in its own frame, coloured with its rgba; None for planes etc."""
    kind, size = int(model.geom_type[g]), model.geom_size[g]
    if kind == _GEOM["box"]:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif kind == _GEOM["sphere"]:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == _GEOM["ellipsoid"]:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size)
    elif kind == _GEOM["capsule"]:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0])
    elif kind == _GEOM["cylinder"]:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1])
    elif kind == _GEOM["mesh"]:
        mesh = _model_mesh(model, int(model.geom_dataid[g]))
    else:
        log.debug("export_glb: geom %d of type %d is not drawn", g, kind)
        return None
    mesh.visual.face_colors = np.clip(model.geom_rgba[g] * 255, 0, 255).astype(np.uint8)
    return mesh


def _model_mesh(model: mujoco.MjModel, mesh_id: int) -> trimesh.Trimesh:
    """A MuJoCo mesh asset (vertices already in the geom frame after compilation)."""
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf])
