"""Small synthetic motion fixtures, made here rather than copied from the corpus.

* :func:`bandai_like_bvh` has the Bandai corpus's hierarchy (22 joints with a
  static ``joint_Root``, 6 channels on every joint, ZXY order, Maya-style
  joint orients, centimetres, 30 fps, zero-length End Sites) and a made-up
  walk: legs swing, arms hang and swing, the body moves forward and turns.
* :func:`cmu_like_bvh` has the CMU mocap shape: 31 joints, position
  channels on the root only, ``Zrotation Yrotation Xrotation``, T-pose rest
  with End Sites of real length, 120 fps.
* :func:`mixamo_rig_bvh` is a Mixamo-named rig in an A-pose (its zero
  pose), centimetres, with channel orders that vary from joint to joint.
"""

from __future__ import annotations

import json

import numpy as np

from core.bvh import BVH, format_bvh
from core.rotations import axis_angle_to_matrix, matrix_to_euler
from core.skeleton import Skeleton, tpose_alignment

# (name, parent, offset in cm) -- the Bandai rig's numbers (its hierarchy, not its motion).
BANDAI_HIERARCHY = [
    ("joint_Root", -1, (0.0, 0.0, 0.0)),
    ("Hips", 0, (-0.726466, 93.3139, -2.00062)),
    ("Spine", 1, (15.7357, 0.0, 0.0)),
    ("Chest", 2, (8.98455, -0.406207, 0.0)),
    ("Neck", 3, (16.3773, 0.0, 0.0)),
    ("Head", 4, (6.45672, 0.0, 0.0)),
    ("Shoulder_L", 3, (12.9942, -0.242716, 4.98039)),
    ("UpperArm_L", 6, (5.34809, 0.0, 0.0)),
    ("LowerArm_L", 7, (24.3286, 1.87007e-05, 0.0)),
    ("Hand_L", 8, (22.2916, 0.0, 0.0)),
    ("Shoulder_R", 3, (12.9945, -0.242716, -4.98039)),
    ("UpperArm_R", 10, (-5.34813, 0.0, 0.0)),
    ("LowerArm_R", 11, (-24.3289, 0.000322201, 0.0)),
    ("Hand_R", 12, (-22.2915, -0.000108084, 0.0)),
    ("UpperLeg_L", 1, (-2.19248, -6.46944, 0.0)),
    ("LowerLeg_L", 14, (39.0811, 0.0, -1.23785e-05)),
    ("Foot_L", 15, (40.9854, 0.0, -1.26872e-05)),
    ("Toes_L", 16, (11.7543, 0.0, 0.0)),
    ("UpperLeg_R", 1, (-2.19251, 6.46944, 0.0)),
    ("LowerLeg_R", 18, (-39.0811, -0.00228153, -0.0401928)),
    ("Foot_R", 19, (-40.9854, 0.0, 0.0)),
    ("Toes_R", 20, (-11.7543, 0.0, 0.0)),
]


def bandai_skeleton() -> Skeleton:
    names, parents, offsets = zip(*BANDAI_HIERARCHY)
    return Skeleton(names, parents, np.array(offsets))


def _rx(a):
    return axis_angle_to_matrix(np.stack([a, 0 * a, 0 * a], -1))


def _rz(a):
    return axis_angle_to_matrix(np.stack([0 * a, 0 * a, a], -1))


def _ry(a):
    return axis_angle_to_matrix(np.stack([0 * a, a, 0 * a], -1))


def walk_pose_rotations(names: tuple[str, ...], frames: int, fps: float, turn_deg: float = 20.0):
    """T-pose-rig local rotations ``(T, J, 3, 3)`` of a made-up walk cycle (1 s period)."""
    t = np.arange(frames) / fps
    w = 2 * np.pi * t
    T, J = frames, len(names)
    rot = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    idx = {n: i for i, n in enumerate(names)}
    yaw = np.deg2rad(turn_deg) * t / max(t[-1], 1e-6)
    rot[:, idx["Hips"]] = _ry(yaw) @ _rx(0.05 * np.sin(2 * w))
    for side, s in (("L", 1.0), ("R", -1.0)):
        phase = 0.0 if s > 0 else np.pi
        rot[:, idx[f"UpperLeg_{side}"]] = _rx(-0.45 * np.sin(w + phase))
        rot[:, idx[f"LowerLeg_{side}"]] = _rx(0.5 * (1 + np.sin(w + phase + 1.2)))
        rot[:, idx[f"Foot_{side}"]] = _rx(-0.2 * np.sin(w + phase))
        # Arms from the T-pose down to the sides, swinging against the legs.
        rot[:, idx[f"UpperArm_{side}"]] = _rx(0.35 * np.sin(w + phase + np.pi)) @ _rz(-s * 1.3 + 0 * w)
        rot[:, idx[f"LowerArm_{side}"]] = _ry(s * (0.3 + 0.1 * np.sin(w)))
    rot[:, idx["Spine"]] = _ry(0.08 * np.sin(w))
    rot[:, idx["Neck"]] = _rx(0.05 * np.sin(2 * w))
    return rot


def bandai_like_bvh(frames: int = 40, fps: float = 30.0, turn_deg: float = 20.0,
                    leaf_roll_deg: float = 0.0) -> BVH:
    """A Bandai-shaped BVH (22 joints, 6 channels each, ZXY, cm) of a synthetic walk.

    ``leaf_roll_deg``: the right toe and the left hand turned by this much about their parent's
    bone in every frame (a rig's convention for leaves, as the real Bandai rig has; no position moves).
    """
    skel = bandai_skeleton()
    B = tpose_alignment(skel)  # (J, 3, 3)
    rig_rot = walk_pose_rotations(skel.names, frames, fps, turn_deg)
    if leaf_roll_deg:
        for leaf, axis in (("Toes_R", (0.0, -0.37, 0.93)), ("Hand_L", (1.0, 0.0, 0.0))):
            a = np.deg2rad(leaf_roll_deg) * np.asarray(axis) / np.linalg.norm(axis)
            rig_rot[:, skel.names.index(leaf)] = rig_rot[:, skel.names.index(leaf)] @ axis_angle_to_matrix(a)
    parent_B = np.stack([np.eye(3) if j == 0 else B[skel.parents[j]] for j in range(skel.num_joints)])
    # Back from the T-pose rig to the file's joint orients: L = B_p^T L' B_j.
    local = np.swapaxes(parent_B, -1, -2) @ rig_rot @ B
    t = np.arange(frames) / fps
    yaw = np.deg2rad(turn_deg) * t / max(t[-1], 1e-6)
    step = 120.0 / fps  # cm per frame (1.2 m/s)
    hips = np.zeros((frames, 3))
    hips[:, 0] = np.cumsum(np.sin(yaw)) * step
    hips[:, 2] = np.cumsum(np.cos(yaw)) * step - 300.0
    hips[:, 1] = 91.0 + 1.5 * np.cos(4 * np.pi * t)
    euler = matrix_to_euler(local, "ZXY")  # (T, J, 3)
    cols = []
    for j in range(skel.num_joints):
        if j == 1:
            pos = hips
        else:
            pos = np.broadcast_to(skel.offsets[j], (frames, 3))
        cols += [pos, euler[:, j]]
    values = np.concatenate(cols, axis=1)
    values[:, 3:6] = 0.0  # joint_Root never rotates
    rot = ("Zrotation", "Xrotation", "Yrotation")
    channels = tuple(("Xposition", "Yposition", "Zposition") + rot for _ in range(skel.num_joints))
    has_end = np.array([skel.is_leaf(j) for j in range(skel.num_joints)])
    return BVH(skel.names, skel.parents, skel.offsets.copy(), channels, np.zeros((skel.num_joints, 3)),
               has_end, 1.0 / fps, values)


CMU_HIERARCHY = [
    ("Hips", -1, (0.0, 0.0, 0.0)),
    ("LHipJoint", 0, (0.0, 0.0, 0.0)),
    ("LeftUpLeg", 1, (1.36, -1.79, 0.84)),
    ("LeftLeg", 2, (2.44, -6.71, 0.0)),
    ("LeftFoot", 3, (2.56, -7.04, 0.0)),
    ("LeftToeBase", 4, (0.16, -0.44, 2.18)),
    ("RHipJoint", 0, (0.0, 0.0, 0.0)),
    ("RightUpLeg", 6, (-1.31, -1.79, 0.84)),
    ("RightLeg", 7, (-2.54, -6.98, 0.0)),
    ("RightFoot", 8, (-2.57, -7.06, 0.0)),
    ("RightToeBase", 9, (-0.15, -0.42, 2.14)),
    ("LowerBack", 0, (0.0, 0.0, 0.0)),
    ("Spine", 11, (0.03, 2.06, -0.01)),
    ("Spine1", 12, (0.05, 2.07, -0.03)),
    ("Neck", 13, (0.0, 0.0, 0.0)),
    ("Neck1", 14, (-0.01, 1.76, 0.0)),
    ("Head", 15, (0.02, 1.76, -0.04)),
    ("LeftShoulder", 13, (0.0, 0.0, 0.0)),
    ("LeftArm", 17, (3.36, 1.2, -0.0)),
    ("LeftForeArm", 18, (4.98, 0.0, 0.0)),
    ("LeftHand", 19, (3.48, 0.0, 0.0)),
    ("LeftFingerBase", 20, (0.0, 0.0, 0.0)),
    ("LeftHandIndex1", 21, (0.72, 0.0, 0.0)),
    ("LThumb", 20, (0.0, 0.0, 0.0)),
    ("RightShoulder", 13, (0.0, 0.0, 0.0)),
    ("RightArm", 24, (-3.14, 1.23, 0.0)),
    ("RightForeArm", 25, (-5.24, 0.0, 0.0)),
    ("RightHand", 26, (-3.45, 0.0, 0.0)),
    ("RightFingerBase", 27, (0.0, 0.0, 0.0)),
    ("RightHandIndex1", 28, (-0.7, 0.0, 0.0)),
    ("RThumb", 27, (0.0, 0.0, 0.0)),
]


def cmu_like_bvh(frames: int = 12, fps: float = 120.0, seed: int = 0) -> BVH:
    """A CMU-shaped BVH: 31 joints, root with 6 channels, the rest with 3 (ZYX)."""
    names, parents, offsets = zip(*CMU_HIERARCHY)
    offsets = np.array(offsets)
    J = len(names)
    rng = np.random.default_rng(seed)
    base = rng.uniform(-25, 25, size=(1, J, 3))
    drift = np.linspace(0, 1, frames)[:, None, None] * rng.uniform(-10, 10, size=(1, J, 3))
    euler = base + drift  # (T, J, 3) in channel order Z, Y, X
    root = np.stack([np.linspace(0, 5, frames), np.full(frames, 17.5), np.linspace(0, 2, frames)], 1)
    values = np.concatenate([root, euler.reshape(frames, J * 3)], axis=1)
    rot = ("Zrotation", "Yrotation", "Xrotation")
    channels = (("Xposition", "Yposition", "Zposition") + rot,) + (rot,) * (J - 1)
    has_end = np.array([all(p != j for p in parents) for j in range(J)])
    ends = np.zeros((J, 3))
    ends[has_end] = [0.0, 0.5, 0.3]
    return BVH(tuple(names), tuple(parents), offsets, channels, ends, has_end, 1.0 / fps, values)


def mixamo_rig_bvh(arm_deg: float = 45.0, prefix: str = "mixamorig:", frames: int = 1) -> BVH:
    """A Mixamo-named rig as a BVH: 1.8 m tall in centimetres, facing +Z, arms ``arm_deg`` below the
    horizontal (an A-pose), three spine bones, fingers and toe ends; ``frames`` frames of its zero
    pose.  Its channels vary as exporters' do: the root ``Xposition Yposition Zposition Zrotation
    Xrotation Yrotation``, the Spine with position channels after its rotations, and the rotation
    order of the other joints going round ``ZXY``, ``XYZ``, ``YZX``.
    """
    a = np.radians(arm_deg)
    p = {"Hips": (0, 100, 0), "Spine": (0, 110, 0), "Spine1": (0, 120, 0), "Spine2": (0, 130, 0),
         "Neck": (0, 150, 0), "Head": (0, 160, 1), "HeadTop_End": (0, 180, 2)}
    spec = [("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Neck", "Spine2"),
            ("Head", "Neck"), ("HeadTop_End", "Head")]
    for side, w in ((1, "Left"), (-1, "Right")):
        arm = np.array([side * np.cos(a), -np.sin(a), 0.0])
        sh = np.array([side * 17.0, 143.0, 0.0])
        p.update({f"{w}Shoulder": (side * 3.0, 142.0, 2.0), f"{w}Arm": sh, f"{w}ForeArm": sh + 28 * arm,
                  f"{w}Hand": sh + 54 * arm, f"{w}HandMiddle1": sh + 63 * arm,
                  f"{w}HandThumb1": sh + 56 * arm + np.array([0, 0, 3.0]),
                  f"{w}UpLeg": (side * 9.0, 95.0, 0.0), f"{w}Leg": (side * 9.0, 52.0, 1.0),
                  f"{w}Foot": (side * 9.0, 9.0, -2.0), f"{w}ToeBase": (side * 9.0, 2.0, 12.0),
                  f"{w}Toe_End": (side * 9.0, 0.0, 20.0)})
        spec += [(f"{w}Shoulder", "Spine2"), (f"{w}Arm", f"{w}Shoulder"), (f"{w}ForeArm", f"{w}Arm"),
                 (f"{w}Hand", f"{w}ForeArm"), (f"{w}HandMiddle1", f"{w}Hand"), (f"{w}HandThumb1", f"{w}Hand"),
                 (f"{w}UpLeg", "Hips"), (f"{w}Leg", f"{w}UpLeg"), (f"{w}Foot", f"{w}Leg"),
                 (f"{w}ToeBase", f"{w}Foot"), (f"{w}Toe_End", f"{w}ToeBase")]
    # BVH order: every joint after its parent, children in the order given (depth first).
    kids: dict = {}
    for n, par in spec:
        kids.setdefault(par, []).append(n)
    order, stack = [], ["Hips"]
    while stack:
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(kids.get(n, [])))
    parent_of = dict(spec)
    parents = tuple(-1 if parent_of[n] is None else order.index(parent_of[n]) for n in order)
    pos = {n: np.asarray(v, np.float64) for n, v in p.items()}
    offsets = np.stack([pos[n] if parent_of[n] is None else pos[n] - pos[parent_of[n]] for n in order])
    orders = (("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Zrotation"),
              ("Yrotation", "Zrotation", "Xrotation"))
    xyz = ("Xposition", "Yposition", "Zposition")
    channels = []
    for j, n in enumerate(order):
        if j == 0:
            channels.append(xyz + orders[0])
        elif n == "Spine":
            channels.append(orders[0] + xyz)
        else:
            channels.append(orders[j % 3])
    J = len(order)
    has_end = np.array([n not in kids for n in order])
    ends = np.zeros((J, 3))
    ends[has_end] = [0.0, 0.0, 2.0]
    row = []
    for j, chans in enumerate(channels):
        row += [offsets[j]["XYZ".index(c[0])] if c.endswith("position") else 0.0 for c in chans]
    values = np.tile(np.array(row), (frames, 1))
    return BVH(tuple(prefix + n for n in order), parents, offsets, tuple(channels), ends, has_end, 1.0 / 30.0, values)


def write(bvh: BVH, path) -> str:
    with open(path, "w") as fh:
        fh.write(format_bvh(bvh))
    return str(path)


def bandai_folder(root, takes: int = 12, contents=("walk", "wave-left-hand"), styles=("normal",),
                  leaf_roll_deg: float = 0.0):
    """A folder in the Bandai layout: ``cfg/`` labels and ``data/<clip>.bvh`` + ``.json``.

    Take ``k`` has content ``contents[k % C]`` and style ``styles[(k // C) % S]``;
    each content turns at its own rate, so contents differ in motion too.
    """
    base = root / "Bandai-Namco-Research-Motiondataset-2"
    (base / "cfg").mkdir(parents=True)
    (base / "data").mkdir()
    (base / "cfg" / "content_label.txt").write_text("".join(f"dataset-2_{c}\n" for c in contents))
    (base / "cfg" / "style_label.txt").write_text("".join(f"dataset-2_{s}\n" for s in styles))
    for k in range(takes):
        cid, sid = k % len(contents), (k // len(contents)) % len(styles)
        name = f"dataset-2_{contents[cid]}_{styles[sid]}_{k:03d}"
        bvh = bandai_like_bvh(frames=30 + k, turn_deg=10 * k if cid == 0 else -40.0 * (cid + 1) - k,
                              leaf_roll_deg=leaf_roll_deg)
        write(bvh, base / "data" / f"{name}.bvh")
        (base / "data" / f"{name}.json").write_text(json.dumps({"content": cid, "style": sid}))
    return root
