"""The touch-manifold search: proposals touch TK by construction, and its answers are at least
as good as the full-box search's; a 7-DoF arm on a holonomic base docks."""

from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

import motojax as mj
from motojax import scenes
from motojax.solver import build, touch

HOLONOMIC = Path(__file__).parent / "assets" / "holonomic_arm.xml"
ARM = tuple(f"arm_j{i}" for i in range(1, 8))


@pytest.fixture(scope="module")
def holonomic():
    return mj.Robot.from_mjcf(
        HOLONOMIC, base_joints=("joint_x", "joint_y", "joint_th"), arm_joints=ARM,
        keypoint_sites=["grasp"],
    )  # fmt: skip


def _mujoco_keypoint(robot, q):
    """The keypoint site by MuJoCo C's own kinematics (an independent reference)."""
    data = mujoco.MjData(robot.model)
    data.qpos[:] = np.asarray(robot.qpos(np.asarray(q, np.float64)))
    mujoco.mj_kinematics(robot.model, data)
    return data.site_xpos[robot.site_ids[0]].copy()


def _proposals(robot, target, n=512, seed=0):
    config = mj.SolverConfig()
    static = build.static_settings(robot, config, None)
    p = build.inputs(robot, config, target, robot.home(), 0, None, fld=_empty_field())
    rng = np.random.default_rng(seed)
    x = rng.uniform(p.lower[2:], p.upper[2:], (n, robot.dof - 2)).astype(np.float32)
    q = np.asarray(jax.jit(lambda x: touch.place(robot, static, p, x))(x))
    return q, p


def _empty_field():
    return mj.Scene.from_points(np.array([[5.0, 5.0, 0.5]]), voxel_size=0.1).field


def test_stretch_has_a_lift_and_every_proposal_touches_the_target(stretch):
    assert touch.lifts(stretch) == ((3, 1.0),)  # joint_lift moves the keypoint straight up
    target = np.array([0.4, -0.3, 0.8])
    q, p = _proposals(stretch, target)
    kp = np.stack([_mujoco_keypoint(stretch, qi) for qi in q[:64]])
    lift = stretch.joint_names.index("joint_lift")
    inside = (q[:64, lift] > stretch.lower[lift] + 1e-4) & (
        q[:64, lift] < stretch.upper[lift] - 1e-4
    )
    inside &= np.all((q[:64, :2] > p.lower[:2]) & (q[:64, :2] < p.upper[:2]), axis=1)
    assert inside.mean() > 0.5
    np.testing.assert_array_less(np.linalg.norm(kp - target, axis=1)[inside], 1e-3)


def test_gauss_newton_matches_the_height_without_a_lift(holonomic):
    assert touch.lifts(holonomic) == ((-1, 0.0),)
    target = np.array([0.3, 0.2, 0.7])
    q, _ = _proposals(holonomic, target, n=256)
    kp = np.stack([_mujoco_keypoint(holonomic, qi) for qi in q])
    err = np.linalg.norm(kp - target, axis=1)
    np.testing.assert_allclose(kp[:, :2], np.broadcast_to(target[:2], (len(q), 2)), atol=1e-4)
    # where the arm can reach that height, a few Gauss-Newton steps match it
    assert np.mean(err < 0.02) > 0.6, np.percentile(err, [25, 50, 75])


@pytest.fixture(scope="module")
def builtin_problems():
    out = []
    for fam in ("kitchen", "counter_wall", "shelf"):
        ps = scenes.generate(fam, 4)
        out.append((mj.Scene.from_points(ps.points, voxel_size=0.04), ps.targets[:4]))
    return out


@pytest.mark.slow  # compiles the box search's program too: ~55 s
def test_touch_answers_are_at_least_as_good_as_box_answers(stretch, builtin_problems):
    small = dict(num_chains=16, proposals_per_chain=32, max_steps=12, trajectory_steps=4)
    wins = []
    for scene, targets in builtin_problems:
        touch_res = mj.solve_batch(stretch, scene, targets, config=mj.SolverConfig(**small))
        box_res = mj.solve_batch(
            stretch, scene, targets, config=mj.SolverConfig(search="box", **small)
        )
        for a, b in zip(touch_res, box_res, strict=True):
            wins.append(
                (a.feasible >= b.feasible) and (a.cost <= b.cost * 1.05 or a.feasible > b.feasible)
            )
    assert np.mean(wins) >= 0.9, wins


@pytest.mark.slow  # compiles the 7-DoF arm's program: ~65 s (benchmarks/compile.py compiles it too)
def test_a_7dof_arm_on_a_holonomic_base_docks(holonomic):
    ps = scenes.generate("table_room", 0)
    scene = mj.Scene.from_points(ps.points, voxel_size=0.04)
    config = mj.SolverConfig(num_chains=32, proposals_per_chain=32, trajectory_steps=4)
    results = mj.solve_batch(holonomic, scene, ps.targets[:3], config=config, seed=0)
    assert any(r.feasible for r in results), [r.reason for r in results]
    for r, target in zip(results, ps.targets[:3], strict=True):
        if r.feasible:  # the verdict agrees with MuJoCo C about where the keypoint is
            assert np.linalg.norm(_mujoco_keypoint(holonomic, r.q) - target) <= config.reach_tol
            fingers = [holonomic.model.joint(n).qposadr[0] for n in ("finger_left", "finger_right")]
            held = np.asarray(holonomic.qpos(r.q))[fingers]
            np.testing.assert_allclose(held, holonomic.qpos0[fingers])  # held at home
