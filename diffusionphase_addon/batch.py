"""Headless main job: a corpus clip through our representation into a .blend.

Runs inside Blender or with the ``bpy`` module::

    blender -b --python diffusionphase_addon/batch.py -- --clip dataset-2_walk_normal_001 --out out/walk.blend
    .venv/bin/python -m diffusionphase_addon.batch --bvh clip.bvh --out out/clip.blend --preview out/clip.png

Steps: read the clip (a BVH file, or one member of the corpus archive,
streamed out of the ``.tar.xz`` without unpacking the rest) -> canonical
:class:`core.motion.Motion` -> canonicalized -> resampled to ``--fps`` ->
``core.features.encode`` -> ``decode`` (the round trip every generated
motion takes) -> print the round-trip error -> build the armature in a
fresh empty file -> bake the decoded motion -> set the scene's frame rate
-> save.  If ``core.features`` is missing the resampled motion is baked
and the round trip is skipped, with a note.

Exit status: 0 on success, 1 on a user error (bad file, unknown clip,
unwritable output; a one-line message, no traceback), 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tarfile
import time

_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CORPUS = os.path.normpath(
    os.path.join(_REPO_ROOT, "..", "shared", "data", "bandai-namco-motion.tar.xz"))

if _REPO_ROOT not in sys.path:  # run as a script (blender --python): make our packages importable
    sys.path.insert(0, _REPO_ROOT)


class BatchError(Exception):
    """A failure the batch reports as one line (wraps non-core causes)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse ``argv`` (default: ``sys.argv``, only what follows ``--`` if present)."""
    if argv is None:
        argv = sys.argv[1:]
        if "--" in sys.argv:
            argv = sys.argv[sys.argv.index("--") + 1:]
    parser = argparse.ArgumentParser(
        prog="diffusionphase_addon.batch",
        description="Round-trip a motion clip through DiffusionPhase's representation "
                    "and bake it onto an armature in a .blend file.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--bvh", help="BVH file to read")
    source.add_argument("--clip", help="corpus clip name, e.g. dataset-2_walk_normal_001")
    parser.add_argument("--corpus", default=DEFAULT_CORPUS,
                        help="corpus archive (.tar.xz) for --clip (default: %(default)s)")
    parser.add_argument("--fps", type=float, default=20.0,
                        help="frame rate of the representation (default: %(default)s)")
    parser.add_argument("--out", required=True, help=".blend file to write")
    parser.add_argument("--preview", help="optional PNG filmstrip of the decoded motion")
    args = parser.parse_args(argv)
    if not args.fps > 0:
        parser.error(f"--fps must be positive, got {args.fps}")
    return args


def read_clip(archive: str, name: str) -> tuple[str, str]:
    """Text of one corpus clip, streamed out of the ``.tar.xz``.

    Members are read in order and the scan stops at the clip; nothing is
    written to disk.

    Args:
        archive: path of the corpus archive.
        name: the clip's file name with or without ``.bvh``
            (``dataset-2_walk_normal_001``), or its full member path.
    Returns:
        ``(text, label)``, the label ``archive:member`` for messages.
    """
    from core.errors import DatasetError

    wanted = name if name.endswith(".bvh") else name + ".bvh"
    try:
        with tarfile.open(archive, "r:xz") as tf:
            for member in tf:
                if member.isfile() and (member.name == wanted
                                        or os.path.basename(member.name) == wanted):
                    fh = tf.extractfile(member)
                    text = fh.read().decode("utf-8", errors="replace")
                    return text, f"{archive}:{member.name}"
    except FileNotFoundError:
        raise DatasetError(f"{archive}: no such corpus archive (give one with --corpus)") from None
    except (OSError, tarfile.TarError, EOFError) as err:
        raise DatasetError(f"{archive}: cannot read the corpus archive ({err})") from None
    raise DatasetError(f"{archive} has no clip named {wanted!r}")


def load_motion(args: argparse.Namespace):
    """The clip as a canonicalized :class:`core.motion.Motion` at ``args.fps``."""
    from core.bvh import parse_bvh, read_bvh
    from core.motion import Motion

    if args.bvh:
        bvh = read_bvh(args.bvh)
    else:
        text, label = read_clip(args.corpus, args.clip)
        bvh = parse_bvh(text, label)
    return Motion.from_bvh(bvh).canonicalized().resampled(args.fps)


def round_trip(motion):
    """``decode(encode(motion))`` and its position error, or ``None`` without ``core.features``.

    Returns:
        ``(decoded, mean_mm, max_mm)``; errors are FK joint-position
        distances over the frames both motions have.
    """
    if importlib.util.find_spec("core.features") is None:
        return None
    import numpy as np

    from core import features

    decoded = features.decode(features.encode(motion), motion.skeleton, motion.fps)
    T = min(motion.num_frames, decoded.num_frames)
    gap = np.linalg.norm(motion.positions()[:T] - decoded.positions()[:T], axis=-1)  # (T, J)
    return decoded, float(gap.mean() * 1000.0), float(gap.max() * 1000.0)


def write_preview(motion, path: str) -> bool:
    """Filmstrip PNG through ``core.preview`` if it exists; False if it does not."""
    if importlib.util.find_spec("core.preview") is None:
        return False
    from core.preview import filmstrip

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    filmstrip(motion, path)
    return True


def save_blend(path: str) -> str:
    """Save the current file to ``path`` (parents created); returns the absolute path."""
    import bpy

    path = os.path.abspath(path)
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
    except OSError as err:
        raise BatchError(f"{path}: cannot create the folder ({err.strerror})") from None
    try:
        bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False)
    except RuntimeError as err:
        raise BatchError(f"{path}: cannot save the .blend ({str(err).strip()})") from None
    return path


def run(args: argparse.Namespace) -> int:
    """The job; raises ``DiffusionPhaseError`` / :class:`BatchError` on user errors."""
    import bpy

    from diffusionphase_addon import set_scene_fps
    from diffusionphase_addon.armature import build_armature
    from diffusionphase_addon.bake import bake_motion, count_keys

    started = time.perf_counter()
    motion = load_motion(args)
    result = round_trip(motion)
    if result is None:
        print("round trip: skipped (core.features is not available); baking the resampled clip")
        baked = motion
    else:
        baked, mean_mm, max_mm = result
        print(f"round trip: mean {mean_mm:.4f} mm, max {max_mm:.4f} mm "
              f"({motion.num_frames} frames x {motion.skeleton.num_joints} joints at {motion.fps:g} fps)")
    if args.preview:
        if write_preview(baked, args.preview):
            print(f"preview: {os.path.abspath(args.preview)}")
        else:
            print("preview: skipped (core.preview is not available)", file=sys.stderr)

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    obj = build_armature(scene, baked.skeleton)
    name = os.path.splitext(os.path.basename(args.bvh or args.clip))[0]
    action = bake_motion(obj, baked, name, frame_start=1, scene=scene)
    set_scene_fps(scene, baked.fps)
    out = save_blend(args.out)
    print(f"saved {out}: {baked.num_frames} frames ({baked.seconds:.2f} s at {baked.fps:g} fps), "
          f"{len(obj.data.bones)} bones, {count_keys(action)} keys, action {action.name!r}, "
          f"in {time.perf_counter() - started:.2f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point: returns the exit status (never raises for user errors)."""
    args = parse_args(argv)
    try:
        from core.errors import DiffusionPhaseError
    except ImportError as err:
        print(f"diffusionphase batch: error: cannot import core ({err})", file=sys.stderr)
        return 1
    try:
        return run(args)
    except (DiffusionPhaseError, BatchError) as err:
        print(f"diffusionphase batch: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
