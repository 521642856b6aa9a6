"""Keypoints for docking (MoTo, Section 4.2): back-projection, multi-view voting, AK transform,
ReKep-style proposals, marks for a VLM, selectors and the dual-arm choice.

Host-side API: inputs are validated here once (``ValueError`` names the argument and value), then
handed to the jitted kernels of ``motojax.kernels.voting``. Cameras use the OpenCV frame (x right,
y down, z forward); pixels are (u, v) = (column, row) with pixel centres at integers; depth is
z-depth in metres. Outputs are NumPy arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from motojax.kernels import voting

__all__ = [
    "NearestToHintSelector",
    "Proposals",
    "ScriptedSelector",
    "Selector",
    "TargetKeypoint",
    "View",
    "Vote",
    "arm_keypoint_offset",
    "backproject",
    "choose_arm",
    "draw_marks",
    "offset_to_world",
    "propose",
    "target_keypoint",
    "vote",
]

_backproject_views = jax.jit(jax.vmap(voting.backproject, in_axes=(0, 0, 0, 0, None)))
_vote_batch = jax.jit(jax.vmap(voting.vote, in_axes=(0, None, None)))
_within = jax.jit(voting.within)
_pixel_to_frame = jax.jit(voting.pixel_to_frame)
_offset_to_world = jax.jit(voting.offset_to_world)


# --------------------------------------------------------------------------------------------
# Validation (host boundary)


def _fmt(value: object) -> str:
    if isinstance(value, np.ndarray) and value.size > 16:
        return f"array of shape {value.shape}"
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=6, separator=", ").replace("\n", "")
    return repr(value)


def _positive_finite(name: str, value: object) -> float:
    """A positive finite float, else ValueError naming ``name``."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}") from None
    if not (np.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return x


def _positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _array(name: str, value: object, ndim: int | tuple[int, ...], tail: tuple = ()) -> np.ndarray:
    """``value`` as a float64 array with ``ndim`` dimensions ending in ``tail``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array, got {value!r}") from None
    ndims = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in ndims or arr.shape[arr.ndim - len(tail) :] != tail:
        want = " or ".join(f"{d}-D" for d in ndims)
        raise ValueError(f"{name} must be a {want} array ending in {tail}, got shape {arr.shape}")
    return arr


def _intrinsics(name: str, value: object, ndim: int | tuple[int, ...] = 2) -> np.ndarray:
    """Pinhole K (..., 3, 3): finite, last row [0, 0, 1], non-singular."""
    K = _array(name, value, ndim, (3, 3))
    for k in K.reshape(-1, 3, 3):
        ok = np.all(np.isfinite(k)) and np.allclose(k[2], [0, 0, 1], atol=1e-9)
        if not ok or np.linalg.cond(k) > 1e12:
            raise ValueError(
                f"{name} must be a finite, non-singular 3x3 pinhole matrix with last row "
                f"[0, 0, 1], got {_fmt(k)}"
            )
    return K


def _pose(name: str, value: object, ndim: int | tuple[int, ...] = 2) -> np.ndarray:
    """Rigid transform (..., 4, 4): R orthonormal (1e-4), det R = +1, last row [0, 0, 0, 1]."""
    T = _array(name, value, ndim, (4, 4))
    for t in T.reshape(-1, 4, 4):
        R = t[:3, :3]
        rigid = (
            np.all(np.isfinite(t))
            and np.allclose(t[3], [0, 0, 0, 1], rtol=0, atol=1e-6)
            and np.allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-4)
            and np.linalg.det(R) > 0
        )
        if not rigid:
            raise ValueError(
                f"{name} must be a rigid 4x4 transform (orthonormal rotation within 1e-4, "
                f"det +1, last row [0, 0, 0, 1]), got {_fmt(t)}"
            )
    return T


def _depth_trunc(value: float | None) -> float:
    return np.inf if value is None else _positive_finite("depth_trunc", value)


# --------------------------------------------------------------------------------------------
# Back-projection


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


# --------------------------------------------------------------------------------------------
# Voting (Eq. 5)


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


# --------------------------------------------------------------------------------------------
# Multi-view target keypoint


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


# --------------------------------------------------------------------------------------------
# Arm keypoint (AK) transform Γ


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


# --------------------------------------------------------------------------------------------
# Keypoint proposals (ReKep-style clustering)


class Proposals(NamedTuple):
    """Keypoint proposals: pixels (n, 2) int (u, v), points (n, 3), mask_id (n,) int."""

    pixels: np.ndarray
    points: np.ndarray
    mask_id: np.ndarray


def propose(
    features: np.ndarray,
    masks: np.ndarray,
    points: np.ndarray,
    k: int = 5,
    merge_dist: float = 0.06,
    seed: int = 0,
    *,
    iters: int = 30,
    restarts: int = 4,
) -> Proposals:
    """Keypoint proposals as in ReKep: per mask, cluster features joined with position.

    features: (H, W, C) per-pixel features of any backbone; masks: (M, H, W) bool part masks;
    points: (H, W, 3) world points of the pixels (NaN where depth is invalid; such pixels are
    skipped). Per mask: PCA of the member features to 3 dims, each dim and the member xyz
    min-max normalised, k-means (k-means++ seeding, ``iters`` Lloyd steps, best of ``restarts``
    by inertia), the member nearest each centre. Candidates closer than ``merge_dist`` (m) in 3-D
    to an earlier kept one are dropped. Deterministic for a given ``seed``.
    """
    feats, member_masks, p = _proposal_inputs(features, masks, points)
    k = _positive_int("k", k)
    iters = _positive_int("iters", iters)
    restarts = _positive_int("restarts", restarts)
    merge_dist = _non_negative("merge_dist", merge_dist)
    seeds = np.random.SeedSequence(seed).spawn(len(member_masks))
    pixels, mask_ids = [], []
    for mask_id, (mask, mask_seed) in enumerate(zip(member_masks, seeds, strict=True)):
        rows, cols = np.nonzero(mask & np.all(np.isfinite(p), axis=-1))
        if rows.size == 0:
            continue
        x = _cluster_space(feats[rows, cols], p[rows, cols])
        rng = np.random.default_rng(mask_seed)
        for member in _kmeans_representatives(rng, x, k, iters, restarts):
            pixels.append((cols[member], rows[member]))
            mask_ids.append(mask_id)
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1, 2)
    keep = _merge(p[pix[:, 1], pix[:, 0]], merge_dist)
    return Proposals(
        pixels=pix[keep],
        points=p[pix[keep, 1], pix[keep, 0]],
        mask_id=np.asarray(mask_ids, dtype=np.int64)[keep],
    )


def _non_negative(name: str, value: object) -> float:
    x = float(value)
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return x


def _proposal_inputs(
    features: object, masks: object, points: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    feats = _array("features", features, 3)
    if not np.all(np.isfinite(feats)):
        raise ValueError(f"features must be finite, got {_fmt(feats)}")
    height, width = feats.shape[:2]
    m = np.asarray(masks)
    if m.dtype != np.bool_ or m.ndim != 3 or m.shape[1:] != (height, width):
        raise ValueError(
            f"masks must be a bool array of shape (M, {height}, {width}), "
            f"got {m.dtype} of shape {m.shape}"
        )
    p = _array("points", points, 3, (3,))
    if p.shape[:2] != (height, width):
        raise ValueError(f"points must have shape ({height}, {width}, 3), got shape {p.shape}")
    return feats, m, p


def _minmax(x: np.ndarray) -> np.ndarray:
    """Each column of (n, d) scaled to [0, 1]; a constant column becomes 0."""
    span = np.ptp(x, axis=0)
    return (x - x.min(axis=0)) / np.where(span > 0, span, 1.0)


def _pca3(x: np.ndarray) -> np.ndarray:
    """(n, C) centred and projected on its top 3 principal axes -> (n, 3), zero-padded."""
    centred = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    projected = centred @ vt[:3].T
    return np.pad(projected, ((0, 0), (0, 3 - projected.shape[1])))


def _cluster_space(feats: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Members' clustering coordinates (n, 6): normalised PCA features and normalised xyz."""
    return np.concatenate([_minmax(_pca3(feats)), _minmax(p)], axis=-1)


def _kmeans_pp(rng: np.random.Generator, x: np.ndarray, k: int) -> np.ndarray:
    """k-means++ seeding: up to k centres (fewer if x has fewer distinct rows) -> (k', d)."""
    centres = [x[rng.integers(x.shape[0])]]
    d2 = np.sum((x - centres[0]) ** 2, axis=-1)
    while len(centres) < k and d2.sum() > 0:
        centres.append(x[rng.choice(x.shape[0], p=d2 / d2.sum())])
        d2 = np.minimum(d2, np.sum((x - centres[-1]) ** 2, axis=-1))
    return np.asarray(centres)


def _sq_dists(x: np.ndarray, centres: np.ndarray) -> np.ndarray:
    return np.sum((x[:, None, :] - centres[None, :, :]) ** 2, axis=-1)


def _lloyd(x: np.ndarray, centres: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """``iters`` Lloyd steps (an empty cluster keeps its centre) -> (centres, labels)."""
    for _ in range(iters):
        labels = np.argmin(_sq_dists(x, centres), axis=-1)
        for j in range(centres.shape[0]):
            if np.any(labels == j):
                centres[j] = x[labels == j].mean(axis=0)
    return centres, np.argmin(_sq_dists(x, centres), axis=-1)


def _kmeans_representatives(
    rng: np.random.Generator, x: np.ndarray, k: int, iters: int, restarts: int
) -> list[int]:
    """Rows of x (n, d) nearest each k-means centre, best of ``restarts`` runs by inertia."""
    best, best_inertia = None, np.inf
    for _ in range(restarts):
        centres, labels = _lloyd(x, _kmeans_pp(rng, x, k), iters)
        inertia = np.sum((x - centres[labels]) ** 2)
        if inertia < best_inertia:
            best, best_inertia = (centres, labels), inertia
    centres, labels = best
    d2 = _sq_dists(x, centres)
    reps = []
    for j in range(centres.shape[0]):
        members = np.flatnonzero(labels == j)
        if members.size:
            reps.append(int(members[np.argmin(d2[members, j])]))
    return reps


def _merge(p: np.ndarray, merge_dist: float) -> np.ndarray:
    """Indices of points (n, 3) kept greedily in order: each at least merge_dist from the kept."""
    keep: list[int] = []
    for i in range(p.shape[0]):
        if all(np.linalg.norm(p[i] - p[j]) >= merge_dist for j in keep):
            keep.append(i)
    return np.asarray(keep, dtype=np.int64)


# --------------------------------------------------------------------------------------------
# Marks and selectors


@runtime_checkable
class Selector(Protocol):
    """Chooses ``n`` of the marked candidates for an instruction (a VLM, a script, a rule)."""

    def select(
        self, image: np.ndarray, instruction: str, candidates: np.ndarray, n: int
    ) -> list[int]:
        """image: (H, W, 3) uint8 with marks; candidates: (n_candidates, 2) (u, v) pixels.

        Returns up to n indices into ``candidates``, most relevant first.
        """
        ...


class ScriptedSelector:
    """Returns a fixed list of candidate indices (tests, replays, human labels)."""

    def __init__(self, indices: Sequence[int]) -> None:
        self.indices = [int(i) for i in indices]

    def select(
        self, image: np.ndarray, instruction: str, candidates: np.ndarray, n: int
    ) -> list[int]:
        """The first n scripted indices; ValueError if one is not a candidate index."""
        n_candidates = len(candidates)
        bad = [i for i in self.indices if not 0 <= i < n_candidates]
        if bad:
            raise ValueError(f"indices must lie in [0, {n_candidates}), got {bad}")
        return self.indices[:n]


class NearestToHintSelector:
    """Picks the candidates nearest a 3-D hint (e.g. an object centre from a detector).

    hint_xyz: (3,) world hint; points: (n_candidates, 3) world points of the candidates (NaN
    rows are never picked).
    """

    def __init__(self, hint_xyz: np.ndarray, points: np.ndarray) -> None:
        self.hint_xyz = _array("hint_xyz", hint_xyz, 1, (3,))
        self.points = _array("points", points, 2, (3,))

    def select(
        self, image: np.ndarray, instruction: str, candidates: np.ndarray, n: int
    ) -> list[int]:
        """Indices of the n valid candidates nearest the hint, nearest first (ties: lowest)."""
        if len(candidates) != len(self.points):
            raise ValueError(
                f"candidates must match the {len(self.points)} points given, got {len(candidates)}"
            )
        dist = np.linalg.norm(self.points - self.hint_xyz, axis=-1)
        order = np.argsort(np.where(np.isfinite(dist), dist, np.inf), kind="stable")
        return [int(i) for i in order[np.isfinite(dist[order])][:n]]


_GLYPHS = {  # 5 x 7 bitmaps, one string per row
    "0": ("01110", "10001", "10011", "10101", "11001", "10001", "01110"),
    "1": ("00100", "01100", "00100", "00100", "00100", "00100", "01110"),
    "2": ("01110", "10001", "00001", "00010", "00100", "01000", "11111"),
    "3": ("11110", "00001", "00001", "01110", "00001", "00001", "11110"),
    "4": ("00010", "00110", "01010", "10010", "11111", "00010", "00010"),
    "5": ("11111", "10000", "11110", "00001", "00001", "10001", "01110"),
    "6": ("00110", "01000", "10000", "11110", "10001", "10001", "01110"),
    "7": ("11111", "00001", "00010", "00100", "01000", "01000", "01000"),
    "8": ("01110", "10001", "10001", "01110", "10001", "10001", "01110"),
    "9": ("01110", "10001", "10001", "01111", "00001", "00010", "01100"),
}
_MARK_FILL = np.array([255, 255, 255], dtype=np.uint8)
_MARK_RING = np.array([230, 25, 25], dtype=np.uint8)
_MARK_TEXT = np.array([0, 0, 0], dtype=np.uint8)


def _text_bitmap(text: str, scale: int) -> np.ndarray:
    """(7·scale, (6·len − 1)·scale) bool bitmap of a digit string, one column between glyphs."""
    glyphs = [np.array([[c == "1" for c in row] for row in _GLYPHS[ch]]) for ch in text]
    gap = np.zeros((7, 1), dtype=bool)
    joined = np.concatenate([g for glyph in glyphs for g in (glyph, gap)][:-1], axis=1)
    return np.kron(joined, np.ones((scale, scale), dtype=bool))


def _paint(image: np.ndarray, top: int, left: int, mask: np.ndarray, colour: np.ndarray) -> None:
    """Paint ``colour`` where ``mask`` is True, its corner at (top, left), clipped to the image."""
    height, width = image.shape[:2]
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + mask.shape[0], height), min(left + mask.shape[1], width)
    if r0 < r1 and c0 < c1:
        region = image[r0:r1, c0:c1]
        region[mask[r0 - top : r1 - top, c0 - left : c1 - left]] = colour


def _draw_mark(image: np.ndarray, u: int, v: int, text: str, scale: int) -> None:
    """A white disc with a red ring at (u, v) and ``text`` centred in black."""
    bitmap = _text_bitmap(text, scale)
    radius = int(np.ceil(np.hypot(*bitmap.shape) / 2)) + 2 * scale
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    r = np.hypot(yy, xx)
    _paint(image, v - radius, u - radius, r <= radius, _MARK_RING)
    _paint(image, v - radius, u - radius, r <= radius - scale, _MARK_FILL)
    _paint(image, v - bitmap.shape[0] // 2, u - bitmap.shape[1] // 2, bitmap, _MARK_TEXT)


def draw_marks(
    image: np.ndarray, pixels: np.ndarray, labels: Sequence[int | str] | None = None
) -> np.ndarray:
    """Numbered marks on a copy of ``image`` (H, W, 3) uint8 at ``pixels`` (n, 2) (u, v).

    Each mark is a white disc with a red ring and its label (digits; default 0..n-1) in black,
    drawn with a built-in 5x7 bitmap font scaled to the image. Returns (H, W, 3) uint8.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be an (H, W, 3) uint8 array, got {img.dtype} {img.shape}")
    uv = _array("pixels", pixels, 2, (2,))
    if not np.all(np.isfinite(uv)):
        raise ValueError(f"pixels must be finite, got {_fmt(uv)}")
    texts = [str(i) for i in range(len(uv))] if labels is None else [str(s) for s in labels]
    if len(texts) != len(uv) or not all(t.isdigit() and t.isascii() for t in texts):
        raise ValueError(f"labels must be {len(uv)} non-negative integers, got {labels!r}")
    scale = max(1, min(img.shape[:2]) // 160)
    out = img.copy()
    for (u, v), text in zip(np.floor(uv + 0.5).astype(int), texts, strict=True):
        _draw_mark(out, int(u), int(v), text, scale)
    return out


# --------------------------------------------------------------------------------------------
# Dual-arm choice


ArmSelector = Callable[[str, Mapping[str, float], Mapping[str, str]], str]


def choose_arm(
    instruction: str,
    distances: Mapping[str, float],
    gripper_contents: Mapping[str, str],
    arm_selector: ArmSelector | None = None,
) -> str:
    """Which arm serves ``instruction``.

    distances: arm name -> distance (m) from its end-effector to the target; gripper_contents:
    arm name -> what it holds ("empty" if nothing). Default rule: the nearest arm whose gripper
    is empty, else the nearest arm (ties: first in ``distances``). With ``arm_selector`` (e.g. a
    VLM classifier), its answer is used after checking it names an arm.
    """
    dist = _arm_distances(distances, gripper_contents)
    if arm_selector is not None:
        arm = arm_selector(instruction, dict(dist), dict(gripper_contents))
        if arm not in dist:
            raise ValueError(f"arm_selector must return one of {sorted(dist)}, got {arm!r}")
        return arm
    empty = [a for a in dist if str(gripper_contents[a]).strip().lower() == "empty"]
    pool = empty or list(dist)
    return min(pool, key=lambda a: dist[a])


def _arm_distances(
    distances: Mapping[str, float], gripper_contents: Mapping[str, str]
) -> dict[str, float]:
    if not distances:
        raise ValueError(f"distances must name at least one arm, got {distances!r}")
    if set(distances) != set(gripper_contents):
        raise ValueError(
            f"gripper_contents must have the arms of distances {sorted(distances)}, "
            f"got {sorted(gripper_contents)}"
        )
    dist = {}
    for arm, d in distances.items():
        value = float(d)
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"distances[{arm!r}] must be a non-negative finite number, got {d!r}")
        dist[arm] = value
    return dist
