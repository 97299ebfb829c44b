"""A motion clip in the canonical rig: what every part of the product passes around.

:class:`Motion` holds local joint rotations and the root trajectory of a
world-aligned T-pose rig (:func:`core.skeleton.to_tpose_rig`) in metres,
Y up, the rest pose facing +Z.  Joint positions come from forward
kinematics, so rotations, trajectory and positions can never disagree.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from core.bvh import UNIT_SCALES, BVH, axes_matrix, guess_unit, read_bvh, write_bvh
from core.errors import MotionError, SkeletonError
from core.rotations import matrix_to_quat, quat_slerp, quat_to_matrix, rotation_y
from core.skeleton import FORWARD, MIRROR, Skeleton, forward_kinematics, mirror_rotations, to_tpose_rig


@dataclass(frozen=True, eq=False)
class Motion:
    """Local rotations and root trajectory at a fixed frame rate.

    Attributes:
        skeleton: world-aligned T-pose rig, offsets in metres.
        rotations: ``(T, J, 3, 3)`` local joint rotations (root: global).
        root_positions: ``(T, 3)`` root joint position, metres, Y up.
        fps: frames per second.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    root_positions: np.ndarray
    fps: float

    def __post_init__(self) -> None:
        rot = np.asarray(self.rotations, dtype=np.float64)
        root = np.asarray(self.root_positions, dtype=np.float64)
        J = self.skeleton.num_joints
        if rot.ndim != 4 or rot.shape[1:] != (J, 3, 3) or root.shape != (rot.shape[0], 3):
            raise MotionError(
                f"motion arrays have shapes {rot.shape} and {root.shape}; expected (T, {J}, 3, 3) "
                f"and (T, 3) for the {J}-joint skeleton"
            )
        if rot.shape[0] == 0:
            raise MotionError("a motion needs at least one frame")
        if not (np.isfinite(rot).all() and np.isfinite(root).all()):
            raise MotionError("motion contains NaN or infinite values")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise MotionError(f"frame rate must be positive, got {self.fps}")
        object.__setattr__(self, "rotations", rot)
        object.__setattr__(self, "root_positions", root)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def seconds(self) -> float:
        return self.num_frames / self.fps

    def positions(self) -> np.ndarray:
        """``(T, J, 3)`` joint positions in metres."""
        return forward_kinematics(self.skeleton, self.rotations, self.root_positions)[0]

    def global_rotations(self) -> np.ndarray:
        """``(T, J, 3, 3)`` joint rotations in the world."""
        return forward_kinematics(self.skeleton, self.rotations, self.root_positions)[1]

    def slice(self, start: int, stop: int) -> "Motion":
        return Motion(self.skeleton, self.rotations[start:stop], self.root_positions[start:stop], self.fps)

    # --- conversions ----------------------------------------------------

    @classmethod
    def from_bvh(cls, bvh: BVH, unit: str = "auto", up: str = "Y", facing: str = "Z") -> "Motion":
        """Motion of a BVH in the canonical rig, metres, Y up, facing +Z.

        Args:
            bvh: parsed file.
            unit: file length unit, one of ``m, cm, mm, inch`` or ``auto``
                (guessed from the rest height of the skeleton).
            up: the file axis that points up (``"Y"``, ``"Z"``, ``"-X"``...;
                :func:`core.bvh.detect_orientation` guesses it).
            facing: the file axis the figure faces, perpendicular to ``up``.
        """
        skeleton, rotations, root = bvh.to_arrays()
        if (up, facing) != ("Y", "Z"):
            # The whole file turned by C (file -> ours): offsets and the root by C, every local
            # rotation as C R C^T, so FK gives C p for every joint (G'_j = C G_j C^T by induction).
            C = axes_matrix(up, facing)
            skeleton = Skeleton(skeleton.names, skeleton.parents, skeleton.offsets @ C.T,
                                skeleton.end_sites @ C.T)
            rotations = C @ rotations @ C.T  # (T, J, 3, 3)
            root = root @ C.T
        scale = unit_scale(skeleton, unit, bvh.path)
        rig, rig_rot = to_tpose_rig(skeleton.scaled(scale), rotations)
        rest_root = np.array([0.0, rig.offsets[0, 1], 0.0])  # rest pose stands above the origin
        rig = Skeleton(rig.names, rig.parents, np.vstack([rest_root, rig.offsets[1:]]), rig.end_sites)
        return cls(rig, rig_rot, root * scale, snap_fps(bvh.fps))

    @classmethod
    def read(cls, path: str | os.PathLike, unit: str = "auto", up: str = "Y", facing: str = "Z") -> "Motion":
        return cls.from_bvh(read_bvh(path), unit, up, facing)

    def scaled(self, factor: float) -> "Motion":
        """The same motion on a rig ``factor`` times the size (offsets and root trajectory scaled)."""
        if not (np.isfinite(factor) and factor > 0):
            raise MotionError(f"a scale must be a positive number, got {factor}")
        return Motion(self.skeleton.scaled(factor), self.rotations, self.root_positions * factor, self.fps)

    def to_bvh(self, order: str = "ZXY", unit: str = "m") -> BVH:
        """A BVH of this motion (6 root channels, 3 elsewhere) in ``unit``."""
        s = 1.0 / UNIT_SCALES[unit]
        return BVH.from_motion(self.skeleton.scaled(s), self.rotations, self.root_positions * s,
                               1.0 / self.fps, order)

    def write_bvh(self, path: str | os.PathLike, order: str = "ZXY", unit: str = "m") -> None:
        write_bvh(self.to_bvh(order, unit), path)

    def save_npz(self, path: str | os.PathLike) -> None:
        """Write rotations (as (w, x, y, z) quaternions), trajectory, positions and skeleton to ``path``.

        Atomic like :func:`core.bvh.write_bvh`: written to ``<path>.part``, renamed when complete; a
        failed or interrupted write removes the ``.part`` file.
        """
        import json

        path = os.fspath(path)
        tmp = f"{path}.part"
        try:
            with open(tmp, "wb") as fh:  # a file object: numpy adds no ".npz" to the name
                np.savez_compressed(
                    fh,
                    quaternions_wxyz=matrix_to_quat(self.rotations).astype(np.float32),
                    root_positions=self.root_positions.astype(np.float32),
                    positions=self.positions().astype(np.float32),
                    fps=np.float64(self.fps),
                    skeleton=np.array(json.dumps(self.skeleton.to_dict())),
                )
            os.replace(tmp, path)
        except BaseException as err:
            if os.path.exists(tmp):
                os.remove(tmp)
            if isinstance(err, OSError):
                raise MotionError(f"{path}: cannot write the file: {err.strerror}") from None
            raise

    @classmethod
    def load_npz(cls, path: str | os.PathLike) -> "Motion":
        import json

        with np.load(path) as data:
            try:
                skeleton = Skeleton.from_dict(json.loads(str(data["skeleton"])))
                rotations = quat_to_matrix(data["quaternions_wxyz"].astype(np.float64))
                return cls(skeleton, rotations, data["root_positions"], float(data["fps"]))
            except KeyError as err:
                raise MotionError(f"{path}: not a motion file, it lacks {err}") from None

    # --- edits ----------------------------------------------------------

    def resampled(self, fps: float) -> "Motion":
        """The same motion at ``fps``: rotations by slerp, the root linearly.

        Frames are taken at ``t = k / fps`` for every ``t`` inside the clip.
        """
        if not (np.isfinite(fps) and fps > 0):
            raise MotionError(f"frame rate must be positive, got {fps}")
        if abs(fps - self.fps) < 1e-9:
            return self
        duration = (self.num_frames - 1) / self.fps
        n = int(np.floor(duration * fps + 1e-6)) + 1
        src = np.arange(n) / fps * self.fps  # fractional source frame index
        i0 = np.clip(np.floor(src).astype(int), 0, self.num_frames - 1)
        i1 = np.clip(i0 + 1, 0, self.num_frames - 1)
        w = src - i0
        q = torch.from_numpy(matrix_to_quat(self.rotations))
        wt = torch.from_numpy(np.broadcast_to(w[:, None], (n, self.skeleton.num_joints)).copy())
        qi = quat_slerp(q[i0], q[i1], wt).numpy()
        root = (1 - w)[:, None] * self.root_positions[i0] + w[:, None] * self.root_positions[i1]
        return Motion(self.skeleton, quat_to_matrix(qi), root, fps)

    def heading(self) -> np.ndarray:
        """``(T,)`` yaw of the root's forward axis, radians (0 = facing +Z)."""
        fwd = self.rotations[:, 0] @ FORWARD  # (T, 3)
        return np.arctan2(fwd[:, 0], fwd[:, 2])

    def canonicalized(self) -> "Motion":
        """Root at the origin in XZ and facing +Z at the first frame (Y unchanged)."""
        yaw0 = self.heading()[0]
        turn = rotation_y(np.array(-yaw0))
        root = self.root_positions - self.root_positions[0] * np.array([1.0, 0.0, 1.0])
        rotations = self.rotations.copy()
        rotations[:, 0] = turn @ rotations[:, 0]
        return Motion(self.skeleton, rotations, root @ turn.T, self.fps)

    def mirrored(self) -> "Motion":
        """Left/right mirror image (the rig must be symmetric, as canonical rigs are)."""
        rotations = mirror_rotations(self.skeleton, self.rotations)
        return Motion(self.skeleton, rotations, self.root_positions @ MIRROR, self.fps)

    def retargeted(self, skeleton: Skeleton) -> "Motion":
        """Same local rotations on another rig of the same topology.

        The root trajectory is scaled by the ratio of rest root heights, so
        feet keep their stride on longer or shorter legs.
        """
        if not skeleton.same_topology(self.skeleton):
            raise SkeletonError("cannot retarget: the skeletons have different joints")
        h_old = self.skeleton.offsets[0, 1]
        h_new = skeleton.offsets[0, 1]
        ratio = h_new / h_old if h_old > 1e-6 else 1.0
        return Motion(skeleton, self.rotations, self.root_positions * ratio, self.fps)


def snap_fps(fps: float) -> float:
    """Round a rate read from a frame time (1 / 0.0333333 = 30.00003) to a whole number."""
    nearest = round(fps)
    return float(nearest) if nearest > 0 and abs(fps - nearest) < 1e-3 * nearest else fps


def unit_scale(skeleton: Skeleton, unit: str, path: str | None = None) -> float:
    """Metres per file unit, given or guessed from the rest pose's height."""
    if unit != "auto":
        if unit not in UNIT_SCALES:
            raise MotionError(f"unknown unit {unit!r}; use one of {sorted(UNIT_SCALES)} or 'auto'")
        return UNIT_SCALES[unit]
    guess = guess_unit(skeleton)
    if guess is not None:
        return UNIT_SCALES[guess]
    height = float(np.ptp(skeleton.rest_positions(), axis=0).max())
    where = f"{path}: " if path else ""
    raise MotionError(
        f"{where}cannot tell the length unit (rest pose spans {height:.2f} units); "
        "say it with unit='m', 'cm', 'mm' or 'inch'"
    )
