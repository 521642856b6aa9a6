"""Plots and GLB export on one solved kitchen problem (compiled once per session: test_cli's
in-process demo solves the same shapes with the same robot)."""

import numpy as np
import pytest
import trimesh
from matplotlib.figure import Figure
from matplotlib.quiver import Quiver

import motojax as mj
from motojax import cli, viz
from motojax.viz import _common as viz_common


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
    assert np.all(gaps >= viz_common._ARROW_SPACING - 1e-9)  # no fan around the docking pose
    plain = viz.plot_topdown(stretch, scene, result)  # a Scene names no objects
    assert len(plain.axes[0].texts) == 0 and "scene points" in _legend(plain)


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
    picked = viz_common._arrow_waypoints(xy)
    assert picked[0] == 0 and np.all(np.linalg.norm(xy[picked] - xy[-1], axis=1) >= 0.25)
    assert np.all(np.diff(xy[picked, 0]) >= 0.25 - 1e-9)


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
