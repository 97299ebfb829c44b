"""Headless main job: prompts (or a clip) in, a .blend with the baked armature out.

Runs inside Blender or with the ``bpy`` module::

    .venv/bin/python -m diffusionphase_addon.batch --segment "walk forward:6" --segment "wave:4" --out scene.blend
    blender -b --python diffusionphase_addon/batch.py -- --prompt "a person jogs" --seconds 8 --out jog.blend
    .venv/bin/python -m diffusionphase_addon.batch --clip dataset-2_walk_normal_001 --out out/walk.blend

With ``--prompt`` / ``--segment`` the batch makes the scene the panel's
Generate & Bake makes: it registers the add-on in a fresh empty file, sets
the scene's frame rate to ``--fps`` (default 30) and fills
``scene.diffusionphase`` (the segments, seed, guidance, blend, follow pose,
clean-up, loop) from the request, then runs the panel's own
:class:`diffusionphase_addon.generate.Job`, with the progress on stderr (the
``python -m core generate`` bar): the armature, the action named after the
prompts, the frame range, a ``DP: <prompt>`` marker per segment, and Cycles
modifiers on a ``--loop``.  Opened in Blender, the panel shows the segments.
The motion is the one ``python -m core generate`` makes of the same flags
(its request is built by that command's own argument code); where a flag has
no field in the panel (``--cycle``, ``--start-bvh``) or a value lies outside
a field's range, the scene's settings hold the nearest the panel can, and a
note on stderr says so.  Segment lines give each segment's first frame as
the core CLI does: the motion's own 0-based frame index (the ``.blend`` puts
frame 0 on scene frame 1, where the first marker is).

With ``--bvh`` / ``--clip``: read the clip (a BVH file, or one member of the
corpus archive, streamed out of the ``.tar.xz`` without unpacking the rest)
-> canonical :class:`core.motion.Motion` -> canonicalized -> at its own
frame rate, or resampled to ``--fps`` when given -> ``core.features.encode``
-> ``decode`` (the round trip every generated motion takes) -> print the
round-trip error -> build the armature in a fresh empty file -> bake the
decoded motion -> set the scene's frame rate -> save.

``--out`` must end in ``.blend`` and be writable; both are checked before
any work.

Exit status: 0 on success, 1 on a user error (bad file, unknown clip,
unwritable output, an ``--out`` not named ``.blend``; a one-line message, no traceback), 2 on bad arguments,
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
    parser.add_argument("--loop-root", choices=("offset", "in_place", "offset_turn"), default="offset",
                        help="with --loop, what the root does from cycle to cycle: carries on straight (Cycles "
                             "repeat with offset), stays in place, or carries on turning with the cycles written "
                             "out (the panel's Loop Root; default %(default)s)")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads (default 0: automatic, half the cores, at most 4, as the add-on "
                             "uses in Blender)")
    parser.add_argument("--loop-cycles", type=int, default=4,
                        help="with --loop-root offset_turn, how many cycles to write out (default %(default)s)")
    args = parser.parse_args(argv)
    if args.threads < 0:
        parser.error(f"--threads must be 0 (automatic) or more, got {args.threads}")
    if not 1 <= args.loop_cycles <= 1000:
        parser.error(f"--loop-cycles must be 1 to 1000, got {args.loop_cycles}")
    sources = [name for name, given in (("--prompt/--segment", args.prompt is not None or args.segment),
                                        ("--bvh", args.bvh), ("--clip", args.clip)) if given]
    if len(sources) != 1:
        parser.error("give exactly one of --prompt/--segment, --bvh or --clip"
                     + (f" (got {', '.join(sources)})" if sources else ""))
    from core.synthesis import MAX_FPS

    if args.fps is not None and not 0 < args.fps <= MAX_FPS:  # generation's cap, for clips too (nan fails)
        parser.error(f"--fps must be above 0 and at most {MAX_FPS:g}, got {args.fps:g}")
    return args


def load_generator(args: argparse.Namespace):
    """The :class:`core.generator.PhaseGenerator` the arguments name (the shipped models by default)."""
    from core.cli import generator_from_args

    from diffusionphase_addon.threads import configure_torch

    configure_torch(args.threads)  # as the add-on does in Blender: steady beside other work
    return generator_from_args(args)


def fill_settings(scene, segments, options, nearest: bool = False) -> list[str]:
    """Put the request into ``scene.diffusionphase`` as the panel would hold it (``nearest``: its
    prompts read as the nearest training caption, ``--nearest-caption``); returns a note for each part
    the panel's fields cannot hold exactly (the motion still follows the request)."""
    from core.synthesis import CONTINUE_POSE_WEIGHT

    from diffusionphase_addon.props import play_name

    settings = scene.diffusionphase
    settings.segments.clear()
    for seg in segments:
        item = settings.segments.add()
        item.prompt, item.seconds, item.mode, item.loop = seg.prompt, seg.seconds, seg.mode, seg.loop
        item.play = play_name(seg.once)
    settings.active_index = 0
    settings.frame_start = 1
    settings.seed = options.seed
    settings.use_model_guidance = options.guidance is None
    if options.guidance is not None:
        settings.guidance = options.guidance
    settings.blend = options.blend
    settings.follow_pose = options.switch_pose_weight
    settings.cleanup = options.cleanup
    settings.read_as_caption = bool(nearest)
    settings.start_from = "NONE"
    settings.target = None
    settings.frame_range = "EXACT"  # a new file: its range is the bake
    notes = []
    held = [(f"segment {i + 1}'s seconds", seg.seconds, item.seconds)
            for i, (seg, item) in enumerate(zip(segments, settings.segments))]
    held += [("--blend", options.blend, settings.blend), ("--switch-pose-weight", options.switch_pose_weight,
                                                           settings.follow_pose)]
    if options.guidance is not None:
        held.append(("--guidance", options.guidance, settings.guidance))
    for what, wanted, stored in held:
        if abs(stored - wanted) > 1e-5 * max(1.0, abs(wanted)):  # float32 fields hold 1e-7 relative
            notes.append(f"{what} {wanted:g} is outside the panel's range; the scene's settings hold {stored:g}")
    for what, given in (("--cycle", any(seg.cycle is not None for seg in segments)),
                        ("--start-bvh", options.start_pose is not None),
                        ("--continue-pose-weight", options.continue_pose_weight != CONTINUE_POSE_WEIGHT)):
        if given:
            notes.append(f"{what} has no field in the panel; the scene's settings do not show it")
    return notes


def panel_job(context, segments, options):
    """The panel's :class:`.generate.Job` for the scene's settings, playing exactly ``segments`` and
    ``options`` (``python -m core generate``'s request): where the panel's fields cannot hold the
    request exactly (float32 fields, ``--cycle``, ``--start-bvh``), its synthesis is made of the
    request itself, and the rest of the job (the bake, markers, Cycles) stays the panel's."""
    import dataclasses

    from core.synthesis import Synthesis, check_request

    from diffusionphase_addon.generate import Job

    job = Job(context)
    own = job.synthesis
    options = dataclasses.replace(options, fps=own.fps)  # the scene's rate, which the request set
    keys = ("seed", "guidance", "blend", "switch_pose_weight", "continue_pose_weight", "cleanup", "start_pose")
    if own.segments != check_request(segments, own.fps) or any(getattr(own.options, k) != getattr(options, k) for k in keys):
        job.synthesis = Synthesis(own.generator, segments, options)
        job.steps = job.synthesis.run()
    return job


def generate_scene(args: argparse.Namespace):
    """Make the panel's scene of ``--prompt`` / ``--segment`` in a fresh empty file; returns
    ``(motion, armature, action, rule)``, ``rule`` the rig's contact calibration
    (:class:`core.contacts.ContactRule`, None for older checkpoints).

    The request is built and checked exactly as ``python -m core generate`` builds it, before the
    models load; the preview (when asked for) is written before the bake.
    """
    import bpy

    import diffusionphase_addon
    from diffusionphase_addon import generate as panel
    from diffusionphase_addon import set_scene_fps

    from core.cli import progress, request_from_args, segment_lines

    segments, options = request_from_args(args)
    generator = load_generator(args)
    bpy.ops.wm.read_homefile(use_empty=True)
    diffusionphase_addon.register()
    scene = bpy.context.scene
    set_scene_fps(scene, options.fps)
    for note in fill_settings(scene, segments, options, nearest=args.nearest_caption):
        print(f"diffusionphase batch: note: {note}", file=sys.stderr)
    scene.diffusionphase.loop_root = args.loop_root.upper()
    scene.diffusionphase.loop_cycles = args.loop_cycles
    from diffusionphase_addon.loading import MODELS

    previous = MODELS.current
    panel.set_generator(generator)
    try:
        job = panel_job(bpy.context, segments, options)
        progress(job.steps, "generating", unit="sample")
        result = job.synthesis.result
        for line in segment_lines(result):
            print(line)
        rule = generator.autoencoder.contact_rule
        if args.preview:  # titled with the prompts and their lengths, as the CLI's preview is
            from core.preview import prompt_title

            write_preview(result.motion, args.preview, rule, prompt_title(segments, options.seed))
            print(f"preview: {os.path.abspath(args.preview)}")
        obj, action = job.bake(bpy.context)
    finally:
        panel.set_generator(previous)
    return result.motion, obj, action, rule


def load_motion(args: argparse.Namespace):
    """The clip as a canonicalized :class:`core.motion.Motion`, at its own rate (``args.fps``: resampled)."""
    from core.bvh import parse_bvh, read_bvh
    from core.data.sources import read_archive_clip
    from core.motion import Motion

    if args.bvh:
        bvh = read_bvh(args.bvh)
    else:
        text, label = read_archive_clip(args.corpus, args.clip)
        bvh = parse_bvh(text, label)
    motion = Motion.from_bvh(bvh).canonicalized()
    return motion if args.fps is None else motion.resampled(args.fps)


def write_preview(motion, path: str, rule=None, title: str | None = None) -> None:
    """Filmstrip PNG of ``motion`` (parent folders created); ``rule``: the rig's contact calibration,
    which the foot strip marks contacts by (see :func:`core.preview.foot_strip`); ``title`` heads it."""
    from core.preview import filmstrip

    filmstrip(motion, path, rule=rule, title=title)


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


def check_out(path: str) -> None:
    """Refuse, before any work, an ``--out`` that is not a ``.blend`` or cannot be written."""
    from core.cli import check_writable

    if os.path.splitext(path)[1].lower() != ".blend":  # Blender would write a .blend under any name
        raise BatchError(f"--out must name a .blend file (the scene is saved as one), got {path!r}")
    check_writable(path, BatchError)


def run(args: argparse.Namespace) -> int:
    """The job; raises ``DiffusionPhaseError`` / :class:`BatchError` on user errors."""
    import bpy

    from diffusionphase_addon import set_scene_fps
    from diffusionphase_addon.armature import build_armature
    from diffusionphase_addon.bake import bake_motion, count_keys

    from core.cli import check_writable
    from core.features import round_trip

    check_out(args.out)  # before any work
    if args.preview:
        check_writable(args.preview, BatchError)
    started = time.perf_counter()
    if args.prompt is not None or args.segment:
        baked, obj, action, _rule = generate_scene(args)
        print(f"generated {baked.num_frames} frames at {baked.fps:g} fps in {time.perf_counter() - started:.2f} s")
    else:
        motion = load_motion(args)
        baked, err_mm = round_trip(motion)
        name = os.path.splitext(os.path.basename(args.bvh or args.clip))[0]
        print(f"round trip: mean {err_mm.mean():.4f} mm, max {err_mm.max():.4f} mm "
              f"({motion.num_frames} frames x {motion.skeleton.num_joints} joints at {motion.fps:g} fps)")
        if args.preview:
            write_preview(baked, args.preview, title=name)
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
