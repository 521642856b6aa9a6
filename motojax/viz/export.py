"""Scene export as GLB (trimesh): the point cloud, the robot's geoms at the answer."""

from __future__ import annotations

import logging
import os
from typing import Any

import matplotlib
import mujoco
import numpy as np
import trimesh

from motojax.robot import Robot
from motojax.viz._common import _GEOM, _scene_points, robot_pose

log = logging.getLogger("motojax")


def export_glb(
    robot: Robot,
    scene_or_mesh: Any,
    q: Any,
    path: str | os.PathLike,
    *,
    target: Any = None,
) -> trimesh.Scene:
    """Write the scene and the robot at ``q`` (dof,) to a binary glTF (``.glb``) file.

    ``scene_or_mesh``: a ProceduralScene (its mesh is used), a trimesh Trimesh or Scene, a
    motojax Scene or (N, 3) points (a point cloud coloured by height), or None (robot only).
    The robot is drawn as its collision geoms (boxes, spheres, capsules, cylinders, ellipsoids,
    meshes) placed by MuJoCo C ``mj_kinematics``. ``target`` (3,) adds a small red sphere.
    Returns the trimesh Scene that was written.
    """
    out = trimesh.Scene()
    _add_scene(out, scene_or_mesh)
    pose = robot_pose(robot, q)
    for g in robot.collision_geoms:
        mesh = _geom_mesh(robot.model, int(g))
        if mesh is None:
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = pose.geom_xmat[g], pose.geom_xpos[g]
        mesh.apply_transform(T)
        name = robot.model.geom(int(g)).name or f"geom{g}"
        out.add_geometry(mesh, geom_name=f"robot_{name}", node_name=f"robot_{name}")
    if target is not None:
        ball = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
        ball.apply_translation(np.asarray(target, dtype=np.float64))
        ball.visual.face_colors = (230, 30, 30, 255)
        out.add_geometry(ball, geom_name="target", node_name="target")
    out.export(os.fspath(path), file_type="glb")
    log.info("wrote %s", os.fspath(path))
    return out


def _add_scene(out: trimesh.Scene, scene_or_mesh: Any) -> None:
    obj = getattr(scene_or_mesh, "mesh", scene_or_mesh)  # a ProceduralScene carries its mesh
    if obj is None:
        return
    if isinstance(obj, trimesh.Scene):
        for name, geom in obj.geometry.items():
            out.add_geometry(geom, geom_name=f"scene_{name}")
    elif isinstance(obj, trimesh.Trimesh | trimesh.PointCloud):
        out.add_geometry(obj, geom_name="scene", node_name="scene")
    else:
        pts = _scene_points(obj)
        out.add_geometry(
            trimesh.PointCloud(pts, colors=_height_colours(pts[:, 2])),
            geom_name="scene_points",
            node_name="scene_points",
        )


def _height_colours(z: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 RGBA viridis colours of heights ``z`` (N,)."""
    span = max(float(np.ptp(z)), 1e-9) if len(z) else 1.0
    rgba = matplotlib.colormaps["viridis"]((z - (z.min() if len(z) else 0.0)) / span)
    return (rgba * 255).astype(np.uint8)


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """A trimesh of geom ``g`` in its own frame, coloured with its rgba; None for planes etc."""
    kind, size = int(model.geom_type[g]), model.geom_size[g]
    if kind == _GEOM["box"]:
        mesh = trimesh.creation.box(extents=2.0 * size)
    elif kind == _GEOM["sphere"]:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == _GEOM["ellipsoid"]:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size)
    elif kind == _GEOM["capsule"]:
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0])
    elif kind == _GEOM["cylinder"]:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1])
    elif kind == _GEOM["mesh"]:
        mesh = _model_mesh(model, int(model.geom_dataid[g]))
    else:
        log.debug("export_glb: geom %d of type %d is not drawn", g, kind)
        return None
    mesh.visual.face_colors = np.clip(model.geom_rgba[g] * 255, 0, 255).astype(np.uint8)
    return mesh


def _model_mesh(model: mujoco.MjModel, mesh_id: int) -> trimesh.Trimesh:
    """A MuJoCo mesh asset (vertices already in the geom frame after compilation)."""
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf])
