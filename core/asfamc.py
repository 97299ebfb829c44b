"""Acclaim ASF (skeleton) and AMC (motion) files, as the CMU motion-capture database ships them.

Pure numpy.  :func:`read_asf` parses a skeleton, :func:`read_amc` a motion of it, and
:func:`asf_amc_motion` gives the motion as a :class:`core.motion.Motion` on the ASF's own skeleton
in metres, Y up, every joint's rest frame the world's (so it goes to
:func:`core.retarget.to_canonical` without rest rotations, like a BVH's motion).

**The ASF.**  ``:units`` gives ``length`` (an ASF length divided by it is in inches: CMU's 0.45)
and ``angle`` (``deg`` or ``rad``).  ``:root`` gives the AMC channel ``order`` of the root
(``TX TY TZ RX RY RZ``), its rotation ``axis`` order, and its rest ``position`` and
``orientation``.  Each bone of ``:bonedata`` has a unit ``direction`` and a ``length`` (the bone in
world axes at rest), an ``axis ax ay az ORDER`` (the bone's local frame: angles about x, y, z,
applied in ``ORDER``) and ``dof`` (the AMC channels ``rx ry rz`` in their order; none: a fixed
bone).  ``:hierarchy`` lists each parent with its children.

**Joints.**  A bone's joint is where it starts (its parent bone's end; the root's children start
at the root), so the skeleton's joints are ``root`` and every bone; a joint's offset is its parent
bone's ``direction * length``, and a bone with no child bone keeps its own as its end site.

**Rotations.**  With ``C`` the bone's axis rotation (``Rz Ry Rx`` for ``XYZ``: x applied first) and
``M`` the product of its dof rotations in the order listed (first listed applied first), the bone
turns its parent's frame by ``L = C M C^T`` (the Acclaim convention ``L = C^-1 M C`` for row
vectors), which is the local rotation of our world-aligned joint.  The root turns by
``C0 M0 C0^T`` with ``C0`` from its ``orientation``; its ``TX TY TZ`` are its world position.

Errors are :class:`AcclaimError` (a :class:`core.errors.MotionError`) naming the file and line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from core.bvh import read_text
from core.errors import MotionError, MotionFileError
from core.skeleton import Skeleton

#: Metres per inch; an ASF length divided by its ``:units length`` is in inches.
INCH = 0.0254
#: The CMU database's frame rate (an AMC file does not say it).
CMU_FPS = 120.0

_ROT = ("rx", "ry", "rz")
_TRANS = ("tx", "ty", "tz")


class AcclaimError(MotionFileError):
    """An ASF or AMC file cannot be read (names the file and line)."""


@dataclass(frozen=True)
class AsfBone:
    """One ``:bonedata`` entry: direction (unit, world axes), length (file units), axis angles
    (degrees or radians, as the file), axis order (``"XYZ"``...), dof channels (``("rx", "rz")``)."""

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...]


@dataclass(frozen=True)
class ASF:
    """A parsed ASF skeleton.

    Attributes:
        path: for messages.
        length_unit: the ``:units length`` value (file length / length_unit = inches).
        degrees: angles in degrees (``:units angle deg``), else radians.
        root_order: AMC channel order of the root, lower case (``("tx", "ty", "tz", "rx", "ry", "rz")``).
        root_axis: the root's rotation order (``"XYZ"``).
        root_position, root_orientation: ``(3,)`` rest position (file units) and orientation.
        bones: name -> :class:`AsfBone`.
        parent: bone name -> parent name (``"root"`` for the root's children), in hierarchy order.
    """

    path: str
    length_unit: float
    degrees: bool
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict
    parent: dict

    @property
    def scale(self) -> float:
        """Metres per file length unit."""
        return INCH / self.length_unit

    def skeleton(self) -> Skeleton:
        """The joints (root first, then bones parents first), offsets in metres, world rest frames."""
        names = ["root"]
        parents = [-1]
        todo = ["root"]
        children: dict[str, list[str]] = {}
        for bone, par in self.parent.items():
            children.setdefault(par, []).append(bone)
        while todo:  # breadth first: parents[j] < j
            name = todo.pop(0)
            for c in children.get(name, []):
                names.append(c)
                parents.append(names.index(name))
                todo.append(c)
        offsets = np.zeros((len(names), 3))
        ends = np.zeros((len(names), 3))
        offsets[0] = self.root_position * self.scale
        for j, name in enumerate(names[1:], start=1):
            par = names[parents[j]]
            if par != "root":
                b = self.bones[par]
                offsets[j] = b.direction * b.length * self.scale
            if not children.get(name):
                b = self.bones[name]
                ends[j] = b.direction * b.length * self.scale
        return Skeleton(tuple(names), tuple(parents), offsets, ends)


def _floats(tokens: list[str], path: str, n: int, what: str, count: int | None = None) -> np.ndarray:
    try:
        vals = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise AcclaimError(f"{what}: {' '.join(tokens)!r} are not numbers", path, n) from None
    if count is not None and vals.shape[0] != count:
        raise AcclaimError(f"{what} needs {count} numbers, found {vals.shape[0]}", path, n)
    if not np.isfinite(vals).all():
        raise AcclaimError(f"{what} has a NaN or infinite value", path, n)
    return vals


def _order(token: str, path: str, n: int) -> str:
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise AcclaimError(f"rotation order {token!r} is not a permutation of XYZ", path, n)
    return order


def parse_asf(text: str, path: str = "<string>") -> ASF:
    """Parse ASF text.  Errors name ``path`` and the line."""
    lines = [(i + 1, line.split("#", 1)[0].split()) for i, line in enumerate(text.splitlines())]
    lines = [(n, t) for n, t in lines if t]
    length_unit, degrees = 1.0, True
    root = {"order": None, "axis": "XYZ", "position": np.zeros(3), "orientation": np.zeros(3)}
    bones: dict[str, AsfBone] = {}
    parent: dict[str, str] = {}
    section, i = None, 0
    bone: dict | None = None
    seen_hierarchy = False
    last = lines[-1][0] if lines else 1
    while i < len(lines):
        n, toks = lines[i]
        i += 1
        key = toks[0].lower()
        if key.startswith(":"):
            section = key
            if key == ":name" or key == ":version" or key == ":documentation":
                continue
            if key == ":hierarchy":
                seen_hierarchy = True
            continue
        if section == ":units":
            if key == "length":
                length_unit = float(_floats(toks[1:2], path, n, "units length", 1)[0])
                if length_unit <= 0:
                    raise AcclaimError("units length must be above 0", path, n)
            elif key == "angle":
                if len(toks) < 2 or toks[1].lower() not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
                    raise AcclaimError("units angle must be deg or rad", path, n)
                degrees = toks[1].lower().startswith("deg")
        elif section == ":root":
            if key == "order":
                order = tuple(t.lower() for t in toks[1:])
                if not set(order) <= set(_ROT + _TRANS) or len(set(order)) != len(order):
                    raise AcclaimError(f"root order {' '.join(toks[1:])!r} must list TX TY TZ RX RY RZ", path, n)
                root["order"] = order
            elif key == "axis":
                root["axis"] = _order(toks[1] if len(toks) > 1 else "", path, n)
            elif key in ("position", "orientation"):
                root[key] = _floats(toks[1:], path, n, f"root {key}", 3)
        elif section == ":bonedata":
            if key == "begin":
                bone = {"line": n}
            elif key == "end":
                if bone is None:
                    raise AcclaimError("'end' without 'begin'", path, n)
                for need in ("name", "direction", "length"):
                    if need not in bone:
                        raise AcclaimError(f"bone {bone.get('name', '?')!r} has no {need}", path, bone["line"])
                if bone["name"] in bones or bone["name"] == "root":
                    raise AcclaimError(f"bone {bone['name']!r} is defined twice", path, bone["line"])
                d = bone["direction"]
                norm = float(np.linalg.norm(d))
                bones[bone["name"]] = AsfBone(bone["name"], d / norm if norm > 0 else d, bone["length"],
                                              bone.get("axis", np.zeros(3)), bone.get("axis_order", "XYZ"),
                                              bone.get("dof", ()))
                bone = None
            elif bone is None:
                raise AcclaimError(f"{toks[0]!r} outside a begin ... end bone", path, n)
            elif key == "name":
                bone["name"] = toks[1] if len(toks) > 1 else ""
            elif key == "direction":
                bone["direction"] = _floats(toks[1:], path, n, "direction", 3)
            elif key == "length":
                bone["length"] = float(_floats(toks[1:], path, n, "length", 1)[0])
            elif key == "axis":
                if len(toks) != 5:
                    raise AcclaimError("axis needs three angles and an order (axis 0 0 20 XYZ)", path, n)
                bone["axis"] = _floats(toks[1:4], path, n, "axis", 3)
                bone["axis_order"] = _order(toks[4], path, n)
            elif key == "dof":
                dof = tuple(t.lower() for t in toks[1:])
                bad = [d for d in dof if d not in _ROT]
                if bad or len(set(dof)) != len(dof):
                    raise AcclaimError(f"dof {' '.join(toks[1:])!r}: only rx, ry, rz (each once) are read", path, n)
                bone["dof"] = dof
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                continue
            par = toks[0]
            if par != "root" and par not in bones:
                raise AcclaimError(f"hierarchy names an unknown bone {par!r}", path, n)
            if par != "root" and par not in parent:
                raise AcclaimError(f"hierarchy lists {par!r} before its own parent", path, n)
            for child in toks[1:]:
                if child not in bones:
                    raise AcclaimError(f"hierarchy names an unknown bone {child!r}", path, n)
                if child in parent:
                    raise AcclaimError(f"bone {child!r} has two parents in the hierarchy", path, n)
                parent[child] = par
    if bone is not None:
        raise AcclaimError(f"bone {bone.get('name', '?')!r} has no 'end' (is the file cut short?)", path, last)
    if not seen_hierarchy or not parent:
        raise AcclaimError("no :hierarchy section (is the file cut short?)", path, last)
    if root["order"] is None:
        raise AcclaimError("the :root section has no order (TX TY TZ RX RY RZ)", path)
    loose = sorted(set(bones) - set(parent))
    if loose:
        raise AcclaimError(f"bones not in the hierarchy: {', '.join(loose)}", path)
    return ASF(path, length_unit, degrees, root["order"], root["axis"], root["position"],
               root["orientation"], bones, parent)


def read_asf(path: str | os.PathLike) -> ASF:
    return parse_asf(_read(path), os.fspath(path))


def _read(path) -> str:
    return read_text(path, AcclaimError)


def _axis_rotations(axis: str, angle: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations by ``angle (T,)`` radians about ``axis`` (``"x"``, ``"y"``, ``"z"``)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i = "xyz".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    out[:, i, i] = 1.0
    out[:, j, j], out[:, j, k], out[:, k, j], out[:, k, k] = c, -s, s, c
    return out


def _ordered(angles: dict[str, np.ndarray], order: str, T: int) -> np.ndarray:
    """``(T, 3, 3)``: the rotations about the axes of ``order`` (``"XYZ"``), the first applied first."""
    R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
    for a in order.lower():
        R = _axis_rotations(a, angles.get(a, np.zeros(T))) @ R
    return R


@dataclass(frozen=True)
class AMC:
    """A parsed AMC motion: ``values[bone]`` ``(T, C)`` the bone's channels per frame (file units)."""

    path: str
    values: dict
    degrees: bool | None  # the file's :DEGREES / :RADIANS, None where it says neither

    @property
    def num_frames(self) -> int:
        return int(next(iter(self.values.values())).shape[0])


def parse_amc(text: str, asf: ASF, path: str = "<string>") -> AMC:
    """Parse AMC text of the skeleton ``asf``: every frame must give every bone with dof (and the
    root) its channels.  Errors name ``path`` and the line."""
    counts = {"root": len(asf.root_order)}
    counts.update({b.name: len(b.dof) for b in asf.bones.values() if b.dof})
    rows: dict[str, list] = {name: [] for name in counts}
    degrees = None
    frame, frame_line, seen = None, 0, set()
    last_line = 0

    def close(n: int) -> None:
        missing = [b for b in counts if b not in seen]
        if missing:
            raise AcclaimError(f"frame {frame} (line {frame_line}) gives no values for "
                               f"{', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''} "
                               "(is the file cut short?)", path, n)

    for n, raw in enumerate(text.splitlines(), start=1):
        toks = raw.split()
        if not toks or toks[0].startswith("#"):
            continue
        last_line = n
        if toks[0].startswith(":"):
            if toks[0].upper() == ":DEGREES":
                degrees = True
            elif toks[0].upper() == ":RADIANS":
                degrees = False
            continue
        if len(toks) == 1 and toks[0].lstrip("-").isdigit():
            if frame is not None:
                close(n)
                if int(toks[0]) != frame + 1:
                    raise AcclaimError(f"frame {toks[0]} follows frame {frame}; frames must count up by one", path, n)
            frame, frame_line, seen = int(toks[0]), n, set()
            continue
        if frame is None:
            raise AcclaimError(f"{toks[0]!r} before the first frame number", path, n)
        name = toks[0]
        if name not in counts:
            what = "has no dof" if name in asf.bones else f"is not a bone of {asf.path}"
            raise AcclaimError(f"bone {name!r} {what}", path, n)
        if name in seen:
            raise AcclaimError(f"bone {name!r} appears twice in frame {frame}", path, n)
        vals = _floats(toks[1:], path, n, f"bone {name!r}", counts[name])
        rows[name].append(vals)
        seen.add(name)
    if frame is None:
        raise AcclaimError("no frames", path, max(last_line, 1))
    close(last_line)
    return AMC(path, {k: np.stack(v) for k, v in rows.items()}, degrees)


def read_amc(path: str | os.PathLike, asf: ASF) -> AMC:
    return parse_amc(_read(path), asf, os.fspath(path))


def asf_amc_motion(asf: ASF, amc: AMC, fps: float = CMU_FPS):
    """``(Skeleton, rotations (T, J, 3, 3), root_positions (T, 3))`` in metres, world rest frames
    (module docstring), as :class:`core.motion.Motion` takes them."""
    from core.motion import Motion

    skeleton = asf.skeleton()
    degrees = asf.degrees if amc.degrees is None else amc.degrees
    to_rad = math.pi / 180.0 if degrees else 1.0
    T = amc.num_frames
    rotations = np.broadcast_to(np.eye(3), (T, skeleton.num_joints, 3, 3)).copy()
    root_vals = amc.values["root"]
    ch = {c: root_vals[:, i] for i, c in enumerate(asf.root_order)}
    root = np.stack([ch.get(t, np.zeros(T)) for t in _TRANS], axis=-1) * asf.scale
    if not any(t in ch for t in _TRANS):
        root = root + asf.root_position * asf.scale
    C0 = _ordered({a: np.full(1, v * to_rad) for a, v in zip("xyz", asf.root_orientation)}, asf.root_axis, 1)[0]
    M0 = _ordered({c[1]: ch[c] * to_rad for c in _ROT if c in ch}, asf.root_axis, T)
    rotations[:, 0] = C0 @ M0 @ C0.T
    for j, name in enumerate(skeleton.names[1:], start=1):
        b = asf.bones[name]
        if not b.dof:
            continue
        C = _ordered({a: np.full(1, v * to_rad) for a, v in zip("xyz", b.axis)}, b.axis_order, 1)[0]
        vals = amc.values[name]
        M = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        for i, d in enumerate(b.dof):  # first listed applied first
            M = _axis_rotations(d[1], vals[:, i] * to_rad) @ M
        rotations[:, j] = C @ M @ C.T
    try:
        return Motion(skeleton, rotations, root, fps)
    except MotionError as err:
        raise AcclaimError(str(err), amc.path) from None


def read_asf_amc(asf_path: str | os.PathLike, amc_path: str | os.PathLike, fps: float = CMU_FPS):
    """The :class:`core.motion.Motion` of an AMC file on its ASF skeleton (own joints, metres, Y up)."""
    asf = read_asf(asf_path)
    return asf_amc_motion(asf, read_amc(amc_path, asf), fps)
