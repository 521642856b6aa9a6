"""Procedural scenes: determinism, geometry sanity, targets on surfaces and reachable, and the
two impossible problems really impossible."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from motojax import scenes
from motojax.scene import Scene

ALL = sorted(scenes.SCENES)
FEASIBLE = [*sorted(scenes.FAMILIES), "kitchen"]
SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def generated() -> dict[tuple[str, int], scenes.ProceduralScene]:
    return {(name, seed): scenes.generate(name, seed) for name in ALL for seed in SEEDS}


def _raycaster(mesh) -> o3d.t.geometry.RaycastingScene:
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)),
        o3d.core.Tensor(mesh.faces.astype(np.uint32)),
    )
    return rc


def test_registry():
    assert set(scenes.FAMILIES) == {
        "table_room",
        "counter_wall",
        "shelf",
        "fridge",
        "cluttered_table",
    }
    assert set(scenes.IMPOSSIBLE) == {"enclosed_box", "dense_clutter"}
    assert set(scenes.SCENES) == set(scenes.FAMILIES) | set(scenes.IMPOSSIBLE) | {"kitchen"}
    with pytest.raises(ValueError, match=r"name must be one of .*got 'garage'"):
        scenes.generate("garage")
    with pytest.raises(ValueError, match=r"seed must be a non-negative integer, got -1"):
        scenes.generate("shelf", -1)


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_scene_and_seeds_differ(generated, name):
    again = scenes.generate(name, 1)
    first = generated[(name, 1)]
    np.testing.assert_array_equal(again.points, first.points)
    np.testing.assert_array_equal(again.targets, first.targets)
    assert again.target_names == first.target_names and again.seed == 1
    assert not np.array_equal(generated[(name, 0)].points, first.points)


@pytest.mark.parametrize("name", ALL)
def test_shapes_budget_floor_and_extent(generated, name):
    for seed in SEEDS:
        s = generated[(name, seed)]
        assert s.name == name and s.points.dtype == np.float32
        assert s.points.ndim == 2 and s.points.shape[1] == 3
        assert 10_000 <= len(s.points) <= scenes.MAX_POINTS
        assert s.points[:, 2].min() >= 0.0  # nothing below the floor
        assert np.abs(s.points[:, :2]).max() <= 2.1  # about a 4 x 4 m area
        assert s.targets.shape == (len(s.target_names), 3) and len(s.targets) >= 1
        assert len(set(s.target_names)) == len(s.target_names)
        assert len(s.mesh.faces) > 0


@pytest.mark.parametrize("name", [n for n in ALL if n != "enclosed_box"])
def test_targets_lie_on_the_mesh_surface(generated, name):
    for seed in SEEDS:
        s = generated[(name, seed)]
        d = _raycaster(s.mesh).compute_distance(o3d.core.Tensor(s.targets.astype(np.float32)))
        assert d.numpy().max() <= 0.02


def _best_base_clearance(s: scenes.ProceduralScene, target: np.ndarray) -> float:
    """Largest horizontal clearance to obstacle points (0.05-1.4 m high) over base positions
    0.35-0.8 m from the target, inside |x|, |y| < 1.95 m (inside the room's walls)."""
    obstacle = s.points[(s.points[:, 2] > 0.05) & (s.points[:, 2] < 1.4), :2]
    r, a = np.meshgrid(np.linspace(0.35, 0.8, 10), np.linspace(0, 2 * np.pi, 72, endpoint=False))
    base = target[:2] + np.stack([r * np.cos(a), r * np.sin(a)], axis=-1).reshape(-1, 2)
    base = base[np.all(np.abs(base) < 1.95, axis=1)]
    return float(cKDTree(obstacle).query(base)[0].max())


@pytest.mark.parametrize("name", FEASIBLE)
def test_every_target_is_reachable_from_free_floor(generated, name):
    """Arm heights 0.2-1.3 m; a base spot within 0.8 m of the target with no furniture within
    0.45 m (the generators promise ~0.5 m of free floor on the accessible side)."""
    for seed in SEEDS:
        s = generated[(name, seed)]
        assert np.all((s.targets[:, 2] >= 0.2) & (s.targets[:, 2] <= 1.3))
        for target, label in zip(s.targets, s.target_names, strict=True):
            assert _best_base_clearance(s, target) >= 0.45, (name, seed, label)


@pytest.mark.parametrize("seed", SEEDS)
def test_enclosed_box_target_is_inside_a_closed_box(generated, seed):
    s = generated[("enclosed_box", seed)]
    target = s.targets[0]
    dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
    dirs = (
        dirs[np.any(dirs != 0, axis=1)]
        / np.linalg.norm(dirs[np.any(dirs != 0, axis=1)], axis=1)[:, None]
    )
    rays = np.concatenate([np.broadcast_to(target, dirs.shape), dirs], axis=1).astype(np.float32)
    t_hit = _raycaster(s.mesh).cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert np.all(t_hit < 0.31)  # every direction hits a box wall (half-diagonal <= 0.31 m)
    hits = target + t_hit[:, None] * dirs
    assert cKDTree(s.points).query(hits)[0].max() < 0.03  # and the points close it too
    assert cKDTree(s.points).query(target)[0] > 0.09  # the centre itself is in free space


@pytest.mark.parametrize("seed", SEEDS)
def test_dense_clutter_leaves_no_room_for_a_robot_footprint(generated, seed):
    s = generated[("dense_clutter", seed)]
    obstacle = s.points[(s.points[:, 2] > 0.05) & (s.points[:, 2] < 1.5), :2]
    g = np.linspace(-1.0, 1.0, 81)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2) + s.targets[0, :2]
    xy = xy[np.hypot(*(xy - s.targets[0, :2]).T) <= 1.0]
    assert cKDTree(obstacle).query(xy)[0].max() < 0.175  # no free disc of 0.35 m diameter


def test_scene_builds_from_a_generated_cloud_and_its_glb(tmp_path, generated):
    s = generated[("kitchen", 0)]
    scene = Scene.from_points(s.points, voxel_size=0.05)
    assert len(scene.points) > 0.9 * len(s.points)  # few points below the 3 cm floor cut
    assert np.asarray(scene.distance(s.targets)).max() < 0.06  # field error + point spacing
    path = tmp_path / "kitchen.glb"
    s.mesh.export(path)
    loaded = Scene.from_file(path, voxel_size=0.05)
    d = _raycaster(s.mesh).compute_distance(o3d.core.Tensor(loaded.points))
    assert d.numpy().max() < 1e-4  # same frame, z up
