"""Shared, session-scoped fixtures: robots and compiled functions are built once per test run,
because MJX compiles slowly on a CPU.

The tests never touch the user's motojax cache: ``MOTOJAX_CACHE_DIR`` points at a temporary
folder, set here before motojax is imported (``motojax._cache`` reads it at import) and removed
when the run ends; subprocesses inherit it. ``MOTOJAX_TEST_CACHE_DIR=<folder>`` keeps one
folder of your choice between runs instead (it is not removed).
"""

import os
import shutil
import tempfile

_KEPT = os.environ.get("MOTOJAX_TEST_CACHE_DIR")
TEST_CACHE_DIR = _KEPT or tempfile.mkdtemp(prefix="motojax-test-cache-")
os.environ["MOTOJAX_CACHE_DIR"] = TEST_CACHE_DIR

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import motojax as mj  # noqa: E402
from motojax import _cache  # noqa: E402

# This process compiles dozens of programs; serialising all of them has aborted XLA late in a
# long run (in jax.experimental.serialize_executable). The program cache is tested in
# subprocesses (test_compile_once, test_startup), which store programs as users' processes do.
_cache.SAVE_PROGRAMS = False


def pytest_unconfigure(config):
    if not _KEPT:
        shutil.rmtree(TEST_CACHE_DIR, ignore_errors=True)


# A small solver config (JSON-ready, for subprocesses too). The modules that solve with it at
# one voxel size share one compiled program: the suite's time goes to compiles.
SMALL = {"num_chains": 16, "proposals_per_chain": 32, "max_steps": 10, "trajectory_steps": 4}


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
