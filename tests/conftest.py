"""Shared, session-scoped fixtures: robots and compiled functions are built once per test run,
because MJX compiles slowly on a CPU."""

import jax
import numpy as np
import pytest

import motojax as mj


@pytest.fixture(scope="session")
def stretch():
    return mj.load_robot("stretch")


@pytest.fixture(scope="session")
def dual_piper():
    return mj.load_robot("dual_piper")


@pytest.fixture(scope="session")
def robots(stretch, dual_piper):
    return {"stretch": stretch, "dual_piper": dual_piper}


@pytest.fixture(scope="session")
def kinematics_jit(robots):
    """Compiled batched kinematics per robot name."""
    return {name: jax.jit(r.kinematics) for name, r in robots.items()}


def random_q(robot, n, seed=0, base_scale=1.0):
    """(n, dof) random configurations within the joint limits (base within +-base_scale m)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot.lower, robot.upper, size=(n, robot.dof))
    q[:, :2] = rng.uniform(-base_scale, base_scale, size=(n, 2))
    return q.astype(np.float32)
