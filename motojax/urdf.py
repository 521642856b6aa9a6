"""URDF input: resolve mesh paths, hand the model to MuJoCo's own URDF import, add keypoints.

MuJoCo reads URDF into an ``MjSpec`` (collision geometry only; links joined by fixed joints stay
bodies here, because keypoints may hang on them). Mesh paths are made absolute first, since
MuJoCo knows neither ``package://`` nor the URDF's folder.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence

import mujoco
import numpy as np


def load_spec(
    path: str | os.PathLike,
    keypoint_links: Sequence[tuple[str, Sequence[float]]],
    package_dirs: Sequence[str | os.PathLike] | None = None,
) -> tuple[mujoco.MjSpec, tuple[str, ...]]:
    """The URDF at ``path`` as an ``MjSpec`` with a keypoint site per ``(link, (x, y, z))``.

    Returns the spec and the K site names (``<link>_keypoint``, numbered when a link has two).
    Raises ValueError naming the file, mesh or link that cannot be found or read.
    """
    root = _read(path)
    for visual in [v for link in root.iter("link") for v in link.findall("visual")]:
        _parent(root, visual).remove(visual)
    base = os.path.dirname(os.path.abspath(str(path)))
    for mesh in root.iter("mesh"):
        mesh.set("filename", resolve(mesh.get("filename", ""), base, package_dirs))
    try:
        spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    except ValueError as err:
        raise ValueError(f"urdf: MuJoCo could not read {str(path)!r}: {err}") from err
    spec.compiler.fusestatic = False  # keep links joined by fixed joints: keypoints hang on them
    return spec, _add_keypoints(spec, keypoint_links)


def resolve(filename: str, base_dir: str, package_dirs: Sequence[str | os.PathLike] | None) -> str:
    """Absolute path of a URDF mesh ``filename`` (``package://pkg/rel``, ``file://``, relative
    to ``base_dir`` or absolute); ValueError naming the file when it does not exist."""
    if filename.startswith("package://"):
        if not package_dirs:
            raise ValueError(f"urdf: mesh {filename!r} needs package_dirs to resolve package://")
        pkg, _, rel = filename[len("package://") :].partition("/")
        dirs = [os.path.abspath(str(d)) for d in package_dirs]
        for c in [os.path.join(d, pkg, rel) for d in dirs] + [os.path.join(d, rel) for d in dirs]:
            if os.path.isfile(c):
                return c
        raise ValueError(f"urdf: mesh {filename!r} not found under package_dirs {dirs}")
    path = filename[len("file://") :] if filename.startswith("file://") else filename
    path = path if os.path.isabs(path) else os.path.join(base_dir, path)
    if not os.path.isfile(path):
        raise ValueError(f"urdf: mesh file not found: {path!r} (from {filename!r})")
    return path


def _read(path: str | os.PathLike) -> ET.Element:
    if not os.path.isfile(str(path)):
        raise ValueError(f"urdf: no such file {str(path)!r}")
    try:
        root = ET.parse(str(path)).getroot()
    except ET.ParseError as err:
        raise ValueError(f"urdf: could not parse {str(path)!r}: {err}") from err
    if root.tag != "robot":
        raise ValueError(f"urdf: {str(path)!r} has root <{root.tag}>, expected <robot>")
    return root


def _parent(root: ET.Element, child: ET.Element) -> ET.Element:
    return next(p for p in root.iter() if child in list(p))


def _add_keypoints(
    spec: mujoco.MjSpec, keypoint_links: Sequence[tuple[str, Sequence[float]]]
) -> tuple[str, ...]:
    """Add a site at each ``(link, offset)``; returns the site names."""
    if not keypoint_links:
        raise ValueError("keypoint_links must name at least one (link, (x, y, z)) pair")
    links = [b.name for b in spec.bodies if b.name != "world"]
    names = []
    for k, entry in enumerate(keypoint_links):
        link, offset = _keypoint(k, entry)
        if link not in links:
            raise ValueError(f"keypoint_links[{k}]: link {link!r} not found; links: {links}")
        name = f"{link}_keypoint" if f"{link}_keypoint" not in names else f"{link}_keypoint{k}"
        spec.body(link).add_site(name=name, pos=offset)
        names.append(name)
    return tuple(names)


def _keypoint(k: int, entry) -> tuple[str, np.ndarray]:
    try:
        link, offset = entry
        offset = np.asarray(offset, dtype=float)
    except (TypeError, ValueError):
        offset = None
    if offset is None or not isinstance(link, str) or offset.shape != (3,):
        raise ValueError(f"keypoint_links[{k}] must be (link_name, (x, y, z)), got {entry!r}")
    if not np.all(np.isfinite(offset)):
        raise ValueError(f"keypoint_links[{k}]: offset must be finite, got {entry!r}")
    return link, offset
