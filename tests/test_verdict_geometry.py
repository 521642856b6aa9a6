"""Verdict geometry: each geom judged with its own shape, against exact point-to-primitive
distances (MuJoCo C geom poses, closed forms) on random poses in a random point-cloud scene."""

import os

import jax
import mujoco
import numpy as np
import pytest
from conftest import random_q
from scipy.spatial import cKDTree

import motojax as mj

VOXEL = 0.02
ASSET = os.path.join(os.path.dirname(__file__), "assets", "holonomic_arm.xml")
ARM = tuple(f"arm_j{i}" for i in range(1, 8))
G = mujoco.mjtGeom


@pytest.fixture(scope="module")
def holonomic():
    return mj.Robot.from_mjcf(
        ASSET, base_joints=("joint_x", "joint_y", "joint_th"), arm_joints=ARM,
        keypoint_sites=["grasp"],
    )  # fmt: skip


@pytest.fixture(scope="module")
def scene_and_cloud():
    return random_scene(seed=0)


@pytest.fixture(scope="module")
def all_robots(stretch, dual_piper, holonomic):
    return {"stretch": stretch, "dual_piper": dual_piper, "holonomic": holonomic}


def _sphere(rng, centre, radius, spacing):
    n = int(4 * np.pi * radius**2 / spacing**2)
    v = rng.normal(size=(n, 3))
    return centre + radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def _pole(centre_xy, radius, spacing, z=(-0.1, 1.9)):
    theta = np.arange(0, 2 * np.pi, spacing / radius)
    zs = np.arange(z[0], z[1], spacing)
    t, h = np.meshgrid(theta, zs)
    return np.c_[
        centre_xy[0] + radius * np.cos(t.ravel()),
        centre_xy[1] + radius * np.sin(t.ravel()),
        h.ravel(),
    ]


def _wall(x, spacing, half_width=1.6, z=(-0.1, 1.9)):
    y, h = np.meshgrid(np.arange(-half_width, half_width, spacing), np.arange(*z, spacing))
    return np.c_[np.full(y.size, x), y.ravel(), h.ravel()]


def random_scene(seed):
    """A wall, poles and balls sampled on their surfaces (5 mm), edges out of the robot's reach:
    the field's own interpolation error stays within half a voxel there."""
    rng = np.random.default_rng(seed)
    parts = [_wall(rng.uniform(0.5, 0.9), 0.005)]
    for _ in range(3):
        parts.append(_pole(rng.uniform(-1.0, 1.0, 2), rng.uniform(0.03, 0.08), 0.005))
    for _ in range(8):
        centre = np.r_[rng.uniform(-1.0, 1.0, 2), rng.uniform(0.1, 1.5)]
        parts.append(_sphere(rng, centre, rng.uniform(0.04, 0.15), 0.005))
    cloud = np.concatenate(parts)
    cloud = cloud[np.linalg.norm(cloud[:, :2], axis=1) < 1.5]
    return mj.Scene.from_points(cloud, voxel_size=VOXEL, floor_height=None), cloud


def _surface_distance(kind, size, p):
    """Distance from geom-frame points p (n, 3) to the geom: signed for spheres and capsules
    (judged by their solid), to the surface for other shapes (judged by surface samples)."""
    if kind == int(G.mjGEOM_SPHERE):
        return np.linalg.norm(p, axis=1) - size[0]
    if kind == int(G.mjGEOM_CAPSULE):
        z = np.clip(p[:, 2], -size[1], size[1])
        return np.linalg.norm(p - np.c_[0 * z, 0 * z, z], axis=1) - size[0]
    if kind == int(G.mjGEOM_BOX):
        q = np.abs(p) - size
    elif kind == int(G.mjGEOM_CYLINDER):
        q = np.c_[np.linalg.norm(p[:, :2], axis=1) - size[0], np.abs(p[:, 2]) - size[1]]
    else:
        raise AssertionError(f"geom type {kind} not covered")
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.abs(outside + np.minimum(q.max(axis=1), 0.0))


def exact_clearance(robot, q, tree, cloud, cutoff):
    """(n,) min over collision geoms and cloud points of the exact distance, MuJoCo C poses;
    ``cutoff`` where nothing lies within it."""
    m, d = robot.model, mujoco.MjData(robot.model)
    out = np.full(len(q), cutoff)
    for i, qpos in enumerate(np.asarray(robot.qpos(q), np.float64)):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        for g in robot.collision_geoms:
            near = tree.query_ball_point(d.geom_xpos[g], m.geom_rbound[g] + cutoff)
            if not near:
                continue
            local = (cloud[near] - d.geom_xpos[g]) @ d.geom_xmat[g].reshape(3, 3)
            dist = _surface_distance(int(m.geom_type[g]), m.geom_size[g], local)
            out[i] = min(out[i], dist.min())
    return out


@pytest.mark.parametrize("name", ["stretch", "dual_piper", "holonomic"])
def test_verdict_clearance_within_half_a_voxel_of_exact(name, all_robots, scene_and_cloud):
    robot = all_robots[name]
    scene, cloud = scene_and_cloud
    q = random_q(robot, 64, seed=7, base_scale=0.3)
    q[:, 2] = np.random.default_rng(8).uniform(-np.pi, np.pi, len(q))
    radii = robot.verdict_radii(VOXEL)
    pts = jax.jit(lambda x: robot.verdict_points(x, VOXEL))(q)
    verdict = np.asarray(scene.distance(pts) - radii).min(axis=1)
    exact = exact_clearance(robot, q, cKDTree(cloud), cloud, scene.truncation)
    assert np.all(verdict <= exact + VOXEL / 2 + 2e-3), (verdict - exact).max()
    # and not blind the other way: the field is within voxel * sqrt(3) / 2 of exact
    assert np.all(verdict >= exact - VOXEL * np.sqrt(3) / 2 - 1e-3), (exact - verdict).max()
    assert (exact < 0.05).sum() >= 8  # the poses come near the scene, and often into it


@pytest.mark.parametrize("name", ["stretch", "dual_piper", "holonomic"])
def test_verdict_points_match_mujoco_c(name, all_robots):
    robot = all_robots[name]
    geo = robot.verdict_geometry(VOXEL)
    q = random_q(robot, 4, seed=3)
    got = np.asarray(robot.verdict_points(q, VOXEL))
    m, d = robot.model, mujoco.MjData(robot.model)
    for qpos, pts in zip(np.asarray(robot.qpos(q), np.float64), got, strict=True):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        rot = d.geom_xmat[geo.geom].reshape(-1, 3, 3)
        ref = d.geom_xpos[geo.geom] + np.einsum("nij,nj->ni", rot, geo.local)
        np.testing.assert_allclose(pts, ref, atol=2e-5)


@pytest.mark.parametrize("voxel", [0.02, 0.05])
def test_spacing_is_half_a_voxel_per_geom(holonomic, stretch, voxel):
    for robot in (holonomic, stretch):
        geo = robot.verdict_geometry(voxel)
        assert set(np.unique(geo.geom)) == set(robot.collision_geoms)
        for g in np.unique(geo.geom):
            pts = geo.local[geo.geom == g]
            if len(pts) < 2:
                continue
            gap, _ = cKDTree(pts).query(pts, k=2)
            assert gap[:, 1].max() <= voxel / 2 + 1e-6, robot.model.geom(int(g)).name
            kind, size = int(robot.model.geom_type[g]), robot.model.geom_size[g]
            if kind in (int(G.mjGEOM_BOX), int(G.mjGEOM_CYLINDER)):
                assert np.abs(_surface_distance(kind, size, pts)).max() < 1e-5
                assert np.all(geo.radii[geo.geom == g] == 0)
            if kind == int(G.mjGEOM_CAPSULE):
                np.testing.assert_allclose(geo.radii[geo.geom == g], size[0], rtol=1e-6)
                assert np.abs(pts[:, :2]).max() == 0


def test_verdict_geometry_is_cached_static_and_validated(holonomic):
    a = holonomic.verdict_geometry(0.02)
    assert a is holonomic.verdict_geometry(0.02) and hash(a) == hash(a)
    assert len(holonomic.verdict_radii(0.02)) == len(holonomic.verdict_geom(0.02)) == len(a)
    assert holonomic.verdict_radii(0.02).dtype == np.float32
    assert len(holonomic.verdict_geometry(0.05)) < len(a)
    q = np.zeros((2, 3, holonomic.dof), np.float32)
    assert holonomic.verdict_points(q, 0.05).shape == (2, 3, len(holonomic.verdict_geom(0.05)), 3)
    for bad in (0.0, -0.01, float("nan"), "0.02", True):
        with pytest.raises(ValueError, match="voxel_size must be a positive number"):
            holonomic.verdict_geometry(bad)
