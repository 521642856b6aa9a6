"""Back-projection, multi-view voting (Eq. 5), the fused target keypoint and the arm-keypoint
offset of a held tool or a wrist camera.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from motojax._validate import count as _positive_int
from motojax._validate import positive as _positive_finite
from motojax.kernels import voting
from motojax.keypoints._checks import _array, _depth_trunc, _fmt, _intrinsics, _pose

_backproject_views = jax.jit(jax.vmap(voting.backproject, in_axes=(0, 0, 0, 0, None)))


_vote_batch = jax.jit(jax.vmap(voting.vote, in_axes=(0, None, None)))


_within = jax.jit(voting.within)


_pixel_to_frame = jax.jit(voting.pixel_to_frame)


_offset_to_world = jax.jit(voting.offset_to_world)


def backproject(
    pixels: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    depth_trunc: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World points seen at ``pixels`` of depth images.

    One view: pixels (..., 2) as (u, v), depth (H, W), K (3, 3), T_world_cam (4, 4).
    Batched: pixels (views, V, 2), depth (views, H, W), K (3, 3) or (views, 3, 3),
    T_world_cam (4, 4) or (views, 4, 4) camera-to-world (OpenCV camera frame).
    The depth (z, metres) is read at the rounded pixel. Returns p_world (..., 3) float32, NaN
    where invalid, and valid (...,) bool: False for a pixel outside the image or a depth that is
    0, negative, NaN, inf or beyond ``depth_trunc``.
    """
    depth_arr = _array("depth", depth, (2, 3))
    batched = depth_arr.ndim == 3
    views = depth_arr.shape[0] if batched else 1
    uv = _array("pixels", pixels, 3 if batched else tuple(range(1, 8)), (2,))
    if batched and uv.shape[0] != views:
        raise ValueError(
            f"pixels must have shape (views, V, 2) with views={views} as in depth, "
            f"got shape {uv.shape}"
        )
    K_views = _views_of("K", _intrinsics("K", K, (2, 3) if batched else 2), views, 3)
    T_views = _views_of("T_world_cam", _pose("T_world_cam", T_world_cam, (2, 3)), views, 4)
    uv_views = uv.reshape(views, -1, 2)
    p_world, valid = _backproject_views(
        jnp.asarray(uv_views, jnp.float32),
        jnp.asarray(depth_arr.reshape(views, *depth_arr.shape[-2:]), jnp.float32),
        jnp.asarray(K_views, jnp.float32),
        jnp.asarray(T_views, jnp.float32),
        jnp.float32(_depth_trunc(depth_trunc)),
    )
    return np.asarray(p_world).reshape(*uv.shape[:-1], 3), np.asarray(valid).reshape(uv.shape[:-1])


def _views_of(name: str, arr: np.ndarray, views: int, n: int) -> np.ndarray:
    """(n, n) or (views, n, n) matrices as (views, n, n)."""
    if arr.ndim == 3 and arr.shape[0] != views:
        raise ValueError(
            f"{name} must have shape ({n}, {n}) or ({views}, {n}, {n}), got shape {arr.shape}"
        )
    return np.broadcast_to(arr, (views, n, n))


class Vote(NamedTuple):
    """Result of ``vote``: for candidates (..., C, 3), index (...) int, point (..., 3), count (...).

    Unbatched (candidates (C, 3)): index and count are ints and point a (3,) array.
    """

    index: int | np.ndarray
    point: np.ndarray
    count: int | np.ndarray


def vote(candidates: np.ndarray, points: np.ndarray, tau: float, chunk: int = 4096) -> Vote:
    """Eq. 5: the scene point with the most candidates strictly within ``tau`` (m).

    candidates: (..., C, 3) P_K; rows with NaN/inf (invalid back-projections) are ignored.
    points: (N, 3) finite scene cloud P. Ties go to the lowest index; with no valid candidate
    every count is 0 and the answer is index 0, count 0. Scene points are processed ``chunk``
    at a time (memory O(chunk · C)); one program is compiled per (batch, C, n_chunks, chunk).
    """
    tau = _positive_finite("tau", tau)
    chunk = _positive_int("chunk", chunk)
    cands = _array("candidates", candidates, tuple(range(2, 8)), (3,))
    p = _array("points", points, 2, (3,))
    if p.shape[0] == 0 or not np.all(np.isfinite(p)):
        raise ValueError(f"points must be a non-empty finite (N, 3) array, got {_fmt(p)}")
    batch = cands.shape[:-2]
    result = _vote_batch(
        jnp.asarray(cands.reshape(-1, *cands.shape[-2:]), jnp.float32),
        jnp.asarray(_chunked(p, chunk)),
        jnp.float32(tau),
    )
    index = np.asarray(result.index).reshape(batch)
    count = np.asarray(result.count).reshape(batch)
    point = p[index]
    if not batch:
        return Vote(index=int(index), point=point, count=int(count))
    return Vote(index=index, point=point, count=count)


def _chunked(points: np.ndarray, chunk: int) -> np.ndarray:
    """(N, 3) -> (ceil(N / chunk), chunk, 3) float32, the tail padded with NaN."""
    n_chunks = -(-points.shape[0] // chunk)
    padded = np.full((n_chunks * chunk, 3), np.nan, dtype=np.float32)
    padded[: points.shape[0]] = points
    return padded.reshape(n_chunks, chunk, 3)


@dataclasses.dataclass(frozen=True, eq=False)
class View:
    """One RGB-D view of the target object with the VLM's selected pixels.

    rgb: (H, W, 3) uint8 or None; depth: (H, W) z-depth (m); K: (3, 3) pinhole intrinsics;
    T_world_cam: (4, 4) camera-to-world (OpenCV frame); pixels: (V, 2) selected (u, v).
    Validated on construction.
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    pixels: np.ndarray

    def __post_init__(self) -> None:
        depth = _array("depth", self.depth, 2)
        if self.rgb is not None:
            rgb = np.asarray(self.rgb)
            if rgb.shape != (*depth.shape, 3) or rgb.dtype != np.uint8:
                raise ValueError(
                    f"rgb must be None or a uint8 array of shape {(*depth.shape, 3)}, "
                    f"got {rgb.dtype} of shape {rgb.shape}"
                )
            object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "K", _intrinsics("K", self.K))
        object.__setattr__(self, "T_world_cam", _pose("T_world_cam", self.T_world_cam))
        object.__setattr__(self, "pixels", _array("pixels", self.pixels, 2, (2,)))


class TargetKeypoint(NamedTuple):
    """The voted target keypoint (TK) of ``target_keypoint``.

    point: (3,) TK in the world; count: candidates within tau of it; index: its row in
    ``scene_points``; per_view_agreement: (views,) fraction of each view's valid candidates
    within tau of TK (NaN for a view without one); candidates: (n, 3) P_K, all views' selected
    pixels back-projected (NaN where invalid); candidate_view: (n,) the view of each candidate;
    scene_points: (N, 3) the fused cloud P voted over.
    """

    point: np.ndarray
    count: int
    index: int
    per_view_agreement: np.ndarray
    candidates: np.ndarray
    candidate_view: np.ndarray
    scene_points: np.ndarray


def target_keypoint(
    views: Sequence[View],
    tau: float = 0.03,
    *,
    stride: int = 1,
    depth_trunc: float | None = None,
    scene_points: np.ndarray | None = None,
    chunk: int = 4096,
) -> TargetKeypoint:
    """The multi-view TK step (Section 4.2, Eq. 5).

    Back-projects each view's selected pixels (P_K), fuses the scene cloud P from every valid
    pixel of every depth image (every ``stride``-th row and column), or uses ``scene_points``
    (N, 3) if given, and votes. Raises ValueError if no selected pixel has a valid depth.
    """
    tau = _positive_finite("tau", tau)
    stride = _positive_int("stride", stride)
    if len(views) == 0 or not all(isinstance(v, View) for v in views):
        raise ValueError(f"views must be a non-empty sequence of View, got {views!r}")
    per_view = [_backproject_view(v, v.pixels, depth_trunc) for v in views]
    candidates = np.concatenate(per_view, axis=0)
    candidate_view = np.repeat(np.arange(len(views)), [len(c) for c in per_view])
    if not np.any(np.isfinite(candidates[:, 0])):
        raise ValueError("views have no selected pixel with a valid depth: nothing to vote with")
    if scene_points is None:
        scene_points = _fuse(views, stride, depth_trunc)
    result = vote(candidates, scene_points, tau, chunk=chunk)
    return TargetKeypoint(
        point=result.point,
        count=result.count,
        index=result.index,
        per_view_agreement=_agreement(per_view, result.point, tau),
        candidates=candidates,
        candidate_view=candidate_view,
        scene_points=np.asarray(scene_points, dtype=np.float32),
    )


def _backproject_view(view: View, uv: np.ndarray, depth_trunc: float | None) -> np.ndarray:
    """(V, 2) pixels of one view -> (V, 3) world points, NaN where invalid."""
    p_world, _ = backproject(uv, view.depth, view.K, view.T_world_cam, depth_trunc)
    return p_world


def _fuse(views: Sequence[View], stride: int, depth_trunc: float | None) -> np.ndarray:
    """(N, 3) valid world points of every ``stride``-th pixel of every view."""
    clouds = []
    for view in views:
        height, width = view.depth.shape
        rows, cols = np.mgrid[0:height:stride, 0:width:stride]
        uv = np.stack([cols.ravel(), rows.ravel()], axis=-1)
        p_world, valid = backproject(uv, view.depth, view.K, view.T_world_cam, depth_trunc)
        clouds.append(p_world[valid])
    cloud = np.concatenate(clouds, axis=0)
    if cloud.shape[0] == 0:
        raise ValueError("views have no valid depth pixel: the fused scene cloud is empty")
    return cloud


def _agreement(per_view: list[np.ndarray], point: np.ndarray, tau: float) -> np.ndarray:
    """(views,) fraction of each view's valid candidates strictly within tau of ``point``."""
    fractions = []
    for candidates in per_view:
        n_valid = int(np.sum(np.all(np.isfinite(candidates), axis=-1)))
        agree = _within(jnp.asarray(candidates, jnp.float32), jnp.asarray(point), jnp.float32(tau))
        fractions.append(np.sum(np.asarray(agree)) / n_valid if n_valid else np.nan)
    return np.asarray(fractions, dtype=np.float64)


def arm_keypoint_offset(
    pixel: np.ndarray, depth: float | np.ndarray, K: np.ndarray, T_site_cam: np.ndarray
) -> np.ndarray:
    """The point a wrist camera sees at ``pixel`` (2,) = (u, v), in the gripper-site frame.

    depth: the z-depth (m) at the pixel, or a depth image (H, W) read at the rounded pixel.
    K: (3, 3); T_site_cam: (4, 4) camera-to-site (OpenCV camera frame). Returns (3,) float32.
    """
    uv = _array("pixel", pixel, 1, (2,))
    K = _intrinsics("K", K)
    T_site_cam = _pose("T_site_cam", T_site_cam)
    z = _pixel_depth(uv, depth)
    p_site = _pixel_to_frame(
        jnp.asarray(uv, jnp.float32),
        jnp.float32(z),
        jnp.asarray(K, jnp.float32),
        jnp.asarray(T_site_cam, jnp.float32),
    )
    return np.asarray(p_site)


def _pixel_depth(uv: np.ndarray, depth: float | np.ndarray) -> float:
    """A valid z-depth (m) for ``uv``: the scalar itself, or the image value at the pixel."""
    d = _array("depth", depth, (0, 2))
    if d.ndim == 2:
        z, _ = voting.lookup_depth(jnp.asarray(uv), jnp.asarray(d))
        d = np.asarray(z)
    return _positive_finite(f"depth at pixel {tuple(uv.tolist())}", float(d))


def offset_to_world(T_world_site: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """World position of an AK offset: T_world_site (..., 4, 4) applied to offset (3,) or (..., 3).

    Inside jitted solver code call ``motojax.kernels.voting.offset_to_world`` directly.
    """
    T = _pose("T_world_site", T_world_site, tuple(range(2, 8)))
    offset_site = _array("offset", offset, tuple(range(1, 8)), (3,))
    if not np.all(np.isfinite(offset_site)):
        raise ValueError(f"offset must be finite, got {_fmt(offset_site)}")
    return np.asarray(
        _offset_to_world(jnp.asarray(T, jnp.float32), jnp.asarray(offset_site, jnp.float32))
    )
