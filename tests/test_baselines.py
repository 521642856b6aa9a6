"""Baselines: SciPy dual annealing on the solver's objective and the naive standoff, both
judged by solver.verify; deterministic per seed."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

import motojax as mj
from motojax import baselines, scenes, solver

# A coarse field over a fixed box keeps the scene cheap; both baselines compile small programs.
BOUNDS = [[-2.5, -2.5, 0.0], [2.5, 2.5, 2.0]]


@pytest.fixture(scope="module")
def fridge():
    ps = scenes.generate("fridge", 0)
    scene = mj.Scene.from_points(ps.points, voxel_size=0.04, bounds=BOUNDS)
    return scene, mj.DockingProblem(ps.targets[1])


@pytest.fixture(scope="module")
def scipy_results(stretch, fridge):
    scene, problem = fridge
    return [baselines.scipy_dual_annealing(stretch, scene, problem, maxfun=400, seed=0)
            for _ in range(2)]  # fmt: skip


def test_scipy_result_is_verified_and_finite(stretch, fridge, scipy_results):
    scene, problem = fridge
    r = scipy_results[0]
    assert isinstance(r, mj.DockingResult)
    for value in (r.cost, r.reach_error, r.clearance, r.radius, r.stats["seconds"]):
        assert math.isfinite(value)
    lo, hi = solver.search_box(stretch, problem)
    assert np.all(r.q >= lo - 1e-5) and np.all(r.q <= hi + 1e-5)
    assert r.stats["evaluations"] >= 400  # maxfun is checked between SciPy's steps
    assert r.stats["compile_seconds"] >= 0.0 and r.stats["solver"].startswith("scipy")
    again = solver.verify(stretch, scene, problem, r.q)
    assert again.cost == pytest.approx(r.cost, rel=1e-5)
    assert r.feasible == (not r.reason)


def test_scipy_reduces_the_objective(stretch, fridge, scipy_results):
    scene, problem = fridge
    start, _ = mj.evaluate(stretch, scene, problem, stretch.home()[None])
    assert scipy_results[0].cost < 0.5 * float(start[0])
    assert scipy_results[0].reach_error < 0.15


def test_scipy_deterministic_per_seed(scipy_results):
    a, b = scipy_results
    np.testing.assert_array_equal(a.q, b.q)
    assert a.stats["evaluations"] == b.stats["evaluations"]


def test_single_objective_matches_evaluate(stretch, fridge):
    scene, problem = fridge
    f, _ = baselines.single_objective(stretch, scene, problem, mj.SolverConfig())
    q = stretch.home()
    q[:2] = problem.target[:2] - 0.6
    total, _ = mj.evaluate(stretch, scene, problem, q[None])
    assert f(q) == pytest.approx(float(total[0]), rel=1e-5)


def test_objective_on_a_named_device_follows_it(stretch, fridge):
    """The baseline's objective placed on the host CPU (as on a GPU machine) runs there."""
    scene, problem = fridge
    cpu = jax.devices("cpu")[0]
    fn = baselines.batched_objective(stretch, scene, problem, mj.SolverConfig(), device=cpu)
    q = np.tile(stretch.home(), (3, 1))
    q[:, :2] = problem.target[:2] - [[0.6, 0.6], [0.7, 0.2], [-0.5, 0.4]]
    total, _ = fn(q)
    assert total.devices() == {cpu}
    expected, _ = mj.evaluate(stretch, scene, problem, q)
    np.testing.assert_allclose(np.asarray(total), np.asarray(expected), rtol=1e-5)


def test_arm_direction_stretch_right_dual_piper_front(stretch, dual_piper):
    assert baselines.arm_direction(stretch) == pytest.approx(-math.pi / 2, abs=1e-3)
    assert baselines.arm_direction(dual_piper) == pytest.approx(0.0, abs=1e-3)


def test_naive_standoff_at_radius_facing_target(stretch, fridge):
    scene, problem = fridge
    r = baselines.naive_standoff(stretch, scene, problem, seed=0)
    r_min, r_max = mj.SolverConfig().margin_bounds(stretch)
    t = problem.target
    assert np.hypot(*(r.base[:2] - t[:2])) == pytest.approx(0.5 * (r_min + r_max), abs=1e-4)
    # the base -y axis (Stretch's arm side) points at the target
    yaw = r.base[2]
    arm_axis = np.array([math.sin(yaw), -math.cos(yaw)])
    to_target = (t[:2] - r.base[:2]) / np.linalg.norm(t[:2] - r.base[:2])
    assert arm_axis @ to_target == pytest.approx(1.0, abs=1e-4)
    assert r.stats["standoff"] == pytest.approx(0.5 * (r_min + r_max))
    assert math.isfinite(r.cost) and r.stats["evaluations"] > 0
    if r.stats["base_clear"]:
        assert r.stats["base_clearance"] >= mj.SolverConfig().min_clearance


def test_naive_standoff_custom_radius_and_deterministic(stretch, fridge):
    scene, problem = fridge
    a = baselines.naive_standoff(stretch, scene, problem, standoff=0.6, seed=3)
    b = baselines.naive_standoff(stretch, scene, problem, standoff=0.6, seed=3)
    np.testing.assert_array_equal(a.q, b.q)
    assert np.hypot(*(a.base[:2] - problem.target[:2])) == pytest.approx(0.6, abs=1e-4)


def test_standoff_poses_nearest_first(stretch):
    target = np.array([1.0, 0.5, 0.8])
    start = np.array([0.0, 0.0])
    poses = baselines.standoff_poses(stretch, target, 0.7, start)
    d = np.linalg.norm(poses[:, :2] - start, axis=1)
    assert np.all(np.diff(d) >= -1e-9)
    np.testing.assert_allclose(np.linalg.norm(poses[:, :2] - target[:2], axis=1), 0.7)
    assert np.all(np.abs(poses[:, 2]) <= math.pi + 1e-9)
