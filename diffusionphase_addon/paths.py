"""Curve objects as root paths (:mod:`core.paths`): a segment's Path is a curve the character
walks along.

The curve is evaluated as Blender draws it (its modifiers, bevel aside, and resolution), taken in the
space the motion is baked in (the armature's), and read in our axes: ground ``(x, z)`` in metres, Y up.
For a rig the motion is retargeted onto, its own axes and the root scale of the retarget (its leg
length over ours) are undone, so that the rig's root lands on the curve.
"""

from __future__ import annotations

import bpy
import numpy as np


def curve_points(curve: bpy.types.Object, space: bpy.types.Object | None = None) -> np.ndarray:
    """``(N, 3)`` the points of ``curve``'s first spline in order, in ``space``'s object space
    (None: world space).

    Raises:
        core.errors.PathError: not a curve, or a curve with no points.
    """
    from core.errors import PathError

    if curve is None or curve.type != "CURVE":
        raise PathError(f"{getattr(curve, 'name', curve)!r} is not a curve object: a path is a curve")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = curve.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        verts = np.array([v.co[:] for v in mesh.vertices], dtype=np.float64).reshape(-1, 3)
        edges = [tuple(e.vertices) for e in mesh.edges]
    finally:
        evaluated.to_mesh_clear()
    if not len(verts):
        raise PathError(f"the curve {curve.name!r} has no points to follow")
    order = _walk(len(verts), edges)
    M = np.array(curve.matrix_world)
    if space is not None:
        M = np.linalg.inv(np.array(space.matrix_world)) @ M
    pts = verts[order] @ M[:3, :3].T + M[:3, 3]
    return pts


def _walk(n: int, edges: list[tuple[int, int]]) -> list[int]:
    """The vertices of the first spline in order along its edges (from an end, for an open one)."""
    if not edges:
        return list(range(n))
    nbrs: dict[int, list[int]] = {}
    for a, b in edges:
        nbrs.setdefault(a, []).append(b)
        nbrs.setdefault(b, []).append(a)
    first = min(nbrs)
    ends = [v for v, k in nbrs.items() if len(k) == 1]
    start = min(ends) if ends else first
    order, seen = [start], {start}
    while True:
        nxt = [v for v in nbrs[order[-1]] if v not in seen]
        if not nxt:
            break
        order.append(nxt[0])
        seen.add(nxt[0])
    if not ends and len(order) > 1:  # a closed spline ends where it starts
        order.append(start)
    return order


def root_path(curve: bpy.types.Object, space: bpy.types.Object | None, axes: np.ndarray, scale: float = 1.0):
    """The :class:`core.paths.RootPath` of ``curve`` for a motion baked in ``space`` (an armature;
    None: world space) whose axes are ``axes`` (our axes -> its armature space) and root scale ``scale``."""
    from core.errors import PathError
    from core.paths import RootPath

    ours = curve_points(curve, space) @ np.asarray(axes)  # rows: C^T p, our axes (Y up)
    try:
        return RootPath(ours[:, [0, 2]] / float(scale))
    except PathError as err:
        raise PathError(f"the curve {curve.name!r}: {err}") from None
