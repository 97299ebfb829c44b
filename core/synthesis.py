"""The phase synthesizer (paper §3.4, suppl. B): any length, loops, chained prompts, any frame rate.

A request is a list of :class:`Segment` (prompt, seconds, mode, loop).  It is
turned into *pieces*: latents ``z`` with a start time and a cycle length.

* ``repeat`` mode: one piece per segment; ``k`` runs past 1 and the period
  repeats for as long as the segment lasts.
* ``generate`` mode: one piece per period, each a new diffusion sample.

Every piece after the first is conditioned on the pose the previous piece
ends in (§3.4), so it starts where the last one stopped; across each join the
two pieces' *signals* are cross-faded over ``blend`` seconds and the decoder
turns the blended signal into motion (the paper's motion blending: "query two
sets of phases that can be blended").  The whole timeline is decoded as one
signal, so the root trajectory and facing, integrated from the decoded
velocities, carry over every join: there is nothing to teleport or snap.

**Loops.**  A looping segment gets a cycle that divides its length, so its
signal is exactly periodic over the clip; the decoder runs over margins of
the signal's own continuation on both sides, so the last frame flows into
the first exactly as any frame into the next.

**Frame rate** (suppl. B).  The decoder works at the model's rate (20 fps).
For a target rate the signal is sampled ``Q`` times as densely, split into
``Q`` base-rate signal sets (offsets ``0, 1/Q, ...``), each decoded, and the
results interleaved; ``Q`` is the denominator of ``base / fps`` (24 fps:
``Q = 6``, 25: 5, 30: 3, 60: 3), and rates with no small ``Q`` are read off a
12-times dense grid by linear interpolation.
"""

from __future__ import annotations

import math
import numbers
import os
import time
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Iterator, Sequence

import numpy as np
import torch

from core.errors import SynthesisError
from core.features import decode, encode, layout_for
from core.generator import PhaseGenerator, once_cycle
from core.motion import Motion
from core.text import check_prompt
from core.timeline import segment_frames

MAX_SECONDS = 3600.0
MAX_FPS = 240.0
MODES = ("repeat", "generate")
#: Densest grid used for frame rates with no small exact factor.
MAX_DENSITY = 12
SWITCH_POSE_WEIGHT = 0.25  # how strongly a new prompt follows the last pose (benchmarks/chained_prompts.py)
#: How strongly each later piece of the same prompt (generate mode's next period, a segment that
#: repeats the prompt before it) follows the pose the last one ends in (benchmarks/continue_pose.py).
CONTINUE_POSE_WEIGHT = 0.75
#: Seeds are whole numbers from 0 to MAX_SEED (the largest a Blender integer property holds), everywhere:
#: the CLI, the batch, the add-on's panel and the API.
MAX_SEED = 2**31 - 1


@dataclass(frozen=True)
class Segment:
    """One prompt on the timeline.

    Attributes:
        prompt: what the character does.
        seconds: how long (> 0).
        mode: ``"repeat"`` (one sample, repeated) or ``"generate"`` (a new sample each period).
        loop: make the segment a whole number of periods (a seamless loop when it is the
            whole clip); repeat mode only.
        cycle: seconds per period (None: the model's prediction for the prompt).
        seed: the seed of the segment's first sample, the next ones counting on from it (None:
            the request's seed plus the sample's place in the request).  A path picks a sample
            that walks at its speed this way.
        once: play the sampled period once and then hold the pose it ends in (which is the pose
            it began in): an action done once, a raise of the hand or a bow, rather than one
            repeated (a wave).  None: as the model reads the prompt (its once head, above
            :data:`core.generator.ONCE_THRESHOLD`; a model without one repeats every prompt).  A period longer
            than the segment is played faster, to end within it; ``mode`` and ``loop`` do not
            apply (one sample; the held pose is the first, so a looping clip of it is seamless).
    """

    prompt: str
    seconds: float
    mode: str = "repeat"
    loop: bool = False
    cycle: float | None = None
    seed: int | None = None
    once: bool | None = None


@dataclass(frozen=True, eq=False)
class SynthesisOptions:
    """How a request is played: everything but the segments and the models.

    The CLI (``python -m core generate``), the batch and the add-on each build one of these.

    Attributes:
        fps: output frame rate (above 0, at most ``MAX_FPS``).
        seed: the same seed (and request) gives the same motion; 0 to ``MAX_SEED`` (2,147,483,647).
        guidance: classifier-free guidance scale, 0 or more (None: the model's default).
        blend: seconds of signal cross-fade across each join.
        switch_pose_weight: how strongly a piece whose prompt differs from the one before is
            held to that pose, from 0 to 1 (same-prompt pieces and the first piece always 1).
            Below 1 a new prompt can leave the old motion (a walk can stop to wave); the
            cross-fade keeps the join smooth either way.  The default is chosen by
            ``benchmarks/chained_prompts.py``.
        continue_pose_weight: the same for a piece that goes on with the prompt before it (generate
            mode's next period; a segment whose prompt repeats the last one's), 0 to 1.  At 1 (the
            paper's §3.4) each period is sampled from the pose the last ends in, and over many
            periods the samples drift from the prompt's style towards what that pose implies;
            lower lets each period follow its text more, the cross-fade keeping the joins smooth.
            The default is chosen by ``benchmarks/continue_pose.py``.
        start_pose: what to continue from (its last frame): a :class:`Motion` on the model's rig
            (a previous result), a BVH file's path (a clip on the corpus's skeleton is put on the rig
            and given its bone-twist corrections; a clip of another humanoid skeleton, Mixamo- or
            CMU-named or any other, goes through :func:`core.retarget.bvh_to_canonical`), or ``(D,)``
            features; None: free.
        join_pose: what conditions each piece after the first: ``"last"`` (the pose the previous
            piece ends in, §3.4), ``"none"``, or an ``(N, D)`` array of poses (features) to draw
            from at random (the comparisons of the paper's Fig. 5).
        cleanup: clean up the result's feet and root (:func:`core.cleanup.clean_up`, on by default):
            planted feet held still on a floor by a two-bone IK on the decoder's contact labels,
            and the slow drift of a figure standing in place taken out.  A single looping segment
            stays an exact loop.  False gives the decoder's motion as it is.
        heading: how each period turns.  ``"prompt"`` (default): as the prompt means, by the
            model's travel head (:class:`core.denoiser.TravelHead`): each sampled period's decoded
            net turn is corrected to the head's rate for its prompt, so a straight walk keeps its
            heading over any length and "walks in a circle" keeps circling; a model without the
            head plays periods as decoded.  ``"free"``: as decoded (phase repetition adds up
            whatever turn one period carries).
    """

    fps: float = 30.0
    seed: int = 0
    guidance: float | None = None
    blend: float = 0.5
    switch_pose_weight: float = SWITCH_POSE_WEIGHT
    continue_pose_weight: float = CONTINUE_POSE_WEIGHT
    start_pose: object = None
    join_pose: object = "last"
    cleanup: bool = True
    heading: str = "prompt"

    def __post_init__(self):
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, numbers.Real) or not math.isfinite(fps) \
                or fps <= 0 or fps > MAX_FPS:
            raise SynthesisError(f"the frame rate must be above 0 and at most {MAX_FPS:g} fps, got {fps}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) \
                or not 0 <= self.seed <= MAX_SEED:
            raise SynthesisError(f"the seed must be a whole number from 0 to {MAX_SEED}, got {self.seed!r}")
        g = self.guidance
        if g is not None and (isinstance(g, bool) or not isinstance(g, numbers.Real) or not math.isfinite(g)
                              or g < 0):
            raise SynthesisError(f"the guidance scale must be a number of 0 or more, got {g!r}")
        if not isinstance(self.blend, numbers.Real) or not math.isfinite(self.blend) or self.blend < 0:
            raise SynthesisError(f"blend must be 0 or more seconds, got {self.blend}")
        for name in ("switch_pose_weight", "continue_pose_weight"):
            w = getattr(self, name)
            if isinstance(w, bool) or not isinstance(w, numbers.Real) or not 0.0 <= float(w) <= 1.0:
                raise SynthesisError(f"{name} must lie between 0 and 1, got {w}")
        if isinstance(self.join_pose, str) and self.join_pose not in ("last", "none"):
            raise SynthesisError(f"join_pose must be 'last', 'none' or an array of poses, not {self.join_pose!r}")
        if not isinstance(self.cleanup, (bool, np.bool_)):
            raise SynthesisError(f"cleanup must be True or False, not {self.cleanup!r}")
        if self.heading not in HEADINGS:
            raise SynthesisError(f"heading must be one of {', '.join(HEADINGS)}, not {self.heading!r}")


#: How periods turn (:attr:`SynthesisOptions.heading`).
HEADINGS = ("prompt", "free")
#: A prompt means a turn of no given side ("turns around": 31-58 deg/s; "walks in a circle": the
#: turning walks' 20-23) where the travel head's size of the turn is over this (rad/s) and its signed
#: turn under half of it; the sample's own side is kept then.  The wobble of straight locomotion
#: stays under it (walks 1-6 deg/s, runs 5-8, a cartwheel 12).
SIDELESS_TURN = math.radians(14.0)
#: A signed turn under this (rad/s) is the head's noise, not a turn the prompt asks for: the period is
#: held straight.  Real waves and straight walks turn 0.1-1.7 deg/s net (per content, median); the
#: corpus's turning walks 20-23 deg/s.
STRAIGHT_TURN = math.radians(3.0)


@dataclass
class Piece:
    """Latent ``z (3, M)`` playing from base frame ``start`` for ``frames`` base frames at ``cycle``
    base frames a period; ``turn_fix`` radians per base frame are added to its decoded turn.  A piece
    played ``once`` stops at the end of its first period and holds it."""

    segment: int
    z: torch.Tensor
    start: float
    frames: float
    cycle: float
    turn_fix: float = 0.0
    once: bool = False


@dataclass
class SynthesisResult:
    """What :class:`Synthesis` made.

    Attributes:
        motion: local rotations and root trajectory at ``fps`` (positions: ``motion.positions()``),
            cleaned up unless the options said ``cleanup=False``.
        features: ``(T, D)`` the decoder's features at ``fps`` (velocities per output frame; before
            the clean-up, which does not change them).
        segments: per segment: ``start_frame``, ``frames``, ``cycle_s``, ``periods``, ``pieces``, and
            ``understood``: the training caption the model read its prompt as (None: read as typed).
        pieces: the sampled latents, in order.
        raw_motion: the decoder's motion before the clean-up (``motion`` itself without one).
        loop_next_root: for a single looping segment, ``(position (3,), rotation (3, 3))`` of
            ``motion``'s root in the frame after the last (where the loop's next cycle starts:
            :func:`core.loops.loop_root`); None otherwise.
    """

    motion: Motion
    features: np.ndarray
    fps: float
    segments: list[dict]
    pieces: list[Piece] = field(repr=False)
    raw_motion: Motion | None = field(default=None, repr=False)
    loop_next_root: tuple | None = field(default=None, repr=False)


def _as_segment(seg) -> Segment:
    if isinstance(seg, Segment):
        return seg
    if isinstance(seg, dict):
        return Segment(**seg)
    return Segment(*seg)


def check_request(segments: Sequence, fps: float, base_fps: float = 20.0) -> list[Segment]:
    """Validate a whole request before any work; :class:`SynthesisError` / :class:`PromptError` say what is wrong."""
    try:
        segs = [_as_segment(s) for s in segments]
    except TypeError as err:
        raise SynthesisError(f"a segment is (prompt, seconds[, mode, loop, cycle, seed, once]): {err}") from None
    if not segs:
        raise SynthesisError("no segments: give at least one (prompt, seconds)")
    fps = SynthesisOptions(fps=fps).fps  # one frame-rate rule
    total = 0.0
    out = []
    for i, s in enumerate(segs):
        where = f"segment {i + 1}"
        prompt = check_prompt(s.prompt)
        if isinstance(s.seconds, bool) or not isinstance(s.seconds, numbers.Real) or not math.isfinite(s.seconds) \
                or s.seconds <= 0:
            raise SynthesisError(f"{where} ({prompt!r}) must last more than 0 seconds, got {s.seconds}")
        if s.mode not in MODES:
            raise SynthesisError(f"{where}: mode must be one of {', '.join(MODES)}, not {s.mode!r}")
        if s.loop and s.mode != "repeat":
            raise SynthesisError(f"{where}: a loop repeats one sample, so it needs mode 'repeat'")
        if s.cycle is not None and (isinstance(s.cycle, bool) or not isinstance(s.cycle, numbers.Real)
                                    or not math.isfinite(s.cycle) or s.cycle * base_fps < 2):
            raise SynthesisError(f"{where}: a cycle must last at least {2 / base_fps:.2f} s, got {s.cycle}")
        if s.seed is not None and (isinstance(s.seed, bool) or not isinstance(s.seed, numbers.Integral)
                                   or not 0 <= s.seed <= MAX_SEED):
            raise SynthesisError(f"{where}: the seed must be a whole number from 0 to {MAX_SEED}, got {s.seed!r}")
        if s.once is not None and not isinstance(s.once, (bool, np.bool_)):
            raise SynthesisError(f"{where}: once must be True, False or None (as the model reads the prompt), "
                                 f"not {s.once!r}")
        total += float(s.seconds)
        cycle = None if s.cycle is None else float(s.cycle)
        out.append(Segment(prompt, float(s.seconds), s.mode, bool(s.loop), cycle,
                           None if s.seed is None else int(s.seed), None if s.once is None else bool(s.once)))
    if total > MAX_SECONDS:
        raise SynthesisError(f"{total:.0f} s of motion asked for; the most one request makes is "
                             f"{MAX_SECONDS:.0f} s (an hour)")
    if round(total * fps) < 1:
        raise SynthesisError(f"{total:g} s at {fps:g} fps is less than one frame")
    return out


def density(base_fps: float, fps: float) -> tuple[int, bool]:
    """``(Q, exact)``: signal sets per base frame that put every output frame on the dense grid."""
    ratio = Fraction(base_fps / fps).limit_denominator(1000)
    if ratio.denominator <= MAX_DENSITY and abs(float(ratio) - base_fps / fps) < 1e-9:
        return ratio.denominator, True
    return MAX_DENSITY, False


def _same_prompt(a: str, b: str) -> bool:
    return " ".join(a.lower().split()) == " ".join(b.lower().split())


def _smoothstep(x: torch.Tensor) -> torch.Tensor:
    x = x.clamp(0, 1)
    return x * x * (3 - 2 * x)


def _unmappable(bvh, err: Exception) -> SynthesisError:
    return SynthesisError(f"{bvh.path}: its skeleton ({len(bvh.topology()[0])} joints) is not the model's, and the "
                          f"retargeter cannot map it: {err}")


def check_start_bvh(path: str | os.PathLike) -> None:
    """Refuse, before any model loads, a start clip that cannot be read, or whose skeleton is neither the
    canonical rig's nor a humanoid the retargeter maps (:exc:`SynthesisError` naming the slots not found)."""
    from core.bvh import read_bvh
    from core.errors import RetargetError
    from core.retarget import bvh_motion, is_canonical, map_skeleton

    bvh = read_bvh(path)
    if is_canonical(*bvh.topology()):
        return
    sk = bvh_motion(bvh).skeleton
    try:
        map_skeleton(sk.names, sk.parents, sk.rest_positions())
    except RetargetError as err:
        raise _unmappable(bvh, err) from None


class Synthesis:
    """One request; :meth:`run` yields ``(done, total)`` and sets :attr:`result`.

    Args:
        generator: the models (see :meth:`PhaseGenerator.shipped`).
        segments: :class:`Segment` items (or ``(prompt, seconds, ...)`` tuples / dicts).
        options: how to play them (:class:`SynthesisOptions`; default: its defaults).
    """

    def __init__(self, generator: PhaseGenerator, segments: Sequence, options: SynthesisOptions | None = None):
        options = SynthesisOptions() if options is None else options
        if not isinstance(options, SynthesisOptions):
            raise SynthesisError(f"options must be SynthesisOptions, not {type(options).__name__}")
        self.generator = generator
        self.options = options
        self.base = generator.fps
        self.segments = check_request(segments, options.fps, self.base)
        self.fps = float(options.fps)
        self.seed = int(options.seed)
        self.guidance = generator.resolve_guidance(options.guidance)
        self.blend = float(options.blend) * self.base  # base frames
        self.skeleton = generator.autoencoder.skeleton
        self.start_pose = self._start_features(options.start_pose)
        self.frames = int(round(sum(s.seconds for s in self.segments) * self.fps))
        join_pose = options.join_pose
        if not isinstance(join_pose, str):
            join_pose = torch.as_tensor(np.asarray(join_pose, np.float32))
            if join_pose.ndim != 2 or join_pose.shape[1] != generator.autoencoder.feature_dim or not len(join_pose):
                raise SynthesisError(f"join poses must be (N, {generator.autoencoder.feature_dim}) features")
        self.join_pose = join_pose
        self.switch_pose_weight = float(options.switch_pose_weight)
        self.continue_pose_weight = float(options.continue_pose_weight)
        self.timings = {"diffusion_s": 0.0, "decode_s": 0.0, "cleanup_s": 0.0}
        self.result: SynthesisResult | None = None

    def _start_features(self, pose) -> torch.Tensor | None:
        if pose is None:
            return None
        if isinstance(pose, (str, os.PathLike)):
            pose = self._read_start(os.fspath(pose))
        if isinstance(pose, Motion):
            pose = self._last_frame(pose)
        f = torch.tensor(np.asarray(pose, np.float32))  # a copy (the caller's may be read-only)
        if f.shape != (self.generator.autoencoder.feature_dim,):
            raise SynthesisError(f"a start pose is a Motion or ({self.generator.autoencoder.feature_dim},) "
                                 f"features, got shape {tuple(f.shape)}")
        if not torch.all(torch.isfinite(f)):
            raise SynthesisError("the start pose holds values that are not finite numbers (inf, nan, or too "
                                 "large for the model); check the clip's last frames")
        return f

    def _last_frame(self, motion: Motion) -> np.ndarray:
        """Features ``(D,)`` of a clip's real last frame, with its real velocities, at the model's rate.

        The last two frames are encoded at the clip's own rate (the last frame's steps are the
        step into it), and the steps are rescaled to steps per model frame: a 30 fps clip's last
        frame is the same pose and motion a 20 fps clip of it would end in.
        """
        if motion.skeleton.num_joints != self.skeleton.num_joints:
            raise SynthesisError(f"the start pose has {motion.skeleton.num_joints} joints; the model's rig "
                                 f"has {self.skeleton.num_joints}")
        used = slice(max(0, motion.num_frames - 2), motion.num_frames)  # the frames the pose comes from
        if not (np.all(np.isfinite(motion.rotations[used])) and np.all(np.isfinite(motion.root_positions[used]))):
            raise SynthesisError("the start pose's last frames hold values that are not finite numbers "
                                 "(inf or nan); check the clip's last frames")
        tail = motion.slice(used.start, used.stop)
        with np.errstate(over="ignore", invalid="ignore"):
            last = encode(tail)[-1]  # float32: a value too large to hold becomes inf, refused below
        return layout_for(self.skeleton).rescale_velocities(last, motion.fps / self.base)

    def _read_start(self, path: str) -> Motion:
        """A BVH clip on the model's rig, in the model's bone-twist convention.

        A clip of the model's skeleton is put on its T-pose rig and given the rig's bone-twist
        corrections, as the dataset's clips are; a clip of another humanoid skeleton goes through the
        retargeter (:func:`core.retarget.bvh_to_canonical`), whose motion is in the model's convention.
        """
        from core.bvh import read_bvh
        from core.skeleton import apply_twist

        bvh = read_bvh(path)
        if bvh.topology() != (self.skeleton.names, self.skeleton.parents):
            return self._read_other_start(bvh)
        motion = Motion.from_bvh(bvh)
        motion = motion.retargeted(self.skeleton)
        twist = (getattr(self.generator.autoencoder, "meta", {}).get("dataset") or {}).get("rig_twist_deg")
        if twist is not None:
            motion = Motion(motion.skeleton, apply_twist(motion.skeleton, motion.rotations, np.radians(twist)),
                            motion.root_positions, motion.fps)
        return motion

    def _read_other_start(self, bvh) -> Motion:
        """A BVH clip of another skeleton on the model's rig, through the retargeter."""
        from core.errors import RetargetError
        from core.retarget import bvh_to_canonical, is_canonical

        if not is_canonical(self.skeleton.names, self.skeleton.parents):
            raise SynthesisError(f"{bvh.path}: its skeleton ({len(bvh.topology()[0])} joints) is not the model's "
                                 f"({self.skeleton.num_joints} joints: {', '.join(self.skeleton.names[:4])}, ...), "
                                 "and the retargeter maps only onto the canonical rig")
        try:
            return bvh_to_canonical(bvh, self.skeleton,
                                    leaf_rest=getattr(self.generator.autoencoder, "leaf_rest", None))[0]
        except RetargetError as err:
            raise _unmappable(bvh, err) from None

    # --- planning and sampling --------------------------------------------------------
    def _once(self) -> list[bool]:
        """Whether each segment is played once: as it says, else as the model's once head reads its
        prompt (a model without the head: never)."""
        todo = [i for i, s in enumerate(self.segments) if s.once is None]
        read = self.generator.played_once([self.segments[i].prompt for i in todo]) if todo else []
        out = [bool(s.once) for s in self.segments]
        for i, one in zip(todo, read):
            out[i] = bool(one)
        return out

    def _cycles(self, once: Sequence[bool]) -> list[float]:
        """Seconds per period of each segment (a loop's divides its length; one played once ends
        within it)."""
        todo = [i for i, s in enumerate(self.segments) if s.cycle is None]
        predicted = self.generator.predicted_cycle([self.segments[i].prompt for i in todo]) if todo else []
        cycles = [s.cycle for s in self.segments]
        for i, c in zip(todo, predicted):
            cycles[i] = float(c)
        cycles = once_cycle(cycles, [s.seconds for s in self.segments], once, self.base)
        return [float(c if one or not s.loop else s.seconds / max(1, round(s.seconds / c)))
                for s, c, one in zip(self.segments, cycles, once)]

    def _source(self, piece: Piece):
        """The signal of ``piece`` played from its start, as a function of base-frame times (one
        played once holds its period's end, before its start and after)."""
        return self.generator.autoencoder.periodic_source(piece.z[None], piece.cycle, piece.start,
                                                          band_limit=self.generator.band_limit, once=piece.once)

    @torch.no_grad()
    def _pose_weight(self, j: int, switch: bool) -> float:
        """How strongly piece ``j`` is held to its pose: the first (from ``start_pose``) fully,
        one of a new prompt at ``switch_pose_weight``, one that goes on with its prompt at
        ``continue_pose_weight``."""
        if j == 0:
            return 1.0
        return self.switch_pose_weight if switch else self.continue_pose_weight

    def _end_pose(self, piece: Piece) -> torch.Tensor:
        """Unnormalised features ``(D,)`` of the last frame of ``piece`` played alone."""
        end = torch.tensor([piece.start + piece.frames], dtype=torch.float64)
        return self.generator.autoencoder.play(self._source(piece), end, "continue")[0, 0]

    def run(self) -> Iterator[tuple[int, int]]:
        gen, base = self.generator, self.base
        once = self._once()
        cycles = self._cycles(once)
        plan = []  # (segment, start, frames, cycle) in base frames
        t = 0.0
        for i, (s, c) in enumerate(zip(self.segments, cycles)):
            length, cyc = s.seconds * base, c * base
            if s.mode == "repeat" or once[i]:
                plan.append((i, t, length, cyc))
            else:
                n = max(1, math.ceil(length / cyc - 1e-9))
                plan += [(i, t + j * cyc, min(cyc, length - j * cyc), cyc) for j in range(n)]
            t += length
        total = len(plan) + 1
        yield 0, total
        pieces: list[Piece] = []
        pose = self.start_pose
        pick = np.random.default_rng(self.seed)
        first = {}  # segment -> index of its first piece in the plan
        for j, (i, *_rest) in enumerate(plan):
            first.setdefault(i, j)
        for j, (i, start, frames, cyc) in enumerate(plan):
            seg = self.segments[i]
            t0 = time.perf_counter()
            switch = j > 0 and not _same_prompt(seg.prompt, self.segments[plan[j - 1][0]].prompt)
            seed = self.seed + j if seg.seed is None else seg.seed + j - first[i]
            z, _ = gen.latents([seg.prompt], [seed], cycle=[cyc / base],
                               pose=None if pose is None else pose[None], guidance=self.guidance,
                               pose_weight=self._pose_weight(j, switch))
            piece = Piece(i, z[0], start, frames, cyc, once=once[i])
            pieces.append(piece)
            if isinstance(self.join_pose, str):
                pose = self._end_pose(piece) if self.join_pose == "last" else None
            else:
                pose = self.join_pose[int(pick.integers(len(self.join_pose)))]
            self.timings["diffusion_s"] += time.perf_counter() - t0
            yield j + 1, total
        if self.options.heading == "prompt":
            self._fix_turns(pieces)
        t0 = time.perf_counter()
        features = self._decode(pieces)
        raw = self._to_motion(features)
        self.timings["decode_s"] += time.perf_counter() - t0
        next_root = self._loop_next_root(features)
        t0 = time.perf_counter()
        motion = raw
        if self.options.cleanup:
            motion, next_root = self._cleaned(raw, features, next_root)
        self.timings["cleanup_s"] += time.perf_counter() - t0
        segs = []
        frames = segment_frames([s.seconds for s in self.segments], self.fps)
        understood = self.generator.understood([s.prompt for s in self.segments])
        for i, (s, c, (start, n)) in enumerate(zip(self.segments, cycles, frames)):
            segs.append({"prompt": s.prompt, "mode": s.mode, "loop": s.loop, "once": once[i], "start_frame": start,
                         "frames": n, "cycle_s": c, "periods": 1.0 if once[i] else s.seconds / c,
                         "pieces": sum(1 for p in pieces if p.segment == i), "understood": understood[i]})
        self.result = SynthesisResult(motion, features, self.fps, segs, pieces, raw, next_root)
        yield total, total

    # --- heading ------------------------------------------------------------------------
    @torch.no_grad()
    def _period_turn(self, piece: Piece) -> float:
        """The net turn (radians) of one period of ``piece`` played alone: its decoded yaw rate
        averaged over the whole base frames of ``n`` periods (4 to 32, the ``n`` whose periods end
        nearest a whole frame), times the cycle."""
        ae = self.generator.autoencoder
        yaw = layout_for(self.skeleton).slices["yaw_velocity"]
        c = piece.cycle
        n = min(range(4, 33), key=lambda k: (abs(k * c - round(k * c)) / (k * c), k))
        t = piece.start + torch.arange(max(2, int(round(n * c))), dtype=torch.float64)
        rate = ae.play(self._source(piece), t, "continue")[0, :, yaw]  # (K, 1) radians per base frame
        return float(rate.mean()) * c

    def _fix_turns(self, pieces: list[Piece]) -> None:
        """Set each piece's ``turn_fix``: the turn its prompt means less the turn its decoded period
        carries, per base frame.  The prompt's turn is the travel head's signed rate ("turns left
        while walking"; 0 for a prompt naming no side, and under :data:`STRAIGHT_TURN`), or, where
        the head reads a turn of no given side (:data:`SIDELESS_TURN`), its size with the sample's
        own side.  Nothing where the model has no head."""
        rates = self.generator.predicted_travel([s.prompt for s in self.segments])
        if rates is None:
            return
        t0 = time.perf_counter()
        for piece in pieces:
            if piece.once:  # an action done once turns as it was done; its held pose does not turn
                continue
            signed, size = float(rates[piece.segment, 0]), float(rates[piece.segment, 3])
            have = self._period_turn(piece) / piece.cycle  # radians per base frame
            want = 0.0 if abs(signed) < STRAIGHT_TURN else signed / self.base
            if size > SIDELESS_TURN and abs(signed) < size / 2:
                want = math.copysign(size, have) / self.base
            piece.turn_fix = want - have
        self.timings["heading_s"] = time.perf_counter() - t0

    # --- decoding -----------------------------------------------------------------------
    def _weights(self, pieces: list[Piece], t: torch.Tensor) -> torch.Tensor:
        """``(P, K)`` cross-fade weights of each piece at base times ``t (K,)``; columns sum to 1."""
        P = len(pieces)
        w = torch.ones(P, len(t), dtype=torch.float64)
        for j in range(1, P):
            join = pieces[j].start
            half = min(self.blend, pieces[j - 1].frames, pieces[j].frames) / 2
            if half <= 0:
                up = (t >= join).double()
            else:
                up = _smoothstep((t - (join - half)) / (2 * half)).double()
            w[:j] *= (1 - up)[None]
            w[j] *= up
        return w / w.sum(0, keepdim=True).clamp(min=1e-12)

    @torch.no_grad()
    def _decode_times(self, pieces: list[Piece], t: torch.Tensor) -> torch.Tensor:
        """Unnormalised features ``(K, D)`` of the blended signal at evenly spaced base times ``t (K,)``."""
        ae = self.generator.autoencoder

        def blended(times: torch.Tensor) -> torch.Tensor:  # (K',) -> (1, C, K')
            w = self._weights(pieces, times)  # (P, K')
            signal = None
            for j, p in enumerate(pieces):
                cols = w[j] > 0
                if bool(torch.all(cols)):  # the piece plays over the whole window (one piece: always)
                    part = self._source(p)(times) * w[j].float()
                elif bool(torch.any(cols)):  # only where its weight is not 0
                    part = torch.zeros(1, ae.config.signal_channels, len(times))
                    part[:, :, cols] = self._source(p)(times[cols]) * w[j][cols].float()
                else:
                    continue
                signal = part if signal is None else signal + part
            return signal

        out = ae.play(blended, t, "continue")[0]
        fixes = torch.tensor([p.turn_fix for p in pieces], dtype=torch.float64)
        if bool(torch.any(fixes != 0)):  # each piece's turn corrected where it plays (cross-faded)
            yaw = layout_for(self.skeleton).slices["yaw_velocity"]
            out[:, yaw] += (self._weights(pieces, t) * fixes[:, None]).sum(0).float()[:, None]
        return out

    def _decode(self, pieces: list[Piece]) -> np.ndarray:
        """Features ``(T, D)`` at the output rate, velocities per output frame."""
        Q, exact = density(self.base, self.fps)
        n = torch.arange(self.frames, dtype=torch.float64)
        t_out = n * (self.base / self.fps)  # (T,) base frames
        last = float(t_out[-1]) if self.frames else 0.0
        grid_n = int(math.floor(last)) + 2  # base frames covered per offset
        dense = []
        for q in range(Q):
            t = q / Q + torch.arange(grid_n, dtype=torch.float64)
            dense.append(self._decode_times(pieces, t))  # (grid_n, D)
        grid = torch.stack(dense, 1).reshape(grid_n * Q, -1)  # interleaved: index = frame * Q + q
        u = t_out * Q
        lo = torch.floor(u + (1e-6 if exact else 0.0)).long().clamp(0, len(grid) - 1)
        frac = (u - lo.double()).clamp(0, 1).float()[:, None]
        if exact:
            frac = torch.zeros_like(frac)
        hi = (lo + 1).clamp(max=len(grid) - 1)
        feats = grid[lo] * (1 - frac) + grid[hi] * frac
        feats = feats.numpy().astype(np.float64)
        layout_for(self.skeleton).rescale_velocities(feats, self.base / self.fps, copy=False)  # per output frame
        return feats.astype(np.float32)

    def _to_motion(self, features: np.ndarray) -> Motion:
        return decode(features, self.skeleton, self.fps)

    def _loop_next_root(self, features: np.ndarray):
        """For a single looping segment, ``(position, rotation)`` of the decoder's root in the frame
        after the last (the loop's first frame again, reached by the last frame's step); else None."""
        if not (len(self.segments) == 1 and self.segments[0].loop):
            return None
        after = decode(np.concatenate([features, features[:1]]), self.skeleton, self.fps)
        return after.root_positions[-1], after.rotations[-1, 0]

    def _cleaned(self, motion: Motion, features: np.ndarray, next_root=None):
        """The clean-up of ``motion`` on the decoder's own contact labels (see :mod:`core.cleanup`).

        The labels agree with the decoded feet (shipped models: labelled frames move 0.05-0.5 m/s,
        the others 2-4 m/s) where a speed rule does not: a generated foot that skates at 0.5 m/s
        is still planted.  A single looping segment is cleaned as a loop, its seam carried by the
        decoder's own last step (the features' velocities of the last frame lead into the first).
        Planted joints rest at the heights the autoencoder's checkpoint calibrated for its rig.
        Returns ``(motion, next_root)``: for a loop the cleaned root in the frame after the last.
        """
        from core.cleanup import clean_up, clean_up_loop

        layout = layout_for(self.skeleton)
        contacts = features[:, layout.slices["contacts"]].astype(np.float64)
        loop = next_root is not None
        rule = getattr(self.generator.autoencoder, "contact_rule", None)
        if loop:  # the cleaned loop's own seam: the taking-out of drift changes its travel and turn
            return clean_up_loop(motion, contacts, next_root=next_root, rule=rule)
        return clean_up(motion, contacts, rule=rule), None


def generate(segments: Sequence, options: SynthesisOptions | None = None, generator: PhaseGenerator | None = None,
             progress=None) -> SynthesisResult:
    """Make the motion of ``segments`` (see :class:`Synthesis`); ``progress(done, total)`` is called as it goes."""
    options = SynthesisOptions() if options is None else options
    if generator is None:
        check_request(segments, options.fps)  # a bad request fails before the models load
    run = Synthesis(generator or PhaseGenerator.shipped(), segments, options)
    for done, total in run.run():
        if progress is not None:
            progress(done, total)
    return run.result
