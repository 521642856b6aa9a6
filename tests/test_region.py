"""Base regions: bilinear sampling against NumPy, rasterisation against matplotlib, distances
against brute force, floor maps, robot footprints and the region cost term."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.path import Path

from motojax.kernels import region as region_lib
from motojax.kernels.costs import Context
from motojax.region import BaseRegion, footprint_points

_sample = jax.jit(region_lib.sample)


def bilinear_reference(values, origin, cell, far, p):
    """NumPy bilinear interpolation of values (nx, ny) at p (N, 2); far outside the centres."""
    u = (p - origin) / cell
    nx, ny = values.shape
    out = np.full(len(p), far, np.float64)
    for k, (a, b) in enumerate(u):
        if not (0 <= a <= nx - 1 and 0 <= b <= ny - 1):
            continue
        i, j = min(int(np.floor(a)), nx - 2), min(int(np.floor(b)), ny - 2)
        fx, fy = a - i, b - j
        v = values[i : i + 2, j : j + 2]
        out[k] = (
            (1 - fx) * (1 - fy) * v[0, 0]
            + (1 - fx) * fy * v[0, 1]
            + fx * (1 - fy) * v[1, 0]
            + fx * fy * v[1, 1]
        )
    return out


def segment_distance(p, poly):
    """(N,) distance from points p (N, 2) to the boundary of polygon poly (n, 2)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", p[:, None] - a, ab) / np.sum(ab * ab, axis=1), 0, 1)
    closest = a + t[..., None] * ab
    return np.min(np.linalg.norm(p[:, None] - closest, axis=-1), axis=1)


def star(seed, n=9, centre=(1.0, 0.5), r=(0.6, 1.4)):
    """A random star-shaped (non-convex) polygon (n, 2)."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(*r, n)
    return np.asarray(centre) + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)


def ctx_with(region):
    """A Context that carries only the region (the term reads nothing else)."""
    return Context(None, None, None, None, None, None, (), extra={"region": region.field})


RECT = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])


@pytest.fixture(scope="module")
def room():
    return BaseRegion.from_polygons(RECT, cell_size=0.05)


# ---------------------------------------------------------------------- sampling


@pytest.mark.parametrize("shape", [(7, 5), (30, 41)])
def test_sample_matches_numpy_bilinear(shape):
    rng = np.random.default_rng(shape[0])
    values = rng.uniform(0, 2, shape).astype(np.float32)
    origin, cell, far = np.array([-0.3, 0.7]), 0.1, 5.0
    field = region_lib.RegionField(
        jnp.asarray(values), jnp.asarray(origin, jnp.float32), jnp.float32(cell), jnp.float32(far)
    )
    span = origin + cell * (np.array(shape) - 1)
    margin = 0.1 * (span - origin)
    p = rng.uniform(origin - margin, span + margin, (2000, 2))
    got = np.asarray(_sample(field, jnp.asarray(p, jnp.float32)))
    want = bilinear_reference(values, origin, cell, far, p)
    inside = np.all((p >= origin + 1e-4) & (p <= span - 1e-4), axis=1)
    assert inside.sum() > 1000 and (~inside).sum() > 100
    np.testing.assert_allclose(got[inside], want[inside], atol=1e-5)
    edge = np.all((p >= origin - 1e-4) & (p <= span + 1e-4), axis=1)
    np.testing.assert_array_equal(got[~edge], far)


def test_sample_keeps_leading_shape(room):
    p = jnp.zeros((3, 4, 5, 2)) + jnp.array([2.0, 1.5])
    assert _sample(room.field, p).shape == (3, 4, 5)


# ---------------------------------------------------------------------- polygons


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rasterisation_matches_contains_points(seed):
    poly = star(seed)
    region = BaseRegion.from_polygons(poly, cell_size=0.04)
    p = np.random.default_rng(seed).uniform(poly.min(0) - 0.5, poly.max(0) + 0.5, (4000, 2))
    clear = segment_distance(p, poly) > 0.04  # away from the edge, the nearest cell decides
    want = Path(poly).contains_points(p)
    np.testing.assert_array_equal(region.allowed(p)[clear], want[clear])
    assert want[clear].sum() > 500 and (~want[clear]).sum() > 500


def test_cell_distance_matches_brute_force():
    region = BaseRegion.from_polygons(star(3), cell_size=0.05)
    i, j = np.meshgrid(*map(np.arange, region.shape), indexing="ij")
    centres = region.origin + 0.05 * np.stack([i.ravel(), j.ravel()], axis=-1)
    inside = region.values.ravel() == 0.0
    out = np.flatnonzero(~inside)[::7]
    brute = np.min(np.linalg.norm(centres[out, None] - centres[None, inside], axis=-1), axis=1)
    np.testing.assert_allclose(region.values.ravel()[out], brute - 0.025, atol=1e-5)


@pytest.mark.parametrize("seed", [4, 5])
def test_sampled_distance_outside_within_one_cell(seed):
    poly, cell = star(seed), 0.05
    region = BaseRegion.from_polygons(poly, cell_size=cell)
    p = np.random.default_rng(seed).uniform(poly.min(0) - 0.8, poly.max(0) + 0.8, (3000, 2))
    outside = ~Path(poly).contains_points(p)
    got = np.asarray(_sample(region.field, jnp.asarray(p[outside], jnp.float32)))
    np.testing.assert_allclose(got, segment_distance(p[outside], poly), atol=cell)
    inner = Path(poly).contains_points(p) & (segment_distance(p, poly) > 1.5 * cell)
    assert np.all(np.asarray(_sample(region.field, jnp.asarray(p[inner], jnp.float32))) == 0.0)


def test_keep_out():
    hole = np.array([[1.5, 1.0], [2.5, 1.0], [2.5, 2.0], [1.5, 2.0]])
    region = BaseRegion.from_polygons(RECT, keep_out=[hole], cell_size=0.05)
    assert not region.allowed([2.0, 1.5]) and region.allowed([0.5, 0.5])
    centre = float(_sample(region.field, jnp.array([2.0, 1.5])))
    assert abs(centre - 0.5) < 0.05
    box = [[0, 0], [4, 3]]
    only_out = BaseRegion.from_polygons(keep_out=hole, bounds=box, cell_size=0.05)
    both = BaseRegion.from_polygons(RECT, keep_out=hole, bounds=box, cell_size=0.05)
    np.testing.assert_array_equal(only_out.values, both.values)


def test_several_inside_polygons_and_default_bounds():
    a, b = RECT * 0.25, RECT * 0.25 + [3.0, 0.0]
    region = BaseRegion.from_polygons([a, b[:3]], cell_size=0.05)
    assert region.allowed([0.5, 0.4]) and region.allowed([3.9, 0.1])
    assert not region.allowed([2.0, 0.4])
    lo = region.origin - 0.025
    np.testing.assert_allclose(lo, [-1.0, -1.0], atol=1e-9)
    assert region.far > region.values.max()


def test_mask_round_trip():
    rng = np.random.default_rng(0)
    mask = rng.uniform(size=(20, 13)) > 0.4
    region = BaseRegion.from_mask(mask, origin=[1.0, -2.0], resolution=0.1)
    i, j = np.meshgrid(np.arange(20), np.arange(13), indexing="ij")
    xy = np.array([1.0, -2.0]) + 0.1 * np.stack([i, j], axis=-1)
    np.testing.assert_array_equal(region.allowed(xy), mask)
    np.testing.assert_array_equal(region.values == 0.0, mask)
    assert not region.allowed([-5.0, 0.0]) and region.shape == (20, 13)


# ---------------------------------------------------------------------- floor


def test_floor_with_hole_behind_wall():
    rng = np.random.default_rng(0)
    g = np.mgrid[0:4:0.07, 0:3:0.07].reshape(2, -1).T  # sparse: some 5 cm cells stay empty
    g = g + rng.uniform(-0.01, 0.01, g.shape)
    hole = (g[:, 0] > 2.5) & (g[:, 0] < 3.7) & (g[:, 1] > 0.5) & (g[:, 1] < 2.5)
    floor = np.c_[g[~hole], np.zeros((~hole).sum())]
    region = BaseRegion.from_floor(floor, cell_size=0.05, close=0.1)
    seen = np.random.default_rng(1).uniform([0.1, 0.1], [2.4, 2.9], (500, 2))
    assert region.allowed(seen).all()
    unseen = np.random.default_rng(2).uniform([2.7, 0.7], [3.5, 2.3], (500, 2))
    assert not region.allowed(unseen).any()
    line = np.stack([np.linspace(2.55, 3.1, 12), np.full(12, 1.5)], axis=-1)
    d = np.asarray(_sample(region.field, jnp.asarray(line, jnp.float32)))
    assert np.all(np.diff(d) > 0) and d[-1] > 0.5
    sparse = BaseRegion.from_floor(floor, cell_size=0.05, close=0.0)
    assert not sparse.allowed(seen).all()  # without closing the gaps of the scan remain


def test_floor_min_points():
    pts = np.zeros((10, 3))
    pts[:3, :2] = [2.0, 2.0]
    region = BaseRegion.from_floor(pts, min_points=5, close=0.0)
    assert region.allowed([0.0, 0.0]) and not region.allowed([2.0, 2.0])


def test_a_scene_floor_region_is_read_once_and_needs_enough_floor(monkeypatch):
    """The default region of a scene (its observed floor, when the floor points cover
    min_floor_area) is built once per scene: a second solve reuses it; a scene whose floor
    covers less has none, for every area asked of it in turn."""
    import motojax as mj
    from motojax.solver import build

    g = np.mgrid[0:2:0.04, 0:1.5:0.04].reshape(2, -1).T  # 3 m^2 of floor
    table = np.random.default_rng(0).uniform([0.5, 0.5, 0.6], [1.2, 1.0, 0.8], (400, 3))
    scene = mj.Scene.from_points(np.r_[np.c_[g, np.zeros(len(g))], table], voxel_size=0.05)
    first = build.resolve_region(scene, None)
    monkeypatch.setattr(BaseRegion, "from_floor", pytest.fail)  # must not be built again
    assert build.resolve_region(scene, None) is first and first.allowed([1.0, 0.2])
    assert build.resolve_region(scene, None, min_floor_area=4.0) is None  # 3 m^2 < 4 m^2
    given = BaseRegion.from_polygons([[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]])
    assert build.resolve_region(scene, given) is given


# ---------------------------------------------------------------------- footprint


@pytest.mark.parametrize("name, half", [("stretch", (0.17, 0.165)), ("dual_piper", (0.3, 0.25))])
def test_footprint_on_base_outline(robots, name, half):
    f = footprint_points(robots[name], n=16)
    hx, hy = half
    assert f.shape == (16, 2) and f.dtype == np.float32
    on_x = np.isclose(np.abs(f[:, 0]), hx, atol=1e-6) & (np.abs(f[:, 1]) <= hy + 1e-6)
    on_y = np.isclose(np.abs(f[:, 1]), hy, atol=1e-6) & (np.abs(f[:, 0]) <= hx + 1e-6)
    assert np.all(on_x | on_y)
    for corner in [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]:
        assert np.min(np.linalg.norm(f - corner, axis=1)) < 1e-6
    np.testing.assert_array_equal(f, footprint_points(robots[name], n=16))


def test_footprint_round_outline_and_all_geoms(dual_piper):
    f = footprint_points(dual_piper, n=40, height=None)  # the shoulder bar overhangs in y
    assert f.shape == (40, 2) and np.isclose(np.abs(f[:, 1]).max(), 0.26)
    few = footprint_points(dual_piper, n=3)  # fewer points than corners: arc-length spacing
    assert few.shape == (3, 2)


# ---------------------------------------------------------------------- cost term


def test_footprint_world_rotates_with_yaw():
    f = np.array([[0.3, 0.0], [0.0, 0.2], [-0.1, -0.4]], np.float32)
    q = np.array([[1.0, 2.0, 0.7, 0.1], [-1.0, 0.5, -2.5, 0.0]], np.float32)
    got = np.asarray(jax.jit(region_lib.footprint_world)(jnp.asarray(q), f))
    for k, (x, y, yaw, _) in enumerate(q):
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        np.testing.assert_allclose(got[k], [x, y] + f @ R.T, atol=1e-6)


def test_region_term_inside_crossing_and_yaw(stretch):
    corridor = np.array([[0.0, -0.2], [3.0, -0.2], [3.0, 0.2], [0.0, 0.2]])  # 0.4 m wide
    region = BaseRegion.from_polygons(corridor, cell_size=0.02)
    f = footprint_points(stretch)
    term = region_lib.region_term(weight=2.0, footprint=f)

    @jax.jit
    def evaluate(q, ctx):
        grad = jax.grad(lambda qq: jnp.sum(term(qq, ctx)))(q)
        field = ctx.extra["region"]
        return (
            term(q, ctx),
            region_lib.violation(field, q, f),
            region_lib.penalty(field, q, f),
            grad,
        )

    q = jnp.array(
        [
            [1.5, 0.0, 0.0, 0.5],  # well inside
            [1.5, 0.0, np.pi / 2, 0.5],  # turned: 0.34 m long across a 0.4 m corridor, still in
            [1.5, 0.0, np.pi / 4, 0.5],  # diagonal 0.47 m > 0.4 m: corners poke out
            [1.5, 0.15, 0.0, 0.5],  # shifted sideways: one side out
            [0.1, 0.0, 0.0, 0.5],  # the back crosses the corridor's end
        ]
    )
    cost, viol, pen, grad = map(np.asarray, evaluate(q, ctx_with(region)))
    assert cost[0] == 0.0 and cost[1] == 0.0 and viol[0] == 0.0
    assert np.all(cost[2:] > 0.0)
    np.testing.assert_allclose(viol[3], 0.15 + 0.165 - 0.2, atol=0.02)
    np.testing.assert_allclose(viol[4], 0.17 - 0.1, atol=0.02)
    np.testing.assert_allclose(cost, 2.0 * pen, rtol=1e-6)
    assert np.isfinite(grad).all() and grad[3, 1] > 0.0 and grad[4, 0] < 0.0


def test_region_is_traced_no_recompile():
    traces = []

    def fn(q, ctx):
        traces.append(1)
        return region_lib.region_term()(q, ctx)

    jfn = jax.jit(fn)
    a = BaseRegion.from_polygons(RECT, bounds=[[-1, -1], [5, 4]], cell_size=0.1)
    b = BaseRegion.from_polygons(RECT + 0.5, bounds=[[-1, -1], [5, 4]], cell_size=0.1)
    q = jnp.array([[0.2, 0.2, 0.0]])
    assert a.shape == b.shape
    assert float(jfn(q, ctx_with(a))[0]) == 0.0 and float(jfn(q, ctx_with(b))[0]) > 0.0
    assert len(traces) == 1


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"inside": [[0, 0], [1, 1]]}, r"inside must be an \(n >= 3, 2\)"),
        ({"inside": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]}, r"inside must be an \(n >= 3, 2\)"),
        ({"inside": [RECT, [[0, 0], [1, 0]]]}, r"inside\[1\]"),
        ({"inside": [[0, 0], [1, np.nan], [1, 1]]}, "inside must be finite"),
        ({"inside": []}, "inside must hold at least one polygon"),
        ({"keep_out": [[0, 0], [1, 0], [np.inf, 1]]}, "keep_out must be finite"),
        ({"inside": RECT, "cell_size": 0.0}, "cell_size must be > 0, got 0.0"),
        ({"inside": RECT, "cell_size": "big"}, "cell_size must be a number"),
        ({"inside": RECT, "bounds": [[0, 0], [0, 1]]}, "bounds must be"),
        ({"inside": RECT, "bounds": [0, 0, 1, 1]}, r"bounds must have shape \(2, 2\)"),
        ({}, "bounds must be given"),
        ({"inside": RECT, "bounds": [[0, 0], [1000, 1000]]}, "use cell_size >= 0.25"),
        ({"inside": RECT, "keep_out": RECT}, "no cell of the grid is allowed"),
    ],
)
def test_from_polygons_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaseRegion.from_polygons(**kwargs)


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.ones((4, 4), int), [0, 0], 0.1), "mask must be a 2-D bool.*int64"),
        ((np.ones(4, bool), [0, 0], 0.1), r"shape \(4,\)"),
        (([[True, True], [True, True]], [0, 0], 0.1), "mask must be a 2-D bool.*list"),
        ((np.ones((1, 4), bool), [0, 0], 0.1), "at least 2 x 2"),
        ((np.ones((4, 4), bool), [0, np.nan], 0.1), "origin must be finite"),
        ((np.ones((4, 4), bool), [0, 0, 0], 0.1), r"origin must have shape \(2,\)"),
        ((np.ones((4, 4), bool), [0, 0], -1.0), "resolution must be > 0, got -1.0"),
        ((np.zeros((4, 4), bool), [0, 0], 0.1), "mask: no cell"),
    ],
)
def test_from_mask_validation(args, match):
    with pytest.raises(ValueError, match=match):
        BaseRegion.from_mask(*args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"floor_points": np.zeros((0, 3))}, "floor_points is empty"),
        ({"floor_points": np.zeros((5, 4))}, r"floor_points must have shape \(M, 3\)"),
        ({"floor_points": [[0, 0, np.nan]]}, "floor_points must be finite"),
        ({"floor_points": np.zeros((5, 3)), "min_points": 0}, "min_points must be a positive"),
        ({"floor_points": np.zeros((5, 3)), "close": -0.1}, "close must be >= 0"),
        ({"floor_points": np.zeros((5, 3)), "cell_size": np.inf}, "cell_size must be finite"),
        ({"floor_points": [[0, 0, 0], [1e4, 1e4, 0]]}, "cells > 16000000"),
    ],
)
def test_from_floor_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BaseRegion.from_floor(**kwargs)


def test_footprint_and_allowed_validation(stretch, room):
    with pytest.raises(ValueError, match="n must be an integer >= 3, got 2"):
        footprint_points(stretch, n=2)
    with pytest.raises(ValueError, match="height must be"):
        footprint_points(stretch, height=-1.0)
    with pytest.raises(ValueError, match=r"xy must have shape \(\.\.\., 2\)"):
        room.allowed([1.0, 2.0, 3.0])


def test_hull_matches_scipy():
    """The footprint's own convex hull against SciPy's Qhull on random and structured sets."""
    from scipy.spatial import ConvexHull

    from motojax.region import _hull

    rng = np.random.default_rng(3)
    sets = [rng.normal(size=(n, 2)) for n in (3, 5, 40, 400)]
    sets.append(np.array([[0, 0], [1, 0], [2, 0], [2, 1], [2, 2], [0, 2], [1, 1]], float))
    for xy in sets:
        ours = _hull(xy)
        ref = xy[ConvexHull(xy).vertices]
        assert len(ours) == len(ref)
        assert {tuple(p) for p in np.round(ours, 9)} == {tuple(p) for p in np.round(ref, 9)}
        area = 0.5 * np.sum(
            ours[:, 0] * np.roll(ours[:, 1], -1) - np.roll(ours[:, 0], -1) * ours[:, 1]
        )
        assert area > 0  # counter-clockwise
    with pytest.raises(ValueError, match="3 points not on one line"):
        _hull(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
