"""Real robot models: URDF through MuJoCo's own import, mesh geoms, and a model as published
(holonomic base joints with other names, unlimited hinges, a coupled gripper, a keyframe)."""

import os

import jax
import mujoco
import numpy as np
import pytest
import trimesh
from conftest import random_q

import motojax as mj

ASSET = os.path.join(os.path.dirname(__file__), "assets", "holonomic_arm.xml")
ARM = [f"arm_j{i}" for i in range(1, 8)]
MARGIN = (0.2, 0.8)  # given, so loading compiles no workspace sampling
TOOL = (0.0, 0.01, 0.12)

URDF = """<robot name="urdf_arm">{extension}
  <link name="base_link">
    <visual><geometry><mesh filename="missing_visual.dae"/></geometry></visual>
    <collision><origin xyz="0 0 0.15"/><geometry><box size="0.5 0.4 0.2"/></geometry></collision>
  </link>
  <link name="upper">
    <collision><origin xyz="0 0 0.15"/><geometry><cylinder radius="0.04" length="0.3"/></geometry>
    </collision>
    <collision><geometry><mesh filename="{mesh}" scale="1 1 1"/></geometry></collision>
  </link>
  <link name="lower"><collision><geometry><sphere radius="0.05"/></geometry></collision></link>
  <link name="slider"><collision><geometry><box size="0.05 0.05 0.2"/></geometry></collision></link>
  <link name="tool0"/>
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/><child link="upper"/><origin xyz="0.1 0 0.3" rpy="0 0.3 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="upper"/><child link="lower"/><origin xyz="0 0 0.3" rpy="0.1 0 0"/>
    <axis xyz="0 0.6 0.8"/>
  </joint>
  <joint name="extend" type="prismatic">
    <parent link="lower"/><child link="slider"/><origin xyz="0.05 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.3" effort="1" velocity="1"/>
  </joint>
  <joint name="flange" type="fixed">
    <parent link="slider"/><child link="tool0"/><origin xyz="0 0 0.1" rpy="0 1.5708 0"/>
  </joint>
</robot>
"""


def write_urdf(folder, mesh="meshes/part.stl", extension=""):
    (folder / "meshes").mkdir(exist_ok=True)
    part = trimesh.creation.icosphere(subdivisions=1, radius=0.03)
    part.apply_translation([0.0, 0.05, 0.1])
    part.export(folder / "meshes" / "part.stl")
    path = folder / "arm.urdf"
    path.write_text(URDF.format(mesh=mesh, extension=extension))
    return path


@pytest.fixture(scope="module")
def urdf_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("urdf")
    write_urdf(folder)
    return folder


@pytest.fixture(scope="module")
def urdf_robot(urdf_dir):
    return mj.Robot.from_urdf(urdf_dir / "arm.urdf", [("tool0", TOOL)], margin=MARGIN)


def mujoco_urdf_keypoints(folder, q):
    """MuJoCo's own URDF import (fixed base, links kept) + mj_kinematics, then the planar base
    (x, y, yaw) of ``q`` (n, 6) applied about the root's origin: (n, 3)."""
    ref = folder / "ref.urdf"
    keep = '<mujoco><compiler fusestatic="false"/></mujoco>'
    ref.write_text(URDF.format(mesh="meshes/part.stl", extension=keep))
    m = mujoco.MjModel.from_xml_path(str(ref))
    d = mujoco.MjData(m)
    out = []
    for qi in q.astype(np.float64):
        for name, value in zip(("shoulder", "elbow", "extend"), qi[3:], strict=True):
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = value
        mujoco.mj_kinematics(m, d)
        body = m.body("tool0").id
        p = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.array(TOOL)
        c, s = np.cos(qi[2]), np.sin(qi[2])
        out.append(np.array([c * p[0] - s * p[1] + qi[0], s * p[0] + c * p[1] + qi[1], p[2]]))
    return np.array(out)


def test_urdf_keypoints_match_mujoco_import(urdf_robot, urdf_dir):
    r = urdf_robot
    assert r.joint_names == ("base_x", "base_y", "base_yaw", "shoulder", "elbow", "extend")
    assert r.keypoint_sites == ("tool0_keypoint",) and r.arm_names == ("tool0",)
    assert r.lower[4] == pytest.approx(-np.pi) and r.upper[5] == pytest.approx(0.3)
    q = random_q(r, 32, seed=5)
    got = np.asarray(jax.jit(r.keypoints)(q))[:, 0]
    np.testing.assert_allclose(got, mujoco_urdf_keypoints(urdf_dir, q), atol=1e-5)


def _distance_to_triangles(p, tri):
    """(n,) distance from points p (n, 3) to the nearest triangle (f, 3, 3) whose plane they
    project into (brute force: small meshes)."""
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normal = np.cross(e1, e2)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    rel = p[:, None] - a[None]  # (n, f, 3)
    height = np.einsum("nfi,fi->nf", rel, normal)
    flat = rel - height[..., None] * normal
    gram = np.stack([np.einsum("fi,fi->f", x, y) for x in (e1, e2) for y in (e1, e2)], -1)
    rhs = np.stack([np.einsum("nfi,fi->nf", flat, e) for e in (e1, e2)], -1)
    uv = np.linalg.solve(gram.reshape(-1, 2, 2)[None], rhs[..., None])[..., 0]
    inside = (uv >= -1e-6).all(-1) & (uv.sum(-1) <= 1 + 1e-6)
    return np.where(inside, np.abs(height), np.inf).min(axis=1)


def test_urdf_mesh_geom_gets_surface_points(urdf_robot):
    r, m = urdf_robot, urdf_robot.model
    kinds = m.geom_type[r.collision_geoms]
    (mesh,) = r.collision_geoms[kinds == int(mujoco.mjtGeom.mjGEOM_MESH)]
    assert len(r.collision_geoms) == 5  # the visual mesh is dropped
    mid = m.geom_dataid[mesh]
    vert = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    face = m.mesh_face[m.mesh_faceadr[mid] : m.mesh_faceadr[mid] + m.mesh_facenum[mid]]
    surface = trimesh.Trimesh(vert, face)
    assert surface.area == pytest.approx(trimesh.creation.icosphere(1, 0.03).area, rel=1e-4)
    geo = r.verdict_geometry(0.02)
    for geom, local in ((r.query_geom, r.query_local), (r.check_geom, r.check_local),
                        (geo.geom, geo.local)):  # fmt: skip
        pts = local[geom == mesh]
        assert len(pts) >= 1
        assert _distance_to_triangles(pts, surface.triangles).max() < 1e-5
    assert np.all(geo.radii[geo.geom == mesh] == 0)


def test_package_paths_resolve_against_package_dirs(tmp_path):
    pkg = tmp_path / "share" / "my_robot"
    pkg.mkdir(parents=True)
    path = write_urdf(pkg, mesh="package://my_robot/meshes/part.stl")
    r = mj.Robot.from_urdf(
        path, [("tool0", TOOL)], package_dirs=[tmp_path / "share"], margin=MARGIN
    )
    assert r.num_arms == 1
    with pytest.raises(
        ValueError, match=r"'package://my_robot/meshes/part.stl' needs package_dirs"
    ):
        mj.Robot.from_urdf(path, [("tool0", TOOL)], margin=MARGIN)
    with pytest.raises(ValueError, match=r"'package://my_robot/meshes/part.stl' not found under"):
        mj.Robot.from_urdf(path, [("tool0", TOOL)], package_dirs=[tmp_path], margin=MARGIN)


@pytest.mark.parametrize(
    "mesh, keypoints, match",
    [
        ("meshes/nope.stl", [("tool0", TOOL)], r"mesh file not found: '.*meshes/nope.stl'"),
        ("meshes/part.stl", [("wrist", TOOL)], r"keypoint_links\[0\]: link 'wrist' not found"),
        ("meshes/part.stl", [("tool0", (0, 0))], r"keypoint_links\[0\] must be"),
        ("meshes/part.stl", [], "keypoint_links must name"),
    ],
)
def test_bad_urdf(tmp_path, mesh, keypoints, match):
    path = write_urdf(tmp_path, mesh=mesh)
    with pytest.raises(ValueError, match=match):
        mj.Robot.from_urdf(path, keypoints, margin=MARGIN)


def test_missing_urdf_file(tmp_path):
    with pytest.raises(ValueError, match="urdf: no such file"):
        mj.Robot.from_urdf(tmp_path / "none.urdf", [("tool0", TOOL)])


MESH_MJCF = """
<mujoco>
  <compiler angle="radian"/>
  <asset><mesh name="part" file="{file}"/></asset>
  <worldbody>
    <body name="base"><freejoint/><geom type="box" size="0.2 0.2 0.1"/>
      <body name="link" pos="0 0 0.1"><joint name="j" axis="0 1 0" range="-1 1"/>
        <geom type="mesh" mesh="part"/><site name="tip" pos="0 0 0.2"/>
      </body>
    </body>
  </worldbody>
  <keyframe><key name="home" qpos="0 0 0 1 0 0 0 0.5"/></keyframe>
</mujoco>
"""


@pytest.mark.parametrize("fmt", ["ascii.stl", "obj", "ply"])
def test_mjcf_mesh_files_any_format(tmp_path, fmt):
    path = tmp_path / f"part.{fmt}"
    part = trimesh.creation.box(extents=[0.04, 0.04, 0.2])
    if fmt == "ascii.stl":
        path.write_text(trimesh.exchange.stl.export_stl_ascii(part))
    else:
        part.export(path)
    xml = tmp_path / "robot.xml"
    xml.write_text(MESH_MJCF.format(file=path.name))
    r = mj.Robot.from_mjcf(xml, keypoint_sites=["tip"], margin=MARGIN)
    mesh_geom = r.collision_geoms[-1]
    assert r.model.geom_type[mesh_geom] == int(mujoco.mjtGeom.mjGEOM_MESH)
    local = r.check_local[r.check_geom == mesh_geom]
    assert np.abs(local).max(axis=0) == pytest.approx([0.02, 0.02, 0.1], abs=1e-4)
    np.testing.assert_allclose(r.home(), [0, 0, 0, 0.5])  # the keyframe, freejoint replaced


def test_mjcf_missing_mesh_names_the_file(tmp_path):
    xml = tmp_path / "robot.xml"
    xml.write_text(MESH_MJCF.format(file="gone.stl"))
    with pytest.raises(ValueError, match=r"mesh 'part': no such file '.*gone.stl'"):
        mj.Robot.from_mjcf(xml, keypoint_sites=["tip"], margin=MARGIN)


# ---------------------------------------------------------------------- a model as published


@pytest.fixture(scope="module")
def holonomic():
    return mj.Robot.from_mjcf(
        ASSET, base_joints=("joint_x", "joint_y", "joint_th"), arm_joints=ARM,
        keypoint_sites=["grasp"],
    )  # fmt: skip


def test_holonomic_arm_layout_and_home(holonomic):
    r = holonomic
    assert r.joint_names == ("joint_x", "joint_y", "joint_th", *ARM) and r.dof == 10
    np.testing.assert_allclose(r.lower[:3], [-50, -50, -np.pi], rtol=1e-6)
    assert r.lower[3] == pytest.approx(-np.pi) and r.upper[5] == pytest.approx(np.pi)  # no range
    assert r.upper[6] == pytest.approx(0.2)  # arm_j4's own range
    np.testing.assert_allclose(r.home(), [0, 0, 0, 0, 0.6, 0, -1.6, 0, 1.0, 0], atol=1e-7)
    fingers = [r.model.jnt_qposadr[r.model.joint(f).id] for f in ("finger_left", "finger_right")]
    np.testing.assert_allclose(r.qpos0[fingers], [0.03, 0.03])  # held at the keyframe
    np.testing.assert_allclose(np.asarray(r.qpos(r.home()))[fingers], [0.03, 0.03], rtol=1e-6)
    assert 0 < r.r_min < r.r_max and {"base", "link3", "finger_right"} <= set(r.geom_names)
    assert "bumper_visual" not in r.geom_names and "floor" not in r.geom_names


def test_holonomic_arm_matches_mujoco_c(holonomic):
    r = holonomic
    q = random_q(r, 32, seed=9)
    kin = jax.jit(r.kinematics)(q)
    m, d = r.model, mujoco.MjData(r.model)
    for i, qpos in enumerate(np.asarray(r.qpos(q), np.float64)):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(np.asarray(kin.keypoints[i]), d.site_xpos[r.site_ids], atol=1e-5)
        np.testing.assert_allclose(np.asarray(kin.base[i]), d.xpos[r.base_body], atol=1e-5)
        rot = d.geom_xmat[r.query_geom].reshape(-1, 3, 3)
        pts = d.geom_xpos[r.query_geom] + np.einsum("nij,nj->ni", rot, r.query_local)
        np.testing.assert_allclose(np.asarray(kin.points[i]), pts, atol=1e-5)


def test_base_joints_must_be_slide_slide_hinge():
    with pytest.raises(ValueError, match=r"base_joints \['joint_th', 'joint_y', 'joint_x'\] must"):
        mj.Robot.from_mjcf(
            ASSET, base_joints=("joint_th", "joint_y", "joint_x"), arm_joints=ARM,
            keypoint_sites=["grasp"], margin=MARGIN,
        )  # fmt: skip
