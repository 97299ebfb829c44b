"""ASF/AMC (CMU) and DeepMimic readers: known answers on small files made here, errors that name the
file and line, and the way onto the canonical rig (bone-map presets)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.asfamc import AcclaimError, INCH, asf_amc_motion, parse_amc, parse_asf, read_asf_amc
from core.deepmimic import DeepMimicError, deepmimic_motion, parse_character, read_deepmimic
from core.errors import MotionError
from core.retarget import map_skeleton, motion_to_canonical
import synth
from core.motion import Motion


@pytest.fixture(scope="module")
def canonical_rig():
    """The canonical rig of the synthetic Bandai-like clips (tests/synth.py)."""
    return Motion.from_bvh(synth.bandai_like_bvh(frames=2)).skeleton

# --- ASF / AMC -------------------------------------------------------------------------------

#: name, parent, direction, length (ASF units), dof.  CMU's bones, straightened: a T-pose facing +Z.
_BONES = [
    ("lhipjoint", "root", (1, -1, 0), 1.0, ""), ("lfemur", "lhipjoint", (0, -1, 0), 8.0, "rx ry rz"),
    ("ltibia", "lfemur", (0, -1, 0), 8.0, "rx"), ("lfoot", "ltibia", (0, 0, 1), 2.0, "rx rz"),
    ("ltoes", "lfoot", (0, 0, 1), 1.0, "rx"),
    ("rhipjoint", "root", (-1, -1, 0), 1.0, ""), ("rfemur", "rhipjoint", (0, -1, 0), 8.0, "rx ry rz"),
    ("rtibia", "rfemur", (0, -1, 0), 8.0, "rx"), ("rfoot", "rtibia", (0, 0, 1), 2.0, "rx rz"),
    ("rtoes", "rfoot", (0, 0, 1), 1.0, "rx"),
    ("lowerback", "root", (0, 1, 0), 2.0, "rx ry rz"), ("upperback", "lowerback", (0, 1, 0), 2.0, "rx ry rz"),
    ("thorax", "upperback", (0, 1, 0), 2.0, "rx ry rz"), ("lowerneck", "thorax", (0, 1, 0), 1.5, "rx ry rz"),
    ("upperneck", "lowerneck", (0, 1, 0), 1.5, "rx ry rz"), ("head", "upperneck", (0, 1, 0), 1.5, "rx ry rz"),
    ("lclavicle", "thorax", (1, 0.2, 0), 3.0, "ry rz"), ("lhumerus", "lclavicle", (1, 0, 0), 5.0, "rx ry rz"),
    ("lradius", "lhumerus", (1, 0, 0), 4.0, "rx"), ("lwrist", "lradius", (1, 0, 0), 0.5, "ry"),
    ("lhand", "lwrist", (1, 0, 0), 1.0, "rx rz"),
    ("rclavicle", "thorax", (-1, 0.2, 0), 3.0, "ry rz"), ("rhumerus", "rclavicle", (-1, 0, 0), 5.0, "rx ry rz"),
    ("rradius", "rhumerus", (-1, 0, 0), 4.0, "rx"), ("rwrist", "rradius", (-1, 0, 0), 0.5, "ry"),
    ("rhand", "rwrist", (-1, 0, 0), 1.0, "rx rz"),
]


def _asf(bones=_BONES, length=0.45, axis=None) -> str:
    out = [":version 1.10", ":name TEST", ":units", f"  mass 1.0", f"  length {length}", "  angle deg",
           ":root", "   order TX TY TZ RX RY RZ", "   axis XYZ", "   position 0 0 0", "   orientation 0 0 0",
           ":bonedata"]
    for i, (name, _par, d, length_, dof) in enumerate(bones, start=1):
        ax = (axis or {}).get(name, "0 0 0")
        out += ["  begin", f"     id {i}", f"     name {name}", f"     direction {d[0]} {d[1]} {d[2]}",
                f"     length {length_}", f"     axis {ax} XYZ"] + ([f"    dof {dof}"] if dof else []) + ["  end"]
    out += [":hierarchy", "  begin"]
    parents: dict[str, list[str]] = {}
    for name, par, *_ in bones:
        parents.setdefault(par, []).append(name)
    out += [f"    {p} {' '.join(c)}" for p, c in parents.items()] + ["  end", ""]
    return "\n".join(out)


def _amc(frames: int = 2, values: dict | None = None, bones=_BONES) -> str:
    values = values or {}
    out = ["#!OML:ASF test", ":FULLY-SPECIFIED", ":DEGREES"]
    for f in range(1, frames + 1):
        out.append(str(f))
        out.append("root " + " ".join(str(v) for v in values.get("root", (0, 20, 0, 0, 0, 0))))
        for name, _p, _d, _l, dof in bones:
            if dof:
                n = len(dof.split())
                out.append(name + " " + " ".join(str(v) for v in values.get(name, (0,) * n)))
    return "\n".join(out) + "\n"


def test_asf_rest_pose_is_the_summed_bones_in_metres():
    asf = parse_asf(_asf(), "t.asf")
    sk = asf.skeleton()
    scale = INCH / 0.45  # an ASF length / units length is in inches
    P = sk.rest_positions()
    lfoot = sk.index("lfoot")  # the joint where lfoot starts: hipjoint + femur + tibia below the root
    expect = (np.array([1, -1, 0]) / np.sqrt(2) * 1.0 + np.array([0, -16.0, 0])) * scale
    np.testing.assert_allclose(P[lfoot], expect, atol=1e-9)
    assert sk.names[0] == "root" and all(p < j for j, p in enumerate(sk.parents) if j)
    np.testing.assert_allclose(sk.end_sites[sk.index("head")], [0, 1.5 * scale, 0], atol=1e-9)


def test_amc_knee_bend_and_root_translation():
    amc_text = _amc(1, {"root": (10, 20, 30, 0, 0, 0), "ltibia": (90,)})
    asf = parse_asf(_asf(), "t.asf")
    m = asf_amc_motion(asf, parse_amc(amc_text, asf, "t.amc"))
    scale = INCH / 0.45
    np.testing.assert_allclose(m.root_positions[0], np.array([10, 20, 30]) * scale)
    P = m.positions()[0]
    knee, ankle = P[m.skeleton.index("ltibia")], P[m.skeleton.index("lfoot")]
    # +90 degrees about x swings the shin from straight down to straight back (-Z), CMU's knee bend
    np.testing.assert_allclose(ankle - knee, [0, 0, -8 * scale], atol=1e-9)
    assert m.fps == 120.0


def test_amc_bone_axis_turns_the_dof_axes():
    # axis 0 0 90 XYZ: the bone's local x is the world's y, so "rx 90" turns about world +Y
    asf = parse_asf(_asf(axis={"lhumerus": "0 0 90"}), "t.asf")
    m = asf_amc_motion(asf, parse_amc(_amc(1, {"lhumerus": (90, 0, 0)}), asf, "t.amc"))
    P = m.positions()[0]
    arm = P[m.skeleton.index("lradius")] - P[m.skeleton.index("lhumerus")]
    np.testing.assert_allclose(arm / np.linalg.norm(arm), [0, 0, -1], atol=1e-9)  # +X turned about +Y


def test_amc_radians_and_units_follow_the_asf():
    text = _asf(length=1.0).replace("angle deg", "angle rad")
    asf = parse_asf(text, "t.asf")
    m = asf_amc_motion(asf, parse_amc(_amc(1, {"ltibia": (np.pi / 2,)}).replace(":DEGREES\n", ""), asf, "t.amc"))
    P = m.positions()[0]
    np.testing.assert_allclose(P[m.skeleton.index("lfoot")] - P[m.skeleton.index("ltibia")], [0, 0, -8 * INCH],
                               atol=1e-9)


@pytest.mark.parametrize("edit, words", [
    (lambda t: t[: t.rindex("ltoes")], "gives no values"),  # cut short inside the last frame
    (lambda t: t.replace("ltibia 0\n", "ltibia nan\n", 1), "NaN"),
    (lambda t: t.replace("ltibia 0\n", "ltibia 0 0\n", 1), "needs 1 numbers, found 2"),
    (lambda t: t.replace("ltibia 0\n", "lknee 0\n", 1), "not a bone"),
    (lambda t: t.replace("\n2\n", "\n3\n"), "must count up"),
])
def test_bad_amc_names_file_and_line(edit, words):
    asf = parse_asf(_asf(), "t.asf")
    text = edit(_amc(2))
    with pytest.raises(AcclaimError, match=words) as err:
        parse_amc(text, asf, "walk.amc")
    assert isinstance(err.value, MotionError) and str(err.value).startswith("walk.amc, line ")


def test_bad_asf_names_file_and_line():
    text = _asf()
    with pytest.raises(AcclaimError, match=r"t\.asf, line \d+: .*no :hierarchy|t\.asf, line \d+: .*no 'end'"):
        parse_asf(text[: text.index(":hierarchy")], "t.asf")
    with pytest.raises(AcclaimError, match=r"t\.asf, line \d+: direction has a NaN"):
        parse_asf(text.replace("direction 0 -1 0", "direction 0 nan 0", 1), "t.asf")
    with pytest.raises(AcclaimError, match="unknown bone 'lknee'"):
        parse_asf(text.replace("lfemur ltibia", "lfemur lknee"), "t.asf")


def test_cmu_names_map_by_preset_and_stand_on_the_canonical_rig(tmp_path, canonical_rig):
    (tmp_path / "s.asf").write_text(_asf())
    (tmp_path / "s.amc").write_text(_amc(3))
    m = read_asf_amc(tmp_path / "s.asf", tmp_path / "s.amc")
    bm = map_skeleton(m.skeleton.names, m.skeleton.parents, m.skeleton.rest_positions())
    assert bm.family == "cmu-asf"
    assert bm["UpperLeg_L"] == "lfemur" and bm["Hand_R"] == "rhand" and bm["Chest"] == "thorax"
    c, _ = motion_to_canonical(m, canonical_rig)
    c = c.canonicalized()
    P = c.positions()
    N = c.skeleton.names
    assert P[0, N.index("Head"), 1] > P[0, N.index("Hips"), 1] > P[0, N.index("Foot_L"), 1]
    assert P[0, N.index("UpperLeg_L"), 0] > P[0, N.index("UpperLeg_R"), 0]  # left at +X: facing +Z
    assert abs(c.heading()[0]) < 1e-6


# --- DeepMimic -----------------------------------------------------------------------------------

_JOINTS = [  # name, type, parent, attach (x, y, z): DeepMimic's humanoid3d, facing +X, right at +Z
    ("root", "none", -1, (0, 0, 0)), ("chest", "spherical", 0, (0, 0.24, 0)), ("neck", "spherical", 1, (0, 0.22, 0)),
    ("right_hip", "spherical", 0, (0, 0, 0.085)), ("right_knee", "revolute", 3, (0, -0.42, 0)),
    ("right_ankle", "spherical", 4, (0, -0.41, 0)), ("right_shoulder", "spherical", 1, (-0.02, 0.24, 0.18)),
    ("right_elbow", "revolute", 6, (0, -0.27, 0)), ("right_wrist", "fixed", 7, (0, -0.26, 0)),
    ("left_hip", "spherical", 0, (0, 0, -0.085)), ("left_knee", "revolute", 9, (0, -0.42, 0)),
    ("left_ankle", "spherical", 10, (0, -0.41, 0)), ("left_shoulder", "spherical", 1, (-0.02, 0.24, -0.18)),
    ("left_elbow", "revolute", 12, (0, -0.27, 0)), ("left_wrist", "fixed", 13, (0, -0.26, 0)),
]
_ROW = 44  # duration, root pos 3, root quat 4, 8 spherical * 4, 4 revolute * 1


def _character() -> str:
    return json.dumps({"Skeleton": {"Joints": [
        {"ID": i, "Name": n, "Type": t, "Parent": p, "AttachX": a[0], "AttachY": a[1], "AttachZ": a[2],
         "AttachThetaX": 0, "AttachThetaY": 0, "AttachThetaZ": 0} for i, (n, t, p, a) in enumerate(_JOINTS)]}})


def _frame(duration=1 / 30, root=(0, 0.85, 0), knee=0.0) -> list[float]:
    row = [duration, *root, 1, 0, 0, 0]
    for _n, t, _p, _a in _JOINTS[1:]:
        row += [1, 0, 0, 0] if t == "spherical" else [knee] if t == "revolute" else []
    return row


def _motion(rows) -> str:
    return '{\n"Loop": "wrap",\n"Frames":\n[\n' + ",\n".join(json.dumps(r) for r in rows) + "\n]\n}\n"


def test_deepmimic_rest_in_our_axes_and_knee_bend():
    ch = parse_character(_character(), "c.txt")
    assert ch.row_length == _ROW
    m = deepmimic_motion(_motion([_frame(knee=-np.pi / 2)] * 3), ch, "k.txt")
    assert m.fps == 30.0
    P = m.positions()[0]
    N = m.skeleton.names
    np.testing.assert_allclose(P[N.index("right_hip")], [-0.085, 0.85, 0], atol=1e-9)  # its right, at our -X
    shin = P[N.index("right_ankle")] - P[N.index("right_knee")]
    np.testing.assert_allclose(shin, [0, 0, -0.41], atol=1e-9)  # the knee bends the shin back (-Z)


def test_deepmimic_uneven_durations_are_resampled():
    ch = parse_character(_character(), "c.txt")
    rows = [_frame(1 / 60, root=(0, 0.85, 0)), _frame(1 / 30, root=(0.1, 0.85, 0)), _frame(1 / 60, root=(0.3, 0.85, 0)),
            _frame(1 / 60, root=(0.4, 0.85, 0)), _frame(0.0, root=(0.5, 0.85, 0))]
    m = deepmimic_motion(_motion(rows), ch, "r.txt")
    assert m.fps == 60.0 and m.num_frames == 6  # rows at 0, 1, 3, 4, 5 sixtieths of a second
    np.testing.assert_allclose(m.root_positions[:, 2], [0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-9)  # file +X -> our +Z


@pytest.mark.parametrize("edit, words", [
    (lambda rows: rows[:1] + [rows[1][:-1]] + rows[2:], "frame 1 has 43 values"),
    (lambda rows: rows[:2] + [[float("nan")] + rows[2][1:]], "frame 2 has a NaN"),
])
def test_bad_deepmimic_rows_name_file_and_line(edit, words):
    ch = parse_character(_character(), "c.txt")
    text = _motion(edit([_frame()] * 3)).replace("NaN", "NaN")
    with pytest.raises(DeepMimicError, match=words) as err:
        deepmimic_motion(text, ch, "walk.txt")
    line = int(str(err.value).split("line ")[1].split(":")[0])
    assert str(err.value).startswith("walk.txt, line ") and text.splitlines()[line - 1].startswith("[")


def test_truncated_deepmimic_and_bad_character(tmp_path):
    ch = parse_character(_character(), "c.txt")
    text = _motion([_frame()] * 3)
    with pytest.raises(DeepMimicError, match=r"cut\.txt, line \d+: not valid JSON"):
        deepmimic_motion(text[: len(text) // 2], ch, "cut.txt")
    bad = json.loads(_character())
    bad["Skeleton"]["Joints"][4]["Type"] = "prismatic"
    with pytest.raises(DeepMimicError, match="unknown Type 'prismatic'"):
        parse_character(json.dumps(bad), "c.txt")


def test_deepmimic_maps_by_preset_onto_the_canonical_rig(tmp_path, canonical_rig):
    (tmp_path / "c.txt").write_text(_character())
    (tmp_path / "m.txt").write_text(_motion([_frame()] * 4))
    m = read_deepmimic(tmp_path / "m.txt", tmp_path / "c.txt")
    c, bm = motion_to_canonical(m, canonical_rig)
    assert bm.family == "deepmimic" and bm["UpperArm_L"] == "left_shoulder" and bm["Hand_R"] == "right_wrist"
    P = c.canonicalized().positions()
    N = c.skeleton.names
    assert P[0, N.index("UpperLeg_L"), 0] > P[0, N.index("UpperLeg_R"), 0]
    assert P[0, N.index("Neck"), 1] > P[0, N.index("Hips"), 1] > P[0, N.index("Foot_L"), 1]


def test_a_hips_frame_that_every_frame_undoes_is_read_from_the_first_frame(canonical_rig):
    """ACCAD's BVH hips carry a 90-degree turn in every frame that the bones below undo, their offsets
    as in a standing zero pose (so the short bone above the hips lies forward, 10 cm): the canonical
    motion keeps the hips upright and the heading, as the plain file gives them."""
    from core.retarget import retarget

    walk = Motion.from_bvh(synth.bandai_like_bvh(frames=30))
    rig = synth.mixamo_rig_bvh(prefix="")
    plain = retarget(walk, rig.skeleton())
    sk = plain.skeleton
    K = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # 90 degrees about x
    hips = sk.index("Hips")
    kids = [j for j, p in enumerate(sk.parents) if p == hips]
    rot = plain.rotations.copy()
    rot[:, hips] = rot[:, hips] @ K
    rot[:, kids] = K.T @ rot[:, kids]
    bent = Motion(sk, rot, plain.root_positions, plain.fps)
    moved = np.linalg.norm(bent.positions() - plain.positions(), axis=-1).max(0)
    assert moved[sk.index("Head")] < 20 and moved[sk.index("LeftFoot")] < 10  # cm: the same figure, near enough
    a, _ = motion_to_canonical(plain, canonical_rig)
    b, _ = motion_to_canonical(bent, canonical_rig)
    up = lambda m: m.rotations[:, 0] @ np.array([0.0, 1.0, 0.0])  # noqa: E731
    # read as the hips bone says: 90 degrees; from the first frame: the 26.6 degrees the 10 cm shift of the
    # spine joint truly tilts the hips' line to the chest (20 cm above it) by
    assert np.degrees(np.arccos(np.clip((up(a) * up(b)).sum(-1), -1, 1))).max() < 30.0
    assert np.degrees(np.abs(np.angle(np.exp(1j * (a.heading() - b.heading()))))).max() < 10.0
