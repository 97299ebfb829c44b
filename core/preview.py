"""Look at a motion: a filmstrip PNG (or GIF) of the skeleton, with its feet.

Under the poses a *foot-height strip* plots, over the whole clip, how high
each foot and toe joint is above the floor and when it is planted, so an
animator sees at a glance whether the feet stay flat on the floor during a
contact or float, slide or vibrate (:func:`foot_strip` computes its data).

Both are labelled in Blender's terms, so what a person reads matches what the
add-on bakes: heights are Blender's Z (our Y, see :func:`to_blender_axes`),
the ground is Blender's X / Y, lengths are metres (the foot strip's
centimetres say so), time is seconds and frames (the first frame is 1, where
the batch bakes it).  A legend says which colour is the left and which the
right side, and the title carries the prompts (:func:`prompt_title`).

Uses matplotlib's Agg backend, so it works headless and inside Blender's
Python when matplotlib is installed there.  A picture is written to
``<path>.part`` and renamed when complete; a failed or interrupted write
removes the ``.part`` file.
"""

from __future__ import annotations

import os
import textwrap
from dataclasses import dataclass

import numpy as np

from core.contacts import ContactRule, contact_mask
from core.features import FeatureConfig, contact_joints
from core.motion import Motion
from core.skeleton import joint_side


def _write_atomic(path: str | os.PathLike, write) -> str:
    """``write(tmp)`` to ``<path>.part``, then rename it to ``path`` (parents created); returns ``path``."""
    path = os.fspath(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.part"
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


SIDE_COLOURS = {1: "tab:red", -1: "tab:blue", 0: "black"}  # left red, right blue: the bones' colours
SIDE_NAMES = {1: "left", -1: "right", 0: "centre"}
#: The frame number a motion's first frame gets, as the batch bakes it (Blender's default scene start).
FIRST_FRAME = 1


def to_blender_axes(points: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` from our axes (Y up, +Z forward) to Blender's (Z up, facing -Y):
    ``(x, y, z) -> (x, -z, y)``, the add-on's ``diffusionphase_addon.armature.AXIS_CHANGE``
    (written out here because ``core`` does not import the add-on)."""
    p = np.asarray(points, dtype=np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def prompt_title(segments, seed: int | None = None) -> str:
    """The title of a preview: the prompts in order with their lengths, e.g.
    ``"walk forward (6 s) → wave (4 s) · seed 0"``.

    Args:
        segments: :class:`core.synthesis.Segment` s, or ``(prompt, seconds)`` pairs.
        seed: added at the end when given.
    """
    parts = []
    for s in segments:
        prompt, seconds = (s.prompt, s.seconds) if hasattr(s, "prompt") else s
        parts.append(f"{prompt} ({float(seconds):g} s)")
    return " → ".join(parts) + ("" if seed is None else f" · seed {seed}")


def _time_label(frame: int, fps: float) -> str:
    """``"1.00 s · frame 31"`` for the frame index ``frame`` (0-based)."""
    return f"{frame / fps:.2f} s · frame {frame + FIRST_FRAME}"


def gif_delays(num_frames: int, fps: float, stride: int) -> list[int]:
    """Centiseconds each picture of a GIF shows, for pictures at every ``stride``-th of ``num_frames``
    frames at ``fps``: picture ``k`` starts at frame ``k * stride``, and its delay is the difference
    of the rounded start times of it and the next (the last runs to ``num_frames / fps``), so the
    delays add up to the motion's length to half a centisecond and each picture starts within half a
    centisecond of its frame's time (GIF delays are whole centiseconds; one that does not divide the
    frame step evenly alternates, e.g. 7, 7, 6 cs for every 2nd frame at 30 fps)."""
    starts = np.arange(0, num_frames, stride)
    edges = np.append(starts, num_frames) / fps  # (N + 1,) s
    cs = np.floor(100.0 * edges + 0.5).astype(np.int64)  # half up, so a whole shift rounds alike
    return np.diff(cs).tolist()


def _bones(motion: Motion) -> list[tuple[int, int]]:
    return [(p, j) for j, p in enumerate(motion.skeleton.parents) if p >= 0]


def _is_toe(name: str) -> bool:
    return "toe" in name.lower()


@dataclass(frozen=True, eq=False)
class FootStrip:
    """The data of the foot-height strip (:func:`foot_strip`).

    Attributes:
        joints: the contact joints (:func:`core.features.contact_joints`:
            foot_L, toe_L, foot_R, toe_R; fewer on a rig that lacks some).
        names: their names; ``sides``: 1 left, -1 right.
        fps: frames per second; ``num_frames``: ``T``.
        floor: height Y of the floor, metres.
        floor_rule: how ``floor`` was chosen, in words (the legend says it).
        standing: ``(C,)`` cm above the floor each joint sits when its foot
            is flat on the floor: 0 for a toe joint, and for an ankle the
            lowest height any ankle reaches over the clip (one level for both
            feet, so a foot that never comes down shows).
        times: ``(N,)`` seconds of the plotted samples.
        heights: ``(N, C)`` cm above the floor at ``times``.  A clip longer
            than ``max_points`` frames keeps, in each run of frames, its
            lowest and its highest value (in time order), so spikes and
            vibration survive the downsampling.
        contacts: ``(T, C)`` bool, every frame: the joint is planted.
        spans: per joint, the ``(start, stop)`` frame runs of ``contacts``
            (``stop`` exclusive).
        lift: ``(C,)`` cm, how high above ``standing`` the joint is while
            planted, on average (0 without contacts): a floating foot.
        slide: ``(C,)`` cm, how far the joint gets horizontally from where
            a contact span began, on average over the spans (0 without
            contacts): a sliding foot.
        shake: ``(C,)`` mm, root mean square over the planted frames of the
            joint's distance from its own moving average over about 0.1 s:
            a vibrating foot.
        contact_height, contact_speed: the contact rule's limits (m, m/s).
        calibrated: the rule is the rig's contact calibration (``standing`` is each joint's
            calibrated resting height) rather than the clip's own lowest heights.
    """

    joints: tuple[int, ...]
    names: tuple[str, ...]
    sides: tuple[int, ...]
    fps: float
    num_frames: int
    floor: float
    floor_rule: str
    standing: np.ndarray
    times: np.ndarray
    heights: np.ndarray
    contacts: np.ndarray
    spans: tuple[tuple[tuple[int, int], ...], ...]
    lift: np.ndarray
    slide: np.ndarray
    shake: np.ndarray
    contact_height: float
    contact_speed: float
    calibrated: bool = False

    @property
    def seconds(self) -> float:
        return self.num_frames / self.fps

    def contact_fraction(self) -> np.ndarray:
        """``(C,)`` share of the frames each joint is planted."""
        return self.contacts.mean(axis=0) if self.num_frames else np.zeros(len(self.joints))


def _runs(mask: np.ndarray) -> tuple[tuple[int, int], ...]:
    """``(start, stop)`` of the runs of True in a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return tuple(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _envelope(h: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """``(frames (N,), values (N, C))`` with ``N <= max_points``: every frame, or per run of
    frames its lowest and highest value, in the order they come (frames: the run's first and last)."""
    T = len(h)
    if T <= max_points:
        return np.arange(T), h
    k = int(np.ceil(T / max(1, max_points // 2)))  # frames per run
    bins = int(np.ceil(T / k))
    padded = np.concatenate([h, np.repeat(h[-1:], bins * k - T, axis=0)]).reshape(bins, k, -1)
    amin, amax = padded.argmin(axis=1), padded.argmax(axis=1)  # (bins, C)
    lo, hi = padded.min(axis=1), padded.max(axis=1)
    first = np.where(amin <= amax, lo, hi)
    second = np.where(amin <= amax, hi, lo)
    values = np.stack([first, second], axis=1).reshape(2 * bins, -1)
    starts = np.arange(bins) * k
    frames = np.stack([starts, np.minimum(starts + k, T) - 1], axis=1).reshape(-1)
    return frames, values


def _floor(P: np.ndarray, joints: tuple[int, ...], names: tuple[str, ...],
           floor: float | str | None) -> tuple[float, str]:
    """The floor's height Y (m) and its rule in words."""
    if floor is not None and not isinstance(floor, str):
        return float(floor), f"floor: Z = {100 * float(floor):.1f} cm (given)"
    if floor not in (None, "lowest"):
        raise ValueError(f"floor must be 'lowest', None or a height in metres, got {floor!r}")
    toes = [j for j in joints if _is_toe(names[j])] or list(joints)
    if not toes:
        return 0.0, "floor: Z = 0 (no foot joints)"
    y = float(P[:, toes, 1].min())
    return y, f"floor: lowest toe, Z = {100 * y:.1f} cm"


def foot_strip(motion: Motion, floor: float | str | None = None, max_points: int = 1200,
               config: FeatureConfig = FeatureConfig(), positions: np.ndarray | None = None,
               rule: ContactRule | None = None) -> FootStrip:
    """Heights above the floor and contact spans of a motion's foot and toe joints.

    Args:
        motion: the clip.
        floor: ``None`` or ``"lowest"``: the floor is the lowest height a toe
            joint reaches over the clip (one floor for all the joints, unlike
            :func:`core.features.foot_contacts`, which takes each joint's own
            lowest height); or the floor's height Y in metres (then a planted
            toe joint is expected within ``contact_height`` of it).
        max_points: at most this many plotted samples (``times``, ``heights``).
        config: ``contact_height`` and ``contact_speed`` of the contact rule.
        positions: ``motion.positions()`` if already computed.
        rule: the rig's contact calibration (:class:`core.contacts.ContactRule`, as the clean-up
            and the physics benchmark use): a joint is planted where :func:`core.contacts.contact_mask`
            says so, and its lift is measured from its calibrated resting height; the floor is
            then Y = 0 unless ``floor`` gives one ("lowest" still finds it).  ``config`` is not used.
    Returns:
        a :class:`FootStrip`.  A joint is planted on a frame where it is at
        most ``contact_height`` above where it sits with its foot flat on the
        floor (``floor + standing``: the floor for a toe, the lowest ankle
        height of the clip for an ankle) and it moves slower than
        ``contact_speed`` towards the previous or the next frame (the slower
        of the two, so a run of still frames counts from its first to its last).
    """
    P = motion.positions() if positions is None else positions
    T = len(P)
    names = motion.skeleton.names
    joints = tuple(contact_joints(motion.skeleton))
    contact_rule = rule
    if contact_rule is not None and floor is None:
        floor = 0.0
    floor_y, rule = _floor(P, joints, names, floor)
    if contact_rule is not None:
        rule = rule.replace("(given)", "(the rig's contact calibration)")
    p = P[:, list(joints)]  # (T, C, 3)
    h = p[..., 1] - floor_y  # (T, C) m
    toes = [k for k, j in enumerate(joints) if _is_toe(names[j])] or list(range(len(joints)))
    ankles = [k for k in range(len(joints)) if k not in toes]
    standing = np.zeros(len(joints))
    if contact_rule is not None:
        standing = np.asarray(contact_rule.rest, np.float64)
        contacts = contact_mask(P, motion.fps, joints, contact_rule, floor_y)
        limits = (contact_rule.height, contact_rule.speed)
    else:
        if ankles:
            standing[ankles] = max(float(h[:, ankles].min()), 0.0)
        if T > 1:
            step = np.linalg.norm(np.diff(p, axis=0), axis=-1) * motion.fps  # (T-1, C)
            big = np.full((1, len(joints)), np.inf)
            speed = np.minimum(np.concatenate([step, big]), np.concatenate([big, step]))
        else:
            speed = np.zeros((T, len(joints)))
        contacts = (h <= standing + config.contact_height) & (speed < config.contact_speed)
        limits = (config.contact_height, config.contact_speed)
    spans = tuple(_runs(contacts[:, c]) for c in range(len(joints)))
    above = np.where(contacts, h - standing, 0.0)
    lift = 100 * above.sum(axis=0) / np.maximum(contacts.sum(axis=0), 1)
    slide = np.zeros(len(joints))
    xz = p[..., [0, 2]]
    for c, runs in enumerate(spans):
        if runs:
            slide[c] = 100 * np.mean([np.linalg.norm(xz[a:b, c] - xz[a, c], axis=-1).max() for a, b in runs])
    shake = np.zeros(len(joints))
    w = max(3, int(round(0.1 * motion.fps)) | 1)  # an odd window of about 0.1 s
    if T >= w and joints:
        padded = np.pad(p, ((w // 2, w // 2), (0, 0), (0, 0)), mode="edge")
        cs = np.concatenate([np.zeros((1,) + p.shape[1:]), np.cumsum(padded, axis=0)])
        dev = np.linalg.norm(p - (cs[w:] - cs[:-w]) / w, axis=-1)  # (T, C) m
        inner = np.zeros_like(contacts)  # planted frames away from the landing and the lift-off
        for c, runs in enumerate(spans):
            for a, b in runs:
                inner[a + w: b - w, c] = True
        shake = 1000 * np.sqrt((dev ** 2 * inner).sum(axis=0) / np.maximum(inner.sum(axis=0), 1))
    frames, values = _envelope(100 * h, max_points)
    return FootStrip(joints, tuple(names[j] for j in joints), tuple(joint_side(names[j]) for j in joints),
                     motion.fps, T, floor_y, rule, 100 * standing, frames / motion.fps, values, contacts,
                     spans, lift, slide, shake, *limits, contact_rule is not None)


def _joint_label(strip: FootStrip, c: int) -> str:
    """``"left foot"``, ``"right toe"``, ..."""
    kind = "toe" if _is_toe(strip.names[c]) else "foot"
    return f"{SIDE_NAMES[strip.sides[c]]} {kind}"


def _draw_feet(ax_h, ax_c, strip: FootStrip, marks=(), compact: bool = False) -> list:
    """The strip: heights in ``ax_h``, one contact bar per joint in ``ax_c`` (sharing x);
    dotted vertical lines at the times ``marks``.  Returns the legend handles."""
    fs = 6 if compact else 9
    handles = []
    for c in range(len(strip.joints)):
        toe = _is_toe(strip.names[c])
        (line,) = ax_h.plot(strip.times, strip.heights[:, c], color=SIDE_COLOURS[strip.sides[c]],
                            lw=0.9 if toe else 1.4, ls=(0, (3, 1.2)) if toe else "-",
                            alpha=0.85 if toe else 1.0, label=_joint_label(strip, c))
        handles.append(line)
    floor_line = ax_h.axhline(0.0, color="0.25", lw=1.0, zorder=0, label="floor")
    handles.append(floor_line)
    feet = [c for c in range(len(strip.joints)) if not _is_toe(strip.names[c])]
    if strip.calibrated:  # every joint's resting height
        for level in sorted({round(float(v), 1) for v in strip.standing}):
            line = ax_h.axhline(level, color="0.45", lw=0.9, ls=":", zorder=0, label="resting height")
        handles.append(line)
    elif feet and strip.standing[feet].max() > 0.5:
        level = float(strip.standing[feet].max())
        handles.append(ax_h.axhline(level, color="0.45", lw=0.9, ls=":", zorder=0, label="lowest ankle"))
    top = max(float(strip.heights.max()) if strip.heights.size else 1.0, 5.0)
    bottom = min(float(strip.heights.min()) if strip.heights.size else 0.0, 0.0)
    pad = 0.08 * (top - bottom)
    ax_h.set_ylim(bottom - pad, top + pad)
    ax_h.set_ylabel("Z above floor\n(cm)", fontsize=fs)
    ax_h.tick_params(labelsize=fs - 1, labelbottom=False, length=2)
    ax_h.grid(axis="y", color="0.9", lw=0.5)
    # one bar per joint, top to bottom in the order L foot, L toe, R foot, R toe
    C = len(strip.joints)
    for c in range(C):
        y = C - 1 - c
        runs = [(a / strip.fps, (b - a) / strip.fps) for a, b in strip.spans[c]]
        ax_c.broken_barh(runs, (y - 0.4, 0.8), facecolors=SIDE_COLOURS[strip.sides[c]],
                         alpha=0.55 if _is_toe(strip.names[c]) else 0.95, lw=0)
    ax_c.set_ylim(-0.6, C - 0.4)
    ax_c.set_yticks(range(C))
    ax_c.set_yticklabels([_joint_label(strip, c) for c in reversed(range(C))], fontsize=fs - 1)
    ax_c.tick_params(labelsize=fs - 1, length=2)
    end = max(strip.num_frames - 1, 1) / strip.fps
    ax_c.set_xlim(0.0, end)
    from matplotlib.ticker import FuncFormatter

    ax_c.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g} s"))  # time in seconds
    if not compact:  # and Blender's frame numbers under it
        fps = strip.fps
        frames = ax_c.secondary_xaxis(-0.55, functions=(lambda t: t * fps + FIRST_FRAME,
                                                        lambda f: (f - FIRST_FRAME) / fps))
        frames.set_xlabel(f"time: seconds above, frame (at {fps:g} fps) below;  bars: planted frames",
                          fontsize=fs)
        frames.tick_params(labelsize=fs - 1, length=2)
        ax_c.preview_frames = frames
    for t in marks:
        for ax in (ax_h, ax_c):
            ax.axvline(t, color="0.55", lw=0.7, ls=(0, (2, 2)), zorder=0)
    return handles


def _side_handles(planted: bool = True) -> list:
    """Legend handles for the poses' colours: the left side, the right side, the centre line, and
    the ring on a planted joint."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=SIDE_COLOURS[k], lw=2, label=f"{SIDE_NAMES[k]} side") for k in (1, -1)]
    handles.append(Line2D([], [], color=SIDE_COLOURS[0], lw=2, label="spine, head"))
    if planted:
        handles.append(Line2D([], [], ls="none", marker="o", ms=4, mfc="white", mec="0.3", mew=1.2,
                              label="planted joint"))
    return handles


def _draw_pose(ax, pose: np.ndarray, bones, side, floor_y: float, planted=()) -> None:
    """A pose centred on the root in a 3/4 view (x plus a bit of z across the page), the floor under it,
    and a dot on each planted joint (``planted``: indices)."""
    ax.axhspan(floor_y - 10.0, floor_y, color="0.9", lw=0, zorder=0)  # the ground
    ax.axhline(floor_y, color="0.45", lw=1.0, zorder=0)
    for a, b in bones:
        ax.plot([pose[a, 0] + 0.35 * pose[a, 2], pose[b, 0] + 0.35 * pose[b, 2]],
                [pose[a, 1], pose[b, 1]], color=SIDE_COLOURS[side[b]], lw=2)
    for j in planted:
        ax.plot(pose[j, 0] + 0.35 * pose[j, 2], pose[j, 1], "o", ms=3.5, mfc="white",
                mec=SIDE_COLOURS[side[j]], mew=1.2, zorder=3)


def dominant_period(positions: np.ndarray, fps: float, min_seconds: float = 0.3,
                    min_correlation: float = 0.5) -> float | None:
    """The period (s) a motion ``positions (T, J, 3)`` repeats with, or None where it does not.

    The first peak of the autocorrelation of its root-relative joint positions, at a lag of at
    least ``min_seconds`` and at most half the clip, that correlates at least ``min_correlation``.
    """
    p = np.asarray(positions, np.float64)
    T = len(p)
    x = (p - p[:, :1]).reshape(T, -1)
    x = x - x.mean(0)
    lo, hi = max(1, int(round(min_seconds * fps))), T // 2
    if hi <= lo + 1 or not np.any(x):
        return None
    n = 1 << int(np.ceil(np.log2(2 * T)))
    spec = np.fft.rfft(x, n, axis=0)
    ac = np.fft.irfft((spec * spec.conj()).real.sum(1), n)[:T]
    ac = ac / np.maximum(ac[0], 1e-12) * T / np.maximum(T - np.arange(T), 1)  # unbiased, 1 at lag 0
    for lag in range(lo, hi):
        if ac[lag] >= min_correlation and ac[lag] >= ac[lag - 1] and ac[lag] >= ac[lag + 1]:
            return lag / fps
    return None


def pose_frames(positions: np.ndarray, count: int, fps: float) -> np.ndarray:
    """The frames a filmstrip shows: ``count`` evenly spaced over the clip, unless that spacing falls
    within 15% of a whole number of the motion's cycles (:func:`dominant_period`), which would show
    the same moment of the cycle in every pose; then the spacing is shortened to ``q - 1/count``
    cycles (``q`` the nearest whole number), so the poses step through the cycle in ``count`` even
    parts.  Returns sorted distinct frame indices."""
    T = len(positions)
    even = np.unique(np.linspace(0, T - 1, count).round().astype(int))
    if count < 2 or T < 4:
        return even
    period = dominant_period(positions, fps)
    step = (T - 1) / (count - 1) / fps  # s between poses
    if period is None:
        return even
    q = round(step / period)
    if q < 1 or abs(step / period - q) > 0.15:
        return even
    spaced = (q - 1.0 / count) * period * fps
    return np.unique((np.arange(count) * spaced).round().astype(int).clip(0, T - 1))


def filmstrip_figure(motion: Motion, frames: int = 8, title: str | None = None, feet: bool = True,
                     floor: float | str | None = None, max_points: int = 1200, rule: ContactRule | None = None):
    """The matplotlib figure :func:`filmstrip` saves (the caller closes it with ``plt.close``).

    ``title`` (e.g. :func:`prompt_title`) heads it, wrapped to the figure's width; under it a legend
    says which colour is the left and which the right side.  The poses' height axis is Blender's
    Z in metres, the top view Blender's X and Y, the strip's time axis seconds with the frame
    numbers under it (from :data:`FIRST_FRAME`).

    The figure's ``preview_axes`` attribute names its axes: ``poses`` (a
    list), ``top``, and with ``feet`` ``heights``, ``contacts`` and ``legend``,
    and ``sides`` is the colours' legend; ``preview_strip`` is the :class:`FootStrip`
    (``None`` without ``feet``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = motion.positions()  # (T, J, 3)
    T = len(P)
    picks = pose_frames(P, min(frames, T), motion.fps)
    n = len(picks)
    bones = _bones(motion)
    side = [joint_side(nm) for nm in motion.skeleton.names]
    strip = foot_strip(motion, floor=floor, max_points=max_points, positions=P, rule=rule) if feet else None
    floor_y = strip.floor if strip else _floor(P, tuple(contact_joints(motion.skeleton)),
                                                motion.skeleton.names, floor)[0]
    strip_h = 2.9  # the strip, its time axis in seconds and the frame numbers under it
    width = 2.0 * n + 3
    lines = textwrap.wrap(title, max(30, int(width * 11))) if title else []
    head = 0.3 + 0.2 * len(lines)  # inches above the poses: the title, then the colours' legend
    fig = plt.figure(figsize=(width, 3.6 + head + (strip_h if feet else 0.0)))
    try:
        if feet:
            gs = fig.add_gridspec(3, n + 1, height_ratios=[2.9, 1.8, 0.8])
        else:
            gs = fig.add_gridspec(1, n + 1)
        lo, hi = min(P[..., 1].min(), floor_y), P[..., 1].max()
        poses = []
        for k, f in enumerate(picks):
            ax = fig.add_subplot(gs[0, k])
            pose = P[f] - [P[f, 0, 0], 0, P[f, 0, 2]]  # centred on the root, X across, Y up
            planted = [j for c, j in enumerate(strip.joints) if strip.contacts[f, c]] if strip else ()
            _draw_pose(ax, pose, bones, side, floor_y, planted)
            ax.set_xlim(-0.9, 0.9)
            ax.set_ylim(lo - 0.05, hi + 0.1)
            ax.set_aspect("equal")
            ax.set_xticks([])
            if k == 0:  # one height scale for all the poses: our Y is Blender's Z
                ax.set_ylabel("Z (m)", fontsize=8)
                ax.tick_params(axis="y", labelsize=7, length=2)
            else:
                ax.set_yticks([])
            ax.set_title(_time_label(int(f), motion.fps), fontsize=8)
            poses.append(ax)
        poses[0].set_xlabel("front view (from -Y)", fontsize=7)
        ax = fig.add_subplot(gs[0, n])
        root = to_blender_axes(P[:, 0])  # (T, 3) Blender X, Y, Z
        ax.plot(root[:, 0], root[:, 1], "k-", lw=1)
        ax.plot(root[picks, 0], root[picks, 1], "ko", ms=3)
        ax.plot(root[0, 0], root[0, 1], "go", ms=6)
        ax.annotate("start", (root[0, 0], root[0, 1]), xytext=(5, 3), textcoords="offset points", fontsize=6,
                    color="green")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title("root path, top view", fontsize=8)
        ax.set_xlabel("X (m)", fontsize=7, labelpad=1)
        ax.set_ylabel("Y (m)", fontsize=7, labelpad=1)
        ax.tick_params(labelsize=6)
        names = {"poses": poses, "top": ax}
        if feet:
            ax_h = fig.add_subplot(gs[1, :n])
            ax_c = fig.add_subplot(gs[2, :n], sharex=ax_h)
            ax_l = fig.add_subplot(gs[1:, n])
            handles = _draw_feet(ax_h, ax_c, strip, marks=picks / motion.fps)
            ax_l.set_axis_off()
            ax_l.legend(handles=handles, loc="upper left", fontsize=8.5, frameon=False, ncol=2,
                        handlelength=2.0, columnspacing=0.8, borderaxespad=0.0)
            ax_l.text(0.0, 0.70, _strip_notes(strip), transform=ax_l.transAxes, fontsize=8, va="top",
                      family="monospace", linespacing=1.15)
            names.update(heights=ax_h, contacts=ax_c, legend=ax_l)
        H = fig.get_figheight()
        if lines:
            fig.suptitle("\n".join(lines), fontsize=10, y=1.0 - 0.08 / H, va="top")
        names["sides"] = fig.legend(handles=_side_handles(feet), loc="upper center", ncol=4, fontsize=8,
                                    frameon=False, bbox_to_anchor=(0.5, 1.0 - (0.1 + 0.2 * len(lines)) / H),
                                    handlelength=1.8, columnspacing=1.5, borderaxespad=0.0)
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - head / H))
        if feet:
            _align_strip(fig, poses, names["heights"], names["contacts"], names["legend"])
    except BaseException:
        plt.close(fig)
        raise
    fig.preview_axes = names
    fig.preview_strip = strip
    return fig


def _strip_notes(strip: FootStrip) -> str:
    frac = strip.contact_fraction()
    cm = 100 * strip.contact_height
    where = (["  its resting height (calibrated", "  on real clips of this rig),"] if strip.calibrated else
             ["  the floor (toe) or the lowest", "  ankle (foot),"])
    lines = [strip.floor_rule,
             f"planted: < {cm:.0f} cm above", *where,
             f"  and slower than {strip.contact_speed:g} m/s",
             "",
             "         planted lift slide shake",
             "                   cm    cm    mm"]
    for c in range(len(strip.joints)):
        lines.append(f"{_joint_label(strip, c):<10}{100 * frac[c]:4.0f} %{strip.lift[c]:5.1f} {strip.slide[c]:5.1f}"
                     f" {strip.shake[c]:5.1f}")
    lines += ["while planted: lift = mean height",
              "over that level; slide = drift",
              "from where the contact began;",
              "shake = jitter (RMS from a 0.1 s",
              "moving average, landing excluded)"]
    return "\n".join(lines)


def _align_strip(fig, poses, ax_h, ax_c, ax_l) -> None:
    """Put the strip's time axis under the poses: its ends under the first and the last pose's centres,
    so each pose stands over its own time; the legend right of it."""
    fig.canvas.draw()  # the poses' final (aspect-adjusted) boxes
    boxes = [ax.get_position() for ax in poses]
    x0, x1 = (boxes[0].x0 + boxes[0].x1) / 2, (boxes[-1].x0 + boxes[-1].x1) / 2
    if x1 - x0 < 1e-3:  # a single pose: the strip as wide as it
        x0, x1 = boxes[0].x0, boxes[0].x1
    for ax in (ax_h, ax_c):
        b = ax.get_position()
        ax.set_position([x0, b.y0, x1 - x0, b.height])
    left = x1 + 0.012
    y0, y1 = ax_c.get_position().y0, ax_h.get_position().y1
    ax_l.set_position([left, y0, max(0.98 - left, 0.05), y1 - y0])


def filmstrip(motion: Motion, path: str | os.PathLike, frames: int = 8, title: str | None = None,
              feet: bool = True, floor: float | str | None = None, rule: ContactRule | None = None) -> str:
    """Draw ``frames`` evenly spaced poses side by side (front-side view, the floor under them) plus
    a top view of the root trajectory, and with ``feet`` the foot-height strip under them
    (:func:`foot_strip`; ``floor`` and ``rule`` as there); writes a PNG and returns its path."""
    import matplotlib.pyplot as plt

    fig = filmstrip_figure(motion, frames=frames, title=title, feet=feet, floor=floor, rule=rule)
    try:
        return _write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=70, format="png"))
    finally:
        plt.close(fig)


def _strip_picture(strip: FootStrip, width_in: float, height_in: float, dpi: float):
    """The GIF's strip drawn once: ``(rgb (H, W, 3) uint8, x_pixel(t), (row0, row1))``, the rows the
    cursor spans."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width_in, height_in), dpi=dpi)
    try:
        gs = fig.add_gridspec(2, 1, height_ratios=[0.9, 0.4], hspace=0.1, left=0.2, right=0.97,
                              top=0.97, bottom=0.16)
        ax_h = fig.add_subplot(gs[0])
        ax_c = fig.add_subplot(gs[1], sharex=ax_h)
        _draw_feet(ax_h, ax_c, strip, compact=True)
        ax_h.set_ylabel("Z (cm)", fontsize=6)
        fig.canvas.draw()
        rgb = np.array(fig.canvas.buffer_rgba())[..., :3]
        H = rgb.shape[0]
        to_px = ax_h.transData.transform
        x0, x1 = to_px([[0.0, 0.0], [1.0, 0.0]])[:, 0]
        rows = (int(round(H - ax_h.get_window_extent().y1)), int(round(H - ax_c.get_window_extent().y0)))
    finally:
        plt.close(fig)
    return rgb, (lambda t: x0 + (x1 - x0) * t), rows


def animation(motion: Motion, path: str | os.PathLike, max_fps: float = 15.0, max_frames: int = 240,
              title: str | None = None, feet: bool = True, floor: float | str | None = None,
              rule: ContactRule | None = None) -> str:
    """An animated GIF of the skeleton (3/4 view, following the root); returns its path.

    The motion is played at its own speed with at most ``max_fps`` pictures a
    second and ``max_frames`` pictures in all (longer motions are sampled more
    sparsely): each picture lasts until the next one's frame is due, in whole
    centiseconds (:func:`gif_delays`), so the GIF lasts as long as the motion to
    half a centisecond.  ``title`` (e.g. :func:`prompt_title`) heads each picture,
    wrapped; each picture says its time and frame, and a legend which colour is the
    left and which the right side.  With ``feet`` a small foot-height strip of the
    whole clip is drawn under the figure with a cursor at the current time (``floor``
    and ``rule`` as in :func:`foot_strip`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    P = motion.positions()  # (T, J, 3)
    T = len(P)
    # at least 2 cs a picture: viewers play a delay of 0 or 1 cs as 10 cs
    stride = max(1, int(np.ceil(motion.fps / max_fps)), int(np.ceil(T / max_frames)),
                 int(np.ceil(0.02 * motion.fps - 1e-9)))
    picks = np.arange(0, T, stride)
    delays = gif_delays(T, motion.fps, stride)
    if len(picks) > 1 and delays[-1] < 2:  # a last picture too short to show: the one before runs on
        picks, delays = picks[:-1], delays[:-2] + [delays[-2] + delays[-1]]
    bones = _bones(motion)
    side = [joint_side(n) for n in motion.skeleton.names]
    strip = foot_strip(motion, floor=floor, max_points=400, positions=P, rule=rule) if feet else None
    floor_y = strip.floor if strip else _floor(P, tuple(contact_joints(motion.skeleton)),
                                                motion.skeleton.names, floor)[0]
    lo, hi = min(P[..., 1].min(), floor_y), P[..., 1].max()
    lines = textwrap.wrap(title, 48) if title else []
    head = 0.13 * len(lines)  # inches for the title
    height = (3.3 if feet else 3.6) + head
    fig = plt.figure(figsize=(3.2, height), dpi=70)
    ax = fig.add_subplot(1, 1, 1)
    fig.subplots_adjust(left=0.03, right=0.97, bottom=0.02, top=1.0 - (0.23 + head) / height)
    if lines:
        fig.suptitle("\n".join(lines), fontsize=6.5, y=1.0 - 0.04 / height, va="top")
    if feet:  # drawn once; each picture gets a copy with the cursor at its time
        strip_rgb, x_pixel, (row0, row1) = _strip_picture(strip, 3.2, 1.4, 70)
    images = []
    try:
        for f in picks:
            ax.cla()
            pose = P[f] - [P[f, 0, 0], 0, P[f, 0, 2]]
            planted = [j for c, j in enumerate(strip.joints) if strip.contacts[f, c]] if strip else ()
            _draw_pose(ax, pose, bones, side, floor_y, planted)
            ax.set_xlim(-0.9, 0.9)
            ax.set_ylim(lo - 0.05, hi + 0.1)
            ax.set_aspect("equal")
            ax.set_anchor("S")  # any spare height above the figure, not between it and the strip
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(_time_label(int(f), motion.fps), fontsize=7)
            ax.legend(handles=_side_handles(False)[:2], loc="upper left", fontsize=5.5, frameon=False,
                      handlelength=1.2, borderaxespad=0.2, labelspacing=0.2)
            fig.canvas.draw()
            rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
            if feet:
                below = strip_rgb.copy()
                x = int(round(x_pixel(f / motion.fps)))
                below[row0:row1, max(x - 1, 0):x + 1] = 0
                rgb = np.concatenate([rgb, below[:, :rgb.shape[1]]], axis=0)
            images.append(Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
    finally:
        plt.close(fig)
    ms = [10 * d for d in delays]  # Pillow writes ms // 10 centiseconds: whole ones go through exactly
    return _write_atomic(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True,
                                                          append_images=images[1:], loop=0, duration=ms))
