"""Hypothesis properties of the kernels: every cost term is non-negative, a far scene costs no
collision, a rigid planar motion of scene, target and robot changes no term, smoothness is
symmetric and blind to yaw +- 2 pi, and Eq. 5's vote ignores the order of its candidates.

Every jitted function is compiled once per module (fixed shapes, traced data): examples vary
values, never shapes.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import motojax as mj
from motojax import costs
from motojax.kernels import field as field_lib

B = 8  # configurations per example
MAX_DOF = 15  # dual_piper; stretch uses the first 6 columns
TERMS = ("keypoint", "collision", "smoothness", "margin")
ROUNDING = 1e-5  # eps0 + radius is summed in float32 inside the term: clear it by more than that

# One grid for every field of this module: a lattice that quarter turns about z and whole-voxel
# shifts map onto itself (origin -1.44 = -(1.2 + truncation), 72 voxels across the centre).
VOXEL = 0.04
TRUNCATION = 0.24
BOUNDS = np.array([[-1.2, -1.2, 0.0], [1.2, 1.2, 1.6]])
CLOUD_RADIUS = 0.85  # scene points within this horizontal radius: moved, they stay in BOUNDS
MAX_SHIFT = 0.2

unit = st.floats(0.0, 1.0, width=32)
seeds = st.integers(0, 2**32 - 1)


def unit_array(shape):
    return hnp.arrays(np.float32, shape, elements=unit)


def configurations(robot, u, base_scale=0.6, yaw_scale=4 * np.pi):
    """(B, dof) configurations from unit draws u (B, >= dof): arm within its limits, base
    within +-base_scale m, yaw anywhere in +-yaw_scale (off the circle on purpose)."""
    u = np.asarray(u, np.float64)[:, : robot.dof]
    q = robot.lower + u * (robot.upper - robot.lower)
    q[:, :2] = (2.0 * u[:, :2] - 1.0) * base_scale
    q[:, 2] = (2.0 * u[:, 2] - 1.0) * yaw_scale
    return q.astype(np.float32)


def context(robot, target, start, fld, radii, arm):
    return costs.Context(
        target=target,
        start=start,
        arm=arm,
        field=fld,
        point_radii=radii,
        kinematics=robot.kinematics,
        arm_groups=robot.arm_groups,
    )


def make_terms_fn(robot):
    """jit(q, target, start, field, radii, arm, weights (4,), eps0, contact, r_min, r_max)
    -> {term: (B,)}, plus the (B, N_q) distances the collision term reads."""

    def fn(q, target, start, fld, radii, arm, w, eps0, contact, r_min, r_max):
        ctx = context(robot, target, start, fld, radii, arm)
        objective = costs.compose(
            keypoint=costs.keypoint_distance(w[0]),
            collision=costs.collision(eps0, w[1], contact),
            smoothness=costs.smoothness(w[2]),
            margin=costs.margin(r_min, r_max, w[3]),
        )
        _, terms = objective(q, ctx)
        return terms, field_lib.sample(fld, robot.kinematics(q).points)

    return jax.jit(fn)


@pytest.fixture(scope="module")
def terms_fns(robots):
    return {name: make_terms_fn(robot) for name, robot in robots.items()}


def scene_cloud(seed):
    """A cluttered scene within CLOUD_RADIUS of the z axis: a table top sheet, a post and
    loose points, so the robot's query points meet the scene at every kind of distance."""
    rng = np.random.default_rng(seed)
    top = np.c_[rng.uniform(0.1, 0.6, (700, 2)), np.full(700, 0.75)]
    post = np.c_[rng.uniform(-0.5, -0.4, (300, 2)), rng.uniform(0.05, 1.4, 300)]
    r = CLOUD_RADIUS * np.sqrt(rng.uniform(0, 1, 500))
    a = rng.uniform(-np.pi, np.pi, 500)
    loose = np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(0.05, 1.5, 500)]
    pts = np.concatenate([top, post, loose])
    assert np.hypot(pts[:, 0], pts[:, 1]).max() <= CLOUD_RADIUS
    return pts


def build_scene(points):
    return mj.Scene.from_points(points, voxel_size=VOXEL, bounds=BOUNDS, truncation=TRUNCATION)


@pytest.fixture(scope="module")
def base_scene():
    return build_scene(scene_cloud(0))


def synthetic_field(template: mj.Scene, values, origin=None, far=None):
    f = template.field
    return field_lib.Field(
        values=jnp.asarray(values, jnp.float32).reshape(f.values.shape),
        origin=f.origin if origin is None else jnp.asarray(origin, jnp.float32),
        voxel_size=f.voxel_size,
        far=f.far if far is None else jnp.float32(far),
    )


def planar_motion(theta, t):
    """(R (3, 3) rotation about z by theta, t (3,)) as float64."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([t[0], t[1], 0.0])


def move_configurations(q, R, t, theta):
    """The same robot poses after the planar motion: base (x, y) -> R (x, y) + t, yaw + theta."""
    q = np.array(q, np.float64)
    q[..., :2] = q[..., :2] @ R[:2, :2].T + t[:2]
    q[..., 2] += theta
    return q.astype(np.float32)


# ---------------------------------------------------------------------- non-negativity


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=30, deadline=None)
@given(
    u=unit_array((B, MAX_DOF)),
    u_start=unit_array((1, MAX_DOF)),
    target=hnp.arrays(np.float32, 3, elements=st.floats(-2.0, 2.0, width=32)),
    w=hnp.arrays(np.float32, 4, elements=st.floats(0.0, 100.0, width=32)),
    field_seed=seeds,
    field_scale=st.floats(0.0, 0.3),
    params=st.tuples(*(st.floats(0.0, 0.3) for _ in range(2)), st.floats(0.0, 1.5), unit),
    arm=st.integers(0, 1),
)
def test_every_term_is_non_negative(
    name, robots, terms_fns, base_scene, u, u_start, target, w, field_seed, field_scale, params, arm
):
    robot = robots[name]
    q = configurations(robot, u)
    start = configurations(robot, u_start)[0]
    values = np.random.default_rng(field_seed).uniform(0.0, field_scale, base_scene.grid_shape)
    values[values < 0.3 * field_scale] = 0.0  # obstacles: voxels on scene points
    fld = synthetic_field(base_scene, values)
    eps0, contact, r_lo, frac = params
    radii = jnp.asarray(robot.query_radii)
    terms, _ = terms_fns[name](
        q, target, start, fld, radii, arm % robot.num_arms, w, eps0, contact, r_lo, r_lo + frac
    )
    for key in TERMS:
        value = np.asarray(terms[key])
        assert value.shape == (B,) and np.all(np.isfinite(value)), (key, value)
        assert np.all(value >= 0.0), (key, value)


# ---------------------------------------------------------------------- far scenes


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=25, deadline=None)
@given(
    u=unit_array((B, MAX_DOF)),
    eps0=st.floats(0.0, 0.2),
    contact=st.floats(0.0, 0.3),
    field_seed=seeds,
    excess=st.floats(0.0, 0.5),
)
def test_collision_is_zero_when_every_value_clears_eps0_plus_radius(
    name, robots, terms_fns, base_scene, u, eps0, contact, field_seed, excess
):
    robot = robots[name]
    clear = eps0 + float(robot.query_radii.max()) + ROUNDING
    values = clear + np.random.default_rng(field_seed).uniform(0.0, excess, base_scene.grid_shape)
    fld = synthetic_field(base_scene, values, far=clear + excess)
    q = configurations(robot, u)
    terms, d = terms_fns[name](
        q,
        q[0, :3],
        q[0],
        fld,
        jnp.asarray(robot.query_radii),
        0,
        np.ones(4, np.float32),
        eps0,
        contact,
        0.0,
        1.0,
    )
    assert np.all(np.asarray(d) >= clear - 1e-6)  # a convex combination of values >= clear
    assert np.all(np.asarray(terms["collision"]) == 0.0)


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=25, deadline=None)
@given(u=unit_array((B, MAX_DOF)), eps0=st.floats(0.0, 0.2), field_seed=seeds)
def test_collision_is_zero_when_the_scene_grid_is_far_away(
    name, robots, terms_fns, base_scene, u, eps0, field_seed
):
    robot = robots[name]
    # a grid full of obstacles (distance 0 everywhere) 50 m away; outside it reads ``far``
    values = np.random.default_rng(field_seed).uniform(0.0, 0.01, base_scene.grid_shape)
    far = eps0 + float(robot.query_radii.max()) + ROUNDING
    fld = synthetic_field(base_scene, values, origin=[50.0, 50.0, 50.0], far=far)
    q = configurations(robot, u)
    terms, d = terms_fns[name](
        q,
        q[0, :3],
        q[0],
        fld,
        jnp.asarray(robot.query_radii),
        0,
        np.ones(4, np.float32),
        eps0,
        0.0,
        0.0,
        1.0,
    )
    assert np.all(np.asarray(d) == np.float32(far))
    assert np.all(np.asarray(terms["collision"]) == 0.0)


# ---------------------------------------------------------------------- rigid planar motion


def moved_terms(robot, fn, scene, u, u_start, u_target, theta, shift, eps0=0.05):
    """Terms and distances before and after one planar motion of scene, target and robot."""
    R, t = planar_motion(theta, shift)
    moved = build_scene(scene.points.astype(np.float64) @ R.T + t)
    assert len(moved.points) == len(scene.points)  # nothing left the bounds
    assert moved.grid_shape == scene.grid_shape  # same compiled program
    q = configurations(robot, u)
    start = configurations(robot, u_start)[0]
    target = np.r_[(np.asarray(u_target[:2], np.float64) * 2 - 1) * 0.6, 0.2 + u_target[2]]
    radii = jnp.asarray(0.5 * robot.query_radii)
    common = (np.ones(4, np.float32), eps0, 0.1, 0.45, 1.0)
    before = fn(q, target.astype(np.float32), start, scene.field, radii, 0, *common)
    after = fn(
        move_configurations(q, R, t, theta),
        (R @ target + t).astype(np.float32),
        move_configurations(start, R, t, theta),
        moved.field,
        radii,
        0,
        *common,
    )
    return before, after, radii, eps0


def assert_exact_terms_unchanged(before, after):
    for key in ("keypoint", "smoothness", "margin"):
        np.testing.assert_allclose(after[0][key], before[0][key], rtol=0, atol=1e-4, err_msg=key)


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=20, deadline=None)
@given(
    u=unit_array((B, MAX_DOF)),
    u_start=unit_array((1, MAX_DOF)),
    u_target=unit_array(3),
    theta=st.floats(-np.pi, np.pi),
    shift=st.tuples(*(st.floats(-MAX_SHIFT, MAX_SHIFT) for _ in range(2))),
)
def test_rigid_planar_motion_leaves_every_term_unchanged(
    name, robots, terms_fns, base_scene, u, u_start, u_target, theta, shift
):
    """Both fields are within voxel * sqrt(3) / 2 of the exact (invariant) distance, so each
    query point's distance moves by at most voxel * sqrt(3) and the collision sum by at most
    that much per point active (inside eps0 + radius) before or after."""
    robot = robots[name]
    before, after, radii, eps0 = moved_terms(
        robot, terms_fns[name], base_scene, u, u_start, u_target, theta, shift
    )
    assert_exact_terms_unchanged(before, after)
    d0, d1 = np.asarray(before[1]), np.asarray(after[1])
    lipschitz = VOXEL * np.sqrt(3.0) + 1e-5
    assert np.all(np.abs(d1 - d0) <= lipschitz)
    reach = eps0 + np.asarray(radii)
    active = (d0 < reach) | (d1 < reach)
    bound = lipschitz * active.sum(axis=1)
    c0, c1 = np.asarray(before[0]["collision"]), np.asarray(after[0]["collision"])
    assert np.all(np.abs(c1 - c0) <= bound), (c0, c1, bound)
    # typical interpolation error is far below the worst case: a few mm per active point
    assert np.abs(c1 - c0).sum() <= 0.002 * active.sum() + 1e-4, (c0, c1, active.sum())


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=20, deadline=None)
@given(
    u=unit_array((B, MAX_DOF)),
    u_start=unit_array((1, MAX_DOF)),
    u_target=unit_array(3),
    quarter=st.integers(0, 3),
    steps=st.tuples(*(st.integers(-5, 5) for _ in range(2))),
)
def test_quarter_turns_and_voxel_shifts_leave_collision_exactly_unchanged(
    name, robots, terms_fns, base_scene, u, u_start, u_target, quarter, steps
):
    """A motion that maps the voxel lattice onto itself maps field onto field, so even the
    interpolated collision cost must agree to float32 rounding."""
    robot = robots[name]
    before, after, _, _ = moved_terms(
        robot,
        terms_fns[name],
        base_scene,
        u,
        u_start,
        u_target,
        quarter * np.pi / 2,
        np.asarray(steps) * VOXEL,
    )
    assert_exact_terms_unchanged(before, after)
    np.testing.assert_allclose(after[1], before[1], rtol=0, atol=2e-5)
    np.testing.assert_allclose(after[0]["collision"], before[0]["collision"], rtol=0, atol=1e-4)


# ---------------------------------------------------------------------- smoothness


def make_smoothness_fn(robot, template):
    def fn(q, start, w):
        ctx = context(robot, start[:3], start, template.field, robot.query_radii, 0)
        return costs.smoothness(w)(q, ctx)

    return jax.jit(jax.vmap(fn, in_axes=(0, 0, None)))


@pytest.fixture(scope="module")
def smoothness_fns(robots, base_scene):
    return {name: make_smoothness_fn(robot, base_scene) for name, robot in robots.items()}


@pytest.mark.parametrize("name", ["stretch", "dual_piper"])
@settings(max_examples=40, deadline=None)
@given(
    u=unit_array((B, MAX_DOF)),
    v=unit_array((B, MAX_DOF)),
    w=st.floats(0.0, 10.0, width=32),
    turns=hnp.arrays(np.int32, (2, B), elements=st.integers(-2, 2)),
)
def test_smoothness_is_symmetric_and_blind_to_full_yaw_turns(
    name, robots, smoothness_fns, u, v, w, turns
):
    robot, fn = robots[name], smoothness_fns[name]
    q = configurations(robot, u, base_scale=2.0, yaw_scale=np.pi)
    s = configurations(robot, v, base_scale=2.0, yaw_scale=np.pi)
    forward = np.asarray(fn(q, s, w))
    assert np.all(np.isfinite(forward)) and np.all(forward >= 0.0)
    np.testing.assert_allclose(fn(s, q, w), forward, rtol=1e-6, atol=1e-5)
    q_turned, s_turned = q.copy(), s.copy()
    q_turned[:, 2] += 2 * np.pi * turns[0]
    s_turned[:, 2] += 2 * np.pi * turns[1]
    atol = 1e-5 * max(1.0, w)
    np.testing.assert_allclose(fn(q_turned, s, w), forward, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(fn(q, s_turned, w), forward, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(fn(q_turned, s_turned, w), forward, rtol=1e-5, atol=atol)
    # the wrapped yaw step never exceeds pi: the base part is at most ||(dx, dy, pi)||
    same_arm = np.asarray(fn(np.c_[q[:, :3], s[:, 3:]], s, 1.0))
    assert np.all(same_arm <= np.hypot(np.hypot(*(q[:, :2] - s[:, :2]).T), np.pi) + 1e-5)


# ---------------------------------------------------------------------- voting (Eq. 5)

N_POINTS, N_CANDIDATES = 200, 32
VOTE_POINTS = np.random.default_rng(3).uniform(-0.5, 0.5, (N_POINTS, 3))


@settings(max_examples=50, deadline=None)
@given(
    near=hnp.arrays(np.int64, N_CANDIDATES, elements=st.integers(0, N_POINTS - 1)),
    noise=hnp.arrays(np.float64, (N_CANDIDATES, 3), elements=st.floats(-0.1, 0.1)),
    invalid=hnp.arrays(np.bool_, N_CANDIDATES),
    order=st.permutations(range(N_CANDIDATES)),
    tau=st.floats(0.005, 0.4),
)
def test_vote_is_invariant_to_candidate_order(near, noise, invalid, order, tau):
    candidates = VOTE_POINTS[near] + noise
    candidates[invalid] = np.nan  # invalid back-projections travel with the permutation
    a = mj.keypoints.vote(candidates, VOTE_POINTS, tau)
    b = mj.keypoints.vote(candidates[list(order)], VOTE_POINTS, tau)
    assert (a.index, a.count) == (b.index, b.count)
    # against brute force in float64, with a band for the float32 rounding of d < tau
    d = np.linalg.norm(candidates[None, :, :] - VOTE_POINTS[:, None, :], axis=-1)  # NaN: False
    low, high = np.sum(d < tau - 1e-6, axis=1), np.sum(d < tau + 1e-6, axis=1)
    assert low[a.index] <= a.count <= high[a.index]
    assert low.max() <= a.count <= high.max()
