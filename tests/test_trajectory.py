"""Algorithm 1's trajectory: around an obstacle the straight line would hit, within the limits,
every waypoint clear by the independent reference (MuJoCo C kinematics, exact distances); no
way to the goal makes the answer infeasible and says where; the floor's navigation function
against SciPy's Dijkstra and distance transform."""

from importlib import resources

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

import motojax as mj
from benchmarks import paths, reference
from motojax.solver import build, path, trajectory

VOXEL = 0.04
CONFIG = mj.SolverConfig(num_chains=16, proposals_per_chain=32, max_steps=10)
TARGET = np.array([1.75, 0.0, 0.8])  # on the near edge of the table
WALL = (0.8, 0.85, -1.2, 0.5)  # x0, x1, y0, y1: across the straight way from the start


def _box(x0, x1, y0, y1, z1, spacing=0.02):
    """Points on the sides and top of the box [x0, x1] x [y0, y1] x [0, z1]."""
    xs, ys = np.arange(x0, x1 + 1e-9, spacing), np.arange(y0, y1 + 1e-9, spacing)
    zs = np.arange(0.0, z1 + 1e-9, spacing)
    faces = []
    for x in (x0, x1):
        y, z = np.meshgrid(ys, zs)
        faces.append(np.stack([np.full(y.size, x), y.ravel(), z.ravel()], 1))
    for y in (y0, y1):
        x, z = np.meshgrid(xs, zs)
        faces.append(np.stack([x.ravel(), np.full(x.size, y), z.ravel()], 1))
    x, y = np.meshgrid(xs, ys)
    faces.append(np.stack([x.ravel(), y.ravel(), np.full(x.size, z1)], 1))
    return np.concatenate(faces)


def _table():
    return _box(1.6, 2.2, -0.4, 0.4, 0.75)


@pytest.fixture(scope="module")
def around_wall(stretch):
    points = np.concatenate([_table(), _box(*WALL, 1.4)])
    scene = mj.Scene.from_points(points, voxel_size=VOXEL)
    start = stretch.home()
    start[:2] = [0.0, -0.2]
    res = mj.solve(stretch, scene, mj.DockingProblem(TARGET, start=start), CONFIG)
    return points, start, res


def _crosses_wall(a, b):
    """Whether the segment a-b (2,) passes through the wall's footprint."""
    t = np.linspace(0, 1, 200)[:, None]
    xy = a + t * (b - a)
    x0, x1, y0, y1 = WALL
    return bool(np.any((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)))


def test_the_base_drives_around_a_wall_within_every_limit(stretch, around_wall):
    points, start, res = around_wall
    assert _crosses_wall(start[:2], res.base[:2])  # the straight way is blocked
    assert res.feasible, res.reason
    assert res.stats["trajectory_ok"], res.stats["trajectory_note"]
    traj, times = res.trajectory, res.trajectory_time
    np.testing.assert_allclose(traj[0], start, atol=1e-6)
    np.testing.assert_allclose(traj[-1], res.q, atol=1e-5)
    for a, b in zip(traj[:-1, :2], traj[1:, :2], strict=True):
        assert not _crosses_wall(a, b)
    # every consecutive pair within the speed limits at the returned times
    dt = np.diff(times)
    d = np.diff(traj, axis=0)
    d[:, 2] = np.angle(np.exp(1j * d[:, 2]))
    moving = dt > 0
    assert np.all(np.abs(d[~moving]) < 1e-9)
    rate = np.abs(d[moving]) / dt[moving, None]
    assert np.all(np.hypot(*d[moving, :2].T) / dt[moving] <= CONFIG.max_base_speed * (1 + 1e-6))
    assert np.all(rate[:, 2] <= CONFIG.max_yaw_rate * (1 + 1e-6))
    assert np.all(rate[:, 3:] <= CONFIG.max_joint_speed * (1 + 1e-6))
    # every waypoint clear by the reference, within the verdict's bound at this voxel size
    judge = reference.Judge(stretch, points, TARGET, contact_radius=CONFIG.contact_radius)
    clear = np.array([judge(q)["clearance"] for q in traj])
    assert clear.min() >= CONFIG.min_clearance - (VOXEL / 2 + 0.002), clear.round(3)
    # the arm drives at the start's pose (Stretch has no tuck keyframe) while the base has more
    # steps left along its way than the arm needs to unfold (the way is no shorter than the
    # straight line)
    arm_steps = np.abs(res.q[3:] - start[3:]).max() / CONFIG.max_joint_step
    far = np.linalg.norm(traj[:, :2] - res.base[:2], axis=1) > (arm_steps + 1.5) * 0.15
    assert far.sum() >= 5
    assert np.abs(traj[far, 3:] - start[3:]).max() < 0.1


def test_no_way_to_the_docking_pose_is_infeasible_and_says_where(stretch):
    """The table stands in a closed room; the robot starts outside it."""
    ring = [(0.9, 0.95, -1.3, 1.3), (2.9, 2.95, -1.3, 1.3), (0.9, 2.95, -1.3, -1.25),
            (0.9, 2.95, 1.25, 1.3)]  # fmt: skip
    points = np.concatenate([_table(), *(_box(*r, 1.4) for r in ring)])
    scene = mj.Scene.from_points(points, voxel_size=VOXEL)
    start = stretch.home()
    start[:2] = [0.2, 0.0]
    res = mj.solve(stretch, scene, mj.DockingProblem(TARGET, start=start), CONFIG)
    assert not res.feasible
    assert "no collision-free way for the base" in res.reason
    row = res.report["path"]
    assert not row["ok"] and row["why"] in res.reason
    x, y = row["blocked_at"]
    assert 0.95 <= x <= 2.9 and -1.25 <= y <= 1.25  # inside the room
    assert x - 0.95 < 0.4  # by the wall that faces the start
    assert not res.stats["trajectory_ok"] and row["why"] == res.stats["trajectory_note"]
    # the pose itself meets every other criterion: it is the way that is missing
    assert all(r["ok"] for k, r in res.report.items() if k != "path")


@pytest.mark.parametrize(("post", "back"), [(None, 0.45), (0.65, 0.2)])
def test_the_stand_off_backs_away_as_far_as_the_line_in_is_clear(stretch, post, back):
    """Docking base 1.2 m from the table's target: with open floor behind it the stand-off is
    the longest back-off; with a post behind it, the longest whose line in the reference finds
    clear, and the next longer line is one the reference finds too close."""
    points = (
        _table()
        if post is None
        else np.concatenate([_table(), _box(post, post + 0.1, -0.5, 0.5, 1.2)])
    )
    scene = mj.Scene.from_points(points, voxel_size=VOXEL)
    prep = mj.prepare(stretch, scene, mj.DockingProblem(TARGET), CONFIG)
    goal = stretch.home()
    goal[:3] = [1.2, 0.0, 0.0]  # the target lies along +x: backing away is along -x
    pre, start_clear, _ = trajectory.stand_off(
        stretch, prep.static, prep.field, prep.inputs, jnp.asarray(goal)
    )
    pre = np.asarray(pre)
    np.testing.assert_allclose(pre[1:], goal[1:], atol=1e-6)
    assert goal[0] - pre[0] == pytest.approx(back, abs=1e-5)
    judge = reference.Judge(stretch, points, TARGET, contact_radius=CONFIG.contact_radius)
    tol = VOXEL / 2 + 0.002  # the check points' field against exact distances

    def line(length):
        return min(
            judge(np.r_[goal[0] - s, goal[1:]])["clearance"]
            for s in np.arange(0, length + 1e-9, 0.01)
        )

    assert line(back) >= CONFIG.min_clearance - tol
    # the start's clearance, judged with the line: the check points' bound (the start is clear),
    # within their spacing below the reference's (the field reads at most ``far``)
    start = judge(np.asarray(prep.inputs.start, np.float64))["clearance"]
    low = min(start, float(prep.field.far)) - stretch.check_cover - tol
    assert (
        CONFIG.min_clearance + trajectory.CHECK_MARGIN <= low <= float(start_clear) <= start + tol
    )
    longer = [b for b in trajectory.BACK_OFF if b > back + 1e-9]
    if longer:
        assert line(longer[0]) < CONFIG.min_clearance + trajectory.CHECK_MARGIN + tol


def _shelf():
    """A shelf open towards -x: two sides, a back, boards at 0.55, 0.9 and 1.25 m."""
    parts = [_box(1.6, 1.95, y, y + 0.02, 1.27) for y in (-0.47, 0.45)]
    parts.append(_box(1.93, 1.95, -0.45, 0.45, 1.27))
    x, y = np.meshgrid(np.arange(1.6, 1.95, 0.02), np.arange(-0.45, 0.45, 0.02))
    for z in (0.55, 0.57, 0.9, 0.92, 1.25, 1.27):
        parts.append(np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1))
    return np.concatenate(parts)


def test_into_a_shelf_the_last_stretch_is_a_straight_line_clear_between_waypoints(stretch):
    """The gripper goes between two boards: the last waypoints have the docking pose's yaw and
    arm and slide in along the line away from the target; every waypoint and three
    configurations between each pair clear by the reference."""
    points, target = _shelf(), np.array([1.68, 0.0, 0.72])
    scene = mj.Scene.from_points(points, voxel_size=VOXEL)
    start = stretch.home()
    start[:2] = [0.0, -0.2]
    res = mj.solve(stretch, scene, mj.DockingProblem(target, start=start), CONFIG)
    assert res.feasible, res.reason
    assert res.stats["trajectory_ok"], res.stats["trajectory_note"]
    traj = res.trajectory
    np.testing.assert_allclose(traj[-1], res.q, atol=1e-5)
    same = np.all(np.abs(traj[:, 2:] - res.q[2:]) < 1e-5, axis=1)
    k = len(same) - np.argmin(same[::-1])  # the first of the last run of such waypoints
    away = (res.q[:2] - target[:2]) / np.linalg.norm(res.q[:2] - target[:2])
    off = traj[k:, :2] - res.q[:2]
    assert np.abs(off @ np.array([-away[1], away[0]])).max() < 1e-4  # on the line
    assert (off @ away).max() >= trajectory.BACK_OFF[0] - 1e-4  # from a stand-off back there
    judge = reference.Judge(stretch, points, target, contact_radius=CONFIG.contact_radius)
    clear = paths.trajectory_clear(judge, traj)
    assert clear["min"] >= CONFIG.min_clearance - (VOXEL / 2 + 0.002), clear["worst"]


def _grid_graph(cost):
    """The 8-connected grid as a sparse graph with the wavefront's edge costs."""
    nx, ny = cost.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if (di, dj) == (0, 0):
                continue
            a = idx[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)]
            b = idx[max(0, di) : nx + min(0, di) or None, max(0, dj) : ny + min(0, dj) or None]
            ca, cb = cost.ravel()[a.ravel()], cost.ravel()[b.ravel()]
            ok = (ca < path.UNREACHED) & (cb < path.UNREACHED)
            rows.append(a.ravel()[ok])
            cols.append(b.ravel()[ok])
            weights.append(np.hypot(di, dj) * 0.5 * (ca + cb)[ok])
    edges = (np.concatenate(rows), np.concatenate(cols))
    return coo_matrix((np.concatenate(weights), edges), shape=(nx * ny, nx * ny))


@pytest.mark.parametrize("seed", range(3))
def test_wavefront_matches_dijkstra(seed):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0.5, 3.0, (23, 31)).astype(np.float32)
    cost[rng.uniform(size=cost.shape) < 0.25] = path.UNREACHED
    goal = np.array([11, 15])
    cost[tuple(goal)] = 1.0
    got, length = (np.asarray(a) for a in path.wavefront(jnp.asarray(cost), jnp.asarray(goal)))
    want = dijkstra(_grid_graph(cost).tocsr(), indices=goal[0] * 31 + goal[1]).reshape(23, 31)
    reached = np.isfinite(want)
    assert 0.3 < reached.mean() < 1.0  # some cells are cut off
    np.testing.assert_allclose(got[reached], want[reached], rtol=1e-5)
    assert np.all(got[~reached] == path.UNREACHED)
    # the cheapest way's length: at least the straight distance, at most its cost / cheapest cell
    ij = np.stack(np.meshgrid(np.arange(23), np.arange(31), indexing="ij"), -1)
    straight = np.linalg.norm(ij - goal, axis=-1)
    assert np.all(length[reached] >= straight[reached] - 1e-4)
    assert np.all(length[reached] <= got[reached] / cost.min() + 1e-3)
    assert np.any(length[reached] > straight[reached] + 1.0)  # some ways go around


def test_on_a_uniform_floor_the_way_is_the_octile_distance():
    cost = np.ones((15, 20), np.float32)
    goal = np.array([4, 13])
    togo, length = (np.asarray(a) for a in path.wavefront(jnp.asarray(cost), jnp.asarray(goal)))
    d = np.abs(np.stack(np.meshgrid(np.arange(15), np.arange(20), indexing="ij"), -1) - goal)
    octile = d.max(-1) - d.min(-1) + np.sqrt(2) * d.min(-1)
    np.testing.assert_allclose(togo, octile, rtol=1e-5)
    np.testing.assert_allclose(length, octile, rtol=1e-5)


def test_distance_transform_matches_scipy():
    rng = np.random.default_rng(0)
    occupied = rng.uniform(size=(37, 29)) < 0.03
    want = ndimage.distance_transform_edt(~occupied)
    got = np.asarray(path.distance_transform(jnp.asarray(occupied), 40))
    np.testing.assert_allclose(got, want, atol=1e-5)  # the reach covers the grid: exact
    got = np.asarray(path.distance_transform(jnp.asarray(occupied), 4))
    near = want <= 4
    assert 0.3 < near.mean() < 0.95
    np.testing.assert_allclose(got[near], want[near], atol=1e-5)  # exact within the reach
    assert np.all(got[~near] > 4)


def test_inscribed_radius_of_outlines():
    square = np.array([[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2], [0.0, 0.2]])
    assert path.inscribed_radius(square) == pytest.approx(0.2)
    assert path.inscribed_radius(square + [0.15, 0.0]) == pytest.approx(0.05)
    assert path.inscribed_radius(square + [0.3, 0.0]) == 0.0  # the origin lies outside


def test_the_tuck_keyframe_is_the_driving_arm(stretch):
    source = resources.files("motojax.assets").joinpath("stretch.xml").read_text()
    tucked = source.replace(
        '<key name="home" qpos="0 0 0 0.3 0 0"/>',
        '<key name="home" qpos="0 0 0 0.3 0 0"/>\n    <key name="tuck" qpos="0 0 0 0.2 0 0.4"/>',
    )
    assert tucked != source
    robot = mj.Robot.from_mjcf(tucked, keypoint_sites=["grasp_center"])
    np.testing.assert_allclose(robot.tuck(), [0.2, 0.0, 0.4], atol=1e-6)
    np.testing.assert_allclose(robot.home()[3:], [0.3, 0.0, 0.0], atol=1e-6)
    assert stretch.tuck() is None
    fld = mj.Scene.from_points(_table(), voxel_size=VOXEL).field
    for r, want in ((robot, [0.2, 0.0, 0.4]), (stretch, stretch.home()[3:])):
        p = build.inputs(r, CONFIG, TARGET, r.home(), 0, None, fld=fld)
        np.testing.assert_allclose(p.tuck, want, atol=1e-6)


def test_every_surface_point_lies_within_check_cover_of_a_check_point(stretch):
    """The bound the waypoint search uses to skip the verdict: a fresh dense sample of each
    collision geom's surface (trimesh, another seed) against that geom's check points."""
    import trimesh
    from scipy.spatial import cKDTree

    from motojax._geometry import _geom_mesh

    worst = 0.0
    for g in stretch.collision_geoms:
        mine = stretch.check_local[stretch.check_geom == g]
        if not len(mine):
            continue
        dense, _ = trimesh.sample.sample_surface(_geom_mesh(stretch.model, int(g)), 20000, seed=7)
        worst = max(worst, float(cKDTree(mine).query(np.asarray(dense))[0].max()))
    assert 0.005 < stretch.check_cover < 0.1
    assert worst <= stretch.check_cover + 0.002, (worst, stretch.check_cover)


def test_judged_clearances_decide_as_the_verdict_and_are_it_where_it_is_short(stretch):
    """The waypoints' clearance judges only the geoms whose check points come close: a pose is
    below the threshold exactly when the verdict's full geometry is, and there the value is the
    verdict's; poses all around the table, arm anywhere (``verdict_clearances`` is itself held
    to MuJoCo C and exact distances in test_verdict_geometry)."""
    import dataclasses

    import jax

    from motojax.solver import objective

    fld = mj.Scene.from_points(_table(), voxel_size=VOXEL).field
    p = build.inputs(stretch, CONFIG, TARGET, stretch.home(), 0, None, fld=fld)
    static = dataclasses.replace(build.static_settings(stretch, CONFIG, None), voxel=VOXEL)
    rng = np.random.default_rng(3)
    q = rng.uniform(stretch.lower, stretch.upper, (256, stretch.dof)).astype(np.float32)
    q[:, :2] = rng.uniform([0.9, -1.1], [2.9, 1.1], (256, 2))
    at = float(p.min_clearance) + 0.005

    @jax.jit
    def both(q):
        judged = objective.judged_clearances(stretch, static, fld, p, q, at)
        return judged, jnp.min(objective.verdict_clearances(stretch, static, fld, p, q), -1)

    judged, exact = map(np.asarray, both(jnp.asarray(q)))
    short = exact < at
    assert 20 < short.sum() < 236, short.sum()  # both sides of the threshold are tried
    clear_of_band = np.abs(exact - at) > 0.002  # trilinear reads differ by less
    np.testing.assert_array_equal((judged < at)[clear_of_band], short[clear_of_band])
    np.testing.assert_allclose(
        judged[short & clear_of_band], exact[short & clear_of_band], atol=1e-6
    )
    assert np.all(judged <= exact + 0.002)  # elsewhere a lower bound


def test_at_the_stand_off_the_arm_unfolds_by_straight_steps(stretch):
    """The robot starts on the stand-off with its wrist far from the docking pose's (several
    joint steps): the base stays put while the arm unfolds, one straight step at a time, then
    the base drives straight in."""
    scene = mj.Scene.from_points(_table(), voxel_size=VOXEL)
    prep = mj.prepare(stretch, scene, mj.DockingProblem(TARGET), CONFIG)
    goal = stretch.home()
    goal[:3] = [1.2, 0.0, 0.0]
    goal[-1] += 0.8  # the wrist: 3.2 joint steps
    pre = trajectory.stand_off(stretch, prep.static, prep.field, prep.inputs, jnp.asarray(goal))[0]
    start = np.r_[np.asarray(pre)[:3], stretch.home()[3:]].astype(np.float32)
    p = build.inputs(stretch, CONFIG, TARGET, start, 0, None, fld=prep.field)
    run = jax.jit(trajectory.trajectory, static_argnums=(0, 1))
    drive = run(stretch, prep.static, jax.random.key(0), prep.field, p, jnp.asarray(goal))
    traj = np.asarray(drive.waypoints)
    assert bool(drive.reached)
    steps = int(np.argmax(np.all(np.abs(traj - goal) < 1e-5, axis=1)))
    unfold = int(np.ceil(0.8 / CONFIG.max_joint_step))
    back = int(np.ceil(float(np.linalg.norm(goal[:2] - start[:2])) / CONFIG.max_base_step))
    assert steps <= unfold + back
    # the base leaves the stand-off only once the arm has unfolded
    arm_done = np.abs(traj[:, -1] - goal[-1]) < 1e-5
    moved = np.linalg.norm(traj[:, :2] - start[:2], axis=1) > 1e-4
    assert not np.any(moved & ~arm_done)
    # every waypoint clear by the reference, within the verdict's bound at this voxel size
    judge = reference.Judge(stretch, _table(), TARGET, contact_radius=CONFIG.contact_radius)
    clear = np.array([judge(q)["clearance"] for q in traj[: steps + 1]])
    assert clear.min() >= CONFIG.min_clearance - (VOXEL / 2 + 0.002), clear.round(3)
    # The window moved k voxels towards the start, the scene read as before, so that its edge
    # lies between where the robot's points start and end (same shapes: no new compile): each
    # waypoint says whether its check points lie inside it.
    low_x = [np.asarray(stretch.check_points(q))[:, 0].min() for q in (start, goal)]
    assert low_x[0] < low_x[1] - 0.1
    k = int(round((float(prep.field.origin[0]) - np.mean(low_x)) / VOXEL))
    far = jnp.full((k, *prep.field.values.shape[1:]), prep.field.far)
    fld = prep.field._replace(
        values=jnp.concatenate([far, prep.field.values[:-k]]),
        origin=prep.field.origin.at[0].add(-k * VOXEL),
    )
    drive = run(stretch, prep.static, jax.random.key(0), fld, p, jnp.asarray(goal))
    xy = np.asarray(stretch.check_points(np.asarray(drive.waypoints)))[..., :2]
    low = np.asarray(fld.origin[:2])
    high = low + float(fld.voxel_size) * (np.asarray(fld.values.shape[:2]) - 1)
    want = np.all((xy >= low) & (xy <= high), axis=(-2, -1))
    np.testing.assert_array_equal(np.asarray(drive.inside), want)
    assert want.any() and not want.all()
