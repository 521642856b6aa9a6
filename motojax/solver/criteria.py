"""The verdict's criteria, one table read by the device-side verdict and the host report.

Each criterion has a margin (positive = met) computed by ``margins`` from an answer's numbers
and the problem's thresholds, and a tolerance below zero that still counts as met. The same
arithmetic runs on device arrays and on NumPy arrays (only ``+ - * abs``).
"""

from __future__ import annotations

from typing import Any, NamedTuple


class Thresholds(NamedTuple):
    """What the answer is judged against (device arrays or host floats)."""

    reach_tol: Any
    min_clearance: Any
    r_min: Any
    r_max: Any


# criterion -> (tolerance, reason format); the formats take the answer's value, the thresholds
# and the details the report adds (the closest geom, the joint nearest its limit).
CRITERIA = {
    "reach_error": (1e-6, "reach error {v_cm:.1f} cm > reach_tol {reach_tol_cm:.1f} cm"),
    "clearance": (
        1e-6,
        "clearance {v_cm:.1f} cm < min_clearance {min_clearance_cm:.1f} cm (geom {geom!r})",
    ),
    "radius": (1e-6, "radius {v:.3f} m outside [r_min, r_max] = [{r_min:.3f}, {r_max:.3f}]"),
    "base_region": (1e-3, "base footprint {v_cm:.1f} cm outside the allowed region"),
    "joint_limits": (1e-6, "joint {joint!r} beyond its limits"),
    "path": (
        0.0,
        "no collision-free way for the base from the start: the free floor around the docking "
        "pose ends near ({blocked_x:.2f}, {blocked_y:.2f}) m",
    ),
}


def values(a) -> dict[str, Any]:
    """criterion -> the answer's own number for it (``a``: an Answer, device or host)."""
    return {
        "reach_error": a.reach_error,
        "clearance": a.clearance,
        "radius": a.radius,
        "base_region": a.region_violation,
        "joint_limits": a.limit_margin,
        "path": a.path_found,
    }


def margins(a, t: Thresholds) -> dict[str, Any]:
    """criterion -> margin (positive = met) of answer ``a`` against thresholds ``t``."""
    r = a.radius
    return {
        "reach_error": t.reach_tol - a.reach_error,
        "clearance": a.clearance - t.min_clearance,
        # min(r - r_min, r_max - r) with arithmetic only
        "radius": 0.5 * ((t.r_max - t.r_min) - abs(2.0 * r - t.r_min - t.r_max)),
        "base_region": -a.region_violation,
        "joint_limits": a.limit_margin,
        "path": 2.0 * a.path_found - 1.0,  # +1 with a way from the start, -1 without
    }


def met(margin: dict[str, Any]) -> dict[str, Any]:
    """criterion -> whether its margin is within tolerance."""
    return {name: m >= -CRITERIA[name][0] for name, m in margin.items()}
