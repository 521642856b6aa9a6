"""Plots and GLB export on one solved kitchen problem (compiled once per session: test_cli's
in-process demo solves the same shapes with the same robot)."""

import dataclasses

import numpy as np
import pytest
import trimesh
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.quiver import Quiver

import motojax as mj
from motojax import cli, viz
from motojax.viz import _common as viz_common
from motojax.viz import _path as viz_path


@pytest.fixture(scope="module")
def kitchen():
    ps = mj.scenes.generate("kitchen", 0)
    return ps, mj.Scene.from_points(ps.points, voxel_size=0.02)


@pytest.fixture(scope="module")
def docked(stretch, kitchen):
    ps, scene = kitchen
    target = ps.targets[ps.target_names.index(cli.DEMO_TARGETS[0])]
    problem = mj.DockingProblem(target=target)
    return problem, mj.solve(stretch, scene, problem, seed=0)


def test_robot_pose_matches_the_solver(stretch, docked):
    _, result = docked
    pose = viz.robot_pose(stretch, result.q)
    np.testing.assert_allclose(pose.keypoints[0], result.keypoint, atol=1e-4)
    np.testing.assert_allclose(pose.base[:2], result.base[:2], atol=1e-6)
    assert pose.points.shape == (len(stretch.check_local), 3)
    assert pose.footprint.shape[1] == 2 and len(pose.footprint) >= 3


def test_robot_pose_rejects_a_wrong_shape(stretch):
    with pytest.raises(ValueError, match="q must have shape"):
        viz.robot_pose(stretch, np.zeros(stretch.dof + 1))


def test_plot_topdown_png(stretch, kitchen, docked, tmp_path):
    _, scene = kitchen
    _, result = docked
    path = tmp_path / "top.png"
    fig = viz.plot_topdown(stretch, scene, result, path=path, start=stretch.home())
    assert isinstance(fig, Figure)
    assert path.stat().st_size > 10_000


def _legend(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def test_topdown_names_objects_arm_lines_and_one_docking_arrow(stretch, kitchen, docked):
    ps, scene = kitchen
    _, result = docked
    fig = viz.plot_topdown(stretch, ps, result)
    ax = fig.axes[0]
    names = {t.get_text() for t in ax.texts}
    assert {"fridge handle", "drawer handle"} <= names
    legend = _legend(fig)
    for label in ("start: footprint, arm direction", "docking pose: footprint, arm direction"):
        assert label in legend
    arrows = {q.get_label(): q for q in ax.collections if isinstance(q, Quiver)}
    assert arrows["docking heading (yaw)"].N == 1
    along = arrows["base heading (yaw)"]
    gaps = np.hypot(along.X - result.base[0], along.Y - result.base[1])
    assert np.all(gaps >= viz_path._ARROW_SPACING - 1e-9)  # no fan around the docking pose
    plain = viz.plot_topdown(stretch, scene, result)  # a Scene names no objects
    names = [t for t in plain.axes[0].texts if t.get_gid() != "time"]
    assert names == [] and "scene points" in _legend(plain)


def test_object_labels_group_a_target_name_by_its_object():
    fake = type("S", (), {})()
    fake.target_names = ["fridge_handle_low", "fridge_handle_high", "drawer_handle"]
    fake.targets = np.array([[1.0, 2.0, 0.5], [1.0, 2.0, 1.5], [0.0, 1.0, 0.7]])
    labels = viz_common._object_labels(fake)
    assert set(labels) == {"fridge_handle", "drawer_handle"}
    np.testing.assert_allclose(labels["fridge_handle"], [1.0, 2.0])
    assert viz_common._object_labels(np.zeros((4, 3))) == {}


def test_arrow_waypoints_skip_the_crowd_at_the_end():
    xy = np.concatenate([np.linspace([0, 0], [2, 0], 9), np.full((16, 2), [2.0, 0.01])])
    picked = viz_path._arrow_waypoints(xy)
    assert picked[0] == 0 and np.all(np.linalg.norm(xy[picked] - xy[-1], axis=1) >= 0.25)
    assert np.all(np.diff(xy[picked, 0]) >= 0.25 - 1e-9)


# ---------------------------------------------------------------------- the driven path, its time


def _driven(result, xy, times, **stats):
    """``result`` with its base path replaced by ``xy`` (T+1, 2) at ``times`` (T+1,), the yaw,
    arm and docking pose kept from the solve (so no new solve is needed)."""
    trajectory = np.repeat(result.trajectory[-1:], len(xy), axis=0)
    trajectory[:, :2] = xy
    return dataclasses.replace(
        result,
        trajectory=trajectory,
        trajectory_time=np.asarray(times, dtype=np.float64),
        stats={**result.stats, **stats},
    )


def _artist(ax, gid):
    (line,) = [a for a in ax.lines if a.get_gid() == gid]
    return line


def _time_labels(ax) -> tuple[list[str], np.ndarray]:
    """The time labels' texts and (n, 2) the points they annotate."""
    texts = [t for t in ax.texts if t.get_gid() == "time"]
    return [t.get_text() for t in texts], np.reshape([t.xy for t in texts], (-1, 2))


def test_topdown_path_line_is_the_trajectory(stretch, kitchen, docked):
    _, scene = kitchen
    _, result = docked
    ax = viz.plot_topdown(stretch, scene, result).axes[0]
    line = _artist(ax, "base path")
    np.testing.assert_array_equal(line.get_xydata(), result.trajectory[:, :2])
    assert line.get_marker() == "."  # one marker per waypoint
    duration = result.trajectory_time[-1]
    assert line.get_label().startswith(
        f"base path, {len(result.trajectory)} waypoints, {duration:.1f} s"
    )


def test_time_marks_follow_the_solved_timing(stretch, kitchen, docked):
    """Marks at every step of the solver's own waypoint times (uneven, the arm's limits slow
    the base near the goal), on the path where the base is at that time."""
    _, scene = kitchen
    _, result = docked
    times, traj = result.trajectory_time, result.trajectory
    step = viz_path._time_step(times[-1])
    ticks = step * np.arange(1, int(times[-1] // step) + 1)
    assert len(ticks) >= 2, times  # the fixture's drive lasts more than a step
    ax = viz.plot_topdown(stretch, scene, result).axes[0]
    expected = np.stack([np.interp(ticks, times, traj[:, 0]), np.interp(ticks, times, traj[:, 1])])
    np.testing.assert_allclose(_artist(ax, "time marks").get_xydata(), expected.T)
    texts, at = _time_labels(ax)
    assert texts[0] == f"{ticks[0]:.1f} s"
    for text, xy in zip(texts, at, strict=True):  # each label names its mark's time
        k = int(np.argmin(np.linalg.norm(expected.T - xy, axis=1)))
        np.testing.assert_allclose(xy, expected[:, k])
        assert text == f"{ticks[k]:.1f} s"


@pytest.mark.parametrize(
    "duration, step, labels",
    [
        (8.0, 1.0, ["1.0 s", "2.0 s", "3.0 s", "4.0 s", "5.0 s", "6.0 s", "7.0 s", "8.0 s"]),
        (30.0, 5.0, ["5.0 s", "10.0 s", "15.0 s", "20.0 s", "25.0 s", "30.0 s"]),
        (1.2, 1.0, ["1.0 s"]),
        (0.8, 0.5, ["0.5 s"]),
    ],
)
def test_time_labels_on_a_straight_drive(stretch, kitchen, docked, duration, step, labels):
    """A drive at constant speed along x from 0 to 4 m: each label sits at x = 4 t / duration."""
    _, scene = kitchen
    _, result = docked
    xy = np.stack([np.linspace(0.0, 4.0, 17), np.zeros(17)], axis=-1)
    fake = _driven(result, xy, np.linspace(0.0, duration, 17))
    ax = viz.plot_topdown(stretch, scene, fake).axes[0]
    texts, at = _time_labels(ax)
    assert texts == labels
    ticks = step * np.arange(1, len(labels) + 1)
    np.testing.assert_allclose(at, np.stack([4 * ticks / duration, 0 * ticks], axis=-1))
    assert f"time from the start, every {step:.1f} s" in _legend(ax.figure)


def test_time_labels_skip_a_base_standing_still(stretch, kitchen, docked):
    """Two metres in 4 s, then 4 s in place (the arm unfolding): eight marks, four labels."""
    _, scene = kitchen
    _, result = docked
    xy = np.stack([np.minimum(np.linspace(0.0, 4.0, 17), 2.0), np.zeros(17)], axis=-1)
    ax = viz.plot_topdown(stretch, scene, _driven(result, xy, np.linspace(0, 8, 17))).axes[0]
    assert len(_artist(ax, "time marks").get_xdata()) == 8
    assert _time_labels(ax)[0] == ["1.0 s", "2.0 s", "3.0 s", "4.0 s"]


@pytest.mark.parametrize(
    "duration, step",
    [(0.05, 0.05), (0.6, 0.5), (1.5, 1.0), (3.0, 1.0), (8.0, 1.0), (8.1, 2.0), (10.5, 2.0),
     (16.0, 2.0), (16.5, 5.0), (30.0, 5.0), (75.0, 10.0), (500.0, 100.0)],
)  # fmt: skip
def test_time_step_is_nice_and_bounds_the_labels(duration, step):
    assert viz_path._time_step(duration) == pytest.approx(step)
    assert 1 <= int(duration / step + 1e-9) <= viz_path._MAX_TIME_LABELS


@pytest.mark.parametrize(
    "t, step, text", [(1.0, 1.0, "1.0 s"), (0.5, 0.5, "0.5 s"), (0.1, 0.05, "0.10 s"),
                      (20.0, 10.0, "20.0 s")]
)  # fmt: skip
def test_time_text(t, step, text):
    assert viz_path._time_text(t, step) == text


def test_no_time_marks_or_verdict_when_the_result_has_none(stretch, kitchen, docked):
    _, scene = kitchen
    _, result = docked
    unknown = {k: v for k, v in result.stats.items() if k != "trajectory_ok"}
    bare = dataclasses.replace(result, trajectory_time=np.zeros(0), stats=unknown)
    ax = viz.plot_topdown(stretch, scene, bare).axes[0]
    assert not _time_labels(ax)[0] and not [a for a in ax.lines if a.get_gid() == "time marks"]
    assert _artist(ax, "base path").get_label() == f"base path, {len(result.trajectory)} waypoints"


@pytest.mark.parametrize("ok", [True, False])
def test_path_shows_the_trajectory_check(stretch, kitchen, docked, ok):
    _, scene = kitchen
    _, result = docked
    note = "" if ok else "trajectory waypoint 7 has clearance 1.2 cm"
    fake = _driven(result, result.trajectory[:, :2], result.trajectory_time,
                   trajectory_ok=ok, trajectory_note=note)  # fmt: skip
    ax = viz.plot_topdown(stretch, scene, fake).axes[0]
    line = _artist(ax, "base path")
    assert to_rgba(line.get_color()) == to_rgba("0.2" if ok else "tab:red")
    assert line.get_linestyle() == ("-" if ok else "--")
    end = "every waypoint clear" if ok else "trajectory check failed"
    assert line.get_label().endswith(end) and line.get_label() in _legend(ax.figure)
    assert ax.get_title() == viz_common._title(fake) + ("" if ok else f"\npath: {note}")


def test_plot_side_png(stretch, kitchen, docked, tmp_path):
    ps, _ = kitchen
    _, result = docked
    path = tmp_path / "side.png"
    fig = viz.plot_side(stretch, result, ps, path=path)
    assert isinstance(fig, Figure)
    assert path.stat().st_size > 10_000
    legend = _legend(fig)
    assert "link base_link" in legend and "link arm_link" in legend
    assert f"scene within {viz_common._SIDE_SLAB:.2f} m of this plane" in legend


def test_unfold_waypoints_span_the_last_stretch():
    """The base drives with the arm folded (waypoints 0-4), the arm unfolds as the base arrives
    (5-9), then repeats of the docking pose (10-11): ghosts go from the last folded waypoint to
    the last one before the docking pose."""
    traj = np.zeros((12, 5))
    traj[:10, 0] = np.linspace(-2.0, 0.0, 10)
    traj[5:, 3:] = np.linspace([0.1, 0.2], [0.5, 0.9], 5).repeat([1, 1, 1, 1, 3], axis=0)
    assert viz_path._unfold_waypoints(traj, 3).tolist() == [4, 6, 8]
    assert viz_path._unfold_waypoints(traj, 10).tolist() == [4, 5, 6, 7, 8]
    assert viz_path._unfold_waypoints(traj, 0).tolist() == []
    still_arm = traj.copy()
    still_arm[:, 3:] = 0.3
    assert viz_path._unfold_waypoints(still_arm, 3).tolist() == [0, 4, 8]
    assert viz_path._unfold_waypoints(np.zeros((5, 5)), 3).tolist() == []


def _side_xz(robot, result, points):
    """Points (N, 3) in the side view's plane of ``result``: along the docking arm direction
    from the docking base centre, and height."""
    base, kp = result.base[:2], result.keypoint[:2]
    u = (kp - base) / np.linalg.norm(kp - base)
    return np.stack([(points[:, :2] - base) @ u, points[:, 2]], axis=-1)


def test_side_view_ghosts_the_robot_along_the_path(stretch, kitchen, docked):
    ps, _ = kitchen
    _, result = docked
    picked = viz_path._unfold_waypoints(result.trajectory, 3)
    assert len(picked) == 3 and picked.max() < len(result.trajectory) - 1
    ax = viz.plot_side(stretch, result, ps, along_path=3).axes[0]
    ghosts = [c for c in ax.collections if c.get_gid() == "ghost"]
    assert len(ghosts) == 3
    for ghost, i in zip(ghosts, picked, strict=True):
        pose = viz.robot_pose(stretch, result.trajectory[i])
        np.testing.assert_allclose(
            ghost.get_offsets(), _side_xz(stretch, result, pose.points), atol=1e-6
        )
        assert ghost.get_alpha() <= 0.3
    alphas = [g.get_alpha() for g in ghosts]
    assert alphas == sorted(alphas)  # the later, the darker
    solid = [c for c in ax.collections if c.get_label() == "link arm_link"]
    assert len(solid) == 1 and solid[0].get_alpha() is None
    span = f"({result.trajectory_time[picked[0]]:.1f}-{result.trajectory_time[picked[-1]]:.1f} s)"
    assert f"robot at waypoints {', '.join(map(str, picked))}\n{span}" in _legend(ax.figure)
    plain = viz.plot_side(stretch, result, ps).axes[0]
    assert not [c for c in plain.collections if c.get_gid() == "ghost"]


def test_plot_docking_draws_both_views(stretch, kitchen, docked, tmp_path):
    ps, _ = kitchen
    _, result = docked
    path = tmp_path / "both.png"
    fig = viz.plot_docking(stretch, ps, result, path=path)
    top, side = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    np.testing.assert_array_equal(_artist(top, "base path").get_xydata(), result.trajectory[:, :2])
    ghosts = [c for c in side.collections if c.get_gid() == "ghost"]
    assert len(ghosts) == len(viz_path._unfold_waypoints(result.trajectory, 4)) >= 2
    assert fig.get_suptitle().startswith(viz_common._title(result))
    assert path.stat().st_size > 10_000


def test_heatmap_is_lowest_near_the_target(stretch, kitchen, docked, tmp_path):
    _, scene = kitchen
    problem, result = docked
    path = tmp_path / "heat.png"
    fig, heat = viz.docking_heatmap(stretch, scene, problem, extent=1.5, resolution=0.15, path=path)
    assert isinstance(fig, Figure) and path.stat().st_size > 10_000
    assert heat.cost.shape == (len(heat.y), len(heat.x)) == heat.collision.shape
    assert heat.q.shape == (*heat.cost.shape, stretch.dof)
    assert heat.samples * heat.cost.size <= 100_000
    assert np.all(np.isfinite(heat.cost))
    best = np.asarray(heat.best())
    assert np.linalg.norm(best - problem.target[:2]) < 1.2
    gx, gy = np.meshgrid(heat.x, heat.y)
    from_target = np.hypot(gx - problem.target[0], gy - problem.target[1])
    from_dock = np.hypot(gx - result.base[0], gy - result.base[1])
    assert heat.cost[from_dock < 0.3].min() < np.median(heat.cost[from_target > 1.3])
    # the best sample's base sits in its cell
    np.testing.assert_allclose(heat.q[..., 0], gx, atol=1e-5)
    np.testing.assert_allclose(heat.q[..., 1], gy, atol=1e-5)


def test_export_glb_reloads(stretch, kitchen, docked, tmp_path):
    ps, scene = kitchen
    _, result = docked
    for source, name in ((ps, "scene"), (scene, "scene_points")):
        path = tmp_path / f"{name}.glb"
        viz.export_glb(stretch, source, result.q, path, target=result.target)
        loaded = trimesh.load(path)
        assert name in loaded.geometry and "target" in loaded.geometry
        robot_geoms = [g for g in loaded.geometry if g.startswith("robot_")]
        assert len(robot_geoms) == len(stretch.collision_geoms)
        base = loaded.geometry["robot_base"].bounds.mean(axis=0)
        assert np.linalg.norm(base[:2] - result.base[:2]) < 0.1
        tip = loaded.geometry["target"].bounds.mean(axis=0)
        np.testing.assert_allclose(tip, result.target, atol=1e-3)
