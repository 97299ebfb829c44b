"""Headless main job: prompts (or a clip) in, a .blend with the baked armature out.

Runs inside Blender or with the ``bpy`` module::

    .venv/bin/python -m diffusionphase_addon.batch --segment "walk forward:6" --segment "wave:4" --out scene.blend
    blender -b --python diffusionphase_addon/batch.py -- --prompt "a person jogs" --seconds 8 --out jog.blend
    .venv/bin/python -m diffusionphase_addon.batch --clip dataset-2_walk_normal_001 --out out/walk.blend

With ``--prompt`` / ``--segment`` the shipped models generate the motion
(:func:`core.synthesis.generate`) at ``--fps`` (default 30, by phase
interpolation), which is baked as it is.  With ``--bvh`` / ``--clip``:
read the clip (a BVH file, or one member of the corpus archive,
streamed out of the ``.tar.xz`` without unpacking the rest) -> canonical
:class:`core.motion.Motion` -> canonicalized -> resampled to ``--fps`` ->
``core.features.encode`` -> ``decode`` (the round trip every generated
motion takes) -> print the round-trip error -> build the armature in a
fresh empty file -> bake the decoded motion -> set the scene's frame rate
-> save.

Exit status: 0 on success, 1 on a user error (bad file, unknown clip,
unwritable output; a one-line message, no traceback), 2 on bad arguments,
130 on Ctrl-C and 143 on SIGTERM (one line saying which files were written;
Blender's half-written ``<file>.blend@`` is removed).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CORPUS = os.path.normpath(
    os.path.join(_REPO_ROOT, "..", "shared", "data", "bandai-namco-motion.tar.xz"))

if _REPO_ROOT not in sys.path:  # run as a script (blender --python): make our packages importable
    sys.path.insert(0, _REPO_ROOT)


class BatchError(Exception):
    """A failure the batch reports as one line (wraps non-core causes)."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse ``argv`` (default: ``sys.argv``, only what follows ``--`` if present).

    The generation arguments are ``python -m core generate``'s (:func:`core.cli.add_request_arguments`).
    """
    from core.cli import add_request_arguments

    if argv is None:
        argv = sys.argv[1:]
        if "--" in sys.argv:
            argv = sys.argv[sys.argv.index("--") + 1:]
    parser = argparse.ArgumentParser(
        prog="diffusionphase_addon.batch",
        description="Generate a motion from prompts (or round-trip a motion clip through DiffusionPhase's "
                    "representation) and bake it onto an armature in a .blend file.")
    add_request_arguments(parser, prompt_flag=True)
    parser.add_argument("--bvh", help="BVH file to read (instead of prompts)")
    parser.add_argument("--clip", help="corpus clip name, e.g. dataset-2_walk_normal_001 (instead of prompts)")
    parser.add_argument("--corpus", default=DEFAULT_CORPUS,
                        help="corpus archive (.tar.xz) for --clip (default: %(default)s)")
    parser.add_argument("--out", required=True, help=".blend file to write")
    parser.add_argument("--preview", help="optional PNG filmstrip of the motion")
    args = parser.parse_args(argv)
    sources = [name for name, given in (("--prompt/--segment", args.prompt is not None or args.segment),
                                        ("--bvh", args.bvh), ("--clip", args.clip)) if given]
    if len(sources) != 1:
        parser.error("give exactly one of --prompt/--segment, --bvh or --clip"
                     + (f" (got {', '.join(sources)})" if sources else ""))
    if not args.out.lower().endswith(".blend"):  # a .blend it is, whatever the name says
        parser.error(f"--out must name a .blend file, got {args.out!r}")
    if args.fps is None and not (args.prompt is not None or args.segment):
        args.fps = 20.0  # a clip plays at the model's rate unless asked otherwise
    from core.synthesis import MAX_FPS

    if args.fps is not None and not 0 < args.fps <= MAX_FPS:  # generation's cap, for clips too (nan fails)
        parser.error(f"--fps must be above 0 and at most {MAX_FPS:g}, got {args.fps:g}")
    return args


def generate_motion(args: argparse.Namespace):
    """The motion of ``--prompt`` / ``--segment`` from the shipped models, a name for its action, and
    the rig's contact calibration (:class:`core.contacts.ContactRule`, None for older checkpoints).

    The request is built and checked exactly as ``python -m core generate`` builds it.
    """
    from core.cli import generator_from_args, request_from_args
    from core.synthesis import generate

    segments, options = request_from_args(args)
    generator = generator_from_args(args)
    result = generate(segments, options, generator)
    for s in result.segments:
        print(f"frame {s['start_frame'] + 1:>6}: {s['frames']} frames, cycle {s['cycle_s']:.2f} s, {s['prompt']!r}")
    return result.motion, " + ".join(s.prompt for s in segments), generator.autoencoder.contact_rule


def load_motion(args: argparse.Namespace):
    """The clip as a canonicalized :class:`core.motion.Motion` at ``args.fps``."""
    from core.bvh import parse_bvh, read_bvh
    from core.data.sources import read_archive_clip
    from core.motion import Motion

    if args.bvh:
        bvh = read_bvh(args.bvh)
    else:
        text, label = read_archive_clip(args.corpus, args.clip)
        bvh = parse_bvh(text, label)
    return Motion.from_bvh(bvh).canonicalized().resampled(args.fps)


def write_preview(motion, path: str, rule=None) -> None:
    """Filmstrip PNG of ``motion`` (parent folders created); ``rule``: the rig's contact calibration,
    which the foot strip marks contacts by (see :func:`core.preview.foot_strip`)."""
    from core.preview import filmstrip

    filmstrip(motion, path, rule=rule)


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
    except BaseException as err:  # an error or an interruption: no half-written file stays behind
        partial = path + "@"  # Blender writes <file>@, then renames it to <file>
        if os.path.exists(partial):
            os.remove(partial)
        if isinstance(err, RuntimeError):
            raise BatchError(f"{path}: cannot save the .blend ({str(err).strip()})") from None
        raise
    return path


def run(args: argparse.Namespace) -> int:
    """The job; raises ``DiffusionPhaseError`` / :class:`BatchError` on user errors."""
    import bpy

    from diffusionphase_addon import set_scene_fps
    from diffusionphase_addon.armature import build_armature
    from diffusionphase_addon.bake import bake_motion, count_keys

    from core.cli import check_writable
    from core.features import round_trip

    for path in [args.out] + ([args.preview] if args.preview else []):  # before any work
        check_writable(path, BatchError)
    started = time.perf_counter()
    rule = None
    if args.prompt is not None or args.segment:
        baked, name, rule = generate_motion(args)
        print(f"generated {baked.num_frames} frames at {baked.fps:g} fps in {time.perf_counter() - started:.2f} s")
    else:
        motion = load_motion(args)
        baked, err_mm = round_trip(motion)
        name = os.path.splitext(os.path.basename(args.bvh or args.clip))[0]
        print(f"round trip: mean {err_mm.mean():.4f} mm, max {err_mm.max():.4f} mm "
              f"({motion.num_frames} frames x {motion.skeleton.num_joints} joints at {motion.fps:g} fps)")
    if args.preview:
        write_preview(baked, args.preview, rule)
        print(f"preview: {os.path.abspath(args.preview)}")

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    obj = build_armature(scene, baked.skeleton)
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
        from core.cli import Outputs, interrupt_signals
        from core.errors import DiffusionPhaseError
    except ImportError as err:
        print(f"diffusionphase batch: error: cannot import core ({err})", file=sys.stderr)
        return 1
    outputs = Outputs(*([("preview", args.preview)] if args.preview else []), ("file", args.out))
    try:
        with interrupt_signals():  # Ctrl-C and SIGTERM raise here, so the clean-up below runs for both
            return run(args)
    except (DiffusionPhaseError, BatchError) as err:
        print(f"diffusionphase batch: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as err:
        print(f"diffusionphase batch: interrupted; {outputs.outcome()}", file=sys.stderr)
        return getattr(err, "exit_status", 130)


if __name__ == "__main__":
    sys.exit(main())
