"""An independent path oracle: does a collision-free base path from the start to a docking pose
exist? And is a returned trajectory clear? No code shared with the solver.

``path_exists`` searches a configuration grid over the base (x, y, yaw) with the arm held at
the start's arm joints (the tucked arm while driving): cells ``cell`` apart over the xy bounding
box of the start and the goal plus ``margin``, through the start's xy, and ``yaw_bins`` headings
through the docking yaw. The robot at the tucked arm is rigid with respect to the base
(checked): its collision geoms (MuJoCo C kinematics, ``benchmarks.reference``) are covered once
by balls in the base frame, whose union holds every point of each geom's surface, and the balls
are moved rigidly per cell. Each ball is grown by a swept margin, half the largest displacement
of its points along a move: ``cell / sqrt 2`` for a step to any of the 8 xy neighbours, the
chord of half a yaw bin at its farthest from the yaw axis for a turn to a neighbouring heading.
A cell the robot may step from has every ball, grown by the step's margin, clear of the cloud by
``min_clearance``; a cell it may also turn at (tried at every ``TURN_EVERY``-th cell in x and y)
the same with the larger margin. A move between two such cells is then clear by
``min_clearance`` at every instant, and no cloud point can enter the robot along it (it would
pass within the margin of a ball at one end). The tests run as a branch-and-bound over blocks
of cells and a tree of the balls, each step a KD-tree nearest-point query.

A path exists when (a) the start is clear by the reference judge (so no cloud point is inside
the robot), and so is its turn of up to half a bin to the grid's nearest heading (judged at
``SNAP_SAMPLES`` configurations), (b) somewhere on the line from the docking base away from the
target (``BACK_OFF`` m back) the robot with its arm tucked is clear by the judge and passes the
step's ball test (which covers its step to the nearest cell), the arm unfolds there (the
straight line from the tucked to the docking arm judged at ``unfold_samples`` configurations)
and, from back there, drives straight in to the docking pose with the arm unfolded (judged
every ``APPROACH_STEP`` m); robot points within ``contact_radius`` of the target are left out
of these judgements, as in the verdict; and (c) the start's cell and that place's are connected.

What the label means: "exists" is sufficient for a path (the drive conservatively, the turn at
the start, the unfolding and the way in at their samples). "Not exists" can be a false negative:
the path may need the arm to move while driving or to unfold elsewhere, leave the window, or pass
where the balls' excess over the geoms (up to about 1.8 cm at the default spacing) or a swept
margin (3.5 cm for a step; for a turn ``2 rho sin(pi / (2 yaw_bins))`` at a distance rho from
the yaw axis, about 12 cm at the tucked Stretch's fingertips) asks for more room than there is.
While driving the whole robot must clear the scene, the contact region included.

``trajectory_clear`` judges a returned trajectory (T+1, dof) by the reference's exact clearance
at every waypoint and at ``between`` configurations interpolated between consecutive waypoints
(yaw on the circle), the contact region left out as in the verdict.

    from benchmarks import paths
    obs = paths.obstacles(scene.points)  # once per scene
    label = paths.path_exists(robot, obs, start_q, result.q, target)
    label["exists"], label["reason"], label["blocked_xy"]
    paths.trajectory_clear(reference_judge, result.trajectory)["ok"]
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from benchmarks import reference

MIN_CLEARANCE = 0.02  # m, SolverConfig.min_clearance
CONTACT_RADIUS = 0.1  # m, SolverConfig.contact_radius
CELL = 0.05  # m, grid spacing in x and y
YAW_BINS = 16
MARGIN = 0.75  # m, around the xy bounding box of start and goal
BALL_SPACING = 0.04  # m, grid of the balls covering each geom
LEAFSIZE = 64  # the grid's KD-tree: its queries land near dense surfaces
QUERY_GROUPS = 4  # KD-tree queries per batch, each bounded by its own largest reach
CLUSTER = 0.06  # m, side of the smallest cubes grouping balls; then twice and four times it
LEVELS = 3  # levels of cubes above the balls
BLOCK = 4  # cells a side of the blocks tested first (a power of 2)
TURN_EVERY = 2  # cells apart in x and y of those the robot may turn at
UNFOLD_SAMPLES = 10
BACK_OFF = (0.0, 0.1, 0.2, 0.3, 0.5)  # m back from the docking base where the arm may unfold
APPROACH_STEP = 0.02  # m, between the judged configurations of the way in, arm unfolded
SNAP_SAMPLES = 6  # judged configurations of the start's turn to the grid's nearest heading
BETWEEN = 3  # configurations judged between consecutive waypoints
YAW = 2  # index of the base yaw in q
# (yaw, x, y) steps to neighbours, one of each opposite pair
STEPS = ((0, 1, 0), (0, 0, 1), (0, 1, 1), (0, 1, -1), (1, 0, 0))


class Cover(NamedTuple):
    """The robot at one arm pose as a tree of balls, in the frame of base pose (0, 0, 0), flat:
    nodes level by level (cubes of ``CLUSTER * 2**k`` m, coarsest first), the balls last.

    centre (n, 3), radius (n,): a node's ball holds the balls under it (swept margin included);
    inner (n,): the most a ball under it reaches beyond ``|ball centre - node centre|``, so a
    cloud point within ``inner`` of the node centre is inside one of them; first, count (n,):
    its children's range (count 0 for a ball); roots: the coarsest nodes' range."""

    centre: np.ndarray
    radius: np.ndarray
    inner: np.ndarray
    first: np.ndarray
    count: np.ndarray
    roots: range

    @property
    def balls(self) -> np.ndarray:
        """Indices of the leaves (the balls covering the geoms)."""
        return np.flatnonzero(self.count == 0)


# ---------------------------------------------------------------------- configurations


def interpolate(a: np.ndarray, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(len(s), dof) configurations a + s (b - a), the yaw along the shorter arc."""
    d = np.asarray(b, np.float64) - a
    d[YAW] = _wrap(d[YAW])
    return a + np.asarray(s, np.float64)[:, None] * d


def _wrap(angle):
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def _rot_z(yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(*np.shape(yaw), 3, 3)


def _config(q: Any, dof: int, field: str) -> np.ndarray:
    q = np.asarray(q, np.float64)
    if q.shape != (dof,) or not np.isfinite(q).all():
        raise ValueError(f"{field} must be a finite ({dof},) configuration, got shape {q.shape}")
    return q


# ---------------------------------------------------------------------- the robot as balls


def _geom_balls(g, spacing: float) -> tuple[np.ndarray, float]:
    """Ball centres (C, 3) in the geom's frame and their common radius: every point of the geom's
    surface lies in one of them. Ellipsoids and meshes are covered through their bounding box."""
    kind, size, offset = g.kind, g.size, np.zeros(3)
    if kind == reference._ELLIPSOID:
        kind, size = reference._BOX, size[:3]
    elif kind == reference._MESH:
        lo, hi = g.mesh[0].min(axis=0), g.mesh[0].max(axis=0)
        kind, size, offset = reference._BOX, (hi - lo) / 2, (hi + lo) / 2
    core, _, cover = reference._core(kind, np.asarray(size, np.float64), spacing)
    depth = -reference.primitive_distance(kind, size, core)[0]
    return core[depth <= cover] + offset, cover  # a ball deeper than its radius misses the surface


def robot_balls(
    model: reference.RobotModel, arm: np.ndarray, spacing: float = BALL_SPACING
) -> tuple[np.ndarray, np.ndarray]:
    """Ball centres (M, 3) and radii (M,) covering every collision geom's surface with the arm
    joints at ``arm`` and the base at (0, 0, 0), in the world frame (MuJoCo C kinematics)."""
    d = model.forward(np.concatenate([np.zeros(3), arm]))
    centres, radii = [], []
    for g in model.geoms:
        core, cover = _geom_balls(g, spacing)
        R = np.asarray(d.geom_xmat[g.id], np.float64).reshape(3, 3)
        centres.append(np.asarray(d.geom_xpos[g.id], np.float64) + core @ R.T)
        radii.append(np.full(len(core), cover))
    return np.concatenate(centres), np.concatenate(radii)


def check_planar(model: reference.RobotModel, arm: np.ndarray) -> None:
    """Raise unless the base joints move the robot rigidly as a planar base: (x, y) translation
    and a yaw about the z axis through the origin of base pose (0, 0, 0)."""
    q0, q1 = np.concatenate([np.zeros(3), arm]), np.concatenate([[0.7, -0.4, 2.0], arm])
    at0 = np.array(model.forward(q0).geom_xpos, np.float64)
    at1 = np.array(model.forward(q1).geom_xpos, np.float64)
    error = float(np.abs(at0 @ _rot_z(q1[YAW]).T + [q1[0], q1[1], 0.0] - at1).max())
    if error > 1e-6:
        names = model.robot.joint_names[:3]
        raise ValueError(
            f"robot {model.robot.name!r}: base joints {names} do not move it as a planar base "
            f"(x, y, yaw about z through the origin): geoms off by {error:.3g} m"
        )


class Covers(NamedTuple):
    """The robot at the tucked arm as two ball trees: ``drive`` with the margin of a step to an
    xy neighbour, ``turn`` with the larger of that and the margin of a turn to a yaw neighbour."""

    drive: Cover
    turn: Cover


def covers(
    model: reference.RobotModel, arm: np.ndarray, cell: float, yaw_bins: int, spacing: float
) -> Covers:
    """The robot at ``arm`` as balls grown by the grid's swept margins: half the largest
    displacement of a ball's points along a step (half a diagonal, ``cell / sqrt 2``) or a turn
    (the chord of half a yaw bin at its farthest from the yaw axis)."""
    centre, radius = robot_balls(model, arm, spacing)
    rho = np.hypot(centre[:, 0], centre[:, 1]) + radius
    step = cell / math.sqrt(2)
    turn = 2 * rho * math.sin(math.pi / (2 * yaw_bins))
    return Covers(
        ball_tree(centre, radius + step), ball_tree(centre, radius + np.maximum(step, turn))
    )


def ball_tree(centre: np.ndarray, radius: np.ndarray) -> Cover:
    """Balls (M, 3), (M,) in a tree of nested cubes, ``CLUSTER`` m a side at the finest."""
    fine = np.floor(centre / CLUSTER).astype(np.int64)
    keys = [fine // 2**k for k in range(LEVELS)]  # finest first; each nests in the next
    order = np.lexsort([a for key in keys for a in key.T[::-1]])
    centre, radius = centre[order], radius[order]
    starts = [np.flatnonzero(_changes(key[order])) for key in reversed(keys)]  # coarsest first
    nodes = [_nodes(centre, radius, s) for s in starts]
    offset = np.cumsum([0] + [len(s) for s in starts])
    first, count = [], []
    for k, s in enumerate(starts):
        below = starts[k + 1] if k + 1 < len(starts) else np.arange(len(centre))
        lo = np.searchsorted(below, s)
        hi = np.searchsorted(below, np.append(s[1:], len(centre)))
        first.append(lo + offset[k + 1])
        count.append(hi - lo)
    first.append(np.zeros(len(centre), np.int64))
    count.append(np.zeros(len(centre), np.int64))
    return Cover(
        np.concatenate([n[0] for n in nodes] + [centre]),
        np.concatenate([n[1] for n in nodes] + [radius]),
        np.concatenate([n[2] for n in nodes] + [radius]),
        np.concatenate(first),
        np.concatenate(count),
        range(0, len(starts[0])),
    )


def _changes(key: np.ndarray) -> np.ndarray:
    """(M,) whether row m of ``key`` (M, 3) starts a new run."""
    return np.concatenate([[True], np.any(key[1:] != key[:-1], axis=1)])


def _nodes(centre: np.ndarray, radius: np.ndarray, starts: np.ndarray):
    """Centre, radius and inner reach of the nodes holding the runs of balls from ``starts``."""
    label = np.cumsum(np.isin(np.arange(len(centre)), starts)) - 1
    count = np.bincount(label)
    mid = np.add.reduceat(centre, starts) / count[:, None]
    gap = np.linalg.norm(centre - mid[label], axis=1)
    return mid, np.maximum.reduceat(gap + radius, starts), np.maximum.reduceat(radius - gap, starts)


# ---------------------------------------------------------------------- the grid


def _distance(tree: cKDTree, p: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """(n,) distance from ``p`` (n, 3) to the nearest cloud point where it is below ``reach``
    (n,), else at least ``reach`` (inf or the distance). Asked in groups of similar reach: a
    query with a smaller bound stops sooner."""
    d = np.full(len(p), np.inf)
    for part in np.array_split(np.argsort(reach), QUERY_GROUPS):
        if len(part):
            bound = float(reach[part].max())
            d[part] = tree.query(p[part], distance_upper_bound=bound, workers=-1)[0]
    return d


class _Pairs(NamedTuple):
    """Pairs (block of configurations, node of the robot's tree), as flat arrays: the block's
    first yaw bin ``k`` and bin count ``w``, xy corner cell ``(i, j)`` and side ``s``; the node
    ``n``; the parent pair's distance to the cloud ``d`` (nan for none) and point ``p``."""

    k: np.ndarray
    w: np.ndarray
    i: np.ndarray
    j: np.ndarray
    s: np.ndarray
    n: np.ndarray
    d: np.ndarray
    p: np.ndarray

    def rows(self, index: np.ndarray) -> _Pairs:
        return _Pairs(*(a[index] for a in self))


def free_cells(
    tree: cKDTree,
    cv: Cover,
    xs: np.ndarray,
    ys: np.ndarray,
    yaws: np.ndarray,
    clearance: float,
    skip: np.ndarray | None = None,
) -> np.ndarray:
    """(yaw_bins, nx, ny) whether each cell's balls clear the cloud by ``clearance`` (False for
    the cells ``skip`` names, not tested); ``yaws`` evenly spaced around the circle, ``len(xs)``
    and ``len(ys)`` multiples of ``BLOCK``.

    A branch-and-bound over pairs (block of cells, node of the robot's tree). A block spans
    yaw bins and a square of xy cells; a node's ball, moved over the block, stays in a ball
    grown by the block's half diagonal and by the chord of its yaw span. A pair is clear when
    that ball clears the cloud; a one-cell pair blocks its cell when a cloud point lies within
    the node's inner reach; a pair in doubt is split on its block (the wider of yaw and xy
    first), then on its node. A pair's distance to the cloud is bounded by its parent's (the
    distance is 1-Lipschitz) and asked of the KD-tree only where the bounds decide nothing."""
    step = 2 * math.pi / len(yaws)
    blocked = np.zeros((len(yaws), len(xs), len(ys)), bool) if skip is None else skip.copy()
    shape = (len(yaws), len(xs) // BLOCK, BLOCK, len(ys) // BLOCK, BLOCK)
    bi, bj = np.nonzero(~blocked.reshape(shape).all(axis=(0, 2, 4)))
    i, n = (a.ravel() for a in np.meshgrid(bi, np.asarray(cv.roots), indexing="ij"))
    j = np.repeat(bj, len(cv.roots))
    one = np.ones(len(n), np.int64)
    pairs = _Pairs(0 * one, len(yaws) * one, i * BLOCK, j * BLOCK, BLOCK * one, n,
                   np.full(len(n), np.nan), np.zeros((len(n), 3)))  # fmt: skip
    while len(pairs.n):
        p, swing, half = _ball_centre(pairs, cv, xs, ys, yaws[0], step)
        reach = clearance + cv.radius[pairs.n] + swing + half
        unit = (pairs.w == 1) & (pairs.s == 1)
        inner = np.where(unit, clearance + cv.inner[pairs.n], -np.inf)
        d = _bounded_distance(tree, p, pairs.d, pairs.p, reach, inner)
        hit = d < inner
        blocked[pairs.k[hit], pairs.i[hit], pairs.j[hit]] = True
        doubt = (d < reach) & ~(unit & blocked[pairs.k, pairs.i, pairs.j])
        pairs = _split(pairs._replace(d=d, p=p).rows(doubt), swing[doubt], half[doubt], cv)
    return ~blocked


def _ball_centre(pairs: _Pairs, cv: Cover, xs, ys, yaw0: float, step: float):
    """Centre (n, 3) of a ball holding each pair's node ball over its block, and how much the
    block grows it: by its yaw span (n,) (the arc of the node centre) and its xy square (n,)."""
    c = cv.centre[pairs.n]
    rho = np.hypot(c[:, 0], c[:, 1])
    span = (pairs.w - 1) * step
    mid = yaw0 + (pairs.k + (pairs.w - 1) / 2) * step
    scale = np.where(span < math.pi, np.cos(span / 2), 0.0)  # the chord's midpoint
    swing = np.where(span < math.pi, rho * np.sin(span / 2), rho)
    cos, sin = np.cos(mid) * scale, np.sin(mid) * scale
    corner = (pairs.s - 1) / 2 * (xs[1] - xs[0])
    p = np.stack([
        cos * c[:, 0] - sin * c[:, 1] + xs[pairs.i] + corner,
        sin * c[:, 0] + cos * c[:, 1] + ys[pairs.j] + corner,
        c[:, 2],
    ], axis=1)  # fmt: skip
    return p, swing, corner * math.sqrt(2)


def _bounded_distance(tree, p, d_up, p_up, reach, inner) -> np.ndarray:
    """(n,) distance from ``p`` (n, 3) to the cloud where it matters: as ``_distance`` (exact
    below ``reach``) unless the parent's distance ``d_up`` at ``p_up`` already puts it at or
    beyond ``reach`` or below ``inner``, where the bound that decides is returned."""
    off = np.linalg.norm(p - p_up, axis=1)
    lo, hi = d_up - off, d_up + off  # nan without a parent: compared false below
    d = np.where(lo >= reach, lo, np.where(hi < inner, hi, np.nan))
    ask = np.isnan(d)
    d[ask] = _distance(tree, p[ask], reach[ask])
    return d


def _split(pairs: _Pairs, swing: np.ndarray, half: np.ndarray, cv: Cover) -> _Pairs:
    """Pairs in doubt split on what grows their ball most: the yaw span into two halves, the
    xy square into quarters, else the node into its children (a leaf at one cell is decided)."""
    by_yaw = (pairs.w > 1) & ((swing >= half) | (pairs.s == 1))
    by_xy = ~by_yaw & (pairs.s > 1)
    by_node = ~by_yaw & ~by_xy & (cv.count[pairs.n] > 0)
    parts = [
        _halves(pairs.rows(by_yaw)),
        _quarters(pairs.rows(by_xy)),
        _children(pairs.rows(by_node), cv),
    ]
    return _Pairs(*(np.concatenate(column) for column in zip(*parts, strict=True)))


def _halves(pairs: _Pairs) -> _Pairs:
    """Each pair as two, its yaw bins split in halves."""
    out = pairs.rows(np.repeat(np.arange(len(pairs.n)), 2))
    first = np.tile([True, False], len(pairs.n))
    w = np.where(first, (out.w + 1) // 2, out.w // 2)
    return out._replace(k=np.where(first, out.k, out.k + (out.w + 1) // 2), w=w)


def _quarters(pairs: _Pairs) -> _Pairs:
    """Each pair as four, its xy square split in quarters."""
    out = pairs.rows(np.repeat(np.arange(len(pairs.n)), 4))
    s = out.s // 2
    di, dj = np.tile([0, 0, 1, 1], len(pairs.n)), np.tile([0, 1, 0, 1], len(pairs.n))
    return out._replace(i=out.i + di * s, j=out.j + dj * s, s=s)


def _children(pairs: _Pairs, cv: Cover) -> _Pairs:
    """Each pair with its node replaced by the node's children."""
    size = cv.count[pairs.n]
    out = pairs.rows(np.repeat(np.arange(len(pairs.n)), size))
    within = np.arange(int(size.sum())) - np.repeat(np.cumsum(size) - size, size)
    return out._replace(n=cv.first[out.n] + within)


def _axis(lo: float, hi: float, origin: float, cell: float) -> tuple[np.ndarray, int]:
    """Cell centres covering [lo, hi] on a lattice through ``origin``, padded to a multiple of
    ``BLOCK``, and the index of ``origin``."""
    below = math.ceil((origin - lo) / cell)
    n = BLOCK * math.ceil((below + math.ceil((hi - origin) / cell) + 1) / BLOCK)
    return origin + (np.arange(n) - below) * cell, below


def grid_free(
    tree: cKDTree, cv: Covers, xs: np.ndarray, ys: np.ndarray, yaws: np.ndarray, clearance: float
) -> tuple[np.ndarray, np.ndarray]:
    """(yaw_bins, nx, ny) twice: the cells the robot can step from (``drive``) and those it can
    also turn at (``turn``, a subset): their balls clear by the margin of each move. Turns are
    tried at every ``TURN_EVERY``-th cell in x and y only, a detour of at most a cell."""
    drive = free_cells(tree, cv.drive, xs, ys, yaws, clearance)
    here = np.zeros_like(drive)
    here[:, ::TURN_EVERY, ::TURN_EVERY] = True
    return drive, free_cells(tree, cv.turn, xs, ys, yaws, clearance, skip=~(drive & here))


def components(drive: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """(yaw_bins, nx, ny) component labels of the ``drive`` cells (-1 elsewhere): joined to their
    8 neighbours in xy that are ``drive`` cells too, and, where both are ``turn`` cells, to their
    neighbours in yaw (wrapping)."""
    index = np.arange(drive.size).reshape(drive.shape)
    pairs = [_edges(turn if step[0] else drive, index, *step) for step in STEPS]
    rows, cols = (np.concatenate(side) for side in zip(*pairs, strict=True))
    graph = coo_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(drive.size, drive.size))
    _, label = connected_components(graph, directed=False)
    return np.where(drive, label.reshape(drive.shape), -1)


def _edges(free: np.ndarray, index: np.ndarray, dy: int, di: int, dj: int):
    """Flat indices of the free cells (y, i, j) whose neighbour (y + dy mod Y, i + di, j + dj)
    exists and is free, and of those neighbours."""
    nx, ny = free.shape[1:]
    src = (slice(None), slice(max(0, -di), nx - max(0, di)), slice(max(0, -dj), ny - max(0, dj)))
    dst = (slice(None), slice(max(0, di), nx - max(0, -di)), slice(max(0, dj), ny - max(0, -dj)))
    free_to, index_to = np.roll(free, -dy, axis=0), np.roll(index, -dy, axis=0)
    both = free[src] & free_to[dst]
    return index[src][both], index_to[dst][both]


# ---------------------------------------------------------------------- the oracle


class Obstacles(NamedTuple):
    """A scene cloud made ready once for many problems: the reference's ``Cloud`` (the judge's)
    and a KD-tree with larger leaves for the grid, whose queries land near dense surfaces."""

    cloud: reference.Cloud
    tree: cKDTree | None


def obstacles(points: np.ndarray | reference.Cloud) -> Obstacles:
    """The ``Obstacles`` of a cloud (N, 3) or of a ``reference.Cloud``."""
    cloud = points if isinstance(points, reference.Cloud) else reference.Cloud(points)
    tree = cKDTree(cloud.points, leafsize=LEAFSIZE) if len(cloud.points) else None
    return Obstacles(cloud, tree)


class _Search(NamedTuple):
    judge: reference.Judge
    tree: cKDTree | None
    covers: Covers
    cell: float
    yaw_bins: int
    margin: float
    unfold_samples: int


def path_exists(
    robot: Any,
    points: np.ndarray | reference.Cloud | Obstacles,
    start_q: Sequence[float],
    goal_q: Sequence[float],
    target: Sequence[float],
    *,
    min_clearance: float = MIN_CLEARANCE,
    contact_radius: float = CONTACT_RADIUS,
    cell: float = CELL,
    yaw_bins: int = YAW_BINS,
    margin: float = MARGIN,
    unfold_samples: int = UNFOLD_SAMPLES,
    spacing: float = BALL_SPACING,
    model: reference.RobotModel | None = None,
) -> dict[str, Any]:
    """Whether ``robot`` (a motojax Robot) can drive from ``start_q`` (dof,), its arm held at
    the start's arm joints, to the docking pose ``goal_q`` (dof,) for ``target`` (3,), in the
    cloud ``points`` (N, 3) (or its ``obstacles``, made once per scene): drive to the docking
    base or up to ``BACK_OFF[-1]`` m back from it (away from the target), unfold the arm there
    and, if back, drive straight in with it unfolded. ``model``: a ``reference.RobotModel`` of
    ``robot`` to reuse.

    Returns exists (bool), reason ("" when it exists), blocked_xy (where, or None), back_off
    (m back from the docking base where the arm unfolds, None without a path), cells (grid
    configurations tested; 0 when decided before the grid) and seconds."""
    t0 = time.perf_counter()
    _check_settings(min_clearance, cell, yaw_bins, margin, unfold_samples, spacing)
    model = model or reference.RobotModel(robot)
    start = _config(start_q, robot.dof, "start_q")
    goal = _config(goal_q, robot.dof, "goal_q")
    obs = points if isinstance(points, Obstacles) else obstacles(points)
    judge = reference.Judge(
        robot, obs.cloud, target, min_clearance=min_clearance, contact_radius=contact_radius,
        model=model,
    )  # fmt: skip
    check_planar(model, start[3:])
    balls = covers(model, start[3:], cell, yaw_bins, spacing)
    search = _Search(judge, obs.tree, balls, cell, int(yaw_bins), margin, int(unfold_samples))
    why, where, back_off, cells = _why_not(search, start, goal)
    return {
        "exists": not why,
        "reason": why,
        "blocked_xy": where,
        "back_off": back_off,
        "cells": cells,
        "seconds": time.perf_counter() - t0,
    }


def _why_not(search: _Search, start: np.ndarray, goal: np.ndarray):
    """(reason, blocked_xy, back_off, cells): the first condition of a path that fails ("" for
    none) and where, or where the arm unfolds. The ways in are judged nearest first, the grid
    built at the first that passes, and the search stops at the first that it reaches."""
    judge = search.judge
    clear, geom = _clearance(judge, start)
    if clear < judge.min_clearance:
        return f"start blocked: {_below(judge, clear, geom)}", _xy(start), None, 0
    if search.tree is None:
        return "", None, 0.0, 0
    bases, grid, passed, first = _bases(search, start, goal), None, [], ""
    for d, base in bases:
        why = _way_why_not(search, base, goal, d)
        first = first or why
        if why:
            continue
        passed.append(base)
        grid = grid or _grid(search, start, goal, bases)
        if not isinstance(grid, _Grid):
            return grid  # the start cannot join the grid
        if _reaches(grid, base):
            return "", None, d, grid.drive.size
    if not passed:
        if len(bases) > 1:
            first += f" (so is every way in from {bases[1][0]:g} to {bases[-1][0]:g} m back)"
        return first, _xy(goal), None, 0
    return (*_unreached(grid, passed), None, grid.drive.size)


def _bases(search: _Search, start: np.ndarray, goal: np.ndarray) -> list:
    """(back_off, q) where the arm may unfold: the tucked arm at the docking yaw, ``BACK_OFF``
    m along the line from the target through the docking base."""
    away = goal[:2] - search.judge.target[:2]
    length = float(np.hypot(*away))
    out = []
    for d in BACK_OFF if length > 1e-9 else BACK_OFF[:1]:
        base = np.concatenate([goal[:3], start[3:]])
        base[:2] += d * away / max(length, 1e-9)
        out.append((d, base))
    return out


def _way_why_not(search: _Search, base: np.ndarray, goal: np.ndarray, d: float) -> str:
    """Why the arm cannot unfold at ``base`` (the tucked arm at the docking yaw, ``d`` m back)
    and drive in to ``goal`` with it unfolded ("" if it can)."""
    judge = search.judge
    where = "the goal" if d == 0 else f"{d:g} m back from the goal"
    clear, geom = _clearance(judge, base)
    if clear < judge.min_clearance:
        return f"goal blocked with the arm tucked at {where}: {_below(judge, clear, geom)}"
    if not _balls_clear(search.tree, search.covers.drive, base, judge.min_clearance):
        return f"goal blocked with the arm tucked at {where}: {_narrow(judge, base)}"
    unfolded = np.concatenate([base[:3], goal[3:]])
    why = _line_why_not(judge, base, unfolded, search.unfold_samples)
    if why:
        return f"arm cannot unfold at {where}: {why}"
    why = _line_why_not(judge, unfolded, goal, math.ceil(d / APPROACH_STEP)) if d else ""
    return f"the way in from {where} with the arm unfolded is blocked: {why}" if why else ""


def _line_why_not(judge: reference.Judge, a: np.ndarray, b: np.ndarray, samples: int) -> str:
    """Why the straight line from ``a`` to ``b`` is not clear ("" if it is): the first of
    ``samples`` configurations evenly along it, ``b`` the last, that the judge does not clear."""
    for k, q in enumerate(interpolate(a, b, np.arange(1, samples + 1) / samples), 1):
        clear, geom = _clearance(judge, q)
        if clear < judge.min_clearance:
            return f"sample {k}/{samples} of the straight line has {_below(judge, clear, geom)}"
    return ""


class _Grid(NamedTuple):
    xs: np.ndarray
    ys: np.ndarray
    drive: np.ndarray
    label: np.ndarray
    start: tuple[int, int, int]


def _grid(search: _Search, start: np.ndarray, goal: np.ndarray, bases: list):
    """The grid over the start and the ``bases``, its cells and their components; or, where the
    start cannot join it, (reason, blocked_xy, back_off, cells). The headings hold the docking
    yaw and the cells the start's xy, so the ways in are cells moved in xy, and the start a cell
    turned by up to half a bin (judged at ``SNAP_SAMPLES`` configurations)."""
    corners = np.array([start[:2], goal[:2], *(base[:2] for _, base in bases)])
    lo, hi = corners.min(axis=0) - search.margin, corners.max(axis=0) + search.margin
    xs, i0 = _axis(lo[0], hi[0], start[0], search.cell)
    ys, j0 = _axis(lo[1], hi[1], start[1], search.cell)
    step = 2 * math.pi / search.yaw_bins
    yaws = goal[YAW] + step * np.arange(search.yaw_bins)
    k0 = round(float(_wrap(start[YAW] - goal[YAW])) / step) % search.yaw_bins
    heading = np.concatenate([start[:2], [yaws[k0]], start[3:]])
    why = _line_why_not(search.judge, start, heading, SNAP_SAMPLES)
    if why:
        return f"start blocked: turning to the grid's heading, {why}", _xy(start), None, 0
    drive, turn = grid_free(search.tree, search.covers, xs, ys, yaws, search.judge.min_clearance)
    if not drive[k0, i0, j0]:
        return f"start blocked: {_narrow(search.judge, heading)}", _xy(start), None, drive.size
    return _Grid(xs, ys, drive, components(drive, turn), (k0, i0, j0))


def _end(grid: _Grid, base: np.ndarray) -> tuple[int, int, int]:
    """The cell nearest ``base`` (at the docking yaw, heading 0)."""
    cell = grid.xs[1] - grid.xs[0]
    return 0, round((base[0] - grid.xs[0]) / cell), round((base[1] - grid.ys[0]) / cell)


def _reaches(grid: _Grid, base: np.ndarray) -> bool:
    end = _end(grid, base)
    return bool(grid.drive[end]) and grid.label[end] == grid.label[grid.start]


def _unreached(grid: _Grid, bases: list) -> tuple[str, tuple[float, float]]:
    """Why none of ``bases`` is reached, and where the start's free region ends towards them."""
    _, i, j = np.nonzero(grid.label == grid.label[grid.start])
    gap = np.min([np.hypot(grid.xs[i] - b[0], grid.ys[j] - b[1]) for b in bases], axis=0)
    near = float(grid.xs[i[np.argmin(gap)]]), float(grid.ys[j[np.argmin(gap)]])
    why = (
        f"no connected path: the start's free region ends near ({near[0]:.2f}, {near[1]:.2f}) m, "
        f"{gap.min():.2f} m from the nearest place the arm can unfold"
    )
    return why, near


def _balls_clear(tree: cKDTree, cv: Cover, q: np.ndarray, clearance: float) -> bool:
    """Whether every ball of ``cv`` clears the cloud with the base at ``q``."""
    leaf = cv.balls
    p = cv.centre[leaf] @ _rot_z(q[YAW]).T + [q[0], q[1], 0.0]
    reach = clearance + cv.radius[leaf]
    return bool(np.all(_distance(tree, p, reach) >= reach))


def _clearance(judge: reference.Judge, q: np.ndarray) -> tuple[float, str]:
    """The reference's exact clearance of ``q`` (contact region left out) and its geom."""
    return judge.clearance(judge.model.forward(q))


def _below(judge: reference.Judge, clear: float, geom: str) -> str:
    return f"clearance {_cm(clear)} ({geom}) < min_clearance {_cm(judge.min_clearance)}"


def _narrow(judge: reference.Judge, q: np.ndarray) -> str:
    """Why a configuration that the judge clears fails the grid's test."""
    clear, geom = _clearance(judge, q)
    return f"clearance {_cm(clear)} ({geom}) leaves no room for the grid's swept margin"


def _cm(metres: float) -> str:
    return f"{100 * metres:.1f} cm"


def _xy(q: np.ndarray) -> tuple[float, float]:
    return float(q[0]), float(q[1])


def _check_settings(min_clearance, cell, yaw_bins, margin, unfold_samples, spacing) -> None:
    for name, value in (("min_clearance", min_clearance), ("margin", margin)):
        if not value >= 0:
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    for name, value in (("cell", cell), ("spacing", spacing)):
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value!r}")
    for name, value, least in (("yaw_bins", yaw_bins, 4), ("unfold_samples", unfold_samples, 1)):
        if int(value) != value or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")


# ---------------------------------------------------------------------- a returned trajectory


def trajectory_clear(
    judge: reference.Judge, trajectory: np.ndarray, *, between: int = BETWEEN
) -> dict[str, Any]:
    """The reference's exact clearance along ``trajectory`` (T+1, dof): at every waypoint and at
    ``between`` configurations evenly between each consecutive pair (yaw on the circle), robot
    points within the judge's contact radius of its target left out.

    Returns waypoints (T+1,) and segments (T,) (the least clearance between each pair), min,
    worst (where the minimum is), ok (min >= the judge's min_clearance)."""
    dof = len(judge.model.joint_ids)
    traj = np.asarray(trajectory, np.float64)
    if traj.ndim != 2 or traj.shape[1] != dof or len(traj) == 0:
        raise ValueError(f"trajectory must be (T+1, {dof}) configurations, got shape {traj.shape}")
    if int(between) != between or between < 0:
        raise ValueError(f"between must be an integer >= 0, got {between!r}")
    way = [_clearance(judge, q) for q in traj]
    s = np.arange(1, between + 1) / (between + 1)
    seg = [
        min((_clearance(judge, q) for q in interpolate(a, b, s)), default=(math.inf, ""))
        for a, b in zip(traj[:-1], traj[1:], strict=True)
    ]
    places = [(c, f"waypoint {k} ({g})") for k, (c, g) in enumerate(way)]
    places += [(c, f"between waypoints {k} and {k + 1} ({g})") for k, (c, g) in enumerate(seg)]
    low, worst = min(places)
    return {
        "waypoints": np.array([c for c, _ in way]),
        "segments": np.array([c for c, _ in seg]),
        "min": float(low),
        "worst": worst,
        "ok": bool(low >= judge.min_clearance),
    }


def trajectory_reaches(trajectory: np.ndarray, q: np.ndarray, tol: float = 1e-4) -> bool:
    """Whether the last waypoint of ``trajectory`` (T+1, dof) is the configuration ``q`` (dof,)
    (the yaw modulo a full turn)."""
    gap = np.asarray(trajectory, np.float64)[-1] - np.asarray(q, np.float64)
    gap[YAW] = _wrap(gap[YAW])
    return bool(np.all(np.abs(gap) <= tol))


# ---------------------------------------------------------------------- benchmark rows


def label_answer(
    robot: Any,
    obs: Obstacles,
    start_q: Sequence[float],
    result: Any,
    target: Sequence[float],
    config: Any,
    *,
    feasible: bool,
    model: reference.RobotModel | None = None,
) -> dict[str, Any]:
    """A benchmark row's path fields for a motojax answer ``result`` (a DockingResult) from
    ``start_q``: the solver's own ``motojax_trajectory_ok``; for a ``feasible`` answer also the
    oracle's ``path_exists``, ``path_reason``, ``path_back_off`` (m back from the docking base
    where the arm unfolds), ``path_s`` (seconds), and the reference's
    ``motojax_trajectory_ok_reference`` (every waypoint and the configurations between them
    clear, the last waypoint the answer) with the trajectory's least clearance and where.
    Thresholds from ``config`` (a SolverConfig: min_clearance, contact_radius)."""
    row = {"motojax_trajectory_ok": bool(result.stats["trajectory_ok"])}
    keys = ("path_exists", "path_reason", "path_back_off", "path_s",
            "motojax_trajectory_ok_reference", "motojax_trajectory_clear_cm",
            "motojax_trajectory_worst")  # fmt: skip
    if not feasible:
        return row | dict.fromkeys(keys)
    limits = {"min_clearance": config.min_clearance, "contact_radius": config.contact_radius}
    model = model or reference.RobotModel(robot)
    label = path_exists(robot, obs, start_q, result.q, target, model=model, **limits)
    judge = reference.Judge(robot, obs.cloud, target, model=model, **limits)
    traj = trajectory_clear(judge, result.trajectory)
    ok = traj["ok"] and trajectory_reaches(result.trajectory, result.q)
    values = (label["exists"], label["reason"], label["back_off"], label["seconds"], ok,
              100 * traj["min"], traj["worst"])  # fmt: skip
    return row | dict(zip(keys, values, strict=True))


def describe() -> str:
    """The oracle's settings in words, for a benchmark's config."""
    backs = ", ".join(f"{d:g}" for d in BACK_OFF)
    return (
        f"benchmarks.paths: cells of {CELL} m, {YAW_BINS} yaw bins, window margin {MARGIN} m, "
        f"balls {BALL_SPACING} m apart, {UNFOLD_SAMPLES} unfolding samples at {backs} m back "
        f"from the docking base; trajectories judged at every waypoint and {BETWEEN} "
        "configurations between each pair"
    )


def path_summary(rows: list[dict[str, Any]], feasible: str) -> dict[str, Any]:
    """Summary of the path fields of ``rows`` whose answer is feasible (``row[feasible]``):
    path_exists (the fraction with a path), path_exists_count, and the solver's own and the
    reference's trajectory_ok over those with a path, and the oracle's median seconds."""
    labelled = [r for r in rows if r[feasible] and r["path_exists"] is not None]
    exists = [r for r in labelled if r["path_exists"]]

    def rate(key: str) -> float | None:
        return sum(bool(r[key]) for r in exists) / len(exists) if exists else None

    return {
        "path_labelled": len(labelled),
        "path_exists": len(exists) / len(labelled) if labelled else None,
        "path_exists_count": len(exists),
        "trajectory_ok_of_path_exists": rate("motojax_trajectory_ok"),
        "trajectory_ok_reference_of_path_exists": rate("motojax_trajectory_ok_reference"),
        "path_seconds_median": float(np.median([r["path_s"] for r in labelled]))
        if labelled
        else None,
    }
