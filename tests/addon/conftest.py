"""Fixtures for the headless-``bpy`` add-on tests.

Every test starts from a fresh empty file (``read_homefile(use_empty=True)``,
which keeps enabled add-ons such as the stock BVH importer).  Motions are
synthetic: a Bandai-like 21-joint canonical rig (offsets rounded from
``dataset-2_walk_normal_001.bvh`` after ``Motion.read``, so the same shape as
the corpus) with smooth random rotations.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)

bpy = pytest.importorskip("bpy")

from core.motion import Motion  # noqa: E402
from core.skeleton import Skeleton  # noqa: E402

# (name, parent, offset in the parent's frame, metres, Y up, facing +Z)
_BANDAI_LIKE = [
    ("Hips", -1, (0.0, 0.93, 0.0)),
    ("Spine", 0, (0.0, 0.157, 0.0)),
    ("Chest", 1, (0.0, 0.09, 0.0)),
    ("Neck", 2, (0.0, 0.164, 0.0)),
    ("Head", 3, (0.0, 0.065, 0.0)),
    ("Shoulder_L", 2, (0.05, 0.13, -0.002)),
    ("UpperArm_L", 5, (0.053, 0.0, 0.0)),
    ("LowerArm_L", 6, (0.243, 0.0, 0.0)),
    ("Hand_L", 7, (0.223, 0.0, 0.0)),
    ("Shoulder_R", 2, (-0.05, 0.13, -0.002)),
    ("UpperArm_R", 9, (-0.053, 0.0, 0.0)),
    ("LowerArm_R", 10, (-0.243, 0.0, 0.0)),
    ("Hand_R", 11, (-0.223, 0.0, 0.0)),
    ("UpperLeg_L", 0, (0.065, -0.022, 0.0)),
    ("LowerLeg_L", 13, (0.0, -0.391, 0.0)),
    ("Foot_L", 14, (0.0, -0.41, 0.0)),
    ("Toes_L", 15, (0.0, -0.044, 0.109)),
    ("UpperLeg_R", 0, (-0.065, -0.022, 0.0)),
    ("LowerLeg_R", 17, (0.0, -0.391, 0.0)),
    ("Foot_R", 18, (0.0, -0.41, 0.0)),
    ("Toes_R", 19, (0.0, -0.044, 0.109)),
]

# Our axes (Y up, +Z forward) -> Blender's (Z up, -Y forward): (x, y, z) -> (x, -z, y).
TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def bandai_like_skeleton() -> Skeleton:
    names, parents, offsets = zip(*_BANDAI_LIKE, strict=True)
    return Skeleton(names, parents, np.array(offsets))


def smooth_motion(skeleton: Skeleton, frames: int = 12, fps: float = 30.0, seed: int = 0) -> Motion:
    """Smooth random motion: per joint, a random rest twist plus a sine about a random axis.

    The root turns through about 90 degrees of yaw and walks forward with a bob.
    """
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    J = skeleton.num_joints
    t = np.arange(frames) / fps                                           # (T,)
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)                   # (J, 3)
    amp = rng.uniform(0.2, 0.8, size=J)
    freq = rng.uniform(0.5, 2.0, size=J)
    phase = rng.uniform(0, 2 * np.pi, size=J)
    bias = rng.normal(scale=0.3, size=(J, 3))
    angle = amp * np.sin(2 * np.pi * freq * t[:, None] + phase)           # (T, J)
    rotvec = bias[None] + angle[..., None] * axes[None]                   # (T, J, 3)
    rot = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(frames, J, 3, 3)
    yaw_vec = np.zeros((frames, 3))
    yaw_vec[:, 1] = np.linspace(0.0, np.pi / 2, frames)
    yaw = Rotation.from_rotvec(yaw_vec).as_matrix()                      # (T, 3, 3)
    rot[:, 0] = yaw @ rot[:, 0]
    root = np.stack([0.3 * t, skeleton.offsets[0, 1] + 0.03 * np.sin(4 * np.pi * t), 1.2 * t], axis=1)
    return Motion(skeleton, rot, root, fps)


def to_blender(points: np.ndarray) -> np.ndarray:
    return np.asarray(points) @ TO_BLENDER.T


def pose_heads(obj, names) -> np.ndarray:
    """``(J, 3)`` world positions of the pose bones' heads at the current frame."""
    return np.array([np.array(obj.matrix_world @ obj.pose.bones[n].head) for n in names])


def scene_snapshot(scene=None) -> tuple:
    """Everything a bake or an import may change, by name, to compare before and after.

    ``[0]`` objects, ``[1]`` actions, ``[2]`` the frame range, ``[3]`` timeline markers, then the
    armature datablocks, the frame rate, the DiffusionPhase target, each object's animation
    (action, slot) and pose-bone rotation modes, and the active and selected objects.
    """
    scene = scene or bpy.context.scene
    view_layer = bpy.context.view_layer
    settings = getattr(scene, "diffusionphase", None)
    target = settings.target if settings is not None else None

    def animation(obj):
        anim = obj.animation_data
        if anim is None:
            return None
        return (anim.action.name if anim.action else None,
                anim.action_slot.identifier if anim.action_slot else None)

    def modes(obj):
        return tuple(pb.rotation_mode for pb in obj.pose.bones) if obj.pose else None

    return (sorted(o.name for o in bpy.data.objects), sorted(a.name for a in bpy.data.actions),
            (scene.frame_start, scene.frame_end),
            sorted((m.name, m.frame, m.select) for m in scene.timeline_markers),
            sorted(a.name for a in bpy.data.armatures),
            (scene.render.fps, scene.render.fps_base),
            target.name if target is not None else None,
            sorted((o.name, animation(o), modes(o)) for o in bpy.data.objects),
            view_layer.objects.active.name if view_layer.objects.active else None,
            sorted(o.name for o in scene.objects if o.select_get(view_layer=view_layer)))


@pytest.fixture(autouse=True)
def fresh_file():
    bpy.ops.wm.read_homefile(use_empty=True)
    yield
    bpy.ops.wm.read_homefile(use_empty=True)


@pytest.fixture
def skeleton() -> Skeleton:
    return bandai_like_skeleton()


@pytest.fixture
def motion(skeleton) -> Motion:
    return smooth_motion(skeleton)


@pytest.fixture
def bvh_path(tmp_path, motion):
    path = tmp_path / "synthetic_clip.bvh"
    motion.write_bvh(path, unit="m")
    return path


def _register_word_encoder() -> str:
    """Register a text encoder of word hashes for the tiny random models; returns its name."""
    import zlib

    import torch

    from core.text import TextEncoder, register_text_encoder

    class Words(TextEncoder):
        name, dim, max_tokens = "addon-test-words", 16, 64

        def num_tokens(self, text):
            return len(text.split())

        def _encode(self, texts):
            out = torch.zeros(len(texts), self.dim)
            for i, t in enumerate(texts):
                for w in t.split():
                    out[i, zlib.crc32(w.encode()) % self.dim] += 1.0
            return torch.nn.functional.normalize(out + 1e-3, dim=-1)

    register_text_encoder(Words.name, Words)
    return Words.name


@pytest.fixture(scope="session")
def tiny_generator():
    """Random tiny models on the Bandai-like rig: fast, and the plumbing is what the add-on tests test."""
    import dataclasses

    import torch

    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS, PhaseDenoiser
    from core.features import layout_for
    from core.generator import PhaseGenerator

    words = _register_word_encoder()
    skel = bandai_like_skeleton()
    D = layout_for(skel).dim
    torch.manual_seed(0)
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], np.zeros(D), np.full(D, 0.05), skel).eval()
    cfg = dataclasses.replace(CONFIGS["tiny"], feature_dim=D, text_encoder=words, text_dim=16)
    return PhaseGenerator(PhaseDenoiser(cfg).eval(), ae, fps=20.0)


@pytest.fixture(scope="session")
def helpers():
    """Module-level helpers for tests (conftest is not importable as a module)."""

    class _Helpers:
        to_blender = staticmethod(to_blender)
        pose_heads = staticmethod(pose_heads)
        smooth_motion = staticmethod(smooth_motion)
        bandai_like_skeleton = staticmethod(bandai_like_skeleton)
        snapshot = staticmethod(scene_snapshot)

    return _Helpers
