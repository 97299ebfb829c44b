"""The per-frame motion representation the models learn, and its inverse.

For a rig of ``J`` joints (root = joint 0) every frame ``t`` is a vector of
``D = 4 + 6J + 3(J-1) + 3J + C`` numbers (``C`` foot-contact joints):

=================  ==========  ================================================
block              size        meaning
=================  ==========  ================================================
``yaw_velocity``   1           heading change to the next frame, rad/frame
``root_velocity``  2           root XZ step to the next frame, heading frame, m
``root_height``    1           root Y, m
``rotations``      6J          local rotations, 6D; the root's relative to heading
``positions``      3(J-1)      joint minus root position, heading frame, m
``velocities``     3J          joint step to the next frame, heading frame, m
``contacts``       C           1 where a foot/toe joint is planted, else 0
=================  ==========  ================================================

The heading ``H_t`` is the yaw of the root's forward axis (+Z of the rig).
:func:`decode` integrates yaw and root velocity from the origin, facing +Z,
so ``decode(encode(m))`` reproduces ``m.canonicalized()`` up to float32
rounding; positions and velocities are redundant with the rotations and are
there for the losses and the segment detector, not for decoding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import MotionError
from core.motion import Motion
from core.rotations import matrix_to_6d, rotation_y, sixd_to_matrix
from core.skeleton import Skeleton, joint_side


@dataclass(frozen=True)
class FeatureConfig:
    """How contacts are labelled (the rest of the representation has no knobs).

    Attributes:
        contact_speed: a planted joint moves slower than this, m/s.
        contact_height: and is at most this far above the clip's floor, m
            (the floor is the lowest contact joint height in the clip).
    """

    contact_speed: float = 0.5
    contact_height: float = 0.06


#: Feature blocks that are per-frame steps (root yaw and XZ, joints), so scale with the frame rate.
VELOCITY_BLOCKS = ("yaw_velocity", "root_velocity", "velocities")


@dataclass(frozen=True)
class FeatureLayout:
    """Where each block sits in a feature vector, for a given rig.

    The blocks named in :data:`VELOCITY_BLOCKS` are per-frame steps: their values depend on the
    frame rate (see :meth:`rescale_velocities`).
    """

    num_joints: int
    contact_joints: tuple[int, ...]

    @property
    def slices(self) -> dict[str, slice]:
        J, C = self.num_joints, len(self.contact_joints)
        sizes = [("yaw_velocity", 1), ("root_velocity", 2), ("root_height", 1),
                 ("rotations", 6 * J), ("positions", 3 * (J - 1)), ("velocities", 3 * J),
                 ("contacts", C)]
        out, start = {}, 0
        for name, size in sizes:
            out[name] = slice(start, start + size)
            start += size
        return out

    @property
    def dim(self) -> int:
        return self.slices["contacts"].stop

    def rescale_velocities(self, features: np.ndarray, factor: float, copy: bool = True) -> np.ndarray:
        """``features (..., D)`` with every per-frame step multiplied by ``factor``: steps per frame at
        rate ``a`` become steps per frame at rate ``b`` with ``factor = a / b``.  A copy, or
        ``features`` itself changed in place with ``copy=False`` (a long clip's features are large)."""
        out = np.array(features, copy=True) if copy else features
        for block in VELOCITY_BLOCKS:
            out[..., self.slices[block]] *= factor
        return out

    def to_dict(self) -> dict:
        return {"num_joints": self.num_joints, "contact_joints": list(self.contact_joints),
                "dim": self.dim, "blocks": {k: [s.start, s.stop] for k, s in self.slices.items()}}


def contact_joints(skeleton: Skeleton) -> tuple[int, ...]:
    """Indices of the foot and toe joints, left first: ``(foot_L, toe_L, foot_R, toe_R)``."""
    found = []
    for side in (1, -1):
        for words in (("foot", "ankle"), ("toe",)):
            for j, name in enumerate(skeleton.names):
                if joint_side(name) == side and any(w in name.lower() for w in words):
                    found.append(j)
                    break
    return tuple(found)


def layout_for(skeleton: Skeleton) -> FeatureLayout:
    return FeatureLayout(skeleton.num_joints, contact_joints(skeleton))


def _heading_frames(yaw: np.ndarray) -> np.ndarray:
    return rotation_y(yaw)  # (T, 3, 3)


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def encode(motion: Motion, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """Features of a motion.

    Args:
        motion: ``T`` frames on a world-aligned rig.
    Returns:
        ``(T, D)`` float32, the layout of :func:`layout_for`.
    """
    layout = layout_for(motion.skeleton)
    m = motion.canonicalized()
    T, J = m.num_frames, m.skeleton.num_joints
    pos = m.positions()  # (T, J, 3)
    yaw = m.heading()  # (T,)
    H = _heading_frames(yaw)  # (T, 3, 3)
    Ht = np.swapaxes(H, -1, -2)

    def forward_diff(x: np.ndarray) -> np.ndarray:
        if T == 1:
            return np.zeros_like(x)
        d = x[1:] - x[:-1]
        return np.concatenate([d, d[-1:]], axis=0)

    yaw_vel = _wrap(forward_diff(yaw))  # (T,)
    root = m.root_positions
    root_step = forward_diff(root)  # (T, 3)
    root_vel = (Ht @ root_step[..., None])[..., 0]  # (T, 3) in heading frame
    rot = m.rotations.copy()
    rot[:, 0] = Ht @ rot[:, 0]
    rel = (Ht[:, None] @ (pos[:, 1:] - root[:, None])[..., None])[..., 0]  # (T, J-1, 3)
    vel = (Ht[:, None] @ forward_diff(pos)[..., None])[..., 0]  # (T, J, 3)
    contacts = foot_contacts(pos, m.fps, layout.contact_joints, config)  # (T, C)
    feats = np.concatenate([
        yaw_vel[:, None], root_vel[:, [0, 2]], root[:, 1:2],
        matrix_to_6d(rot).reshape(T, 6 * J), rel.reshape(T, -1), vel.reshape(T, -1), contacts,
    ], axis=1)
    assert feats.shape[1] == layout.dim
    return feats.astype(np.float32)


def decode(features: np.ndarray, skeleton: Skeleton, fps: float) -> Motion:
    """Rotations and root trajectory from features (the inverse of :func:`encode`).

    Args:
        features: ``(T, D)`` for ``skeleton``'s layout.
    Returns:
        the motion, starting at the origin facing +Z.
    """
    layout = layout_for(skeleton)
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != layout.dim:
        raise MotionError(f"features have shape {f.shape}; this {skeleton.num_joints}-joint rig "
                          f"needs (T, {layout.dim})")
    if not np.isfinite(f).all():
        raise MotionError("features contain NaN or infinite values")
    s = layout.slices
    T, J = f.shape[0], skeleton.num_joints
    yaw = np.concatenate([[0.0], np.cumsum(f[:-1, s["yaw_velocity"]][:, 0])])  # (T,)
    H = _heading_frames(yaw)
    step = np.zeros((T, 3))
    step[:, [0, 2]] = f[:, s["root_velocity"]]
    world_step = (H @ step[..., None])[..., 0]  # (T, 3)
    root = np.zeros((T, 3))
    root[1:] = np.cumsum(world_step[:-1], axis=0)
    root[:, 1] = f[:, s["root_height"]][:, 0]
    rot = sixd_to_matrix(f[:, s["rotations"]].reshape(T, J, 6))  # (T, J, 3, 3)
    rot[:, 0] = H @ rot[:, 0]
    return Motion(skeleton, rot, root, fps)


def round_trip(motion: Motion, config: FeatureConfig = FeatureConfig()) -> tuple[Motion, np.ndarray]:
    """``decode(encode(motion))`` and its error against ``motion.canonicalized()``.

    Returns:
        ``(decoded, error_mm (T, J))``: joint-position distances in millimetres.
    """
    canonical = motion.canonicalized()
    decoded = decode(encode(canonical, config), canonical.skeleton, canonical.fps)
    err = np.linalg.norm(decoded.positions() - canonical.positions(), axis=-1) * 1000.0
    return decoded, err


def foot_contacts(positions: np.ndarray, fps: float, joints: tuple[int, ...],
                  config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """``(T, C)`` contact labels (0/1) from joint positions ``(T, J, 3)``."""
    if not joints:
        return np.zeros((positions.shape[0], 0))
    p = positions[:, list(joints)]  # (T, C, 3)
    if p.shape[0] > 1:
        v = np.linalg.norm(np.diff(p, axis=0), axis=-1) * fps
        speed = np.concatenate([v, v[-1:]], axis=0)
    else:
        speed = np.zeros(p.shape[:2])
    height = p[..., 1]
    floor = height.min(axis=0, keepdims=True)  # each joint's own lowest height
    return ((speed < config.contact_speed) & (height < floor + config.contact_height)).astype(np.float64)


def mirror_indices(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """``(perm (D,), sign (D,))`` with ``mirror(f) = f[..., perm] * sign``.

    Mirroring a motion (:meth:`Motion.mirrored`) is a signed permutation of
    its features: joints swap with their partners, X components flip, and a
    6D rotation ``(c0, c1)`` becomes ``(c0x, -c0y, -c0z, -c1x, c1y, c1z)``
    (``M R M`` with ``M = diag(-1, 1, 1)``).
    """
    layout = layout_for(skeleton)
    s = layout.slices
    J = skeleton.num_joints
    partner = skeleton.mirror_map()
    perm = np.arange(layout.dim)
    sign = np.ones(layout.dim)
    sign[s["yaw_velocity"].start] = -1.0
    sign[s["root_velocity"].start] = -1.0
    r0 = s["rotations"].start
    six_sign = np.array([1, -1, -1, -1, 1, 1], dtype=np.float64)
    for j in range(J):
        perm[r0 + 6 * j: r0 + 6 * j + 6] = r0 + 6 * partner[j] + np.arange(6)
        sign[r0 + 6 * j: r0 + 6 * j + 6] = six_sign
    p0 = s["positions"].start
    for j in range(1, J):
        perm[p0 + 3 * (j - 1): p0 + 3 * j] = p0 + 3 * (partner[j] - 1) + np.arange(3)
        sign[p0 + 3 * (j - 1)] = -1.0
    v0 = s["velocities"].start
    for j in range(J):
        perm[v0 + 3 * j: v0 + 3 * j + 3] = v0 + 3 * partner[j] + np.arange(3)
        sign[v0 + 3 * j] = -1.0
    c0 = s["contacts"].start
    cj = list(layout.contact_joints)
    for i, j in enumerate(cj):
        perm[c0 + i] = c0 + cj.index(partner[j])
    return perm, sign


def mirror_features(features: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Features ``(..., D)`` of the mirrored motion."""
    perm, sign = mirror_indices(skeleton)
    return (features[..., perm] * sign).astype(features.dtype)


@dataclass(frozen=True, eq=False)
class Normalizer:
    """Per-dimension mean and std ``(D,)``; ``normalize(x) = (x - mean) / std``."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, features: list[np.ndarray], min_std: float = 1e-3) -> "Normalizer":
        """Statistics over all frames of ``features`` (a list of ``(T_i, D)``)."""
        if not features:
            raise MotionError("cannot compute statistics of zero clips")
        allf = np.concatenate(features, axis=0).astype(np.float64)
        return cls(allf.mean(0).astype(np.float32), np.maximum(allf.std(0), min_std).astype(np.float32))

    def normalize(self, x):
        return (x - self.mean) / self.std

    def denormalize(self, x):
        return x * self.std + self.mean

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        return cls(np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32))
