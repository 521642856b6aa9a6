"""Cost heat-maps over base positions: where around the target the base could stand."""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from motojax.problem import DockingProblem, SolverConfig
from motojax.robot import Robot
from motojax.solver import evaluate
from motojax.viz._common import _figure, _finish, _in_window, _scene_points, _subsample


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
