"""Robots: an MJCF model on device (MJX), its joint layout, bounds and collision query points.

The decision vector is ``q = [base_x, base_y, base_yaw, arm...]`` (``robot.dof`` entries). Every
function of ``q`` here takes any leading shape ``(..., dof)`` and is a pure JAX function, so the
solver can fuse it under its own ``jit``.

Collision query points are sampled once, at load time, on the surfaces of the geoms MuJoCo itself
would collide (contype or conaffinity non-zero), and fixed in their geom frames. They are spread
evenly: an area-weighted share per geom, then farthest-point thinning of a dense area-weighted
sample, so the largest gap between points is about as small as their number allows (random
sampling leaves holes through which a link can tunnel through a thin surface). A second, denser
set (``check_points``) verifies every answer the solver returns.
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import os
from collections.abc import Sequence
from functools import cached_property
from importlib import resources
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from motojax.kernels import fk

if TYPE_CHECKING:  # imported where used: MJX (with trimesh) takes ~0.6 s to import
    import trimesh
    from mujoco import mjx

log = logging.getLogger("motojax")

BASE_JOINTS = ("base_x", "base_y", "base_yaw")
_BASE_TYPES = (
    mujoco.mjtJoint.mjJNT_SLIDE,
    mujoco.mjtJoint.mjJNT_SLIDE,
    mujoco.mjtJoint.mjJNT_HINGE,
)

# Built-in robots: asset file, keypoint sites, arm names, margin bounds (r_min, r_max) in metres.
BUILTINS = {
    "stretch": ("stretch.xml", ("grasp_center",), ("arm",), (0.45, 1.0)),
    "dual_piper": ("dual_piper.xml", ("left_grasp", "right_grasp"), ("left", "right"), (0.3, 0.8)),
}


class _GeomType:
    """MuJoCo geom type codes as plain ints (model arrays hold ints, not enum members)."""

    BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
    SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
    ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
    CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
    MESH = int(mujoco.mjtGeom.mjGEOM_MESH)


class Kinematics(NamedTuple):
    """Forward kinematics of a batch of configurations (leading shape ``...``).

    keypoints: (..., K, 3) world positions of the arm keypoint sites.
    keypoint_rot: (..., K, 3, 3) world orientations of the keypoint sites.
    points: (..., N_q, 3) collision query points, world frame.
    base: (..., 3) world position of the base centre (origin of the body carrying base_yaw).
    """

    keypoints: jax.Array
    keypoint_rot: jax.Array
    points: jax.Array
    base: jax.Array


class Robot:
    """A mobile manipulator: planar base joints first, then arm joints; MJX kinematics on device.

    Build one with :func:`load_robot` or :meth:`Robot.from_mjcf`. Attributes are read-only.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        name: str,
        base_joints: Sequence[str],
        arm_joints: Sequence[str],
        keypoint_sites: Sequence[str],
        arm_names: Sequence[str],
        margin: tuple[float, float] | None,
        num_query_points: int,
        num_check_points: int,
        seed: int,
    ):
        self.name = name
        self.model = model
        self.base_joint_names = tuple(base_joints)
        self.arm_joint_names = tuple(arm_joints)
        self.joint_names = self.base_joint_names + self.arm_joint_names
        self.keypoint_sites = tuple(keypoint_sites)
        self.arm_names = tuple(arm_names)
        jids = [model.joint(n).id for n in self.joint_names]
        self._qpos_index = np.array([model.jnt_qposadr[j] for j in jids], dtype=np.int32)
        self.lower = np.array([model.jnt_range[j, 0] for j in jids], dtype=np.float32)
        self.upper = np.array([model.jnt_range[j, 1] for j in jids], dtype=np.float32)
        unlimited = ~np.array([model.jnt_limited[j] for j in jids], dtype=bool)
        self.lower[unlimited], self.upper[unlimited] = -np.pi, np.pi
        self.lower[2], self.upper[2] = -np.pi, np.pi  # yaw lives on a circle
        self._site_ids = np.array([model.site(s).id for s in self.keypoint_sites], dtype=np.int32)
        self._base_body = int(model.jnt_bodyid[jids[2]])
        self.arm_groups = _arm_groups(model, jids[3:], self._site_ids)
        self.collision_geoms = _collision_geoms(model)
        self.geom_names = tuple(model.geom(g).name or f"geom{g}" for g in self.collision_geoms)
        self.query_geom, self.query_local, self.query_radii = _surface_points(
            model, self.collision_geoms, num_query_points, seed
        )
        self.check_geom, self.check_local, _ = _surface_points(
            model, self.collision_geoms, num_check_points, seed + 1
        )
        self._qpos0 = np.asarray(model.key_qpos[_home_key(model)] if model.nkey else model.qpos0)
        self._tree, self._tree_index = _tree(model, self._site_ids, self.collision_geoms)
        self._query_segments = _segments(model, self._tree_index, self.query_geom, self.query_local)
        self._check_segments = _segments(model, self._tree_index, self.check_geom, self.check_local)
        self._site_body = [self._tree_index[int(model.site_bodyid[s])] for s in self._site_ids]
        self._site_pos = model.site_pos[self._site_ids].astype(np.float32)
        self._site_rot = np.stack([_quat_to_mat(model.site_quat[s]) for s in self._site_ids])
        self.r_min, self.r_max = margin if margin is not None else self._sampled_margin(seed)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_mjcf(
        cls,
        mjcf: str | os.PathLike,
        base_joints: Sequence[str] | None = None,
        arm_joints: Sequence[str] | None = None,
        keypoint_sites: Sequence[str] | None = None,
        *,
        arm_names: Sequence[str] | None = None,
        margin: tuple[float, float] | None = None,
        num_query_points: int = 128,
        num_check_points: int = 1024,
        seed: int = 0,
        name: str | None = None,
    ) -> Robot:
        """Load any MJCF (a path or an XML string).

        Base joints are found by name (``base_x``, ``base_y``, ``base_yaw`` or ``base_joints``);
        a freejoint on the root body (as MuJoCo Menagerie models have) is replaced by planar x/y/
        yaw joints. ``arm_joints`` default to every other joint; ``keypoint_sites`` name the arm
        keypoint sites (required). ``margin`` is (r_min, r_max) of Eq. 9; None estimates it from
        the arm's workspace (5th and 95th percentile of the radius over uniform joint samples).
        """
        spec = _load_spec(mjcf)
        base_joints = tuple(base_joints) if base_joints is not None else BASE_JOINTS
        _ensure_base_joints(spec, base_joints)
        model = _compile(spec, mjcf)
        _check_joint_types(model)
        all_joints = [model.joint(i).name for i in range(model.njnt)]
        if arm_joints is None:
            arm_joints = [j for j in all_joints if j not in base_joints]
        _check_names("arm_joints", arm_joints, all_joints)
        if not arm_joints:
            raise ValueError(f"arm_joints: the model has no joints besides the base {base_joints}")
        sites = [model.site(i).name for i in range(model.nsite)]
        if not keypoint_sites:
            raise ValueError(f"keypoint_sites must name the arm keypoint site(s); sites: {sites}")
        _check_names("keypoint_sites", keypoint_sites, sites)
        arm_names = tuple(arm_names) if arm_names is not None else tuple(keypoint_sites)
        if len(arm_names) != len(keypoint_sites):
            raise ValueError(f"arm_names {arm_names} must match keypoint_sites {keypoint_sites}")
        if num_query_points < 8 or num_check_points < 8:
            raise ValueError(
                f"num_query_points/num_check_points must be >= 8, got "
                f"{num_query_points}/{num_check_points}"
            )
        if margin is not None and not 0 <= margin[0] <= margin[1]:
            raise ValueError(
                f"margin must be (r_min, r_max) with 0 <= r_min <= r_max, got {margin}"
            )
        return cls(
            model,
            name=name or model.names[: model.names.find(b"\0")].decode() or "robot",
            base_joints=base_joints,
            arm_joints=tuple(arm_joints),
            keypoint_sites=tuple(keypoint_sites),
            arm_names=arm_names,
            margin=margin,
            num_query_points=int(num_query_points),
            num_check_points=int(num_check_points),
            seed=int(seed),
        )

    # ------------------------------------------------------------------ layout

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def num_arms(self) -> int:
        return len(self.keypoint_sites)

    def home(self) -> np.ndarray:
        """(dof,) home configuration: base at the origin, arm at the `home` keyframe (or qpos0)."""
        q = self._qpos0[self._qpos_index].astype(np.float32)
        q[:3] = 0.0
        return np.clip(q, self.lower, self.upper)

    def arm_index(self, arm: str | int | None) -> int | None:
        """Index of an arm by name, keypoint-site name or index; None stays None."""
        if arm is None:
            return None
        if isinstance(arm, int | np.integer) and 0 <= int(arm) < self.num_arms:
            return int(arm)
        for names in (self.arm_names, self.keypoint_sites):
            if arm in names:
                return names.index(arm)
        raise ValueError(f"arm must be one of {list(self.arm_names)} (or None), got {arm!r}")

    def __repr__(self) -> str:
        return (
            f"Robot({self.name!r}, dof={self.dof}, arms={list(self.arm_names)}, "
            f"N_q={len(self.query_local)})"
        )

    # ------------------------------------------------------------------ kinematics (pure JAX)

    def kinematics(
        self, q: jax.Array, offsets: jax.Array | None = None, backend: str = "lean"
    ) -> Kinematics:
        """Forward kinematics of ``q`` (..., dof).

        ``offsets`` (K, 3): arm-keypoint offsets in each keypoint site's frame (a held tool's
        tip, a point seen by a wrist camera); None means the sites themselves.
        ``backend``: "lean" (``kernels.fk``: only the bodies that matter, unrolled; the solver's
        hot path, because it compiles several times faster) or "mjx" (``mjx.kinematics`` on the
        device model). Both equal MuJoCo C's ``mj_kinematics`` (tests).
        """
        if backend not in ("lean", "mjx"):
            raise ValueError(f"backend must be 'lean' or 'mjx', got {backend!r}")
        one = self._lean_one if backend == "lean" else self._mjx_one
        return _batched(lambda qi: _with_offsets(one(qi), offsets), q)

    def _qpos(self, q: jax.Array) -> jax.Array:
        return jnp.asarray(self._qpos0, q.dtype).at[self._qpos_index].set(q)

    @cached_property
    def mjx_model(self) -> mjx.Model:
        """The kinematic MJX model on device (made on first use: the solver does not need it)."""
        return _mjx().put_model(_kinematic_copy(self.model))

    @cached_property
    def _data0(self) -> mjx.Data:
        return _mjx().make_data(self.mjx_model)

    def _mjx_one(self, q: jax.Array) -> Kinematics:
        d = _mjx().kinematics(self.mjx_model, self._data0.replace(qpos=self._qpos(q)))
        return Kinematics(
            keypoints=d.site_xpos[self._site_ids],
            keypoint_rot=d.site_xmat[self._site_ids],
            points=_geom_points(d, self.query_geom, self.query_local),
            base=d.xpos[self._base_body],
        )

    def _lean_one(self, q: jax.Array, segments=None) -> Kinematics:
        pos, rot = fk.forward(self._tree, self._qpos(q))
        site_rot = jnp.stack([rot[b] @ self._site_rot[k] for k, b in enumerate(self._site_body)])
        site_pos = jnp.stack(
            [pos[b] + rot[b] @ self._site_pos[k] for k, b in enumerate(self._site_body)]
        )
        return Kinematics(
            keypoints=site_pos,
            keypoint_rot=site_rot,
            points=fk.transform_points(pos, rot, segments or self._query_segments),
            base=pos[self._tree_index[self._base_body]],
        )

    def keypoints(self, q: jax.Array) -> jax.Array:
        """(..., K, 3) world positions of the K arm keypoint sites."""
        return self.kinematics(q).keypoints

    def query_points(self, q: jax.Array) -> jax.Array:
        """(..., N_q, 3) collision query points on the robot surface, world frame."""
        return self.kinematics(q).points

    def check_points(self, q: jax.Array) -> jax.Array:
        """(..., N_check, 3) the dense verification points on the robot surface, world frame."""

        def one(qi):
            pos, rot = fk.forward(self._tree, self._qpos(qi))
            return fk.transform_points(pos, rot, self._check_segments)

        return _batched(one, q)

    def radius(self, q: jax.Array) -> jax.Array:
        """(..., K) horizontal distance from each keypoint to the base centre (r of Eq. 9)."""
        kin = self.kinematics(q)
        return horizontal_radius(kin.keypoints, kin.base)

    # ------------------------------------------------------------------ helpers

    @cached_property
    def extent(self) -> tuple[float, float]:
        """(horizontal, top): how far (m) the robot's surface reaches from the base centre and
        how high, over 512 random configurations (a bound for cropping scenes)."""
        rng = np.random.default_rng(0)
        q = rng.uniform(self.lower, self.upper, size=(512, self.dof)).astype(np.float32)
        q[:, :3] = 0.0
        pts = np.asarray(jax.jit(self.check_points)(jnp.asarray(q)))
        return float(np.linalg.norm(pts[..., :2], axis=-1).max()), float(pts[..., 2].max())

    @cached_property
    def _radius_jit(self):
        return jax.jit(self.radius)

    def _sampled_margin(self, seed: int) -> tuple[float, float]:
        rng = np.random.default_rng(seed)
        q = rng.uniform(self.lower, self.upper, size=(2048, self.dof)).astype(np.float32)
        q[:, :3] = 0.0
        r = np.asarray(self._radius_jit(jnp.asarray(q)))
        lo, hi = np.percentile(r, [5, 95])
        return round(float(lo), 2), round(float(hi), 2)


def horizontal_radius(keypoints: jax.Array, base: jax.Array) -> jax.Array:
    """(..., K) horizontal distance from keypoints (..., K, 3) to the base centre (..., 3)."""
    dxy = keypoints[..., :2] - base[..., None, :2]
    return jnp.sqrt(jnp.sum(dxy**2, axis=-1))


def load_robot(name: str, **kwargs) -> Robot:
    """A built-in robot by name: ``"stretch"`` or ``"dual_piper"``. kwargs go to ``from_mjcf``."""
    if name not in BUILTINS:
        raise ValueError(f"unknown robot {name!r}; built-in robots: {sorted(BUILTINS)}")
    fname, sites, arms, margin = BUILTINS[name]
    xml = resources.files("motojax.assets").joinpath(fname).read_text()
    kwargs.setdefault("margin", margin)
    return Robot.from_mjcf(xml, keypoint_sites=sites, arm_names=arms, name=name, **kwargs)


# ---------------------------------------------------------------------- pure helpers


def _mjx():
    """``mujoco.mjx``, imported on first use."""
    with contextlib.redirect_stdout(io.StringIO()):  # mjx prints when its optional warp is absent
        from mujoco import mjx
    return mjx


def _batched(fn, q: jax.Array):
    """Apply a one-configuration function over any leading shape of ``q`` (..., dof)."""
    q = jnp.asarray(q)
    lead = q.shape[:-1]
    out = jax.vmap(fn)(q.reshape((-1, q.shape[-1])))
    return jax.tree.map(lambda a: a.reshape(lead + a.shape[1:]), out)


def _with_offsets(kin: Kinematics, offsets: jax.Array | None) -> Kinematics:
    if offsets is None:
        return kin
    shift = jnp.einsum("kij,kj->ki", kin.keypoint_rot, jnp.asarray(offsets, kin.keypoints.dtype))
    return kin._replace(keypoints=kin.keypoints + shift)


def _geom_points(d: mjx.Data, geom: np.ndarray, local: np.ndarray) -> jax.Array:
    """World positions (N, 3) of points fixed in geom frames: p = x_geom + R_geom p_local.

    ``geom`` is sorted, so each geom's points are one static slice: a small dense matmul per
    geom instead of a per-point gather of rotations (the gather was 8x slower on the CPU).
    """
    starts = np.flatnonzero(np.r_[True, geom[1:] != geom[:-1]])
    ends = np.r_[starts[1:], len(geom)]
    parts = []
    for a, b in zip(starts, ends, strict=True):
        g = int(geom[a])
        parts.append(d.geom_xpos[g] + jnp.asarray(local[a:b], d.geom_xmat.dtype) @ d.geom_xmat[g].T)
    return jnp.concatenate(parts, axis=0)


# ---------------------------------------------------------------------- host-side loading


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


def _compile(spec: mujoco.MjSpec, mjcf) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as err:
        raise ValueError(f"mjcf: MuJoCo could not compile the model: {err}") from err


def _ensure_base_joints(spec: mujoco.MjSpec, names: Sequence[str]) -> None:
    """Leave named base joints alone, or replace a root freejoint by planar x/y/yaw joints."""
    existing = {j.name for j in spec.joints}
    if all(n in existing for n in names):
        return
    root_free = [
        j for b in spec.worldbody.bodies for j in b.joints if j.type == mujoco.mjtJoint.mjJNT_FREE
    ]
    if not root_free:
        raise ValueError(
            f"base joints not found: looked for joints named {list(names)} or a freejoint on a "
            f"root body; the model has joints {sorted(existing)}"
        )
    joint = root_free[0]
    body = joint.parent
    spec.delete(joint)
    rot = _quat_to_mat(np.asarray(body.quat, dtype=float))
    for name, jtype, world_axis in zip(names, _BASE_TYPES, np.eye(3), strict=True):
        body.add_joint(name=name, type=jtype, axis=rot.T @ world_axis)
    log.info("replaced the freejoint of body %r by planar joints %s", body.name, list(names))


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


def _collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Geoms MuJoCo would collide, on moving bodies, of a type we can sample a surface of."""
    keep = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        if _geom_mesh(model, g) is None:
            log.warning("skipping geom %r of unsupported type for query points", model.geom(g).name)
            continue
        keep.append(g)
    if not keep:
        raise ValueError("the robot has no collision geoms (contype/conaffinity non-zero)")
    return np.array(keep, dtype=np.int32)


def _geom_mesh(model: mujoco.MjModel, g: int) -> trimesh.Trimesh | None:
    """The surface of geom ``g`` as a triangle mesh in the geom frame."""
    import trimesh

    t, size = int(model.geom_type[g]), model.geom_size[g]
    gt = _GeomType
    if t == gt.BOX:
        return trimesh.creation.box(extents=2 * size)
    if t == gt.SPHERE:
        return trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    if t == gt.ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size)
        return mesh
    if t == gt.CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[32, 32])
    if t == gt.CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=64)
    if t == gt.MESH:
        mid = model.geom_dataid[g]
        v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
        return trimesh.Trimesh(model.mesh_vert[v0 : v0 + nv], model.mesh_face[f0 : f0 + nf])
    return None


def _surface_points(model, geoms: np.ndarray, n: int, seed: int):
    """Spread n points evenly over the geoms' surfaces.

    Returns (n,) geom index, (n, 3) geom-frame points and (n,) covering radii: every point of a
    dense area-weighted sample of the surface lies within its nearest chosen point's radius, so
    a clearance of eps0 + radius at every chosen point means eps0 for the whole surface (the
    distance to the scene is 1-Lipschitz).
    """
    import trimesh

    meshes = [_geom_mesh(model, int(g)) for g in geoms]
    counts = _allocate(np.array([m.area for m in meshes]), n)
    geom_idx, local, radii = [], [], []
    for k, (g, mesh, c) in enumerate(zip(geoms, meshes, counts, strict=True)):
        if c == 0:
            continue
        dense, _ = trimesh.sample.sample_surface(mesh, 24 * c, seed=seed * 1000 + k)
        chosen, radius = _farthest_points(np.asarray(dense), c)
        local.append(chosen)
        radii.append(radius)
        geom_idx.append(np.full(c, g, dtype=np.int32))
    return (
        np.concatenate(geom_idx),
        np.concatenate(local).astype(np.float32),
        np.concatenate(radii).astype(np.float32),
    )


def _allocate(area: np.ndarray, n: int) -> np.ndarray:
    """Split n points over geoms by area (largest remainder), at least one per geom if n allows."""
    share = area / area.sum() * n
    counts = np.floor(share).astype(int)
    if n >= len(area):
        counts = np.maximum(counts, 1)
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    order = np.argsort(-(share - np.floor(share)), kind="stable")
    for i in order[: n - counts.sum()]:
        counts[i] += 1
    return counts


def _farthest_points(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k of ``points`` (M, 3) by farthest-point sampling from the first, and each chosen
    point's covering radius (the farthest of the points nearest to it)."""
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=1)
    owner = np.zeros(len(points), dtype=int)
    for j in range(1, k):
        i = int(np.argmax(dist))
        chosen.append(i)
        d = np.linalg.norm(points - points[i], axis=1)
        owner = np.where(d < dist, j, owner)
        dist = np.minimum(dist, d)
    radius = np.zeros(k)
    np.maximum.at(radius, owner, dist)
    return points[chosen], radius
