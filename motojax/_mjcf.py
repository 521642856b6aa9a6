"""Reading robot models into MuJoCo: MJCF specs, meshes, planar base joints, joint bounds and
keyframes, and the static kinematic tree the lean forward kinematics runs on."""

from __future__ import annotations

import copy
import logging
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from motojax.kernels import fk

if TYPE_CHECKING:  # imported where used: MJX (with trimesh) takes ~0.6 s to import
    pass

log = logging.getLogger("motojax")


_BASE_TYPES = (
    mujoco.mjtJoint.mjJNT_SLIDE,
    mujoco.mjtJoint.mjJNT_SLIDE,
    mujoco.mjtJoint.mjJNT_HINGE,
)


_BASE_REACH = 50.0  # m: the bound of base x/y joints without a range, as the built-ins have


def _load_spec(mjcf: str | os.PathLike) -> mujoco.MjSpec:
    text = str(mjcf)
    try:
        if isinstance(mjcf, str) and text.lstrip().startswith("<"):
            return mujoco.MjSpec.from_string(text)
        if not os.path.isfile(text):
            raise ValueError(f"mjcf: no such file {text!r}")
        return mujoco.MjSpec.from_file(text)
    except ValueError as err:
        if str(err).startswith("mjcf:"):
            raise
        raise ValueError(f"mjcf: MuJoCo could not parse the model: {err}") from err


def _compile(spec: mujoco.MjSpec) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as err:
        raise ValueError(f"mjcf: MuJoCo could not compile the model: {err}") from err


def _model_dir(mjcf: str | os.PathLike) -> str:
    """The folder relative asset paths start from: the model file's, or the working one."""
    text = str(mjcf)
    if isinstance(mjcf, str) and text.lstrip().startswith("<"):
        return os.getcwd()
    return os.path.dirname(os.path.abspath(text))


def _load_meshes(spec: mujoco.MjSpec, model_dir: str) -> None:
    """Check every mesh file exists; hand formats MuJoCo cannot read to it through trimesh."""
    mesh_dir = os.path.join(model_dir, spec.meshdir)
    for mesh in spec.meshes:
        if not mesh.file:
            continue
        path = mesh.file if os.path.isabs(mesh.file) else os.path.join(mesh_dir, mesh.file)
        if not os.path.isfile(path):
            raise ValueError(f"mesh {mesh.name!r}: no such file {path!r}")
        if not _mujoco_reads(path):
            _mesh_from_trimesh(mesh, path)


def _mujoco_reads(path: str) -> bool:
    """Whether MuJoCo's own decoders read ``path``: OBJ, MSH and binary (not ASCII) STL."""
    ext = os.path.splitext(path)[1].lower()
    if ext in (".obj", ".msh"):
        return True
    if ext != ".stl":
        return False
    with open(path, "rb") as f:
        head = f.read(84)
    count = int.from_bytes(head[80:84], "little") if len(head) == 84 else -1
    return os.path.getsize(path) == 84 + 50 * count


def _mesh_from_trimesh(mesh: mujoco.MjsMesh, path: str) -> None:
    import trimesh

    try:
        tm = trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many types for unreadable files
        raise ValueError(f"mesh {mesh.name!r}: could not read {path!r}: {err}") from err
    if len(tm.faces) == 0:
        raise ValueError(f"mesh {mesh.name!r}: {path!r} has no triangles")
    mesh.file = ""
    mesh.uservert = np.asarray(tm.vertices, dtype=float).ravel().tolist()
    mesh.userface = np.asarray(tm.faces, dtype=int).ravel().tolist()


def _ensure_base_joints(
    spec: mujoco.MjSpec, names: Sequence[str], fixed_root: bool = False
) -> None:
    """Leave named base joints alone, or give the root body planar x/y/yaw joints in place of
    its freejoint (or, with ``fixed_root``, of no joint at all)."""
    existing = {j.name for j in spec.joints}
    if all(n in existing for n in names):
        return
    roots = list(spec.worldbody.bodies)
    free = [j for b in roots for j in b.joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if free:
        body = free[0].parent
        _drop_from_keys(spec, free[0])
        spec.delete(free[0])
    elif fixed_root and len(roots) == 1 and not list(roots[0].joints):
        body = roots[0]
        _drop_from_keys(spec, None)
    else:
        raise ValueError(
            f"base joints not found: looked for joints named {list(names)} or a freejoint on a "
            f"root body; the model has joints {sorted(existing)}"
        )
    rot = _quat_to_mat(np.asarray(body.quat, dtype=float))
    for name, jtype, world_axis in zip(names, _BASE_TYPES, np.eye(3), strict=True):
        body.add_joint(name=name, type=jtype, axis=rot.T @ world_axis)
    log.info("gave body %r planar base joints %s", body.name, list(names))


def _drop_from_keys(spec: mujoco.MjSpec, free: mujoco.MjsJoint | None) -> None:
    """Rewrite keyframes for planar base joints (at zero) in place of the root freejoint
    (``None``: added to a jointless root, which comes first in qpos)."""
    nq = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}
    nv = {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}
    joints = list(spec.joints)
    i = joints.index(free) if free is not None else 0
    qadr = sum(nq.get(j.type, 1) for j in joints[:i])
    vadr = sum(nv.get(j.type, 1) for j in joints[:i])
    nq_free, nv_free = (7, 6) if free is not None else (0, 0)
    for key in spec.keys:
        if len(key.qpos):
            old = list(key.qpos)
            key.qpos = old[:qadr] + [0.0, 0.0, 0.0] + old[qadr + nq_free :]
        if len(key.qvel):
            old = list(key.qvel)
            key.qvel = old[:vadr] + [0.0, 0.0, 0.0] + old[vadr + nv_free :]


def _tree(model: mujoco.MjModel, site_ids, geoms) -> tuple[fk.Tree, dict[int, int]]:
    """The bodies that carry keypoint sites or collision geoms, with all their ancestors, in
    MuJoCo's order (parents first), as a static ``kernels.fk.Tree``; and the body-id -> tree
    index map."""
    needed = set()
    for body in [int(model.site_bodyid[s]) for s in site_ids] + [
        int(model.geom_bodyid[g]) for g in geoms
    ]:
        while body > 0:
            needed.add(body)
            body = int(model.body_parentid[body])
    index, bodies = {}, []
    for b in sorted(needed):
        joints = tuple(
            fk.Joint(
                kind=int(model.jnt_type[j]),
                axis=model.jnt_axis[j].copy(),
                anchor=model.jnt_pos[j].copy(),
                qpos_index=int(model.jnt_qposadr[j]),
                qpos0=float(model.qpos0[model.jnt_qposadr[j]]),
            )
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
        )
        parent = int(model.body_parentid[b])
        bodies.append(
            fk.Body(
                parent=index.get(parent, -1),
                pos=model.body_pos[b].copy(),
                rot=_quat_to_mat(model.body_quat[b]),
                joints=joints,
            )
        )
        index[b] = len(bodies) - 1
    return fk.Tree(tuple(bodies)), index


def _segments(model, tree_index, geom: np.ndarray, local: np.ndarray) -> tuple:
    """Points fixed in geom frames as (tree body, (n, 3) body-frame points) runs."""
    body = np.array([model.geom_bodyid[g] for g in geom])
    p_body = np.empty_like(local)
    for g in np.unique(geom):
        m = geom == g
        p_body[m] = model.geom_pos[g] + local[m] @ _quat_to_mat(model.geom_quat[g]).T
    starts = np.flatnonzero(np.r_[True, body[1:] != body[:-1]])
    ends = np.r_[starts[1:], len(body)]
    return tuple(
        (tree_index[int(body[a])], p_body[a:b].astype(np.float32))
        for a, b in zip(starts, ends, strict=True)
    )


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat / np.linalg.norm(quat))
    return mat.reshape(3, 3)


def _kinematic_copy(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy with contacts off: only kinematics run on device, and MJX rejects some pairs."""
    kin = copy.deepcopy(model)
    kin.geom_contype[:] = 0
    kin.geom_conaffinity[:] = 0
    return kin


def _check_joint_types(model: mujoco.MjModel) -> None:
    for j in range(model.njnt):
        if int(model.jnt_type[j]) not in (
            int(mujoco.mjtJoint.mjJNT_HINGE),
            int(mujoco.mjtJoint.mjJNT_SLIDE),
        ):
            kind = mujoco.mjtJoint(model.jnt_type[j]).name
            raise NotImplementedError(
                f"joint {model.joint(j).name!r} has type {kind}: only hinge and slide joints are "
                f"supported (the root freejoint is replaced by planar base joints)"
            )


def _check_base_types(model: mujoco.MjModel, names: Sequence[str]) -> None:
    kinds = [mujoco.mjtJoint(model.jnt_type[model.joint(n).id]) for n in names]
    if tuple(kinds) != _BASE_TYPES:
        raise ValueError(
            f"base_joints {list(names)} must be (slide, slide, hinge) joints for x, y and yaw; "
            f"got {[k.name for k in kinds]}"
        )


def _joint_bounds(model: mujoco.MjModel, jids: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(dof,) lower and upper bounds: the joint ranges; [-pi, pi] where a joint has none (base
    x/y: +-_BASE_REACH), and always for the base yaw, which lives on a circle."""
    lower = np.array([model.jnt_range[j, 0] for j in jids], dtype=np.float32)
    upper = np.array([model.jnt_range[j, 1] for j in jids], dtype=np.float32)
    unlimited = ~np.array([model.jnt_limited[j] for j in jids], dtype=bool)
    reach = np.full(len(jids), np.pi, dtype=np.float32)
    reach[:2] = _BASE_REACH
    lower[unlimited], upper[unlimited] = -reach[unlimited], reach[unlimited]
    lower[2], upper[2] = -np.pi, np.pi
    return lower, upper


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


def _check_names(field: str, names: Sequence[str], known: Sequence[str]) -> None:
    missing = [n for n in names if n not in known]
    if missing:
        raise ValueError(f"{field}: {missing} not found in the model; it has {list(known)}")


def _home_key(model: mujoco.MjModel) -> int:
    names = [model.key(k).name for k in range(model.nkey)]
    return names.index("home") if "home" in names else 0


def _arm_groups(model: mujoco.MjModel, arm_jids: Sequence[int], site_ids) -> tuple:
    """Partition the arm joints (indices into q) by the first keypoint site they move."""
    groups, taken = [], set()
    for site in site_ids:
        chain, body = set(), int(model.site_bodyid[site])
        while body > 0:
            chain.update(np.flatnonzero(model.jnt_bodyid == body).tolist())
            body = int(model.body_parentid[body])
        group = [3 + i for i, j in enumerate(arm_jids) if j in chain and j not in taken]
        taken.update(arm_jids[i - 3] for i in group)
        groups.append(tuple(group))
    rest = tuple(3 + i for i, j in enumerate(arm_jids) if j not in taken)
    return tuple(g for g in (*groups, rest) if g)
