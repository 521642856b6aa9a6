"""RGB-D frames and a backbone-free default proposer (colour and surface-normal features,
depth-discontinuity segments as masks), so the loop from views runs without a model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from motojax._validate import count as _positive_int
from motojax.keypoints._checks import _array, _fmt, _intrinsics, _pose
from motojax.keypoints.geometry import backproject
from motojax.keypoints.proposals import Proposals, propose

DEPTH_RANGE = (0.05, 20.0)  # plausible median z-depth (m) of an RGB-D view; outside: wrong unit


_JUMP_ABS, _JUMP_REL = 0.02, 0.03  # a depth step > 2 cm + 3 % of the depth splits segments


_CREASE_DEG = 35.0  # neighbours whose normals differ by more split segments (faces of a box)


_MIN_SEGMENT = 30  # pixels; smaller segments are dropped


_MAX_SEGMENTS = 24  # largest first


def check_depth_units(
    name: str, depth: np.ndarray, hint: str = "millimetres? divide by 1000"
) -> float:
    """The median valid depth of ``depth`` (H, W), in metres; ValueError naming ``name`` when no
    pixel is valid or the median lies outside ``DEPTH_RANGE`` (millimetres read as metres; the
    message then ends with ``hint``)."""
    valid = depth[np.isfinite(depth) & (depth > 0)]
    if valid.size == 0:
        raise ValueError(f"{name} has no valid pixel (finite and > 0)")
    median = float(np.median(valid))
    low, high = DEPTH_RANGE
    if not low <= median <= high:
        raise ValueError(
            f"{name} must be z-depth in metres: its median valid depth {median:.4g} is outside "
            f"the plausible {low}-{high} m" + (f" ({hint})" if median > high else "")
        )
    return median


@dataclasses.dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D frame for ``motojax.pipeline.dock_from_views``.

    rgb: (H, W, 3) uint8; depth: (H, W) z-depth (m; 0, NaN or inf where invalid); K: (3, 3)
    pinhole intrinsics; T_world_cam: (4, 4) camera-to-world (OpenCV frame). features: (H, W, C)
    per-pixel features of a backbone (DINOv2 in the paper) or None for ``default_features``;
    masks: (M, H, W) bool part masks (SAM in the paper) or None for ``depth_segments``.
    Validated on construction; a depth whose median is not a plausible distance in metres is
    refused (``check_depth_units``).
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray
    features: np.ndarray | None = None
    masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        depth = _array("depth", self.depth, 2)
        check_depth_units("depth", depth)
        rgb = np.asarray(self.rgb)
        if rgb.shape != (*depth.shape, 3) or rgb.dtype != np.uint8:
            raise ValueError(
                f"rgb must be a uint8 array of shape {(*depth.shape, 3)}, "
                f"got {rgb.dtype} of shape {rgb.shape}"
            )
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "K", _intrinsics("K", self.K))
        object.__setattr__(self, "T_world_cam", _pose("T_world_cam", self.T_world_cam))
        if self.features is not None:
            feats = _array("features", self.features, 3)
            if feats.shape[:2] != depth.shape or not np.all(np.isfinite(feats)):
                raise ValueError(
                    f"features must be finite of shape ({depth.shape[0]}, {depth.shape[1]}, C), "
                    f"got {_fmt(feats)}"
                )
            object.__setattr__(self, "features", feats)
        if self.masks is not None:
            m = np.asarray(self.masks)
            if m.dtype != np.bool_ or m.ndim != 3 or m.shape[1:] != depth.shape:
                raise ValueError(
                    f"masks must be a bool array of shape (M, {depth.shape[0]}, "
                    f"{depth.shape[1]}), got {m.dtype} of shape {m.shape}"
                )
            object.__setattr__(self, "masks", m)

    def points(self, depth_trunc: float | None = None) -> np.ndarray:
        """(H, W, 3) world points of every pixel, NaN where the depth is invalid."""
        height, width = self.depth.shape
        rows, cols = np.mgrid[0:height, 0:width]
        uv = np.stack([cols, rows], axis=-1)
        p_world, _ = backproject(uv, self.depth, self.K, self.T_world_cam, depth_trunc)
        return p_world


def surface_normals(points: np.ndarray) -> np.ndarray:
    """(H, W, 3) unit normals of an organised cloud (H, W, 3) from central differences along
    rows and columns; 0 where a neighbour is missing (NaN) or the surface is degenerate."""
    p = _array("points", points, 3, (3,))
    du = np.full_like(p, np.nan)
    dv = np.full_like(p, np.nan)
    du[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dv[1:-1] = p[2:] - p[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    ok = np.isfinite(norm) & (norm > 1e-12)
    return np.where(ok, n / np.where(ok, norm, 1.0), 0.0)


def default_features(rgb: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Backbone-free per-pixel features (H, W, 6): colour in [0, 1] and the surface normal."""
    colour = np.asarray(rgb, dtype=np.float64) / 255.0
    return np.concatenate([colour, surface_normals(points)], axis=-1)


def depth_segments(
    depth: np.ndarray,
    points: np.ndarray,
    *,
    min_pixels: int = _MIN_SEGMENT,
    max_segments: int = _MAX_SEGMENTS,
) -> np.ndarray:
    """Backbone-free part masks (M, H, W) bool: the connected regions of valid pixels left when
    depth discontinuities (a step > 2 cm + 3 % of the depth) and creases (normals more than
    35 degrees apart) are cut; at least ``min_pixels`` each, the ``max_segments`` largest."""
    from scipy import ndimage

    d = _array("depth", depth, 2)
    normals = surface_normals(points)
    valid = np.isfinite(d) & (d > 0) & np.any(normals != 0, axis=-1)
    z = np.where(valid, d, np.nan)
    cos_crease = np.cos(np.deg2rad(_CREASE_DEG))
    cut = ~valid
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        za, zb = z[tuple(a)], z[tuple(b)]
        step = np.abs(za - zb) > _JUMP_ABS + _JUMP_REL * np.fmin(za, zb)
        crease = np.sum(normals[tuple(a)] * normals[tuple(b)], axis=-1) < cos_crease
        edge = step | crease | np.isnan(za) | np.isnan(zb)
        cut[tuple(a)] |= edge
    labels, n = ndimage.label(~cut)
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    keep = [i + 1 for i in np.argsort(-sizes, kind="stable") if sizes[i] >= min_pixels]
    keep = keep[: _positive_int("max_segments", max_segments)]
    return np.stack([labels == i for i in keep]) if keep else np.zeros((0, *d.shape), bool)


def propose_frame(
    frame: Frame,
    k: int = 5,
    merge_dist: float = 0.06,
    seed: int = 0,
    depth_trunc: float | None = None,
) -> Proposals:
    """``propose`` on one frame: its own features and masks, else ``default_features`` and
    ``depth_segments``."""
    points = frame.points(depth_trunc)
    features = frame.features if frame.features is not None else default_features(frame.rgb, points)
    masks = frame.masks if frame.masks is not None else depth_segments(frame.depth, points)
    return propose(features, masks, points, k=k, merge_dist=merge_dist, seed=seed)


class NearestToPixelSelector:
    """Picks the marks nearest a pixel of each image (default: its centre, for views taken
    looking at the object); a rule that needs no model."""

    def __init__(self, pixel: Sequence[float] | None = None) -> None:
        self.pixel = None if pixel is None else _array("pixel", pixel, 1, (2,))

    def select(
        self, image: np.ndarray, instruction: str, candidates: np.ndarray, n: int
    ) -> list[int]:
        """Indices of the n candidates nearest the pixel, nearest first (ties: lowest)."""
        height, width = np.shape(image)[:2]
        pixel = np.array([(width - 1) / 2, (height - 1) / 2]) if self.pixel is None else self.pixel
        dist = np.linalg.norm(np.asarray(candidates, dtype=np.float64) - pixel, axis=-1)
        return [int(i) for i in np.argsort(dist, kind="stable")[:n]]
