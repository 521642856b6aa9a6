"""Cost terms against NumPy implementations of Eq. 3, 7, 8, 9; gradients; yaw wrap."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_q
from scipy.ndimage import map_coordinates

from motojax import costs
from motojax.kernels import costs as kcosts
from motojax.kernels import field as field_lib

R_MIN, R_MAX, EPS0 = 0.45, 1.0, 0.05


class _Points(NamedTuple):  # kinematics already done: the query points themselves
    points: jax.Array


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


def test_outside_contact_is_each_spheres_part_outside_the_ball():
    """Against points drawn inside each sphere: the part outside the contact ball spans the
    returned sphere's stretch of the ray from the target; wholly outside spheres are unchanged,
    wholly inside ones are left out."""
    rng = np.random.default_rng(3)
    target, contact = np.array([0.2, -0.1, 0.7]), 0.1
    centres = target + rng.normal(size=(40, 3)) * rng.uniform(0.0, 0.15, (40, 1))
    radii = rng.uniform(0.01, 0.06, 40)
    got_c, got_r, got_out = (
        np.asarray(a) for a in kcosts.outside_contact(centres, radii, target, contact)
    )
    for c, r, gc, gr, out in zip(centres, radii, got_c, got_r, got_out, strict=True):
        u = rng.normal(size=(20000, 3))
        u *= (rng.uniform(size=(20000, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
        dist = np.linalg.norm(c + r * u - target, axis=1)
        outside = dist[dist > contact]
        assert out == (np.linalg.norm(c - target) + r > contact)
        if not out:
            continue
        if np.linalg.norm(c - target) - r >= contact:  # wholly outside: itself
            np.testing.assert_allclose(gc, c, atol=1e-6)
            np.testing.assert_allclose(gr, r, atol=1e-6)
            continue
        g = np.linalg.norm(gc - target)
        np.testing.assert_allclose(np.cross(gc - target, c - target), 0.0, atol=1e-6)
        np.testing.assert_allclose([g - gr, g + gr], [contact, outside.max()], atol=2e-3)


def test_a_sphere_reaching_out_of_the_contact_ball_counts_by_its_outer_part():
    """A wall 0.18 m from the target along x; a sphere centred inside the 0.1 m contact ball
    reaches 0.14 m out, 4 cm from the wall: under eps0 = 5 cm it costs 1 cm (the whole ball
    left it out before); moved wholly inside the ball it costs nothing."""
    axis = np.arange(-0.3, 0.3001, 0.01)
    x = np.meshgrid(axis, axis, axis, indexing="ij")[0]
    fld = field_lib.Field(
        jnp.asarray(np.abs(x - 0.18), jnp.float32),
        jnp.full(3, -0.3, jnp.float32),
        jnp.float32(0.01),
        jnp.float32(1.0),
    )
    term = costs.collision(EPS0, 1.0, 0.1)

    def cost(centre, radius):
        ctx = costs.Context(
            jnp.zeros(3), None, None, fld, jnp.asarray([radius], jnp.float32), None, (),
            kin=_Points(jnp.asarray([centre], jnp.float32)),
        )  # fmt: skip
        return float(term(None, ctx))

    np.testing.assert_allclose(cost([0.09, 0.0, 0.0], 0.05), 0.01, atol=1e-5)
    assert cost([0.04, 0.0, 0.0], 0.05) == 0.0
    np.testing.assert_allclose(cost([0.13, 0.0, 0.0], 0.01), EPS0 - 0.04, atol=1e-5)
