"""Cost terms against NumPy implementations of Eq. 3, 7, 8, 9; gradients; yaw wrap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_q
from scipy.ndimage import map_coordinates

from motojax import costs
from motojax.kernels import field as field_lib

R_MIN, R_MAX, EPS0 = 0.45, 1.0, 0.05


@pytest.fixture(scope="module")
def grid_field():
    rng = np.random.default_rng(0)
    values = rng.uniform(0.0, 0.12, size=(60, 60, 40)).astype(np.float32)
    return field_lib.Field(
        jnp.asarray(values), jnp.array([-0.6, -0.6, 0.0]), jnp.float32(0.03), jnp.float32(0.25)
    )


def make_ctx(robot, field, target, start):
    return costs.Context(
        target=jnp.asarray(target, jnp.float32),
        start=jnp.asarray(start, jnp.float32),
        arm=jnp.int32(0),
        field=field,
        point_radii=jnp.asarray(robot.query_radii),
        kinematics=robot.kinematics,
        arm_groups=robot.arm_groups,
    )


def numpy_terms(robot, field, q, target, start):
    """Eq. 3, 7, 8, 9 in NumPy, with kinematics from MuJoCo C and SciPy's trilinear sampling."""
    from test_robot import mujoco_reference

    kp, base, pts = mujoco_reference(robot, q)
    ak = kp[:, 0]
    keypoint = np.linalg.norm(ak - target, axis=1)
    u = (pts - np.asarray(field.origin)) / float(field.voxel_size)
    n = np.array(field.values.shape)
    inside = np.all((u >= 0) & (u <= n - 1), axis=-1)
    d = map_coordinates(np.asarray(field.values), u.reshape(-1, 3).T, order=1, mode="nearest")
    d = np.where(inside, d.reshape(u.shape[:-1]), float(field.far))
    collision = np.maximum(0.0, EPS0 - (d - robot.query_radii)).sum(axis=1)
    dq = q - start
    dyaw = (dq[:, 2] + np.pi) % (2 * np.pi) - np.pi
    smooth = np.linalg.norm(np.c_[dq[:, :2], dyaw], axis=1)
    for group in robot.arm_groups:
        smooth = smooth + np.linalg.norm(dq[:, list(group)], axis=1)
    r = np.linalg.norm(ak[:, :2] - base[:, :2], axis=1)
    margin = np.abs((R_MIN + R_MAX) / 2 - r)
    return {"keypoint": keypoint, "collision": collision, "smoothness": smooth, "margin": margin}


def objective():
    return costs.compose(
        keypoint=costs.keypoint_distance(),
        collision=costs.collision(eps0=EPS0),
        smoothness=costs.smoothness(),
        margin=costs.margin(R_MIN, R_MAX),
    )


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
def test_terms_match_numpy(name, robots, grid_field):
    robot = robots[name]
    q = random_q(robot, 48, seed=5, base_scale=0.3)
    target = np.array([0.2, -0.5, 0.7])
    start = random_q(robot, 1, seed=6)[0]
    ctx = make_ctx(robot, grid_field, target, start)
    total, terms = jax.jit(lambda q: objective()(q, ctx))(q)
    ref = numpy_terms(robot, grid_field, q.astype(np.float64), target, start)
    assert np.any(ref["collision"] > 0)  # the random field makes the hinge active
    for key in ref:
        np.testing.assert_allclose(np.asarray(terms[key]), ref[key], rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(np.asarray(total), sum(ref.values()), rtol=2e-4, atol=5e-4)


def test_weights_scale_terms(stretch, grid_field):
    q = random_q(stretch, 8, seed=7)
    ctx = make_ctx(stretch, grid_field, [0.3, 0.3, 0.8], stretch.home())
    for term in (costs.keypoint_distance, costs.smoothness):
        np.testing.assert_allclose(term(weight=3.0)(q, ctx), 3.0 * term(weight=1.0)(q, ctx), 1e-5)


def test_batched_over_any_leading_shape(stretch, grid_field):
    q = random_q(stretch, 12, seed=8)
    ctx = make_ctx(stretch, grid_field, [0.3, 0.3, 0.8], stretch.home())
    flat, _ = objective()(q, ctx)
    grid, terms = objective()(q.reshape(3, 4, -1), ctx)
    assert grid.shape == (3, 4) and all(v.shape == (3, 4) for v in terms.values())
    np.testing.assert_allclose(np.asarray(grid).reshape(-1), flat, rtol=1e-6)


def test_yaw_plus_two_pi_unchanged(stretch, grid_field):
    q = random_q(stretch, 16, seed=9, base_scale=0.3)
    ctx = make_ctx(stretch, grid_field, [0.3, -0.4, 0.8], stretch.home())
    shifted = q.copy()
    shifted[:, 2] += 2 * np.pi
    a, ta = objective()(q, ctx)
    b, tb = objective()(shifted, ctx)
    for key in ta:
        np.testing.assert_allclose(np.asarray(ta[key]), np.asarray(tb[key]), atol=2e-4)


def test_gradients_match_finite_differences(stretch, grid_field):
    with jax.enable_x64(True):
        fld = field_lib.Field(*(jnp.asarray(np.asarray(a), jnp.float64) for a in grid_field))
        q = random_q(stretch, 6, seed=10, base_scale=0.3).astype(np.float64)
        ctx = make_ctx(stretch, fld, [0.2, -0.5, 0.7], stretch.home())
        ctx = ctx._replace(target=ctx.target.astype(jnp.float64))
        ctx = ctx._replace(start=ctx.start.astype(jnp.float64))

        def f(qi):
            return objective()(qi, ctx)[0]

        grad = jax.jit(jax.vmap(jax.grad(f)))(jnp.asarray(q))
        h = 1e-6
        fd = np.zeros_like(q)
        fj = jax.jit(jax.vmap(f))
        for i in range(q.shape[1]):
            e = np.zeros(q.shape[1])
            e[i] = h
            fd[:, i] = (np.asarray(fj(q + e)) - np.asarray(fj(q - e))) / (2 * h)
        assert np.all(np.isfinite(np.asarray(grad)))
        np.testing.assert_allclose(np.asarray(grad), fd, rtol=1e-3, atol=1e-3)


def test_norm_gradient_is_finite_at_zero():
    g = jax.grad(lambda x: costs.safe_norm(x))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_compose_accepts_a_plain_function(stretch, grid_field):
    ctx = make_ctx(stretch, grid_field, [0.3, 0.3, 0.8], stretch.home())

    def base_far_from_origin(q, ctx):
        return jnp.linalg.norm(q[..., :2], axis=-1)

    q = random_q(stretch, 4, seed=11)
    total, terms = costs.compose(kp=costs.keypoint_distance(), far=base_far_from_origin)(q, ctx)
    np.testing.assert_allclose(terms["far"], np.linalg.norm(q[:, :2], axis=1), rtol=1e-6)
    np.testing.assert_allclose(total, terms["kp"] + terms["far"], rtol=1e-6)
    with pytest.raises(ValueError, match="term 'bad'"):
        costs.compose(bad=3)
