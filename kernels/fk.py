"""Lean forward kinematics of a fixed kinematic tree: only the bodies a robot's keypoints and
collision points hang on, as straight-line rotation-matrix algebra unrolled at trace time.

It follows MuJoCo's ``mj_kinematics`` conventions (body offset, then each joint of the body in
order; hinge angles and slide displacements relative to ``qpos0``). The result equals MuJoCo C
and ``mjx.kinematics`` (tests) but lowers to a few dozen fused ops instead of MJX's general tree
scan, which keeps the solver's compile time down: the solver inlines kinematics several times.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

HINGE, SLIDE = 3, 2  # mujoco.mjtJoint values


class Joint(NamedTuple):
    kind: int  # HINGE or SLIDE
    axis: np.ndarray  # (3,) in the body frame
    anchor: np.ndarray  # (3,) in the body frame
    qpos_index: int  # address in qpos
    qpos0: float  # MuJoCo's reference position


class Body(NamedTuple):
    parent: int  # index into Tree.bodies, -1 for the world
    pos: np.ndarray  # (3,) offset in the parent frame
    rot: np.ndarray  # (3, 3) orientation in the parent frame
    joints: tuple[Joint, ...]


class Tree(NamedTuple):
    """Static description (NumPy and ints only) of the bodies to compute, parents first."""

    bodies: tuple[Body, ...]


def _skew(a: jnp.ndarray) -> jnp.ndarray:
    x, y, z = a[0], a[1], a[2]
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]), jnp.stack([-y, x, zero])])


def axis_rotation(axis: np.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """(3, 3) rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = jnp.asarray(axis, dtype=angle.dtype)
    kx = _skew(k)
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * (kx @ kx)


def forward(tree: Tree, qpos) -> tuple[list[jnp.ndarray], list[jnp.ndarray]]:
    """World positions and rotations of every body of ``tree`` for one ``qpos`` (nq,): an array
    or a sequence of scalars (``Robot.qpos_entries``: no scatter to build it).

    Returns two lists, (3,) positions and (3, 3) rotations, indexed like ``tree.bodies``.
    """
    dtype = qpos[0].dtype
    pos, rot = [], []
    for body in tree.bodies:
        if body.parent < 0:
            p = jnp.asarray(body.pos, dtype)
            r = jnp.asarray(body.rot, dtype)
        else:
            # No products with a zero offset or an identity rotation (the usual MJCF body), and
            # constant vectors as sums of columns: XLA:CPU makes each small product a kernel
            # of its own, at each of the solver's kinematics sites (compile-cpu.json).
            p, r = pos[body.parent], rot[body.parent]
            if np.any(body.pos):
                p = p + _times(r, body.pos)
            if not np.array_equal(body.rot, np.eye(3)):
                r = r @ jnp.asarray(body.rot, dtype)
        for j in body.joints:
            value = qpos[j.qpos_index] - j.qpos0
            if j.kind == SLIDE:
                p = p + _times(r, j.axis) * value
            elif not np.any(j.anchor):  # about the body's origin, which stays where it is
                r = r @ axis_rotation(j.axis, value)
            else:  # rotate about the anchor, which stays fixed in the world
                anchor = jnp.asarray(j.anchor, dtype)
                world_anchor = p + r @ anchor
                r = r @ axis_rotation(j.axis, value)
                p = world_anchor - r @ anchor
        pos.append(p)
        rot.append(r)
    return pos, rot


def _times(r: jnp.ndarray, v: np.ndarray) -> jnp.ndarray:
    """``r @ v`` for a constant ``v`` (3,) as a sum of ``r``'s columns over the nonzero entries
    of ``v``: elementwise work that fuses, where a product is a kernel of its own."""
    terms = [r[:, k] * r.dtype.type(v[k]) for k in np.flatnonzero(v)]
    return sum(terms[1:], terms[0]) if terms else jnp.zeros(3, r.dtype)


def transform_points(
    pos: list[jnp.ndarray], rot: list[jnp.ndarray], segments: tuple[tuple[int, np.ndarray], ...]
) -> jnp.ndarray:
    """World positions of points fixed in bodies: ``segments`` holds (body, (n, 3) points in the
    body frame) pairs; one small dense matmul per body. Returns (sum n, 3)."""
    parts = [pos[b] + jnp.asarray(local, rot[b].dtype) @ rot[b].T for b, local in segments]
    return jnp.concatenate(parts, axis=0)
