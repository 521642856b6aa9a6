"""Scene: distance field against scipy's exact KD-tree distances, file formats, RGB-D, crop,
validation at the host boundary."""

from __future__ import annotations

import dataclasses
import logging
import re

import jax
import numpy as np
import open3d as o3d
import pytest
import trimesh
from scipy.spatial import cKDTree

from motojax.scene import Scene, default_truncation


def _cloud(seed: int = 0, n: int = 3000) -> np.ndarray:
    """(n, 3) points on a table-like sheet, a wall and a scattered blob, all above the floor."""
    rng = np.random.default_rng(seed)
    k = n // 3
    sheet = np.c_[rng.uniform(-0.5, 0.5, (k, 2)), np.full(k, 0.75)]
    wall = np.c_[rng.uniform(-0.6, 0.6, k), np.full(k, 0.6), rng.uniform(0.1, 1.2, k)]
    blob = rng.normal((0.2, -0.2, 0.4), 0.08, (n - 2 * k, 3))
    return np.concatenate([sheet, wall, blob]).astype(np.float32)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene.from_points(_cloud(), voxel_size=0.04)


def _near_queries(scene: Scene, n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) random points inside the grid within the truncation of the cloud, and their
    exact distances."""
    rng = np.random.default_rng(seed)
    lo, hi = scene.grid_bounds
    q = rng.uniform(lo, hi, (20 * n, 3))
    d, _ = cKDTree(scene.points).query(q)
    keep = d <= scene.truncation
    return q[keep][:n], d[keep][:n]


@pytest.mark.parametrize("voxel", [0.02, 0.05])
def test_distance_matches_exact_kdtree_within_half_diagonal(voxel):
    s = Scene.from_points(_cloud(seed=2), voxel_size=voxel)
    q, exact = _near_queries(s, 4000)
    assert len(q) == 4000
    err = np.abs(np.asarray(s.distance(q)) - exact)
    assert err.max() <= voxel * np.sqrt(3) / 2 + 1e-5


def test_field_is_exact_at_every_voxel_centre(scene):
    """The far-voxel mask must skip only voxels that are truly beyond the truncation."""
    nx, ny, nz = scene.grid_shape
    ijk = np.stack(np.meshgrid(*map(np.arange, (nx, ny, nz)), indexing="ij"), -1).reshape(-1, 3)
    centres = scene.grid_bounds[0] + ijk * scene.voxel_size
    exact = np.minimum(cKDTree(scene.points).query(centres)[0], scene.truncation)
    values = np.asarray(scene.field.values).reshape(-1)
    np.testing.assert_allclose(values, exact, atol=2e-6)


def test_outside_the_grid_reads_far_and_is_far(scene):
    lo, hi = scene.grid_bounds
    rng = np.random.default_rng(3)
    q = rng.uniform(lo - 1.0, hi + 1.0, (5000, 3))
    outside = np.any((q < lo - 1e-4) | (q > hi + 1e-4), axis=1)
    q = q[outside]
    np.testing.assert_array_equal(np.asarray(scene.distance(q)), np.float32(scene.truncation))
    assert cKDTree(scene.points).query(q)[0].min() >= scene.truncation


def test_distance_batches_any_leading_shape_and_traces(scene):
    q, _ = _near_queries(scene, 24)
    flat = np.asarray(scene.distance(q))
    assert scene.distance(q.reshape(2, 3, 4, 3)).shape == (2, 3, 4)
    traced = jax.jit(lambda p: scene.distance(p))(q)
    np.testing.assert_allclose(np.asarray(traced), flat, rtol=0, atol=1e-6)


def test_attributes_defaults_and_immutability(scene):
    assert scene.points.dtype == np.float32 and scene.points.shape == (3000, 3)
    assert scene.truncation == default_truncation(0.04) == 0.25
    assert scene.grid_shape == scene.field.values.shape
    assert scene.nbytes == 4 * np.prod(scene.grid_shape)
    np.testing.assert_allclose(scene.bounds, [scene.points.min(0), scene.points.max(0)])
    assert np.all(scene.grid_bounds[0] <= scene.bounds[0] - scene.truncation + 1e-6)
    assert np.all(scene.grid_bounds[1] >= scene.bounds[1] + scene.truncation - 1e-6)
    assert re.fullmatch(r"Scene\(points=3000, .*MB\)", repr(scene))
    with pytest.raises(dataclasses.FrozenInstanceError):
        scene.voxel_size = 0.1
    with pytest.raises(ValueError, match="read-only"):
        scene.points[0, 0] = 1.0
    assert default_truncation(0.1) == pytest.approx(0.6)


def test_bounds_fix_the_region_and_drop_points_outside():
    pts = _cloud()
    box = np.array([[-0.3, -0.3, 0.0], [0.3, 0.3, 1.0]])
    s = Scene.from_points(pts, voxel_size=0.05, bounds=box)
    inside = np.all((pts >= box[0]) & (pts <= box[1]), axis=1)
    np.testing.assert_array_equal(s.points, pts[inside])
    np.testing.assert_allclose(s.bounds, box)


# -------------------------------------------------------------------- floor


def test_floor_points_are_split_off():
    pts = np.concatenate([_cloud(n=300), [[0.0, 0.0, 0.0], [1.0, 1.0, 0.029], [0.0, 1.0, -0.1]]])
    s = Scene.from_points(pts, voxel_size=0.05)
    assert len(s.points) == 300 and len(s.floor_points) == 3
    assert s.floor_points[:, 2].max() < 0.03 and s.points[:, 2].min() >= 0.03
    kept = Scene.from_points(pts, voxel_size=0.05, floor_height=None)
    assert len(kept.points) == 303 and kept.floor_points.shape == (0, 3)
    assert kept.floor_height is None


def test_all_floor_cloud_builds_an_empty_scene_that_reads_far(caplog):
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-1, 1, (500, 2)), rng.uniform(0, 0.02, 500)]
    with caplog.at_level(logging.WARNING, logger="motojax"):
        s = Scene.from_points(floor, voxel_size=0.05)
    assert "no points left" in caplog.text
    assert len(s.points) == 0 and len(s.floor_points) == 500
    q = rng.uniform(-2, 2, (100, 3))  # trilinear weights of a constant round at 1e-7
    np.testing.assert_allclose(np.asarray(s.distance(q)), s.truncation, atol=1e-6)


# -------------------------------------------------------------------- validation


def test_partly_non_finite_cloud_is_cleaned_and_counted(caplog):
    pts = _cloud(n=300).astype(np.float64)
    pts[[3, 50, 77], [0, 2, 1]] = [np.nan, np.inf, -np.inf]
    with caplog.at_level(logging.WARNING, logger="motojax"):
        s = Scene.from_points(pts, voxel_size=0.05)
    assert "dropped 3 of 300 rows" in caplog.text
    assert len(s.points) == 297 and np.isfinite(s.points).all()


_GOOD = np.zeros((4, 3)) + [[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"points": np.zeros((5, 2))}, r"points must have shape \(N, 3\), got \(5, 2\)"),
        ({"points": np.zeros(6)}, r"points must have shape \(N, 3\), got \(6,\)"),
        ({"points": np.zeros((0, 3))}, r"points is empty"),
        ({"points": np.full((4, 3), np.nan)}, r"points has no finite row: all 4 rows"),
        ({"points": [["a", "b", "c"]]}, r"points must be an \(N, 3\) array"),
        ({"voxel_size": 0.0}, r"voxel_size must be > 0, got 0.0"),
        ({"voxel_size": -0.02}, r"voxel_size must be > 0, got -0.02"),
        ({"voxel_size": float("nan")}, r"voxel_size must be finite, got nan"),
        ({"voxel_size": "big"}, r"voxel_size must be a number, got 'big'"),
        ({"truncation": 0.0}, r"truncation must be > 0, got 0.0"),
        ({"floor_height": float("inf")}, r"floor_height must be finite, got inf"),
        ({"max_voxels": 0}, r"max_voxels must be an int >= 1, got 0"),
        ({"max_voxels": 1.5}, r"max_voxels must be an int >= 1, got 1.5"),
        ({"bounds": np.zeros((3, 2))}, r"bounds must have shape \(2, 3\).*got shape \(3, 2\)"),
        ({"bounds": [[0, 0, 0], [1, 1, np.nan]]}, r"bounds must be finite, got .*nan"),
        ({"bounds": [[0, 0, 2], [1, 1, 1]]}, r"bounds must have min <= max.*2\.0"),
        ({"crop": 3.0}, r"crop must be \(center, radius\), got 3.0"),
        ({"crop": ((0, 0, 0, 0), 1.0)}, r"crop center must be finite with shape"),
        ({"crop": ((0, 0), -1.0)}, r"crop radius must be > 0, got -1.0"),
    ],
)
def test_from_points_rejects_bad_input_naming_argument_and_value(kwargs, message):
    args = {"points": _GOOD, "voxel_size": 0.05, **kwargs}
    with pytest.raises(ValueError, match=message):
        Scene.from_points(**args)


def test_distance_rejects_wrong_shape(scene):
    with pytest.raises(ValueError, match=r"p_world must have shape \(\.\.\., 3\), got \(4, 2\)"):
        scene.distance(np.zeros((4, 2)))


def test_too_many_voxels_names_memory_and_a_voxel_size_that_fits():
    pts = _cloud()
    with pytest.raises(ValueError) as info:
        Scene.from_points(pts, voxel_size=0.01, max_voxels=100_000)
    msg = str(info.value)
    assert "max_voxels=100,000" in msg and re.search(r"\d+\.\d (MB|GB)", msg)
    assert "crop=(center, radius)" in msg and "Scene.crop" in msg
    fit = float(re.search(r"voxel_size>=([0-9.]+)", msg).group(1))
    s = Scene.from_points(pts, voxel_size=fit, max_voxels=100_000)
    assert np.prod(s.grid_shape) <= 100_000


# -------------------------------------------------------------------- crop


def test_crop_keeps_points_within_horizontal_radius_and_rebuilds():
    pts = np.concatenate([_cloud(), [[0.1, 0.1, 0.01], [2.0, 2.0, 0.01]]])
    s = Scene.from_points(pts, voxel_size=0.05, truncation=0.3)
    c = s.crop((0.1, 0.0, 5.0), 0.4)  # the centre's z is ignored: the crop is horizontal
    keep = np.hypot(s.points[:, 0] - 0.1, s.points[:, 1]) <= 0.4
    np.testing.assert_array_equal(c.points, s.points[keep])
    assert len(c.floor_points) == 1
    assert (c.voxel_size, c.truncation, c.floor_height) == (0.05, 0.3, 0.03)
    assert np.prod(c.grid_shape) < np.prod(s.grid_shape)
    q, exact = _near_queries(c, 500)
    assert np.abs(np.asarray(c.distance(q)) - exact).max() <= 0.05 * np.sqrt(3) / 2 + 1e-5
    early = Scene.from_points(pts, voxel_size=0.05, truncation=0.3, crop=((0.1, 0.0), 0.4))
    np.testing.assert_array_equal(early.points, c.points)
    assert early.grid_shape == c.grid_shape


def test_crop_to_nothing_gives_an_empty_scene():
    s = Scene.from_points(_cloud(n=300), voxel_size=0.05).crop((10.0, 10.0), 0.5)
    assert len(s.points) == 0
    assert float(s.distance(np.array([10.0, 10.0, 0.5]))) == pytest.approx(s.truncation)


# -------------------------------------------------------------------- files


def _o3d_cloud(pts: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))


def _write_points(path, pts: np.ndarray) -> None:
    ext = path.suffix
    if ext in (".ply", ".pcd"):
        assert o3d.io.write_point_cloud(str(path), _o3d_cloud(pts))
    elif ext == ".xyz":  # extra columns (normals, colour) must be ignored
        np.savetxt(path, np.c_[pts, np.ones((len(pts), 3))], fmt="%.9g")
    else:
        np.save(path, pts)


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".xyz", ".npy"])
def test_point_files_round_trip(tmp_path, ext):
    pts = _cloud(n=600)
    path = tmp_path / f"cloud{ext}"
    _write_points(path, pts)
    s = Scene.from_file(path, voxel_size=0.05)
    ref = Scene.from_points(pts, voxel_size=0.05)
    order = lambda p: p[np.lexsort(p.T)]  # noqa: E731
    np.testing.assert_allclose(order(s.points), order(ref.points), atol=1e-6)
    np.testing.assert_allclose(np.asarray(s.field.values), np.asarray(ref.field.values), atol=1e-5)


def _box_mesh() -> trimesh.Trimesh:
    return trimesh.creation.box(
        extents=(0.6, 0.4, 0.3), transform=trimesh.transformations.translation_matrix((0, 0, 0.5))
    )


def _distance_to_box_surface(p: np.ndarray) -> np.ndarray:
    """Exact distance of points on or inside the box of ``_box_mesh`` to its surface."""
    half = np.array([0.3, 0.2, 0.15])
    return np.min(half - np.abs(p - (0, 0, 0.5)), axis=1)


@pytest.mark.parametrize("ext", [".obj", ".stl", ".glb", ".gltf", ".ply"])
def test_mesh_files_are_surface_sampled(tmp_path, ext):
    path = tmp_path / f"box{ext}"
    mesh = _box_mesh()
    if ext == ".ply":  # a mesh PLY goes through open3d
        o3d_mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces)
        )
        assert o3d.io.write_triangle_mesh(str(path), o3d_mesh)
    else:
        mesh.export(path)
    s = Scene.from_file(path, voxel_size=0.02)
    expected = max(10_000, 4 * mesh.area / 0.02**2)  # about 4 points per voxel face
    assert abs(len(s.points) - expected) <= 1
    assert np.abs(_distance_to_box_surface(s.points)).max() < 1e-5
    np.testing.assert_array_equal(Scene.from_file(path, voxel_size=0.02).points, s.points)


def test_from_file_passes_options_through(tmp_path):
    path = tmp_path / "cloud.npy"
    np.save(path, _cloud(n=300))
    s = Scene.from_file(str(path), voxel_size=0.05, truncation=0.2, crop=((0, 0), 0.3))
    assert s.truncation == 0.2 and np.hypot(*s.points[:, :2].T).max() <= 0.3


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("missing.ply", None, r"missing\.ply: no such file"),
        ("cloud.las", b"x", r"cloud\.las: unknown extension '\.las'"),
        ("empty.xyz", b"", r"empty\.xyz: empty or unreadable"),
        ("bad.xyz", b"1 2\n3 4\n", r"bad\.xyz: could not read"),
        ("bad.ply", b"garbage\n", r"bad\.ply: not a PLY file"),
        ("empty.ply", b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n", r"empty\.ply"),
        ("bad.pcd", b"garbage\n", r"bad\.pcd: empty or unreadable"),
        ("bad.npy", b"garbage", r"bad\.npy: could not read"),
        ("bad.obj", b"garbage\n", r"bad\.obj: could not read \(mesh has no triangles\)"),
        ("bad.glb", b"garbage", r"bad\.glb: could not read"),
    ],
)
def test_from_file_errors_name_the_path(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        Scene.from_file(path, voxel_size=0.05)


def test_npy_of_wrong_shape_names_the_path(tmp_path):
    path = tmp_path / "flat.npy"
    np.save(path, np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"flat\.npy: expected \(N, 3\) points, got shape"):
        Scene.from_file(path)


# -------------------------------------------------------------------- RGB-D


def _look_at(eye, target) -> np.ndarray:
    """(4, 4) T_world_camera for an OpenCV camera at ``eye`` looking at ``target``, world z up
    appearing as image up (camera -y)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def _numpy_back_projection(depth_m, K, T, trunc, stride):
    v, u = np.mgrid[0 : depth_m.shape[0] : stride, 0 : depth_m.shape[1] : stride]
    z = depth_m[::stride, ::stride]
    ok = np.isfinite(z) & (z > 0) & (z <= trunc)
    u, v, z = u[ok], v[ok], z[ok]
    p_cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    return p_cam @ T[:3, :3].T + T[:3, 3]


def test_from_rgbd_matches_numpy_back_projection():
    rng = np.random.default_rng(0)
    h, w = 24, 32
    K = np.array([[30.0, 0, 15.5], [0, 28.0, 11.5], [0, 0, 1]])
    T = np.stack([_look_at((0, -2.0, 1.0), (0, 0, 0.8)), _look_at((1.5, 0, 1.2), (0, 0, 0.6))])
    depth_mm = rng.integers(500, 3500, (2, h, w)).astype(np.uint16)
    depth_mm[0, 0, :5] = 0  # invalid pixels
    depth_mm[1, 4, 4] = 3000  # exactly depth_trunc: kept
    s = Scene.from_rgbd(
        depth_mm,
        K,
        T,
        depth_scale=1000.0,
        depth_trunc=3.0,
        stride=2,
        voxel_size=0.05,
        floor_height=None,
    )
    ref = np.concatenate(
        [_numpy_back_projection(depth_mm[i] / 1000.0, K, T[i], 3.0, 2) for i in range(2)]
    )
    assert len(s.points) == len(ref)
    d, _ = cKDTree(ref).query(s.points)
    assert d.max() < 1e-5


def test_from_rgbd_frame_convention_and_invalid_float_depths():
    """OpenCV frame: the principal point at depth d is d along the camera's z (forward); the
    top image row is above it in the world when the camera looks horizontally."""
    h, w = 9, 11
    K = np.array([[20.0, 0, 5.0], [0, 20.0, 4.0], [0, 0, 1]])
    T = _look_at(np.array([0.0, -2.0, 1.0]), (0.0, 0.0, 1.0))  # looking along world +y
    depth = np.full((h, w), 2.0, np.float32)
    depth[0, 0], depth[0, 1], depth[0, 2] = np.nan, np.inf, -1.0
    s = Scene.from_rgbd(depth, K, T, voxel_size=0.05, floor_height=None)
    assert len(s.points) == h * w - 3
    centre = s.points[np.argmin(np.abs(s.points[:, 0]) + np.abs(s.points[:, 2] - 1.0))]
    np.testing.assert_allclose(centre, (0.0, 0.0, 1.0), atol=1e-6)
    np.testing.assert_allclose(s.points[:, 1], 0.0, atol=1e-6)  # the plane y = 0
    assert s.points[:, 2].max() == pytest.approx(1.0 + 4 * 2.0 / 20.0, abs=1e-6)  # top row
    assert s.points[:, 0].max() == pytest.approx(5 * 2.0 / 20.0, abs=1e-6)  # image right = +x


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"depths": np.ones(5)}, r"depths must have shape \(V, H, W\) or \(H, W\), got \(5,\)"),
        ({"depths": np.zeros((1, 4, 5))}, r"depths: no valid pixel"),
        ({"intrinsics": np.eye(2)}, r"intrinsics must have shape \(3, 3\) or \(1, 3, 3\)"),
        ({"intrinsics": np.diag([10.0, -1.0, 1.0])}, r"intrinsics\[0\] must be"),
        ({"camera_poses": np.eye(3)}, r"camera_poses must have shape \(1, 4, 4\), got \(3, 3\)"),
        ({"camera_poses": np.ones((4, 4))}, r"camera_poses\[0\] must be a finite rigid"),
        ({"depth_scale": 0}, r"depth_scale must be > 0, got 0"),
        ({"depth_trunc": -1.0}, r"depth_trunc must be > 0, got -1.0"),
        ({"stride": 0}, r"stride must be an int >= 1, got 0"),
    ],
)
def test_from_rgbd_rejects_bad_input(kwargs, message):
    K = np.array([[10.0, 0, 2.0], [0, 10.0, 2.0], [0, 0, 1]])
    args = {"depths": np.ones((1, 4, 5)), "intrinsics": K, "camera_poses": np.eye(4), **kwargs}
    with pytest.raises(ValueError, match=message):
        Scene.from_rgbd(**args, voxel_size=0.05)


def test_ply_reads_without_open3d_and_pcd_says_how_to_get_it(tmp_path):
    """A process where `import open3d` fails still reads a PLY cloud; a PCD names the extra."""
    import subprocess
    import sys

    import trimesh

    cloud = np.random.default_rng(0).uniform(0, 1, (300, 3))
    trimesh.PointCloud(cloud).export(tmp_path / "c.ply")
    (tmp_path / "c.pcd").write_text("# not read\n")
    code = (
        "import sys; sys.modules['open3d'] = None\n"
        "import motojax as mj\n"
        f"s = mj.Scene.from_file({str(tmp_path / 'c.ply')!r}, voxel_size=0.05, floor_height=None)\n"
        "print(len(s.points))\n"
        "try:\n"
        f"    mj.Scene.from_file({str(tmp_path / 'c.pcd')!r}, voxel_size=0.05)\n"
        "except Exception as err:\n"
        "    print(err)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "300"
    assert "pip install 'motojax[io]'" in lines[-1]
