"""The driven path in the plots: waypoints with their time, heading arrows, the trajectory
check's verdict, and which waypoints the side view shows the arm at."""

from __future__ import annotations

import math

import numpy as np

from motojax.problem import DockingResult

_MAX_ARROWS = 12


_ARROW_SPACING = 0.25  # metres of base path between heading arrows (closer ones pile up)


_MAX_TIME_LABELS = 8  # more labels crowd a long drive


_TIME_LABEL_SPACING = 0.15  # metres between labelled time marks (a label's width at 7 pt)


_STILL = 1e-3  # rad or m: two waypoints closer than this in every coordinate are the same


def _path_style(result: DockingResult) -> tuple[str, str, str]:
    """(colour, line style, legend label) of the base path: dark and solid when the trajectory
    check passed (``stats["trajectory_ok"]``), red and dashed when it failed, and the drive's
    waypoints and duration in the label."""
    n, times = len(result.trajectory), _times(result)
    label = f"base path, {n} waypoints" + (f", {times[-1]:.1f} s" if len(times) else "")
    ok = result.stats.get("trajectory_ok")
    if ok is None:
        return "0.2", "-", label
    if ok:
        return "0.2", "-", f"{label}, every waypoint clear"
    return "tab:red", "--", f"{label}: trajectory check failed"


def _path_note(result: DockingResult) -> str:
    """A title line with the trajectory check's note when it failed, else ""."""
    if result.stats.get("trajectory_ok", True):
        return ""
    note = result.stats.get("trajectory_note") or "trajectory check failed"
    return "\npath: " + (note if len(note) <= 80 else note[:77] + "...")


def _times(result: DockingResult) -> np.ndarray:
    """(T+1,) waypoint times, or (0,) when the result carries none for its trajectory."""
    times = np.asarray(result.trajectory_time, dtype=np.float64)
    return times if len(times) == len(result.trajectory) else np.zeros(0)


def _time_step(duration: float) -> float:
    """Seconds between time labels on a drive of ``duration`` s: about one a second, a 1-2-5
    step long enough for at most ``_MAX_TIME_LABELS`` labels, and at least one label (half the
    drive) on a drive shorter than two seconds."""
    least = max(duration / _MAX_TIME_LABELS, min(1.0, duration / 2))
    decade = 10.0 ** math.floor(math.log10(least))
    return next(m * decade for m in (1, 2, 5, 10) if m * decade >= least * (1 - 1e-9))


def _time_marks(
    trajectory: np.ndarray, times: np.ndarray, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """(n,) times k * step (k = 1..n, within the drive) and (n, 2) base positions then, linear
    between waypoints (``trajectory`` (T+1, dof), ``times`` (T+1,) non-decreasing)."""
    ticks = step * np.arange(1, math.floor(times[-1] / step * (1 + 1e-9)) + 1)
    xy = np.stack([np.interp(ticks, times, trajectory[:, i]) for i in (0, 1)], axis=-1)
    return ticks, xy


def _time_text(t: float, step: float) -> str:
    """``1.0 s``, ``0.5 s``, ``0.05 s``: as many decimals as the step needs, at least one."""
    return f"{t:.{max(1, math.ceil(-math.log10(step) - 1e-9))}f} s"


def _draw_trajectory(ax, result: DockingResult, dock_colour: str) -> None:
    """Base path (x, y) through its waypoints, styled by the trajectory check, with its time
    labels, heading (yaw) arrows along it and one arrow at the docking pose."""
    trajectory = result.trajectory
    colour, style, label = _path_style(result)
    ax.plot(
        trajectory[:, 0],
        trajectory[:, 1],
        ls=style,
        marker=".",
        color=colour,
        lw=1,
        ms=3,
        label=label,
        gid="base path",
    )
    _draw_time_marks(ax, trajectory, _times(result), colour)
    along = _arrow_waypoints(trajectory[:, :2])
    for t, c, name in (
        (trajectory[along], colour, "base heading (yaw)"),
        (trajectory[-1:], dock_colour, "docking heading (yaw)"),
    ):
        if len(t):
            ax.quiver(
                t[:, 0],
                t[:, 1],
                np.cos(t[:, 2]),
                np.sin(t[:, 2]),
                color=c,
                angles="xy",
                scale_units="xy",
                scale=4.0,
                width=0.005,
                zorder=4,
                label=name,
            )


def _draw_time_marks(ax, trajectory: np.ndarray, times: np.ndarray, colour: str) -> None:
    """Open circles on the path at every time step from the start (gid ``time marks``), labelled
    with their time (texts with gid ``time``) where a label does not cover an earlier one."""
    if len(times) == 0 or times[-1] <= 0:
        return
    step = _time_step(float(times[-1]))
    ticks, xy = _time_marks(trajectory, times, step)
    ax.plot(
        *xy.T,
        "o",
        mfc="white",
        mec=colour,
        ms=5,
        zorder=5,
        gid="time marks",
        label=f"time from the start, every {_time_text(step, step)}",
    )
    keep = _spaced(xy, _TIME_LABEL_SPACING)
    for t, p in zip(ticks[keep], xy[keep], strict=True):
        ax.annotate(
            _time_text(t, step),
            p,
            xytext=(4, 4),
            textcoords="offset points",
            fontsize=7,
            color=colour,
            gid="time",
            zorder=6,
            bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7},
        )


def _spaced(xy: np.ndarray, spacing: float) -> np.ndarray:
    """(n,) mask of the points ``xy`` (n, 2) kept in order, each at least ``spacing`` from every
    point kept before it (the base slows down near the goal and its time labels pile up)."""
    keep = np.zeros(len(xy), dtype=bool)
    for i, p in enumerate(xy):
        keep[i] = not np.any(np.linalg.norm(xy[keep] - p, axis=1) < spacing)
    return keep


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


def _unfold_waypoints(trajectory: np.ndarray, count: int) -> np.ndarray:
    """Indices of at most ``count`` waypoints of ``trajectory`` (T+1, dof), spread evenly over
    its last stretch: from the last waypoint with the arm still in its start configuration
    (from the first waypoint when the arm never moves) to the last one that is not yet the
    docking pose (the trajectory may end on repeats of it)."""
    differs = np.flatnonzero(np.abs(trajectory - trajectory[-1]).max(axis=1) > _STILL)
    if count <= 0 or not len(differs):
        return np.zeros(0, dtype=int)
    last = int(differs[-1])
    arm = trajectory[: last + 1, 3:]
    at_start = np.flatnonzero(np.abs(arm - arm[0]).max(axis=1, initial=0.0) <= _STILL)
    first = 0 if at_start[-1] == last else int(at_start[-1])
    return np.unique(np.round(np.linspace(first, last, count)).astype(int))
