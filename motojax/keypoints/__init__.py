"""Keypoints for docking (MoTo, Section 4.2): back-projection, multi-view voting, AK transform,
ReKep-style proposals, marks for a VLM, selectors, the dual-arm choice and RGB-D frames
(one file each: geometry, proposals, selection, frames).

Host-side API: inputs are validated here once (``ValueError`` names the argument and value), then
handed to the jitted kernels of ``motojax.kernels.voting``. Cameras use the OpenCV frame (x right,
y down, z forward); pixels are (u, v) = (column, row) with pixel centres at integers; depth is
z-depth in metres. Outputs are NumPy arrays.
"""

from motojax.keypoints.frames import (
    Frame,
    NearestToPixelSelector,
    check_depth_units,
    default_features,
    depth_segments,
    propose_frame,
    surface_normals,
)
from motojax.keypoints.geometry import (
    TargetKeypoint,
    View,
    Vote,
    arm_keypoint_offset,
    backproject,
    offset_to_world,
    target_keypoint,
    vote,
)
from motojax.keypoints.proposals import (
    Proposals,
    propose,
)
from motojax.keypoints.selection import (
    NearestToHintSelector,
    ScriptedSelector,
    Selector,
    choose_arm,
    draw_marks,
)

__all__ = [
    "Frame",
    "NearestToHintSelector",
    "NearestToPixelSelector",
    "Proposals",
    "ScriptedSelector",
    "Selector",
    "TargetKeypoint",
    "View",
    "Vote",
    "arm_keypoint_offset",
    "backproject",
    "check_depth_units",
    "choose_arm",
    "default_features",
    "depth_segments",
    "draw_marks",
    "offset_to_world",
    "propose",
    "propose_frame",
    "surface_normals",
    "target_keypoint",
    "vote",
]
