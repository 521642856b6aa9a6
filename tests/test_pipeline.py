"""The solver as a pipeline: one objective in every stage (user terms reach the trajectory),
one criteria table for the device verdict and the host report, and ``mj.prepare`` as the
extension point other solvers use."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL  # voxel 0.04: test_compile_once's program

import motojax as mj
from motojax import scenes
from motojax.solver import criteria


@pytest.fixture(scope="module")
def counter():
    ps = scenes.generate("counter_wall", 0)
    return ps, mj.Scene.from_points(ps.points, voxel_size=0.04)


def _answers(n, seed, t):
    """Random answers, a quarter of each criterion exactly at its threshold."""
    rng = np.random.default_rng(seed)
    a = SimpleNamespace(
        reach_error=rng.uniform(0, 2 * t.reach_tol, n).astype(np.float32),
        clearance=rng.uniform(-0.02, 2 * t.min_clearance, n).astype(np.float32),
        radius=rng.uniform(t.r_min - 0.1, t.r_max + 0.1, n).astype(np.float32),
        region_violation=rng.uniform(0, 0.003, n).astype(np.float32),
        limit_margin=rng.uniform(-0.01, 0.1, n).astype(np.float32),
        path_found=rng.uniform(size=n) > 0.05,
    )
    k = n // 4
    a.reach_error[:k] = t.reach_tol
    a.clearance[k : 2 * k] = t.min_clearance
    a.radius[2 * k : 3 * k : 2], a.radius[2 * k + 1 : 3 * k : 2] = t.r_min, t.r_max
    a.region_violation[3 * k :] = 1e-3
    return a


def test_device_verdict_and_host_report_agree_with_the_definition():
    t = criteria.Thresholds(*np.float32([0.02, 0.02, 0.45, 1.0]))
    a = _answers(4000, 0, t)

    @jax.jit
    def device(fields):
        m = criteria.margins(SimpleNamespace(**fields), t)
        return jnp.all(jnp.stack(list(criteria.met(m).values())), axis=0)

    on_device = np.asarray(device(vars(a)))
    host = criteria.met(criteria.margins(a, t))
    on_host = np.all(np.stack([np.asarray(v) for v in host.values()]), axis=0)
    # the README's definition, written out here
    want = (
        (a.reach_error <= t.reach_tol + 1e-6)
        & (a.clearance >= t.min_clearance - 1e-6)
        & (a.radius >= t.r_min - 1e-6)
        & (a.radius <= t.r_max + 1e-6)
        & (a.region_violation <= 1e-3 + 1e-6)
        & (a.limit_margin >= -1e-6)
        & a.path_found
    )
    np.testing.assert_array_equal(on_device, want)
    np.testing.assert_array_equal(on_host, want)
    assert 0.02 < want.mean() < 0.5  # both verdicts occur


def test_report_reads_the_verdicts_margins(stretch, counter):
    ps, scene = counter
    res = mj.solve(stretch, scene, mj.DockingProblem(ps.targets[0]), mj.SolverConfig(**SMALL))
    rep = res.report
    assert res.feasible == all(row["ok"] for row in rep.values())
    assert rep["clearance"]["threshold"] == mj.SolverConfig().min_clearance
    assert rep["clearance"]["eps0"] == mj.SolverConfig().eps0
    assert rep["clearance"]["margin"] == pytest.approx(res.clearance - 0.02, abs=1e-6)
    assert rep["reach_error"]["margin"] == pytest.approx(0.02 - res.reach_error, abs=1e-6)


def test_an_extra_term_reaches_every_trajectory_waypoint(stretch, counter):
    """A term that forbids the half-plane y > y0 for the base keeps every waypoint out of it."""
    ps, scene = counter
    target = ps.targets[0]
    start = mj.solver.free_start(stretch, scene, target, seed=1)
    y0 = float(start[1]) + 0.05

    def keep_out(q, ctx):
        return 1e3 * jax.nn.relu(q[..., 1] - y0)

    problem = mj.DockingProblem(target, start=start)
    config = mj.SolverConfig(**{**SMALL, "trajectory_steps": 12})  # a program of its own anyway
    res = mj.solve(stretch, scene, problem, config, extra_terms={"keep_out": keep_out})
    assert "keep_out" in res.terms
    assert res.base[1] <= y0 + 1e-3
    assert np.all(res.trajectory[:, 1] <= y0 + 1e-3), res.trajectory[:, 1].max() - y0
    total, terms = mj.evaluate(stretch, scene, problem, res.trajectory, config,
                               extra_terms={"keep_out": keep_out})  # fmt: skip
    assert np.all(terms["keep_out"] <= 1.0)


def test_prepare_gives_the_solvers_objective_box_and_verdict(stretch, counter):
    ps, scene = counter
    problem = mj.DockingProblem(ps.targets[1])
    config = mj.SolverConfig(**SMALL)
    prep = mj.prepare(stretch, scene, problem, config)
    lo, hi = mj.solver.search_box(stretch, problem, config)
    np.testing.assert_array_equal(prep.lower, lo)
    np.testing.assert_array_equal(prep.upper, hi)
    rng = np.random.default_rng(0)
    q = rng.uniform(prep.lower, prep.upper, (3, 5, stretch.dof)).astype(np.float32)
    total, terms = prep.objective(q)
    assert total.shape == (3, 5) and set(terms) >= {"keypoint", "collision", "region"}
    ref, _ = mj.evaluate(stretch, scene, problem, q, config)
    np.testing.assert_allclose(np.asarray(total), ref, rtol=1e-6)
    res = mj.solve(stretch, scene, problem, config)
    judged = prep.verify(res.q)
    assert judged.feasible == res.feasible
    assert judged.clearance == pytest.approx(res.clearance, abs=1e-5)  # whole field vs window
    feasible, margins = prep.criteria(np.stack([res.q, q[0, 0]]))
    assert feasible.shape == (2,) and bool(feasible[0]) == res.feasible
    assert margins["clearance"][0] == pytest.approx(res.clearance - config.min_clearance, abs=1e-5)


def test_per_problem_seeds_give_each_problem_its_own_answer(stretch, counter):
    ps, scene = counter
    config = mj.SolverConfig(**SMALL)
    targets = ps.targets[:2]
    # a world per problem: each gets mj.solve's field window, so the single solves' program
    scene = [scene, scene]
    batch = mj.solve_batch(stretch, scene, targets, config=config, seed=[7, 3])
    seven = mj.solve_batch(stretch, scene, targets, config=config, seed=7)[0]
    three = mj.solve_batch(stretch, scene, targets[::-1], config=config, seed=3)[0]
    np.testing.assert_array_equal(batch[0].q, seven.q)
    np.testing.assert_array_equal(batch[1].q, three.q)
    with pytest.raises(ValueError, match=r"seed\[1\] must be an int in \[0, 2\*\*31\), got -1"):
        mj.solve_batch(stretch, scene, targets, config=config, seed=[1, -1])
    with pytest.raises(ValueError, match="seed must be an int or 2 ints"):
        mj.solve_batch(stretch, scene, targets, config=config, seed=[1, 2, 3])
