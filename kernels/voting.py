"""Keypoint geometry: pinhole back-projection, multi-view voting (Eq. 5), arm-keypoint offset.

Pure ``jnp`` functions for one view / one candidate set; ``motojax.keypoints`` validates on the
host, pads, vmaps and places ``jit``. Cameras use the OpenCV frame (x right, y down, z forward)
and pixel coordinates (u, v) = (column, row) with pixel centres at integers. Invalid values are
NaN, never a silent point at the origin.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class VoteResult(NamedTuple):
    """The winner of one vote.

    index: () int32 index of the winning scene point.
    count: () int32 number of valid candidates strictly within ``tau`` of it.
    """

    index: jnp.ndarray
    count: jnp.ndarray


def pixel_to_frame(
    uv: jnp.ndarray, z: jnp.ndarray, K: jnp.ndarray, T_frame_cam: jnp.ndarray
) -> jnp.ndarray:
    """Points at pixels ``uv`` (..., 2) and z-depths ``z`` (...,), in the frame of ``T_frame_cam``.

    K: (3, 3) pinhole intrinsics; T_frame_cam: (4, 4) camera-to-frame pose. Returns (..., 3).
    """
    uv1 = jnp.concatenate([uv, jnp.ones_like(uv[..., :1])], axis=-1)
    ray_cam = uv1 @ jnp.linalg.inv(K).T
    p_cam = ray_cam * z[..., None]
    return p_cam @ T_frame_cam[:3, :3].T + T_frame_cam[:3, 3]


def lookup_depth(uv: jnp.ndarray, depth: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Depth (m) at the nearest pixel to ``uv`` (..., 2) in ``depth`` (H, W) -> (z, inside).

    Rounds half up (pixel i covers [i - 0.5, i + 0.5)). Outside the image ``z`` is NaN.
    """
    height, width = depth.shape
    col = jnp.floor(uv[..., 0] + 0.5)
    row = jnp.floor(uv[..., 1] + 0.5)
    inside = (col >= 0) & (col <= width - 1) & (row >= 0) & (row <= height - 1)
    col_i = jnp.clip(jnp.nan_to_num(col), 0, width - 1).astype(jnp.int32)
    row_i = jnp.clip(jnp.nan_to_num(row), 0, height - 1).astype(jnp.int32)
    z = jnp.where(inside, depth[row_i, col_i], jnp.nan)
    return z, inside


def backproject(
    uv: jnp.ndarray,
    depth: jnp.ndarray,
    K: jnp.ndarray,
    T_world_cam: jnp.ndarray,
    depth_trunc: jnp.ndarray,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """World points seen at pixels ``uv`` (..., 2) of one depth image ``depth`` (H, W).

    K: (3, 3); T_world_cam: (4, 4) camera-to-world; depth_trunc: () largest valid depth (m).
    The ray goes through ``uv`` itself; the depth is read at the rounded pixel.
    Returns p_world (..., 3), NaN where invalid, and valid (...,) bool: inside the image and a
    depth that is finite, > 0 and <= ``depth_trunc``.
    """
    z, inside = lookup_depth(uv, depth)
    valid = inside & jnp.isfinite(z) & (z > 0) & (z <= depth_trunc)
    p_world = pixel_to_frame(uv, jnp.where(valid, z, 0.0), K, T_world_cam)
    return jnp.where(valid[..., None], p_world, jnp.nan), valid


def _finite_rows(candidates: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Candidates (C, 3) with non-finite rows zeroed, and the (C,) mask of finite rows."""
    valid = jnp.all(jnp.isfinite(candidates), axis=-1)
    return jnp.where(valid[:, None], candidates, 0.0), valid


def within(candidates: jnp.ndarray, point: jnp.ndarray, tau: jnp.ndarray) -> jnp.ndarray:
    """(C,) bool: candidate (C, 3) is finite and strictly within ``tau`` of ``point`` (3,)."""
    clean, valid = _finite_rows(candidates)
    d2 = jnp.sum(jnp.square(clean - point), axis=-1)
    return valid & (d2 < tau * tau)


def counts(
    candidates: jnp.ndarray, valid: jnp.ndarray, points: jnp.ndarray, tau: jnp.ndarray
) -> jnp.ndarray:
    """Eq. 5's inner sum: for each point (S, 3), the number of valid candidates (C, 3) within tau.

    Compares squared distances (d² < τ², the same test as d < τ). NaN points count 0.
    Returns (S,) int32.
    """
    d2 = jnp.sum(jnp.square(points[:, None, :] - candidates[None, :, :]), axis=-1)
    return jnp.sum((d2 < tau * tau) & valid, axis=-1, dtype=jnp.int32)


def vote(candidates: jnp.ndarray, point_chunks: jnp.ndarray, tau: jnp.ndarray) -> VoteResult:
    """Eq. 5, V(P_K, P) = argmax_i Σ_j 1[‖P(i) − P_K(j)‖ < τ], over chunks of scene points.

    candidates: (C, 3) P_K, non-finite rows ignored; point_chunks: (n_chunks, S, 3) the scene
    cloud P in order, the tail padded with NaN; tau: () threshold (m). Ties go to the lowest
    index. Memory is O(S·C): one chunk at a time.
    """
    clean, valid = _finite_rows(candidates)

    def best_in_chunk(points: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
        chunk_counts = counts(clean, valid, points, tau)
        i = jnp.argmax(chunk_counts)
        return chunk_counts[i], i.astype(jnp.int32)

    best_counts, best_local = jax.lax.map(best_in_chunk, point_chunks)
    c = jnp.argmax(best_counts).astype(jnp.int32)
    chunk = point_chunks.shape[1]
    return VoteResult(index=c * chunk + best_local[c], count=best_counts[c])


def offset_to_world(T_world_site: jnp.ndarray, offset_site: jnp.ndarray) -> jnp.ndarray:
    """Arm keypoint in the world: T_world_site (..., 4, 4) applied to offset_site (..., 3)."""
    rotated = jnp.einsum("...ij,...j->...i", T_world_site[..., :3, :3], offset_site)
    return rotated + T_world_site[..., :3, 3]
