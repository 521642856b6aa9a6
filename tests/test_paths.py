"""The path oracle (``benchmarks.paths``) on point clouds built here: a ring of wall around the
start, open or closed, obstacles at the start, where the arm unfolds and by the tucked arm at
the goal; its grid against brute force and the reference's exact geometry; and the trajectory
check on a box that a straight drive would cross."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from benchmarks import paths, reference

SPACING = 0.02  # m, between the points of the walls and boxes built here
RING = 1.0  # m, radius of the wall around the start
FAR_TARGET = (5.0, 5.0, 1.0)  # a target away from everything: no contact region in play
# (yaw, x, y) moves to every neighbour of a cell
MOVES = [(0, di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj] + [
    (1, 0, 0),
    (-1, 0, 0),
]


def ring(gap: float) -> np.ndarray:
    """(N, 3) a cylindrical wall of radius ``RING`` around the origin, 1.5 m high, with an
    opening ``gap`` wide facing +x (none for 0)."""
    angle = np.arange(0, 2 * math.pi, SPACING / RING)
    z = np.arange(0, 1.5, SPACING)
    a, h = (g.ravel() for g in np.meshgrid(angle, z))
    pts = np.stack([RING * np.cos(a), RING * np.sin(a), h], axis=1)
    return pts[~((pts[:, 0] > 0) & (np.abs(pts[:, 1]) < gap / 2))]


def solid_box(lo, hi) -> np.ndarray:
    """(N, 3) points filling the box [lo, hi]."""
    axes = [np.arange(a, b + 1e-9, SPACING) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def at(robot, x: float, y: float, yaw: float = 0.0, arm=None) -> np.ndarray:
    """Stretch's q at base (x, y, yaw), the arm (lift, extension, wrist yaw) at home or ``arm``."""
    q = robot.home().astype(np.float64)
    q[:3] = x, y, yaw
    if arm is not None:
        q[3:] = arm
    return q


@pytest.fixture(scope="module")
def model(stretch):
    return reference.RobotModel(stretch)


@pytest.fixture(scope="module")
def covers(stretch, model):
    arm = stretch.home()[3:].astype(np.float64)
    return paths.covers(model, arm, paths.CELL, paths.YAW_BINS, paths.BALL_SPACING)


# ---------------------------------------------------------------------- path_exists


def test_an_opening_wider_than_the_robot_lets_it_out(stretch, model):
    # the tucked arm sticks out 0.57 m sideways: the robot must turn to fit the 0.8 m opening
    out = paths.path_exists(
        stretch, ring(gap=0.8), at(stretch, 0, 0), at(stretch, 2.0, 0, 0, arm=(0.6, 0.3, 0.0)),
        FAR_TARGET, model=model,
    )  # fmt: skip
    assert out["exists"], out["reason"]
    assert out["reason"] == "" and out["blocked_xy"] is None and out["cells"] > 0
    assert out["back_off"] == 0.0  # nothing near the goal: the arm unfolds there


def test_a_closed_ring_has_no_path_and_says_where_it_ends(stretch, model):
    out = paths.path_exists(
        stretch, ring(gap=0.0), at(stretch, 0, 0), at(stretch, 2.0, 0), FAR_TARGET, model=model
    )
    assert not out["exists"] and out["back_off"] is None
    assert out["reason"].startswith("no connected path")
    x, y = out["blocked_xy"]
    # the last free cell towards the goal lies inside the ring, short of the wall by at least
    # the base's half width, on the goal's side
    assert 0.4 < math.hypot(x, y) < RING - 0.17
    assert x > 0.4 and abs(y) < 0.5


def test_an_opening_narrower_than_the_base_has_no_path(stretch, model):
    # the base is 0.33 m wide however it turns
    out = paths.path_exists(
        stretch, ring(gap=0.3), at(stretch, 0, 0), at(stretch, 2.0, 0), FAR_TARGET, model=model
    )
    assert not out["exists"] and out["reason"].startswith("no connected path")


def test_a_start_inside_an_obstacle_is_blocked(stretch, model):
    block = solid_box((-0.1, -0.1, 0.1), (0.1, 0.1, 0.3))  # inside the base box
    out = paths.path_exists(
        stretch, np.concatenate([ring(0.8), block]), at(stretch, 0, 0), at(stretch, 2.0, 0),
        FAR_TARGET, model=model,
    )  # fmt: skip
    assert not out["exists"]
    assert out["reason"].startswith("start blocked: clearance -")
    assert out["blocked_xy"] == (0.0, 0.0) and out["cells"] == 0


def test_an_arm_that_cannot_unfold_at_the_goal_nor_on_the_way_in(stretch, model):
    # at yaw 0 the arm points to -y: extended by 0.5 m its hand reaches y = -1.07, into the box,
    # tucked it stays 0.28 m away; the target lies further along the arm, so the ways in come
    # from +y, and each pushes the unfolded hand into the box
    block = solid_box((1.9, -1.1, 0.3), (2.1, -0.85, 0.7))
    goal = at(stretch, 2.0, 0, 0, arm=(0.3, 0.5, 0.0))
    points = np.concatenate([ring(0.8), block])
    out = paths.path_exists(stretch, points, at(stretch, 0, 0), goal, (2.0, -5.0, 1.0), model=model)
    assert not out["exists"]
    assert out["reason"].startswith("arm cannot unfold at the goal")
    assert "so is every way in" in out["reason"] and out["blocked_xy"] == (2.0, 0.0)
    tucked = paths.path_exists(
        stretch, points, at(stretch, 0, 0), at(stretch, 2.0, 0), (2.0, -5.0, 1.0), model=model
    )
    assert tucked["exists"], tucked["reason"]


def test_a_post_by_the_tucked_fingers_is_passed_by_unfolding_further_back(stretch, monkeypatch):
    # tucked at the docking base, a finger (x = 2.022-2.038, y down to -0.57) grazes a post;
    # raised to 1.15 m and extended 0.3 m, the hand passes over the post's top at 0.6 m: the
    # robot unfolds back from the goal (away from the target, +y) and drives in
    post = solid_box((2.02, -0.54, 0.0), (2.04, -0.52, 0.6))
    goal = at(stretch, 2.0, 0, 0, arm=(1.0, 0.3, 0.0))
    target = reference.RobotModel(stretch).keypoint(goal)
    args = (stretch, np.concatenate([ring(0.8), post]), at(stretch, 0, 0), goal, target)
    out = paths.path_exists(*args)
    assert out["exists"], out["reason"]
    assert out["back_off"] >= 0.1
    monkeypatch.setattr(paths, "BACK_OFF", (0.0,))
    only_here = paths.path_exists(*args)
    assert not only_here["exists"]
    assert only_here["reason"].startswith("goal blocked with the arm tucked at the goal")
    assert "< min_clearance" in only_here["reason"]


def test_a_start_that_cannot_turn_to_the_grids_heading_is_blocked(stretch, model):
    # the grid's headings are the docking yaw's, 22.5 degrees apart: a start at 0.4 of a bin
    # turns back 9 degrees to join it, sweeping its arm, 0.54 m out, through a pole 8 degrees
    # behind it, 3.7 cm clear of the fingers at the start itself
    step = 2 * math.pi / paths.YAW_BINS
    start = at(stretch, 0, 0, 0.4 * step)
    angle = -math.pi / 2 + start[2] - math.radians(8)
    z = np.arange(0, 1.5, 0.01)
    pole = np.stack([0.54 * math.cos(angle) + 0 * z, 0.54 * math.sin(angle) + 0 * z, z], axis=1)
    judge = reference.Judge(stretch, pole, FAR_TARGET, model=model)
    assert judge.clearance(model.forward(start))[0] > 0.03
    out = paths.path_exists(stretch, pole, start, at(stretch, 2.0, 0), FAR_TARGET, model=model)
    assert not out["exists"] and out["blocked_xy"] == (0.0, 0.0)
    assert out["reason"].startswith("start blocked: turning to the grid's heading, sample")


@pytest.mark.parametrize(
    "field, value",
    [("start_q", np.zeros(4)), ("goal_q", np.full(6, np.nan)), ("yaw_bins", 2), ("cell", 0.0)],
)
def test_bad_inputs_name_the_field(stretch, model, field, value):
    good = {"start_q": at(stretch, 0, 0), "goal_q": at(stretch, 1, 0), "target": FAR_TARGET}
    with pytest.raises(ValueError, match=field):
        paths.path_exists(stretch, ring(0.8), model=model, **(good | {field: value}))


# ---------------------------------------------------------------------- the grid


def test_free_cells_and_the_moves_between_them_are_clear(stretch, model, covers):
    # on the free set's border, where the grid's margins are tightest: each cell to step from
    # clears the cloud by min_clearance plus half a diagonal step in the reference's exact
    # geometry, and the configuration halfway to each neighbour it may move to by min_clearance
    points = np.concatenate([ring(0.8), BOX])
    judge = reference.Judge(stretch, points, FAR_TARGET, model=model)
    arm = stretch.home()[3:].astype(np.float64)
    xs, ys = np.arange(64) * paths.CELL - 1.2, np.arange(32) * paths.CELL - 1.2
    step = 2 * math.pi / paths.YAW_BINS
    yaws = step * np.arange(paths.YAW_BINS)
    drive, turn = paths.grid_free(paths.obstacles(points).tree, covers, xs, ys, yaws, 0.02)
    assert 0.2 < drive.mean() < 0.8 and turn.mean() < drive.mean()
    assert not np.any(turn & ~drive)
    k, i, j = np.nonzero(drive & _next_to(~drive))
    pick = np.random.default_rng(0).choice(len(k), size=100, replace=False)
    cells = [np.concatenate([[xs[i[n]], ys[j[n]], yaws[k[n]]], arm]) for n in pick]
    clear = np.array([judge.clearance(model.forward(q))[0] for q in cells])
    margin = 0.02 + paths.CELL / math.sqrt(2)
    assert clear.min() >= margin
    assert clear.min() < margin + 0.05  # and the grid is not far more cautious than that
    moved = 0
    for n in pick[np.argsort(clear)[:8]]:
        for dk, di, dj in MOVES:
            ends = drive if dk == 0 else turn
            kk, ii, jj = (k[n] + dk) % len(yaws), i[n] + di, j[n] + dj
            if not (0 <= ii < len(xs) and 0 <= jj < len(ys)):
                continue
            if ends[k[n], i[n], j[n]] and ends[kk, ii, jj]:
                half = np.array([di * paths.CELL, dj * paths.CELL, dk * step]) / 2
                q = np.concatenate([[xs[i[n]], ys[j[n]], yaws[k[n]]] + half, arm])
                assert judge.clearance(model.forward(q))[0] >= 0.02, q
                moved += 1
    assert moved > 20


def _next_to(blocked: np.ndarray) -> np.ndarray:
    """(Y, nx, ny) whether a cell has a ``blocked`` neighbour (none outside the grid)."""
    nx, ny = blocked.shape[1:]
    pad = np.pad(blocked, ((0, 0), (1, 1), (1, 1)), constant_values=False)
    out = np.zeros_like(blocked)
    for dk, di, dj in MOVES:
        out |= np.roll(pad, -dk, axis=0)[:, 1 + di : 1 + di + nx, 1 + dj : 1 + dj + ny]
    return out


def test_the_branch_and_bound_matches_every_ball_at_every_cell(stretch, model):
    points = np.concatenate([ring(0.8), BOX])
    obs = paths.obstacles(points)
    arm = stretch.home()[3:].astype(np.float64)
    cv = paths.covers(model, arm, paths.CELL, 8, paths.BALL_SPACING)
    xs, ys = np.arange(12) * paths.CELL + 0.3, np.arange(12) * paths.CELL - 0.35
    yaws = np.arange(8) * 2 * math.pi / 8
    every = {name: _every_ball(obs, c, xs, ys, yaws) for name, c in cv._asdict().items()}
    assert 0.1 < every["turn"].mean() < every["drive"].mean() < 0.9
    turn = paths.free_cells(obs.tree, cv.turn, xs, ys, yaws, 0.02)
    np.testing.assert_array_equal(turn, every["turn"])
    rest = paths.free_cells(obs.tree, cv.drive, xs, ys, yaws, 0.02, skip=turn)
    np.testing.assert_array_equal(rest, every["drive"] & ~turn)


def _every_ball(obs, cv, xs, ys, yaws) -> np.ndarray:
    """(Y, nx, ny) the ball test of every leaf ball at every cell, by brute force."""
    leaf = cv.balls
    c, s = np.cos(yaws), np.sin(yaws)
    x = c[:, None] * cv.centre[leaf, 0] - s[:, None] * cv.centre[leaf, 1]  # (Y, M)
    y = s[:, None] * cv.centre[leaf, 0] + c[:, None] * cv.centre[leaf, 1]
    p = np.stack(np.broadcast_arrays(
        x[:, None, None] + xs[None, :, None, None], y[:, None, None] + ys[None, None, :, None],
        cv.centre[leaf, 2],
    ), axis=-1)  # fmt: skip
    d, _ = obs.tree.query(p.reshape(-1, 3), distance_upper_bound=0.03 + cv.radius.max())
    return np.all(d.reshape(p.shape[:-1]) >= 0.02 + cv.radius[leaf], axis=-1)


def test_components_step_to_diagonal_neighbours_and_turn_only_where_both_ends_may():
    drive = np.zeros((4, 3, 3), bool)
    drive[:, 0, 0] = drive[:, 1, 1] = True  # diagonal neighbours in each of 4 yaw bins
    turn = np.zeros_like(drive)
    label = paths.components(drive, turn)
    assert label[0, 0, 0] == label[0, 1, 1] and label[0, 2, 2] == -1
    assert len({label[k, 0, 0] for k in range(4)}) == 4  # no turns anywhere
    turn[0, 1, 1] = turn[3, 1, 1] = turn[1, 0, 0] = True  # bins 0 and 3 across the wrap
    label = paths.components(drive, turn)
    assert label[0, 0, 0] == label[3, 0, 0] != label[1, 0, 0] != label[2, 0, 0]


def test_a_blocks_ball_holds_its_node_at_every_configuration_of_the_block(covers):
    cv = covers.turn
    xs, ys = np.arange(16) * paths.CELL - 0.3, np.arange(16) * paths.CELL + 0.2
    step = 2 * math.pi / 16
    rng = np.random.default_rng(0)
    for w, s in ((16, 4), (9, 4), (5, 2), (2, 1), (1, 4), (1, 1)):
        k, i, j = rng.integers(16), 4 * rng.integers(4), 4 * rng.integers(4)
        n = rng.integers(len(cv.centre), size=20)
        pairs = paths._Pairs(
            *(np.full(20, v) for v in (k, w, i, j, s)), n, np.zeros(20), np.zeros((20, 3))
        )
        p, swing, half = paths._ball_centre(pairs, cv, xs, ys, 0.3, step)
        for b in range(w):
            R = paths._rot_z(np.array(0.3 + (k + b) * step))
            for di, dj in np.ndindex(s, s):
                moved = cv.centre[n] @ R.T + [xs[i + di], ys[j + dj], 0]
                assert np.all(np.linalg.norm(moved - p, axis=1) <= swing + half + 1e-9), (w, s)


def test_turning_past_a_pole_is_judged_on_the_whole_turn(stretch, model):
    # a pole 0.54 m from the yaw axis, within the tucked arm's 0.57 m, halfway between the arm's
    # directions at two neighbouring yaw bins 45 degrees apart: it stands clear of both by
    # 0.54 sin(22.5 deg) less the fingers' 3.8 cm, but the arm sweeps it
    yaw_bins = 8
    step = 2 * math.pi / yaw_bins
    angle = -math.pi / 2 + step / 2
    z = np.arange(0, 1.5, 0.01)
    pole = np.stack([0.54 * math.cos(angle) + 0 * z, 0.54 * math.sin(angle) + 0 * z, z], axis=1)
    judge = reference.Judge(stretch, pole, FAR_TARGET, model=model)
    arm = stretch.home()[3:].astype(np.float64)
    cv = paths.covers(model, arm, paths.CELL, yaw_bins, paths.BALL_SPACING)
    xs = ys = np.arange(4) * paths.CELL  # the robot at (0, 0): a cell it may turn at
    yaws = step * np.arange(yaw_bins)
    drive, turn = paths.grid_free(paths.obstacles(pole).tree, cv, xs, ys, yaws, 0.02)
    for yaw in (0.0, step):
        assert judge.clearance(model.forward(np.r_[0, 0, yaw, arm]))[0] > 0.16
    assert drive[0, 0, 0] and drive[1, 0, 0]  # the robot may stand at either
    assert not (turn[0, 0, 0] and turn[1, 0, 0])  # but not turn from one to the other
    turns = [k for k in range(yaw_bins) if turn[k, 0, 0] and turn[(k + 1) % yaw_bins, 0, 0]]
    assert len(turns) > yaw_bins // 2
    for k in turns:
        for yaw in step * (k + np.linspace(0, 1, 9)):
            assert judge.clearance(model.forward(np.r_[0, 0, yaw, arm]))[0] >= 0.02, (k, yaw)


def test_the_balls_cover_every_geom(stretch, model):
    # the reference's own surface samples of each geom (every 7th) each lie in some ball
    arm = np.array([0.7, 0.2, 1.0])
    centre, radius = paths.robot_balls(model, arm)
    d = model.forward(np.concatenate([[0, 0, 0], arm]))
    tree = cKDTree(centre)
    for g in model.geoms:
        R = np.asarray(d.geom_xmat[g.id]).reshape(3, 3)
        surface = d.geom_xpos[g.id] + g.surface()[::7] @ R.T
        dist, idx = tree.query(surface, k=8)
        assert np.all(np.min(dist - radius[idx], axis=1) <= 1e-9), g.name


# ---------------------------------------------------------------------- trajectories


BOX = solid_box((0.8, -0.2, 0.0), (1.2, 0.2, 1.0))


@pytest.fixture(scope="module")
def judge(stretch, model):
    return reference.Judge(stretch, BOX, FAR_TARGET, model=model)


def test_a_waypoint_inside_the_box_is_flagged(stretch, judge):
    traj = np.stack([at(stretch, x, 0) for x in (0.0, 1.0, 2.0)])
    out = paths.trajectory_clear(judge, traj)
    assert not out["ok"]
    assert out["waypoints"].shape == (3,) and out["segments"].shape == (2,)
    assert out["waypoints"][1] < 0 < out["waypoints"][0] and out["waypoints"][2] > 0
    assert out["min"] <= out["waypoints"][1]


def test_a_segment_through_the_box_is_flagged_between_its_waypoints(stretch, judge):
    traj = np.stack([at(stretch, 0, 0), at(stretch, 2.0, 0)])  # both ends clear of the box
    out = paths.trajectory_clear(judge, traj)
    assert out["waypoints"].min() >= judge.min_clearance
    assert not out["ok"] and out["worst"].startswith("between waypoints 0 and 1")


def test_a_trajectory_around_the_box_is_clear(stretch, judge):
    # at yaw 0 the tucked arm reaches 0.57 m to -y: at y = 0.9 its fingertips pass 0.13 m above
    # the box's face at y = 0.2, the nearest the robot comes
    corners = [(0, 0), (0, 0.9), (1.0, 0.9), (2.0, 0.9), (2.0, 0)]
    out = paths.trajectory_clear(judge, np.stack([at(stretch, x, y) for x, y in corners]))
    assert out["ok"], out["worst"]
    assert out["min"] == pytest.approx(0.13, abs=0.005)
    assert out["min"] == min(out["waypoints"].min(), out["segments"].min())


def test_a_trajectory_of_the_wrong_shape_is_refused(judge):
    with pytest.raises(ValueError, match="trajectory"):
        paths.trajectory_clear(judge, np.zeros((3, 4)))


def test_the_contact_region_is_left_out(stretch, model):
    q = at(stretch, 0, 0)
    touch = np.array([[0.0, -0.49, 0.45]])  # 1 cm in front of the gripper body (at y = -0.48)
    far = reference.Judge(stretch, touch, FAR_TARGET, model=model)
    near = reference.Judge(stretch, touch, touch[0], model=model)
    assert not paths.trajectory_clear(far, q[None])["ok"]
    assert paths.trajectory_clear(near, q[None])["ok"]


def test_a_trajectory_that_stops_short_does_not_reach(stretch):
    goal = at(stretch, 1.0, 0.5, 3.1)
    assert paths.trajectory_reaches(np.stack([at(stretch, 0, 0), goal]), goal)
    assert paths.trajectory_reaches(goal[None] - [0, 0, 2 * math.pi, 0, 0, 0], goal)
    assert not paths.trajectory_reaches(np.stack([goal, at(stretch, 0.99, 0.5, 3.1)]), goal)


def test_yaw_is_interpolated_on_the_circle():
    a, b = np.array([0.0, 0.0, 3.0, 0.0]), np.array([1.0, 0.0, -3.0, 0.0])
    mid = paths.interpolate(a, b, np.array([0.5]))[0]
    assert abs(abs(mid[2]) - math.pi) < 1e-9 and mid[0] == 0.5
