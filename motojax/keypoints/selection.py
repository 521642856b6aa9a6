"""Asking for a keypoint: the Selector protocol, scripted and nearest-to-hint selectors,
numbered marks drawn for a VLM, and the dual-arm choice.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from motojax.keypoints._checks import _array, _fmt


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
