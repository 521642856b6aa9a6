"""ReKep-style keypoint proposals: k-means over (feature, position) within each mask, one
representative per cluster, merged when closer than ``merge_dist``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from motojax._validate import count as _positive_int
from motojax.keypoints._checks import _array, _fmt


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
