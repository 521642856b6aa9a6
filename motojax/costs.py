"""The MoTo cost terms and their combinator (re-exported from ``motojax.kernels.costs``)."""

from motojax.kernels.costs import (
    Context,
    Params,
    Term,
    Weights,
    active_keypoint,
    collision,
    compose,
    keypoint_distance,
    kinematics_of,
    margin,
    moto,
    safe_norm,
    smoothness,
    wrap_angle,
)

__all__ = [
    "Context",
    "Params",
    "Term",
    "Weights",
    "active_keypoint",
    "collision",
    "compose",
    "keypoint_distance",
    "kinematics_of",
    "margin",
    "moto",
    "safe_norm",
    "smoothness",
    "wrap_angle",
]
