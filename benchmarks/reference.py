"""An independent judge of a docking answer: no code shared with the solver's verdict.

Kinematics by MuJoCo C (``mujoco.mj_kinematics`` on ``robot.model`` with the full qpos), clearance
by exact point-to-primitive distances from every collision geom (sphere, capsule, box, cylinder)
to the scene's point cloud (``scipy.spatial.cKDTree``); ellipsoids and meshes by dense surface
samples. A cloud point inside a geom counts as a negative distance (the penetration depth), so
the inside of a link is never read as free space.

The contact region matches ``SolverConfig.contact_radius``: robot surface points within
``contact_radius`` of the target are left out of the clearance. For a cloud point whose nearest
point on a geom lies outside that ball the exact distance stands (the nearest point of the whole
surface is also the nearest of what is left); otherwise the distance is taken to surface samples
of the geom outside the ball, ``SURFACE_SPACING`` apart.

    from benchmarks import reference
    verdict = reference.judge(robot, points, target, q, r_min=0.45, r_max=1.0)
    verdict["feasible"], verdict["clearance"], verdict["reason"]
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from scipy.spatial import cKDTree

SURFACE_SPACING = 0.003  # m, surface samples of meshes and of geoms cut by the contact ball
FAR = 0.3  # m, clearances beyond this read as FAR
CORE_SPACING = 0.04  # m, grid of core points inside a geom that bounds the cloud query
LIMIT_TOL = 1e-5  # joint-limit tolerance (rad or m)

_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)
_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)
_CLOSED_FORM = (_SPHERE, _CAPSULE, _BOX, _CYLINDER)


# ---------------------------------------------------------------------- closed-form distances


def primitive_distance(
    kind: int, size: np.ndarray, p_geom: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (M,) from points ``p_geom`` (M, 3), in the geom's frame, to a solid
    primitive (negative inside), and the nearest point of the solid (M, 3) (the point itself
    when inside). ``kind``: a MuJoCo geom type (sphere, capsule, box, cylinder); ``size``: the
    MuJoCo geom size."""
    p = np.asarray(p_geom, np.float64)
    if kind == _SPHERE:
        return _round(p, np.zeros_like(p), size[0])
    if kind == _CAPSULE:
        axis = np.zeros_like(p)
        axis[:, 2] = np.clip(p[:, 2], -size[1], size[1])
        return _round(p, axis, size[0])
    if kind == _BOX:
        half = np.asarray(size[:3], np.float64)
        near = np.clip(p, -half, half)
        out = np.linalg.norm(p - near, axis=1)
        inside = np.max(np.abs(p) - half, axis=1)
        return np.where(out > 0, out, inside), near
    if kind == _CYLINDER:
        r, h = size[0], size[1]
        rho = np.hypot(p[:, 0], p[:, 1])
        dr, dz = rho - r, np.abs(p[:, 2]) - h
        out = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
        scale = np.minimum(1.0, r / np.maximum(rho, 1e-12))
        near = np.stack([p[:, 0] * scale, p[:, 1] * scale, np.clip(p[:, 2], -h, h)], axis=1)
        return np.where(out > 0, out, np.maximum(dr, dz)), near
    raise ValueError(f"kind must be sphere, capsule, box or cylinder, got geom type {kind}")


def _round(p: np.ndarray, core: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the set of points within ``radius`` of ``core`` (each point's nearest core
    point given)."""
    v = p - core
    n = np.linalg.norm(v, axis=1)
    scale = np.minimum(1.0, radius / np.maximum(n, 1e-12))
    return n - radius, core + v * scale[:, None]


def _geom_surface(kind: int, size: np.ndarray, mesh: tuple | None, spacing: float) -> np.ndarray:
    """(S, 3) points on the geom's surface in its frame, about ``spacing`` apart."""
    import trimesh

    if kind == _BOX:
        m = trimesh.creation.box(extents=2 * np.asarray(size))
    elif kind == _SPHERE:
        m = trimesh.creation.icosphere(subdivisions=4, radius=size[0])
    elif kind == _ELLIPSOID:
        m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
        m.apply_scale(size)
    elif kind == _CAPSULE:
        m = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[48, 48])
    elif kind == _CYLINDER:
        m = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=96)
    else:
        m = trimesh.Trimesh(*mesh, process=False)
    count = int(min(400_000, max(200, 4.0 * m.area / spacing**2)))
    pts, _ = trimesh.sample.sample_surface(m, count, seed=0)
    return np.asarray(pts, np.float64)


# ---------------------------------------------------------------------- the robot, by MuJoCo C


class _Geom:
    """One collision geom: id, name, type, size, bounding radius about its origin, and (made on
    first use) surface samples in its frame."""

    def __init__(self, model: mujoco.MjModel, g: int):
        self.id = g
        self.name = model.geom(g).name or f"geom{g}"
        self.kind = int(model.geom_type[g])
        self.size = np.asarray(model.geom_size[g], np.float64).copy()
        self.mesh = None
        if self.kind == _MESH:
            mid = int(model.geom_dataid[g])
            v0, nv = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            f0, nf = model.mesh_faceadr[mid], model.mesh_facenum[mid]
            verts = np.asarray(model.mesh_vert[v0 : v0 + nv], np.float64)
            self.mesh = (verts, np.asarray(model.mesh_face[f0 : f0 + nf]))
            self.bound = float(np.linalg.norm(verts, axis=1).max())
        elif self.kind == _BOX:
            self.bound = float(np.linalg.norm(self.size))
        elif self.kind == _CAPSULE:
            self.bound = float(self.size[0] + self.size[1])
        elif self.kind == _CYLINDER:
            self.bound = float(math.hypot(self.size[0], self.size[1]))
        else:
            self.bound = float(np.max(self.size[:3]) if self.kind == _ELLIPSOID else self.size[0])
        self._surface = None
        self.core = _core(self.kind, self.size)

    def surface(self) -> np.ndarray:
        if self._surface is None:
            self._surface = _geom_surface(self.kind, self.size, self.mesh, SURFACE_SPACING)
        return self._surface


def _core(kind: int, size: np.ndarray, spacing: float = CORE_SPACING):
    """Core points (C, 3) of a closed-form geom in its frame, which of them lie inside the solid,
    and the cover radius: every point of the solid is within it of a core point. None for
    ellipsoids and meshes (measured by surface samples)."""
    if kind == _SPHERE:
        return np.zeros((1, 3)), np.ones(1, bool), float(size[0])
    if kind == _CAPSULE:
        n = max(1, math.ceil(2 * size[1] / spacing))
        z = (np.arange(n) + 0.5) / n * 2 * size[1] - size[1]
        core = np.stack([np.zeros(n), np.zeros(n), z], axis=1)
        return core, np.ones(n, bool), float(size[0] + size[1] / n)
    if kind == _BOX:
        return _grid_core(np.asarray(size[:3], np.float64), spacing)
    if kind == _CYLINDER:
        core, inside, cover = _grid_core(np.array([size[0], size[0], size[1]]), spacing)
        inside = np.hypot(core[:, 0], core[:, 1]) <= size[0]
        inside[np.argmin(np.hypot(core[:, 0], core[:, 1]))] = True  # a cell on the axis line
        return core, inside, cover
    return None


def _grid_core(half: np.ndarray, spacing: float):
    """Cell centres of a grid over the box of half sizes ``half``, and the cells' half
    diagonal."""
    n = np.maximum(1, np.ceil(2 * half / spacing)).astype(int)
    axes = [(np.arange(k) + 0.5) / k * 2 * h - h for k, h in zip(n, half, strict=True)]
    core = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return core, np.ones(len(core), bool), float(np.linalg.norm(half / n))


def collision_geoms(model: mujoco.MjModel) -> list[int]:
    """Geoms MuJoCo would collide (contype or conaffinity non-zero) on bodies other than the
    world, of a type this judge measures."""
    keep = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        if int(model.geom_type[g]) in (*_CLOSED_FORM, _ELLIPSOID, _MESH):
            keep.append(g)
    return keep


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """The full qpos joints outside q are held at: the keyframe named ``home``, else the first
    keyframe, else ``qpos0``."""
    if model.nkey:
        names = [model.key(k).name for k in range(model.nkey)]
        k = names.index("home") if "home" in names else 0
        return np.asarray(model.key_qpos[k], np.float64).copy()
    return np.asarray(model.qpos0, np.float64).copy()


class RobotModel:
    """MuJoCo C kinematics of a motojax ``Robot``'s model: the full qpos from ``q`` (dof,),
    keypoint sites, the base body and the collision geoms' world poses."""

    def __init__(self, robot: Any):
        self.robot = robot
        self.model = robot.model
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.joint_ids = [m.joint(n).id for n in robot.joint_names]
        self.qpos_adr = np.array([m.jnt_qposadr[j] for j in self.joint_ids])
        # the robot's own held pose where it declares one (``Robot.qpos0``), else the keyframe
        held = getattr(robot, "qpos0", None)
        self.qpos_home = np.array(held, np.float64) if held is not None else home_qpos(m)
        self.site_ids = [m.site(s).id for s in robot.keypoint_sites]
        self.base_body = int(m.jnt_bodyid[self.joint_ids[2]])  # the body the yaw joint turns
        self.geoms = [_Geom(m, g) for g in collision_geoms(m)]
        self.limited = np.array([bool(m.jnt_limited[j]) for j in self.joint_ids[3:]])
        self.lower = np.array([m.jnt_range[j, 0] for j in self.joint_ids[3:]], np.float64)
        self.upper = np.array([m.jnt_range[j, 1] for j in self.joint_ids[3:]], np.float64)

    def qpos(self, q: np.ndarray) -> np.ndarray:
        """(nq,) the full MuJoCo qpos of the decision vector ``q`` (dof,)."""
        qpos = self.qpos_home.copy()
        qpos[self.qpos_adr] = np.asarray(q, np.float64)
        return qpos

    def forward(self, q: np.ndarray) -> mujoco.MjData:
        self.data.qpos[:] = self.qpos(q)
        mujoco.mj_kinematics(self.model, self.data)
        return self.data

    def keypoint(self, q: np.ndarray, arm: int = 0, offset: Sequence[float] | None = None):
        """(3,) world position of arm ``arm``'s keypoint site (plus ``offset`` in its frame)."""
        d = self.forward(q)
        return self._keypoint(d, arm, offset)

    def _keypoint(self, d: mujoco.MjData, arm: int, offset) -> np.ndarray:
        s = self.site_ids[arm]
        p = np.array(d.site_xpos[s], np.float64)
        if offset is not None:
            p = p + d.site_xmat[s].reshape(3, 3) @ np.asarray(offset, np.float64)
        return p

    def limit_violation(self, q: np.ndarray) -> tuple[float, int]:
        """The largest joint-limit violation of the arm joints (<= 0 inside) and its q index."""
        a = np.asarray(q, np.float64)[3:]
        over = np.maximum(self.lower - a, a - self.upper)
        over = np.where(self.limited, over, -np.inf)
        if not len(over) or not np.isfinite(over).any():
            return -math.inf, -1
        j = int(np.argmax(over))
        return float(over[j]), j + 3


# ---------------------------------------------------------------------- clearance


class Cloud:
    """A scene point cloud (N, 3) with its KD-tree."""

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, np.float64).reshape(-1, 3)
        self.tree = cKDTree(self.points) if len(self.points) else None


def geom_clearance(
    geom: _Geom,
    x: np.ndarray,
    R: np.ndarray,
    cloud: Cloud,
    target: np.ndarray,
    contact_radius: float,
    far: float = FAR,
) -> float:
    """Distance from the geom at pose (x (3,), R (3, 3)) to the cloud, leaving out the geom's
    surface within ``contact_radius`` of ``target``; negative when a cloud point is inside it
    (outside the contact ball); ``far`` when nothing is nearer.

    Only cloud points that can be nearest are measured: those within ``U + cover`` of the
    geom's core points (inside the solid, at most ``cover`` from any of its points), where
    ``U`` bounds the answer from above (the nearest cloud point of a core point).
    """
    if cloud.tree is None:
        return far
    if geom.core is None:
        d, _ = cloud.tree.query(x + geom.surface() @ R.T, distance_upper_bound=far)
        return min(float(d.min()), far)  # contact ball: left in (conservative)
    local_core, inside, cover = geom.core
    core = x + local_core @ R.T
    d_core, _ = cloud.tree.query(core[inside], distance_upper_bound=far + cover)
    upper = min(float(np.min(d_core)), far)
    for _ in range(3):
        lists = cloud.tree.query_ball_point(core, upper + cover)
        idx = np.unique(np.concatenate([np.asarray(i, np.int64) for i in lists]))
        best = _clearance_of(geom, x, R, cloud.points[idx], target, contact_radius)
        if best <= upper or upper >= far:
            return min(best, far)
        upper = min(best, far)  # the contact ball hid the nearer points: look further
    return min(best, far)


def _clearance_of(geom, x, R, pts: np.ndarray, target, contact_radius: float) -> float:
    if len(pts) == 0:
        return math.inf
    local = (pts - x) @ R  # world -> geom frame: R^T (p - x)
    if geom.kind not in _CLOSED_FORM:
        return _sampled(geom, x, R, pts, target, contact_radius)
    d, near = primitive_distance(geom.kind, geom.size, local)
    near_world = x + near @ R.T
    in_ball = np.linalg.norm(near_world - target, axis=1) <= contact_radius
    best = float(d[~in_ball].min()) if (~in_ball).any() else math.inf
    if in_ball.any():
        best = min(best, _sampled(geom, x, R, pts[in_ball], target, contact_radius))
    return best


def _sampled(geom, x, R, pts, target, contact_radius: float) -> float:
    """Distance from cloud points ``pts`` to the geom's surface samples outside the ball."""
    surf = x + geom.surface() @ R.T
    surf = surf[np.linalg.norm(surf - target, axis=1) > contact_radius]
    if len(surf) == 0 or len(pts) == 0:
        return math.inf
    d, _ = cKDTree(surf).query(pts)
    return float(d.min())


# ---------------------------------------------------------------------- the judge


class Judge:
    """The reference verdict of docking answers for one robot, cloud and target.

    ``judge(q)`` -> dict: feasible, reason, reach_error, clearance, closest_geom, radius,
    limit_violation, keypoint, and each criterion's ok flag. Thresholds as in ``judge``.
    """

    def __init__(
        self,
        robot: Any,
        points: np.ndarray | Cloud,
        target: Sequence[float],
        *,
        min_clearance: float = 0.02,
        reach_tol: float = 0.02,
        r_min: float | None = None,
        r_max: float | None = None,
        contact_radius: float = 0.1,
        arm: int = 0,
        offset: Sequence[float] | None = None,
        model: RobotModel | None = None,
    ):
        self.model = model or RobotModel(robot)
        self.cloud = points if isinstance(points, Cloud) else Cloud(points)
        self.target = np.asarray(target, np.float64)
        self.min_clearance, self.reach_tol = float(min_clearance), float(reach_tol)
        self.r_min = float(robot.r_min if r_min is None else r_min)
        self.r_max = float(robot.r_max if r_max is None else r_max)
        self.contact_radius = float(contact_radius)
        self.arm, self.offset = int(arm), offset

    def clearance(self, d: mujoco.MjData) -> tuple[float, str]:
        """Minimum clearance over the collision geoms (after ``forward``), and its geom."""
        best, name = math.inf, ""
        for g in self.model.geoms:
            x = np.array(d.geom_xpos[g.id], np.float64)
            R = np.array(d.geom_xmat[g.id], np.float64).reshape(3, 3)
            c = geom_clearance(g, x, R, self.cloud, self.target, self.contact_radius)
            if c < best:
                best, name = c, g.name
        return best, name

    def __call__(self, q: Sequence[float]) -> dict[str, Any]:
        q = np.asarray(q, np.float64)
        d = self.model.forward(q)
        ak = self.model._keypoint(d, self.arm, self.offset)
        base = np.array(d.xpos[self.model.base_body], np.float64)
        reach = float(np.linalg.norm(ak - self.target))
        radius = float(np.hypot(*(ak[:2] - base[:2])))
        clear, geom = self.clearance(d)
        over, joint = self.model.limit_violation(q)
        out = {
            "reach_error": reach,
            "clearance": clear,
            "closest_geom": geom,
            "radius": radius,
            "limit_violation": over,
            "keypoint": ak,
            "reach_ok": reach <= self.reach_tol,
            "clearance_ok": clear >= self.min_clearance,
            "radius_ok": self.r_min <= radius <= self.r_max,
            "limits_ok": over <= LIMIT_TOL,
        }
        out["feasible"] = all(
            out[k] for k in ("reach_ok", "clearance_ok", "radius_ok", "limits_ok")
        )
        out["reason"] = self._reason(out, joint)
        out["margin"] = self.margin(out)
        return out

    def margin(self, v: dict[str, Any]) -> float:
        """The smallest criterion margin (m; positive = every criterion met)."""
        return min(
            v["clearance"] - self.min_clearance,
            v["radius"] - self.r_min,
            self.r_max - v["radius"],
            self.reach_tol - v["reach_error"],
            -max(v["limit_violation"], 0.0),
        )

    def _reason(self, v: dict[str, Any], joint: int) -> str:
        why = []
        if not v["reach_ok"]:
            why.append(f"reach error {100 * v['reach_error']:.1f} cm > {100 * self.reach_tol:g} cm")
        if not v["clearance_ok"]:
            why.append(
                f"clearance {100 * v['clearance']:.1f} cm ({v['closest_geom']}) < "
                f"min_clearance {100 * self.min_clearance:g} cm"
            )
        if not v["radius_ok"]:
            why.append(f"radius {v['radius']:.3f} m outside [{self.r_min:g}, {self.r_max:g}] m")
        if not v["limits_ok"]:
            name = self.model.robot.joint_names[joint]
            why.append(f"joint {name} {v['limit_violation']:.3g} beyond its limit")
        return "; ".join(why)


def judge(
    robot: Any,
    points: np.ndarray,
    target: Sequence[float],
    q: Sequence[float],
    min_clearance: float = 0.02,
    reach_tol: float = 0.02,
    r_min: float | None = None,
    r_max: float | None = None,
    contact_radius: float = 0.1,
    *,
    arm: int = 0,
    offset: Sequence[float] | None = None,
) -> dict[str, Any]:
    """The reference verdict of one docking answer ``q`` (dof,) of ``robot`` (a motojax Robot)
    for ``target`` (3,) in the cloud ``points`` (N, 3).

    feasible: reach error <= ``reach_tol``, exact clearance of every collision geom outside the
    contact ball (``contact_radius`` around the target) >= ``min_clearance``, keypoint radius
    (horizontal, keypoint to the base body) in [r_min, r_max] (None: the robot's own), arm
    joints within their limits. Build a ``Judge`` to judge many answers of one problem.
    """
    j = Judge(
        robot,
        points,
        target,
        min_clearance=min_clearance,
        reach_tol=reach_tol,
        r_min=r_min,
        r_max=r_max,
        contact_radius=contact_radius,
        arm=arm,
        offset=offset,
    )
    return j(q)
