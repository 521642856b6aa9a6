"""Keypoint geometry against NumPy references, an end-to-end rendered scene, and the errors."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from motojax import keypoints as kp
from motojax.keypoints import geometry, selection

# --------------------------------------------------------------------------------------------
# Helpers and NumPy references


def random_pose(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-2, 2, 3)
    return T


def random_K(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    fx, fy = rng.uniform(60, 200, 2)
    return np.array(
        [[fx, rng.uniform(-1, 1), width / 2 - 0.5], [0, fy, height / 2 - 0.5], [0, 0, 1]]
    )


def random_depth(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    depth = rng.uniform(0.2, 5.0, (height, width))
    bad = rng.random((height, width))
    depth[bad < 0.05] = 0.0
    depth[(bad >= 0.05) & (bad < 0.1)] = np.nan
    depth[(bad >= 0.1) & (bad < 0.15)] = np.inf
    depth[(bad >= 0.15) & (bad < 0.2)] = -1.0
    return depth


def backproject_ref(uv, depth, K, T_world_cam, depth_trunc=np.inf):
    """Per-pixel loop: round half up, z from the image, p = T (z K^-1 [u, v, 1])."""
    height, width = depth.shape
    p_world = np.full((len(uv), 3), np.nan)
    valid = np.zeros(len(uv), dtype=bool)
    for i, (u, v) in enumerate(uv):
        col, row = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if not (0 <= col < width and 0 <= row < height):
            continue
        z = depth[row, col]
        if not (np.isfinite(z) and 0 < z <= depth_trunc):
            continue
        p_cam = z * np.linalg.solve(K, [u, v, 1.0])
        p_world[i] = T_world_cam[:3, :3] @ p_cam + T_world_cam[:3, 3]
        valid[i] = True
    return p_world, valid


def vote_ref(candidates, points, tau):
    """Brute force Eq. 5 in float64 with true distances."""
    c = candidates[np.all(np.isfinite(candidates), axis=-1)].astype(np.float64)
    p = points.astype(np.float64)
    counts = np.concatenate(
        [
            np.sum(np.linalg.norm(p[s : s + 4096, None] - c[None], axis=-1) < tau, axis=-1)
            for s in range(0, len(p), 4096)
        ]
    )
    return int(np.argmax(counts)), int(counts.max())


def clustered_vote_inputs(rng, n_points=20_000, n_candidates=64, n_nan=6):
    """Scene points with dense spots, candidates scattered around a few of them, some NaN."""
    points = rng.uniform(-1, 1, (n_points, 3)).astype(np.float32)
    spots = points[rng.choice(n_points, 4, replace=False)]
    candidates = spots[rng.integers(0, 4, n_candidates)] + rng.normal(0, 0.05, (n_candidates, 3))
    candidates = candidates.astype(np.float32)
    candidates[rng.choice(n_candidates, n_nan, replace=False)] = np.nan
    return candidates, points


# --------------------------------------------------------------------------------------------
# Back-projection


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_backproject_matches_reference_batched(seed):
    rng = np.random.default_rng(seed)
    views, height, width, n_pix = 3, 24, 32, 200
    depth = np.stack([random_depth(rng, height, width) for _ in range(views)])
    K = np.stack([random_K(rng, width, height) for _ in range(views)])
    T = np.stack([random_pose(rng) for _ in range(views)])
    uv = np.stack([rng.uniform(-3, [width + 3, height + 3], (n_pix, 2)) for _ in range(views)])
    trunc = 4.0
    p_world, valid = kp.backproject(uv, depth, K, T, depth_trunc=trunc)
    assert p_world.shape == (views, n_pix, 3) and valid.shape == (views, n_pix)
    for i in range(views):
        p_ref, valid_ref = backproject_ref(uv[i], depth[i], K[i], T[i], trunc)
        np.testing.assert_array_equal(valid[i], valid_ref)
        np.testing.assert_allclose(p_world[i][valid_ref], p_ref[valid_ref], atol=2e-5, rtol=1e-5)
        assert np.all(np.isnan(p_world[i][~valid_ref]))
    assert 0.2 < valid.mean() < 0.9


def test_backproject_single_view_int_pixels_and_opencv_frame():
    depth = np.full((20, 30), 2.0)
    depth[3, 4] = 0.0
    K = np.array([[100.0, 0, 15], [0, 100, 10], [0, 0, 1]])
    pixels = np.array([[15, 20 - 10], [15, 10], [25, 10], [4, 3], [30, 10]])  # (u, v) ints
    p_cam, valid = kp.backproject(pixels, depth, K, np.eye(4))
    np.testing.assert_array_equal(valid, [True, True, True, False, False])
    np.testing.assert_allclose(p_cam[1], [0, 0, 2], atol=1e-6)
    np.testing.assert_allclose(p_cam[2], [0.2, 0, 2], atol=1e-6)  # u right -> +x
    p_down, _ = kp.backproject(np.array([15, 15]), depth, K, np.eye(4))
    np.testing.assert_allclose(p_down, [0, 0.1, 2], atol=1e-6)  # v down -> +y


def test_backproject_shared_intrinsics_and_leading_pixel_shape():
    rng = np.random.default_rng(3)
    depth = random_depth(rng, 16, 16)
    K, T = random_K(rng, 16, 16), random_pose(rng)
    uv = rng.uniform(0, 15, (4, 5, 2))
    p_world, valid = kp.backproject(uv, depth, K, T)
    p_ref, valid_ref = backproject_ref(uv.reshape(-1, 2), depth, K, T)
    np.testing.assert_array_equal(valid.reshape(-1), valid_ref)
    np.testing.assert_allclose(p_world.reshape(-1, 3)[valid_ref], p_ref[valid_ref], atol=2e-5)


# --------------------------------------------------------------------------------------------
# Voting


@pytest.mark.parametrize("seed,chunk,tau", [(0, 4096, 0.05), (1, 3000, 0.1), (2, 777, 0.03)])
def test_vote_matches_brute_force(seed, chunk, tau):
    rng = np.random.default_rng(seed)
    candidates, points = clustered_vote_inputs(rng)
    result = kp.vote(candidates, points, tau, chunk=chunk)
    index, count = vote_ref(candidates, points, tau)
    assert (result.index, result.count) == (index, count)
    assert isinstance(result.index, int) and isinstance(result.count, int)
    np.testing.assert_array_equal(result.point, points[index])
    assert count > 1


def test_vote_batched_candidates():
    rng = np.random.default_rng(4)
    sets = [clustered_vote_inputs(rng, n_points=5000) for _ in range(3)]
    points = sets[0][1]
    candidates = np.stack([c for c, _ in sets])
    result = kp.vote(candidates, points, 0.08, chunk=1024)
    assert result.index.shape == (3,) and result.point.shape == (3, 3)
    for b in range(3):
        assert (result.index[b], result.count[b]) == vote_ref(candidates[b], points, 0.08)


def test_vote_ties_strictness_and_invalid_candidates():
    points = np.array([[5.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]])
    candidates = np.array([[0.0, 0, 0], [1.0, 0, 0], [np.nan, 0, 0], [0.5, 0, 0]])
    # Strict <: the candidate at 0.5 is exactly tau from both 0 and 1 and counts for neither.
    result = kp.vote(candidates, points, 0.5, chunk=2)
    assert (result.index, result.count) == (1, 1)
    none = kp.vote(np.full((3, 3), np.nan), points, 0.5)
    assert (none.index, none.count) == (0, 0)


def test_vote_compiles_once_per_shape():
    rng = np.random.default_rng(5)
    candidates, points = clustered_vote_inputs(rng, n_points=3000)
    kp.vote(candidates, points, 0.05, chunk=1000)
    size = geometry._vote_batch._cache_size()
    kp.vote(candidates + 0.01, points[::-1], 0.07, chunk=1000)
    kp.vote(candidates, points[:2500], 0.07, chunk=1000)  # same number of chunks after padding
    assert geometry._vote_batch._cache_size() == size


def test_vote_million_points():
    rng = np.random.default_rng(6)
    points = rng.uniform(-5, 5, (1_000_000, 3)).astype(np.float32)
    true = points[123_456]
    candidates = (true + rng.normal(0, 0.01, (64, 3))).astype(np.float32)
    candidates[:20] = rng.uniform(-5, 5, (20, 3))
    result = kp.vote(candidates, points, 0.05)
    assert (result.index, result.count) == vote_ref(candidates, points, 0.05)
    assert np.linalg.norm(result.point - true) < 0.1


# --------------------------------------------------------------------------------------------
# End-to-end target keypoint on rendered views

WIDTH, HEIGHT = 160, 120
K_CAM = np.array([[140.0, 0, (WIDTH - 1) / 2], [0, 140.0, (HEIGHT - 1) / 2], [0, 0, 1]])
HANDLE_CENTRE = np.array([0.155, 0.0, 0.80])
HANDLE_EXTENTS = np.array([0.03, 0.015, 0.06])


def scene_meshes() -> dict[str, trimesh.Trimesh]:
    """A table top, a mug (cylinder) with a box handle on its +x side, and a book."""
    table = trimesh.creation.box((1.0, 0.6, 0.05))
    table.apply_translation((0, 0, 0.725))
    mug = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=48)
    mug.apply_translation((0.1, 0, 0.80))
    handle = trimesh.creation.box(HANDLE_EXTENTS)
    handle.apply_translation(HANDLE_CENTRE)
    book = trimesh.creation.box((0.2, 0.15, 0.04))
    book.apply_translation((-0.25, 0.12, 0.77))
    return {"table": table, "mug": mug, "handle": handle, "book": book}


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose, OpenCV frame: z towards target, x right, y down (world z up)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def render(meshes: dict[str, trimesh.Trimesh], T_world_cam: np.ndarray):
    """Z-depth (H, W) (inf on a miss) and the name of the mesh hit at each pixel."""
    scene = o3d.t.geometry.RaycastingScene()
    names = {}
    for name, mesh in meshes.items():
        gid = scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(mesh.faces.astype(np.uint32)),
        )
        names[gid] = name
    # Open3D's ray for pixel c goes through c + 0.5; shift the centre to the OpenCV convention.
    K_o3d = K_CAM + np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])
    rays = scene.create_rays_pinhole(
        o3d.core.Tensor(K_o3d), o3d.core.Tensor(np.linalg.inv(T_world_cam)), WIDTH, HEIGHT
    )
    hit = scene.cast_rays(rays)
    depth = hit["t_hit"].numpy().astype(np.float64)  # ray directions have unit camera z
    gids = hit["geometry_ids"].numpy()
    hit_name = np.vectorize(lambda g: names.get(int(g), ""))(gids)
    return depth, hit_name


def project(p_world: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    p_cam = np.linalg.inv(T_world_cam)[:3] @ np.append(p_world, 1.0)
    uv = K_CAM @ (p_cam / p_cam[2])
    return uv[:2]


def box_distance(p: np.ndarray, centre: np.ndarray, extents: np.ndarray) -> float:
    q = np.abs(p - centre) - extents / 2
    return float(np.linalg.norm(np.maximum(q, 0)))


def rendered_views(seed: int, n_right: int = 3, n_wrong: int = 2) -> list[kp.View]:
    """Four views around the mug; per view n_right pixels on the handle and n_wrong elsewhere."""
    rng = np.random.default_rng(seed)
    meshes = scene_meshes()
    views = []
    for azimuth in np.deg2rad([-60, -20, 20, 60]):
        eye = np.array([0.1 + 0.9 * np.cos(azimuth), 0.9 * np.sin(azimuth), 1.2])
        T_world_cam = look_at(eye, np.array([0.1, 0.0, 0.8]))
        depth, hit_name = render(meshes, T_world_cam)
        centre = np.floor(project(HANDLE_CENTRE, T_world_cam) + 0.5).astype(int)
        right = centre + np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]])[:n_right]
        assert all(hit_name[v, u] == "handle" for u, v in right)  # the setup sees the handle
        rows, cols = np.nonzero(np.isfinite(depth) & (hit_name != "handle"))
        pick = rng.choice(len(rows), n_wrong, replace=False)
        wrong = np.stack([cols[pick], rows[pick]], axis=-1)
        rgb = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
        pixels = np.concatenate([right, wrong])
        views.append(kp.View(rgb=rgb, depth=depth, K=K_CAM, T_world_cam=T_world_cam, pixels=pixels))
    return views


@pytest.mark.parametrize("seed", [0, 1])
def test_target_keypoint_on_rendered_views(seed):
    views = rendered_views(seed)  # 12 right, 8 wrong: 40% wrong
    tau = 0.03
    tk = kp.target_keypoint(views, tau=tau)
    assert box_distance(tk.point, HANDLE_CENTRE, HANDLE_EXTENTS) < tau
    assert np.linalg.norm(tk.point - HANDLE_CENTRE) < tau
    assert tk.count >= 8
    np.testing.assert_array_equal(tk.point, tk.scene_points[tk.index])
    assert tk.candidates.shape == (20, 3) and tk.per_view_agreement.shape == (4,)
    np.testing.assert_array_equal(tk.candidate_view, np.repeat(np.arange(4), 5))
    n_valid = [np.sum(np.isfinite(tk.candidates[tk.candidate_view == i, 0])) for i in range(4)]
    assert np.isclose(np.sum(tk.per_view_agreement * n_valid), tk.count)
    assert np.all(tk.per_view_agreement >= 0.4)
    index, count = vote_ref(tk.candidates, tk.scene_points, tau)
    assert (tk.index, tk.count) == (index, count)


def test_target_keypoint_stride_and_given_scene_points():
    views = rendered_views(0)
    fused = kp.target_keypoint(views, stride=2)
    n_full = sum(np.sum(np.isfinite(v.depth[::2, ::2])) for v in views)
    assert fused.scene_points.shape == (n_full, 3)
    given = kp.target_keypoint(views, scene_points=fused.scene_points[::3])
    assert box_distance(given.point, HANDLE_CENTRE, HANDLE_EXTENTS) < 0.03


# --------------------------------------------------------------------------------------------
# Arm keypoint transform


def test_arm_keypoint_offset_matches_reference_and_world_chain():
    rng = np.random.default_rng(7)
    K, T_site_cam, T_world_site = random_K(rng, 64, 48), random_pose(rng), random_pose(rng)
    pixel, z = np.array([40.3, 12.8]), 0.42
    offset = kp.arm_keypoint_offset(pixel, z, K, T_site_cam)
    ref = T_site_cam[:3, :3] @ (z * np.linalg.solve(K, [*pixel, 1.0])) + T_site_cam[:3, 3]
    np.testing.assert_allclose(offset, ref, atol=1e-5)
    depth = np.full((48, 64), np.nan)
    depth[13, 40] = z
    np.testing.assert_allclose(kp.arm_keypoint_offset(pixel, depth, K, T_site_cam), ref, atol=1e-5)
    p_world = kp.offset_to_world(T_world_site, offset)
    p_direct, _ = kp.backproject(pixel, np.full((48, 64), z), K, T_world_site @ T_site_cam)
    np.testing.assert_allclose(p_world, p_direct, atol=1e-5)


def test_offset_to_world_batched_and_kernel():
    from motojax.kernels import voting

    rng = np.random.default_rng(8)
    T = np.stack([random_pose(rng) for _ in range(5)])
    offsets = rng.normal(size=(5, 3))
    ref = np.einsum("bij,bj->bi", T[:, :3, :3], offsets) + T[:, :3, 3]
    np.testing.assert_allclose(kp.offset_to_world(T, offsets), ref, atol=1e-5)
    shared_ref = np.einsum("bij,j->bi", T[:, :3, :3], offsets[0]) + T[:, :3, 3]
    np.testing.assert_allclose(kp.offset_to_world(T, offsets[0]), shared_ref, atol=1e-5)
    np.testing.assert_allclose(voting.offset_to_world(T, offsets), ref, atol=1e-5)


# --------------------------------------------------------------------------------------------
# Proposals


def five_region_image(rng, with_nan=False):
    """One mask split into 5 vertical bands, each with its own feature vector and position."""
    height, width, channels = 30, 50, 16
    band = np.arange(width) // 10  # 5 bands of 10 columns
    codes = rng.normal(size=(5, channels))
    features = codes[np.broadcast_to(band, (height, width))] + rng.normal(
        0, 0.01, (height, width, channels)
    )
    rows, cols = np.mgrid[0:height, 0:width]
    points = np.stack([band * 0.2 + cols * 0.002, rows * 0.002, np.ones_like(rows) * 1.0], -1)
    masks = np.ones((1, height, width), dtype=bool)
    if with_nan:
        points[:, 0] = np.nan
    return features, masks, points.astype(float), band


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_propose_one_candidate_per_region(seed):
    rng = np.random.default_rng(seed)
    features, masks, points, band = five_region_image(rng, with_nan=True)
    proposals = kp.propose(features, masks, points, k=5, seed=seed)
    assert proposals.pixels.shape == (5, 2) and proposals.points.shape == (5, 3)
    assert sorted(band[proposals.pixels[:, 0]]) == [0, 1, 2, 3, 4]
    assert np.all(proposals.pixels[:, 0] > 0)  # the NaN column is never proposed
    np.testing.assert_array_equal(proposals.mask_id, 0)
    np.testing.assert_array_equal(
        proposals.points, points[proposals.pixels[:, 1], proposals.pixels[:, 0]]
    )


def test_propose_deterministic_and_merges_close_candidates():
    rng = np.random.default_rng(9)
    features, masks, points, _ = five_region_image(rng)
    a = kp.propose(features, masks, points, seed=11)
    b = kp.propose(features, masks, points, seed=11)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    twice = kp.propose(features, np.concatenate([masks, masks]), points, seed=11)
    assert len(twice.pixels) == 5  # the second mask's candidates duplicate the first's
    np.testing.assert_array_equal(twice.mask_id, 0)
    coarse = kp.propose(features, masks, points, merge_dist=0.5, seed=11)
    d = np.linalg.norm(coarse.points[:, None] - coarse.points[None], axis=-1)
    assert np.all(d[~np.eye(len(d), dtype=bool)] >= 0.5) and len(coarse.pixels) < 5


def test_propose_small_and_empty_masks():
    rng = np.random.default_rng(10)
    features, _, points, _ = five_region_image(rng)
    masks = np.zeros((2, 30, 50), dtype=bool)
    masks[1, 0, :3] = True  # three members: at most three clusters
    proposals = kp.propose(features, masks, points, k=5, merge_dist=0.0)
    assert 1 <= len(proposals.pixels) <= 3
    np.testing.assert_array_equal(proposals.mask_id, 1)
    empty = kp.propose(features, np.zeros((1, 30, 50), dtype=bool), points)
    assert empty.pixels.shape == (0, 2) and empty.points.shape == (0, 3)


# --------------------------------------------------------------------------------------------
# Marks and selectors


def test_draw_marks_renders_readable_digits():
    image = np.full((160, 160, 3), 90, dtype=np.uint8)
    marked = kp.draw_marks(image, np.array([[40, 40], [120, 100]]), labels=[7, 12])
    assert marked.dtype == np.uint8 and marked.shape == image.shape
    assert np.all(image == 90)  # the input is untouched
    black = np.all(marked == 0, axis=-1)
    glyph = np.array([[c == "1" for c in row] for row in selection._GLYPHS["7"]])
    np.testing.assert_array_equal(black[37:44, 38:43], glyph)  # scale 1: 7 x 5 at the centre
    assert np.all(marked[40, 40 - 7] == selection._MARK_RING)  # radius 7 at scale 1
    assert np.any(black[95:106, 110:130]) and not np.any(black[60:80, 60:80])


def test_draw_marks_default_labels_and_clipping():
    image = np.full((480, 640, 3), 90, dtype=np.uint8)
    marked = kp.draw_marks(image, np.array([[0, 0], [639.4, 479.6], [320, 240]]))
    assert np.any(marked[:5, :5] != 90) and np.any(marked[-5:, -5:] != 90)
    assert np.any(np.all(marked[220:260, 300:340] == selection._MARK_FILL, axis=-1))


def test_selectors():
    pixels = np.array([[1, 1], [2, 2], [3, 3], [4, 4]])
    scripted = kp.ScriptedSelector([2, 0, 3])
    assert isinstance(scripted, kp.Selector)
    assert scripted.select(None, "open the drawer", pixels, 2) == [2, 0]
    points = np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [0.5, 0, 0]])
    nearest = kp.NearestToHintSelector(np.array([0.9, 0, 0]), points)
    assert isinstance(nearest, kp.Selector)
    assert nearest.select(None, "", pixels, 2) == [1, 3]
    assert nearest.select(None, "", pixels, 10) == [1, 3, 0]
    with pytest.raises(ValueError, match="indices"):
        kp.ScriptedSelector([4]).select(None, "", pixels, 1)
    with pytest.raises(ValueError, match="candidates"):
        nearest.select(None, "", pixels[:2], 1)


# --------------------------------------------------------------------------------------------
# Dual-arm choice


def test_choose_arm_rule_and_hook():
    dist = {"left": 0.4, "right": 0.3}
    assert kp.choose_arm("pick", dist, {"left": "empty", "right": "empty"}) == "right"
    assert kp.choose_arm("pick", dist, {"left": "empty", "right": "cup"}) == "left"
    assert kp.choose_arm("pick", dist, {"left": "cup", "right": "sponge"}) == "right"
    seen = {}

    def classifier(instruction, distances, contents):
        seen.update(instruction=instruction, distances=distances, contents=contents)
        return "left"

    contents = {"left": "cup", "right": "empty"}
    assert kp.choose_arm("pour water", dist, contents, arm_selector=classifier) == "left"
    assert seen == {"instruction": "pour water", "distances": dist, "contents": contents}
    with pytest.raises(ValueError, match="arm_selector must return one of"):
        kp.choose_arm("pick", dist, contents, arm_selector=lambda *a: "middle")


# --------------------------------------------------------------------------------------------
# Errors

DEPTH = np.ones((4, 4))
PIX = np.zeros((2, 2))
ROT_SCALED = np.diag([1.01, 1, 1, 1])
LAST_ROW = np.eye(4)
LAST_ROW[3] = [0, 0, 1, 1]
REFLECT = np.diag([-1.0, 1, 1, 1])
CANDS = np.zeros((3, 3))
POINTS = np.zeros((5, 3))
FEATS = np.zeros((4, 4, 2))
MASKS = np.ones((1, 4, 4), dtype=bool)
P_IMG = np.zeros((4, 4, 3))

ERRORS = [
    (lambda: kp.backproject(PIX, DEPTH, np.zeros((3, 3)), np.eye(4)), "K must be"),
    (lambda: kp.backproject(PIX, DEPTH, np.eye(2), np.eye(4)), "K must be"),
    (lambda: kp.backproject(PIX, DEPTH, np.eye(3), ROT_SCALED), "T_world_cam must be a rigid"),
    (lambda: kp.backproject(PIX, DEPTH, np.eye(3), LAST_ROW), "T_world_cam must be a rigid"),
    (lambda: kp.backproject(PIX, DEPTH, np.eye(3), REFLECT), "T_world_cam must be a rigid"),
    (
        lambda: kp.backproject(np.zeros((3, 2, 2)), np.ones((2, 4, 4)), np.eye(3), np.eye(4)),
        "pixels must have shape",
    ),
    (lambda: kp.backproject(PIX, DEPTH, np.stack([np.eye(3)] * 3), np.eye(4)), "K must be"),
    (lambda: kp.backproject(np.zeros((2, 3)), DEPTH, np.eye(3), np.eye(4)), "pixels must be"),
    (lambda: kp.backproject(PIX, DEPTH, np.eye(3), np.eye(4), depth_trunc=-1), "depth_trunc"),
    (lambda: kp.vote(CANDS, POINTS, -0.1), r"^tau must be > 0, got -0.1$"),
    (lambda: kp.vote(CANDS, POINTS, 0.0), "tau must be"),
    (lambda: kp.vote(CANDS, POINTS, float("nan")), "tau must be"),
    (lambda: kp.vote(CANDS, POINTS, float("inf")), "tau must be"),
    (lambda: kp.vote(CANDS, POINTS, 0.1, chunk=0), "chunk must be an int >= 1, got 0"),
    (lambda: kp.vote(CANDS, np.full((5, 3), np.nan), 0.1), "points must be"),
    (lambda: kp.vote(np.zeros((3, 2)), POINTS, 0.1), "candidates must be"),
    (lambda: kp.target_keypoint([], 0.03), "views must be"),
    (
        lambda: kp.target_keypoint([kp.View(None, np.zeros((4, 4)), np.eye(3), np.eye(4), PIX)]),
        "no selected pixel with a valid depth",
    ),
    (lambda: kp.View(np.zeros((3, 3, 3), np.uint8), DEPTH, np.eye(3), np.eye(4), PIX), "rgb"),
    (lambda: kp.arm_keypoint_offset([1, 1], 0.0, np.eye(3), np.eye(4)), r"depth at pixel"),
    (lambda: kp.arm_keypoint_offset([1, 1], DEPTH * np.nan, np.eye(3), np.eye(4)), "depth at"),
    (lambda: kp.arm_keypoint_offset([1, 1], 1.0, np.eye(3), ROT_SCALED), "T_site_cam"),
    (lambda: kp.offset_to_world(np.eye(4), [np.nan, 0, 0]), "offset must be finite"),
    (lambda: kp.propose(FEATS, MASKS, P_IMG, k=0), "k must be an int >= 1, got 0"),
    (lambda: kp.propose(FEATS, np.ones((1, 3, 4), bool), P_IMG), "masks must be"),
    (lambda: kp.propose(FEATS, MASKS.astype(int), P_IMG), "masks must be"),
    (lambda: kp.propose(FEATS, MASKS, np.zeros((4, 5, 3))), "points must have shape"),
    (lambda: kp.propose(FEATS, MASKS, P_IMG, merge_dist=-1), "merge_dist"),
    (lambda: kp.draw_marks(np.zeros((4, 4, 3)), PIX), "image must be"),
    (lambda: kp.draw_marks(np.zeros((4, 4, 3), np.uint8), PIX, labels=["a", "1"]), "labels"),
    (lambda: kp.choose_arm("x", {}, {}), "distances must name"),
    (lambda: kp.choose_arm("x", {"l": 0.1}, {"r": "empty"}), "gripper_contents"),
    (lambda: kp.choose_arm("x", {"l": -1.0}, {"l": "empty"}), r"distances\['l'\]"),
]


@pytest.mark.parametrize("call,message", ERRORS)
def test_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()
