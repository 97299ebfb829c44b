"""Rotation conversions: rotation matrices, quaternions, 6D, Euler angles.

Conventions, stated once and kept at every boundary:

* Rotation matrices act on column vectors: ``v_world = R @ v_local``.
* Quaternions in this module are **(w, x, y, z)**, scalar first, as Blender
  uses.  ``roma`` (which does the work) is (x, y, z, w); the conversion is
  done here and nowhere else.
* 6D is the first two *columns* of the matrix, concatenated:
  ``(R[:, 0], R[:, 1])`` -> shape ``(..., 6)`` (Zhou et al. 2019).  The
  inverse is Gram-Schmidt (``roma.special_gramschmidt``).
* Euler angles are in degrees, *intrinsic*, in the BVH channel order: the
  order string ``"ZXY"`` means ``R = Rz @ Rx @ Ry``.

Every function takes a torch tensor or a numpy array and returns the same
kind (numpy goes through torch in float64, so precision is not lost).
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

from core.errors import MotionError

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)

_EULER_ORDERS = frozenset({"XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"})


def _numpy_compatible(fn: Callable[..., torch.Tensor]) -> Callable:
    """Let a torch implementation accept and return numpy arrays too."""

    @functools.wraps(fn)
    def wrapper(x, *args, **kwargs):
        if isinstance(x, torch.Tensor):
            return fn(x, *args, **kwargs)
        arr = np.asarray(x)
        out = fn(torch.from_numpy(np.ascontiguousarray(arr, dtype=np.float64)), *args, **kwargs)
        return out.numpy().astype(arr.dtype if arr.dtype.kind == "f" else np.float64, copy=False)

    return wrapper


@_numpy_compatible
def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(w, x, y, z) quaternions ``(..., 4)`` -> rotation matrices ``(..., 3, 3)``.

    The quaternion is normalised first, so any non-zero 4-vector is accepted.
    """
    xyzw = torch.cat([q[..., 1:], q[..., :1]], dim=-1)
    return roma.unitquat_to_rotmat(xyzw / xyzw.norm(dim=-1, keepdim=True))


@_numpy_compatible
def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` -> unit (w, x, y, z) quaternions ``(..., 4)``, w >= 0."""
    xyzw = roma.rotmat_to_unitquat(m)
    wxyz = torch.cat([xyzw[..., 3:], xyzw[..., :3]], dim=-1)
    return torch.where(wxyz[..., :1] < 0, -wxyz, wxyz)


@_numpy_compatible
def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` -> 6D ``(..., 6)``: first column, then second."""
    return m[..., :, :2].transpose(-1, -2).reshape(*m.shape[:-2], 6)


@_numpy_compatible
def sixd_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """6D ``(..., 6)`` -> rotation matrices ``(..., 3, 3)`` by Gram-Schmidt."""
    cols = d6.reshape(*d6.shape[:-1], 2, 3).transpose(-1, -2)  # (..., 3, 2)
    return roma.special_gramschmidt(cols)


@_numpy_compatible
def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``(..., 3)`` (axis * angle in radians) -> matrices ``(..., 3, 3)``."""
    return roma.rotvec_to_rotmat(rotvec)


def quat_slerp(q0: torch.Tensor, q1: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Spherical interpolation of (w, x, y, z) quaternions along the short arc.

    Args:
        q0, q1: ``(..., 4)`` unit quaternions.
        w: ``(...)`` interpolation weights in [0, 1] (0 gives q0).
    Returns:
        ``(..., 4)`` unit quaternions.
    """
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    w = w[..., None]
    near = sin_theta < 1e-6
    safe = torch.where(near, torch.ones_like(sin_theta), sin_theta)
    a = torch.where(near, 1.0 - w, torch.sin((1.0 - w) * theta) / safe)
    b = torch.where(near, w, torch.sin(w * theta) / safe)
    out = a * q0 + b * q1
    return out / out.norm(dim=-1, keepdim=True)


def euler_to_matrix(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles in degrees ``(..., 3)`` -> matrices ``(..., 3, 3)``.

    ``angles_deg[..., i]`` is the angle about axis ``order[i]``; ``"ZXY"``
    gives ``Rz @ Rx @ Ry``, the BVH meaning of ``Zrotation Xrotation Yrotation``.
    """
    order = _check_order(order)
    angles = np.asarray(angles_deg, dtype=np.float64)
    flat = angles.reshape(-1, 3)
    mats = Rotation.from_euler(order, flat, degrees=True).as_matrix()
    return mats.reshape(*angles.shape[:-1], 3, 3)


def matrix_to_euler(m: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> intrinsic Euler angles in degrees ``(..., 3)``."""
    order = _check_order(order)
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gimbal lock warning: the answer is still valid
            angles = Rotation.from_matrix(flat).as_euler(order, degrees=True)
    return angles.reshape(*m.shape[:-2], 3)


def _check_order(order: str) -> str:
    upper = order.upper()
    if upper not in _EULER_ORDERS:
        raise MotionError(
            f"unknown rotation order {order!r}; expected one of {sorted(_EULER_ORDERS)}"
        )
    return upper


def rotation_y(angle: ArrayT) -> ArrayT:
    """Rotations about +Y by ``angle`` radians ``(...)`` -> matrices ``(..., 3, 3)``."""
    xp = torch if isinstance(angle, torch.Tensor) else np
    c, s = xp.cos(angle), xp.sin(angle)
    zero, one = xp.zeros_like(angle), xp.ones_like(angle)
    rows = [xp.stack([c, zero, s], -1), xp.stack([zero, one, zero], -1), xp.stack([-s, zero, c], -1)]
    return xp.stack(rows, -2)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations taking directions ``a`` onto directions ``b``: ``(..., 3)`` each ->
    ``(..., 3, 3)`` (a single pair of ``(3,)`` directions gives one ``(3, 3)`` matrix)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    v = np.cross(a, b)  # (..., 3): axis times the sine
    c = np.sum(a * b, axis=-1)  # (...,): the cosine
    K = np.zeros(v.shape + (3,))  # (..., 3, 3) cross-product matrix of v
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    R = np.eye(3) + K + (K @ K) / np.maximum(1.0 + c, 1e-9)[..., None, None]  # Rodrigues, (1 - c) / s^2
    opposite = c < -1.0 + 1e-9
    if np.any(opposite):  # half a turn about any axis at right angles to a
        n = np.cross(a[opposite], [1.0, 0.0, 0.0])
        weak = np.linalg.norm(n, axis=-1) < 1e-6
        n[weak] = np.cross(a[opposite][weak], [0.0, 0.0, 1.0])
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        R[opposite] = 2 * n[..., :, None] * n[..., None, :] - np.eye(3)
    return R

def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles (radians) wrapped into ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def heading_of(rotations: np.ndarray) -> np.ndarray:
    """``(...,)`` heading of rotations ``(..., 3, 3)``: the yaw of their forward (+Z) axis about +Y,
    as :meth:`core.motion.Motion.heading` reads a root's."""
    fwd = np.asarray(rotations)[..., :, 2]
    return np.arctan2(fwd[..., 0], fwd[..., 2])


def nearest_rotations(M: np.ndarray) -> np.ndarray:
    """The nearest rotations ``(N, 3, 3)`` to matrices ``M (N, 3, 3)`` (Frobenius norm; the chordal
    mean of rotations when ``M`` is their sum or mean)."""
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[:, :, 2] *= d[:, None]
    return U @ Vt
