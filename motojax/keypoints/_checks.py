"""Host-boundary checks of the keypoint inputs (cameras, poses, depths): each error names the
argument and the value.
"""

from __future__ import annotations

import numpy as np

from motojax._validate import positive as _positive_finite


def _fmt(value: object) -> str:
    if isinstance(value, np.ndarray) and value.size > 16:
        return f"array of shape {value.shape}"
    if isinstance(value, np.ndarray):
        return np.array2string(value, precision=6, separator=", ").replace("\n", "")
    return repr(value)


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
