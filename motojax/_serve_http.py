"""The service's HTTP side without Ray: request checks (each 4xx names the field and the value),
scene ids by content hash, and results shaped as ROS messages (PoseStamped, JointState)."""

import hashlib
import io
import json
import math
from typing import Any

import numpy as np

import motojax as mj

MAX_SEED = 2**31


FRAME_ID = "map"


class InputError(ValueError):
    """A request the service cannot take: ``status`` 422 (bad value) or 404 (unknown scene)."""

    def __init__(self, message: str, status: int = 422):
        super().__init__(message)
        self.status = status


def pose_stamped(base: Any, frame_id: str = FRAME_ID) -> dict[str, Any]:
    """A base pose (x, y, yaw) as a ``geometry_msgs/PoseStamped``-shaped dict (z = 0,
    orientation the quaternion of a rotation by yaw about z)."""
    x, y, yaw = (float(v) for v in base[:3])
    return {
        "header": {"frame_id": frame_id},
        "pose": {
            "position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)},
        },
    }


def joint_state(names: Any, values: Any) -> dict[str, Any]:
    """Arm joints as a ``sensor_msgs/JointState``-shaped dict (positions in m or rad)."""
    return {"name": list(names), "position": [float(v) for v in values]}


def result_json(robot: mj.Robot, result: mj.DockingResult, **extra: Any) -> dict[str, Any]:
    """``result.to_dict()`` with ``base`` {"x", "y", "yaw"}, ``base_pose`` (PoseStamped),
    ``arm`` (JointState) and ``extra`` keys; JSON-ready."""
    out = result.to_dict()
    x, y, yaw = (float(v) for v in result.base)
    out["base"] = {"x": x, "y": y, "yaw": yaw}
    out["base_pose"] = pose_stamped(result.base)
    out["arm"] = joint_state(robot.arm_joint_names, result.arm)
    return json.loads(json.dumps({**out, **extra}, default=_plain))


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def scene_id(points: np.ndarray, voxel_size: float) -> str:
    """Content hash of a (N, 3) float32 cloud and its voxel size."""
    h = hashlib.sha256(np.ascontiguousarray(points, dtype=np.float32).tobytes())
    h.update(repr(float(voxel_size)).encode())
    return h.hexdigest()[:32]


def check_points(points: Any, field: str = "points") -> np.ndarray:
    """(N, 3) float32 points with at least one finite row, or InputError naming ``field``."""
    try:
        arr = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError):
        raise InputError(f"{field}: expected a list of [x, y, z] numbers") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise InputError(f"{field}: expected shape (N, 3) with N >= 1, got shape {arr.shape}")
    if not np.isfinite(arr).all(axis=1).any():
        raise InputError(f"{field}: no finite point among {arr.shape[0]}")
    return arr


def check_voxel(value: Any, voxel: float) -> float:
    """The scene's voxel size, which must be the service's (another compiles a new program)."""
    if value is None:
        return voxel
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"voxel_size: expected a number, got {value!r}") from None
    if not math.isclose(v, voxel, rel_tol=1e-9):
        raise InputError(
            f"voxel_size: this service solves at {voxel} m (motojax serve --voxel), got {value!r}"
        )
    return voxel


def read_body(body: bytes) -> np.ndarray:
    """(N, 3) points from an ``.npy`` or point-cloud ``.ply`` request body."""
    if body.startswith(b"\x93NUMPY"):
        try:
            return check_points(np.load(io.BytesIO(body), allow_pickle=False), "body (.npy)")
        except ValueError as err:
            if isinstance(err, InputError):
                raise
            raise InputError(f"body (.npy): could not read ({err})") from None
    if body.startswith(b"ply"):
        import trimesh

        try:
            cloud = trimesh.load(io.BytesIO(body), file_type="ply")
        except Exception as err:  # trimesh raises anything on corrupt input
            raise InputError(f"body (.ply): could not read ({type(err).__name__}: {err})") from None
        if getattr(cloud, "faces", None) is not None and len(cloud.faces):
            raise InputError("body (.ply): a mesh; send a point-cloud PLY or .npy points")
        return check_points(getattr(cloud, "vertices", np.zeros((0, 3))), "body (.ply)")
    raise InputError(
        f"body: expected JSON, .npy or .ply, got {len(body)} bytes starting {body[:8]!r}"
    )


def check_dock(body: Any, info: dict[str, Any]) -> dict[str, Any]:
    """A ``/dock`` request checked against the robot (``Solver.info``): the job a Solver takes,
    or InputError naming the field and the value."""
    if not isinstance(body, dict):
        raise InputError(f"body: expected a JSON object, got {type(body).__name__}")
    unknown = sorted(set(body) - {"scene_id", "target", "start", "seed", "arm"})
    if unknown:
        raise InputError(f"{unknown[0]}: unknown field; fields: scene_id, target, start, seed, arm")
    sid = body.get("scene_id")
    if not isinstance(sid, str) or not sid:
        raise InputError(f"scene_id: expected the id from POST /scenes, got {sid!r}")
    target = _numbers("target", body.get("target"), 3)
    start = body.get("start")
    if start is not None:
        start = _numbers("start", start, info["dof"], names=info["joint_names"])
    seed = body.get("seed")
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < MAX_SEED
    ):
        raise InputError(f"seed: expected an integer in [0, 2**31), got {seed!r}")
    arm = body.get("arm")
    if arm is not None and arm not in info["arm_names"]:
        raise InputError(f"arm: expected one of {info['arm_names']} (or none), got {arm!r}")
    return {"scene_id": sid, "target": target, "start": start, "seed": seed, "arm": arm}


def _numbers(field: str, value: Any, count: int, names: Any = None) -> list[float]:
    what = f"{count} numbers" + (f" {list(names)}" if names is not None else "")
    ok = isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    )
    if not ok or len(value) != count:
        raise InputError(f"{field}: expected {what}, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise InputError(f"{field}: numbers must be finite, got {value!r}")
    return [float(v) for v in value]
