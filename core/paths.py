"""Follow a path: the root goes along a polyline in the ground plane, facing along it.

The animator gives points ``(x, z)`` in metres (Y up; in Blender, a curve object), optionally with
the time each is reached.  :func:`follow_path` then

1. rounds the corners into arcs the figure can walk: the radius is the speed over the turn rate
   a person makes at a corner (``turn_rate_deg_s``, 45 by default: a walk at 1.3 m/s turns on a
   1.7 m radius; a tight corner between short legs gets what room there is);
2. picks the cycle length so that the locomotion's own speed matches the path's (the stride stays
   the model's: speed is matched by cadence, not by sliding the feet).  Without times the path is
   walked at the prompt's own speed; with times each stretch of legs of about one speed is its own
   segment with its own cycle, chained as prompts are, and walks the one of a few samples of the
   prompt whose own speed is nearest the stretch's (:data:`CANDIDATE_SAMPLES`);
3. walks each corner long enough (:data:`MIN_CORNER_SECONDS`) in the prompt's turning variant
   ("a person walks, turning left": the turning motion the model makes, where its travel head
   reads the variant as a turn to that side), cross-faded in and out as chained prompts are;
4. makes the motion (repeat mode), and steers it: the root is put on the rounded path at the arc
   length the decoded root has travelled (so the feet's travel is the model's), facing along the
   path's tangent plus the body's own sway about its line of travel;
5. runs the planted-feet clean-up on the steered motion (its contacts are the decoder's; no drift
   is taken out, since the path says where the root goes).

Deviation from the path, the speed the decoder reached against the path's, and the rounded path
come back in :class:`PathResult`; ``benchmarks/paths.py`` measures them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass, field

import numpy as np
import torch

from core.errors import PathError
from core.features import layout_for
from core.motion import Motion
from core.rotations import rotation_y

#: Points closer than this (metres) are one point.
SAME_POINT = 1e-3
#: The shortest path followed (metres): under it there is no stride to take.
MIN_LENGTH = 0.5
#: Slowest locomotion a path can be walked at (m/s at the prompt's cycle).
MIN_SPEED = 0.15
#: How far the cycle may be stretched or shortened from the prompt's own to match a path's speed.
CYCLE_RANGE = (0.4, 2.5)
#: Legs whose speeds differ by less than this share one segment (and one cycle).
SPEED_TOLERANCE = 0.15
#: Samples of the prompt tried for a path with times: each stretch walks the one whose own speed is
#: nearest its own (a prompt's samples range over a gait's speeds: "a person walks" 0.5-1.3 m/s),
#: whose cycle is then fitted.  Cadence alone cannot take a slow shuffle to a brisk walk.
CANDIDATE_SAMPLES = 6
#: A corner shorter than this (seconds) is walked in the straight gait: the cross-fades into and out
#: of it would leave nothing of a turning one.
MIN_CORNER_SECONDS = 1.0
#: A prompt's turning variant ("..., turning left") is walked at a corner where the travel head reads
#: it as a turn to that side at least this fast (rad/s), and reads the prompt itself as straight.
CORNER_TURN = math.radians(10.0)
#: The turning variant's speed must come within this ratio of the path's at a cycle in range.
CORNER_SPEED_TOLERANCE = 0.3


@dataclass(frozen=True)
class RootPath:
    """A polyline in the ground plane: ``points (N, 2)`` as ``(x, z)`` metres, Y up; ``times (N,)``
    seconds at which each is reached (increasing), or None (walked at the prompt's own speed).

    Consecutive repeated points are merged; fewer than two distinct points, a path shorter than
    :data:`MIN_LENGTH`, non-finite values or times that do not increase are a :class:`PathError`.
    """

    points: np.ndarray
    times: np.ndarray | None = None

    def __post_init__(self):
        try:
            pts = np.asarray(self.points, dtype=np.float64)
        except (TypeError, ValueError):
            raise PathError("a path's points must be numbers: (x, z) pairs in metres") from None
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise PathError(f"a path's points must be (x, z) pairs, got an array of shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise PathError("a path's points must be finite numbers (no inf or nan)")
        times = None
        if self.times is not None:
            times = np.asarray(self.times, dtype=np.float64)
            if times.shape != (len(pts),):
                raise PathError(f"a path with times needs one per point: {len(pts)} points, {times.size} times")
            if not np.all(np.isfinite(times)):
                raise PathError("a path's times must be finite numbers of seconds")
        keep = [0]
        for i in range(1, len(pts)):
            if np.linalg.norm(pts[i] - pts[keep[-1]]) > SAME_POINT:
                keep.append(i)
            elif times is not None and times[i] != times[keep[-1]]:
                raise PathError(f"point {i + 1} repeats point {keep[-1] + 1} at another time: a path cannot stand "
                                "still (end one segment there and start another)")
        if len(keep) < 2:
            raise PathError(f"a path needs at least two distinct points; got {len(pts)} "
                            f"point{'s' if len(pts) != 1 else ''} within {SAME_POINT * 1000:g} mm of each other")
        pts = pts[keep]
        if times is not None:
            times = times[keep]
            if np.any(np.diff(times) <= 0):
                raise PathError("a path's times must increase from point to point")
            times = times - times[0]
        length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        if length < MIN_LENGTH:
            raise PathError(f"the path is {length:.2f} m long; a path to follow needs at least {MIN_LENGTH:g} m")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "times", times)

    @property
    def length(self) -> float:
        """Metres along the polyline."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


def read_path(path: str | os.PathLike) -> RootPath:
    """A path from a CSV (``x,z`` or ``x,z,t`` rows, a header line allowed) or a JSON file
    (``{"points": [[x, z], ...], "times": [...]}``, or a list of ``[x, z]`` / ``[x, z, t]``)."""
    name = os.fspath(path)
    try:
        with open(name, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as err:
        raise PathError(f"{name}: cannot read the path file ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise PathError(f"{name}: not a text file (a path is a CSV or JSON of points)") from None
    if name.lower().endswith(".json") or text.lstrip().startswith(("{", "[")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise PathError(f"{name}, line {err.lineno}: not valid JSON ({err.msg})") from None
        times = None
        if isinstance(data, dict):
            rows, times = data.get("points"), data.get("times")
            if rows is None:
                raise PathError(f'{name}: a JSON path needs "points": [[x, z], ...]')
        else:
            rows = data
        try:
            rows = [[float(v) for v in r] for r in rows]
        except (TypeError, ValueError):
            raise PathError(f"{name}: every point must be a list of numbers [x, z] or [x, z, t]") from None
    else:
        rows, times = [], None
        for k, row in enumerate(csv.reader(io.StringIO(text)), start=1):
            if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                continue
            try:
                rows.append([float(c) for c in row if c.strip()])
            except ValueError:
                if not rows and k == 1:  # a header
                    continue
                raise PathError(f"{name}, line {k}: not numbers: {','.join(row)!r}") from None
    widths = {len(r) for r in rows}
    if not rows:
        raise PathError(f"{name}: no points")
    if widths not in ({2}, {3}):
        raise PathError(f"{name}: every point needs x, z (and optionally t): found rows of {sorted(widths)} values")
    arr = np.array(rows)
    if arr.shape[1] == 3:
        times = arr[:, 2]
    try:
        return RootPath(arr[:, :2], times)
    except PathError as err:
        raise PathError(f"{name}: {err}") from None


def rounded(points: np.ndarray, radius: float, step: float = 0.05) -> np.ndarray:
    """The polyline ``points (N, 2)`` with each corner replaced by a circular arc of ``radius``
    (less where the legs beside it are short: the arc takes at most half of each), sampled about
    every ``step`` metres: ``(M, 2)``."""
    pts = np.asarray(points, dtype=np.float64)
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[i - 1], pts[i], pts[i + 1]
        u, v = b - a, c - b
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        u, v = u / lu, v / lv
        turn = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))  # signed turn at the corner
        if abs(turn) < 1e-4:
            out.append(b)
            continue
        tangent = min(radius * math.tan(abs(turn) / 2), 0.5 * lu, 0.5 * lv)
        r = tangent / math.tan(abs(turn) / 2)
        p0 = b - u * tangent  # where the arc leaves the incoming leg
        normal = np.array([-u[1], u[0]]) * math.copysign(1.0, turn)  # towards the centre
        centre = p0 + normal * r
        n = max(2, int(math.ceil(r * abs(turn) / step)) + 1)
        start = math.atan2(*(p0 - centre)[::-1])
        for k in range(n):
            ang = start + math.copysign(1.0, turn) * abs(turn) * k / (n - 1)
            out.append(centre + r * np.array([math.cos(ang), math.sin(ang)]))
    out.append(pts[-1])
    dense = [out[0]]
    for p in out[1:]:  # sample the straight legs too
        gap = np.linalg.norm(p - dense[-1])
        if gap < SAME_POINT:
            continue
        k = max(1, int(math.ceil(gap / step)))
        dense += [dense[-1] + (p - dense[-1]) * j / k for j in range(1, k + 1)]
    return np.array(dense)


def distance_to_polyline(xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance ``(T,)`` of each of ``xy (T, 2)`` to the polyline ``points (N, 2)``."""
    a, b = points[:-1], points[1:]  # (S, 2)
    ab = b - a
    t = np.clip(np.einsum("tsk,sk->ts", xy[:, None] - a[None], ab) / np.maximum((ab ** 2).sum(1), 1e-12), 0, 1)
    nearest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(xy[:, None] - nearest, axis=-1).min(1)


class _Along:
    """Position and tangent heading along a dense polyline, by arc length."""

    def __init__(self, points: np.ndarray):
        self.points = points
        seg = np.diff(points, axis=0)
        self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
        heading = np.arctan2(seg[:, 0], seg[:, 1])  # yaw of +Z turned onto the tangent (x, z)
        self.heading = np.unwrap(heading)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (T, 2), tangent headings (T,))`` at arc lengths ``s (T,)``."""
        s = np.clip(s, 0.0, self.length)
        xy = np.stack([np.interp(s, self.s, self.points[:, k]) for k in range(2)], 1)
        mid = 0.5 * (self.s[1:] + self.s[:-1])
        return xy, np.interp(s, mid, self.heading)


@dataclass
class PathResult:
    """What :func:`follow_path` made.

    Attributes:
        motion: the steered motion, feet planted (at ``fps``).
        raw_motion: the decoder's motion before steering; ``steered``: after it, before the clean-up.
        path: the path as given; ``followed (M, 2)``: its corners rounded.
        segments: per stretch of the path: ``seconds``, ``cycle_s``, ``path_m``, ``target_m_s``
            (the path's speed), ``decoded_m_s`` (the locomotion's at that cycle), ``seed`` (the
            sample walked; None: the request's).
        pieces: what was walked, in order: ``prompt``, ``seconds``, ``path_m`` and ``corner``
            (True for a corner walked in the prompt's turning variant).
        deviation_m: ``mean`` and ``worst`` distance of the root from the path as given.
    """

    motion: Motion
    raw_motion: Motion
    steered: Motion
    path: RootPath
    followed: np.ndarray
    segments: list[dict] = field(default_factory=list)
    pieces: list[dict] = field(default_factory=list)
    deviation_m: dict = field(default_factory=dict)
    synthesis: object = field(default=None, repr=False)


@torch.no_grad()
def decoded_speed(generator, prompt: str, cycle: float, seed: int, guidance: float | None = None) -> float:
    """Root speed (m/s) of the prompt's first sampled period at ``cycle`` seconds, as the synthesizer
    samples it (same seed, no start pose): its travel over one middle period of three."""
    from core.features import decode

    z, cyc = generator.latents([prompt], [seed], cycle=[cycle], guidance=guidance)
    n = max(2, int(round(cycle * generator.fps)))
    f = generator.decode(z, cyc, 3 * n + 1)[0].numpy()
    root = decode(f, generator.autoencoder.skeleton, generator.fps).root_positions
    return float(np.hypot(*(root[2 * n] - root[n])[[0, 2]])) / (n / generator.fps)


def _stretches(path: RootPath) -> list[tuple[int, int, float]]:
    """``(first point, last point, speed m/s)`` of runs of legs at about one speed (times given)."""
    legs = np.linalg.norm(np.diff(path.points, axis=0), axis=1) / np.diff(path.times)
    out, start = [], 0
    for i in range(1, len(legs) + 1):
        if i == len(legs) or abs(legs[i] - legs[start:i].mean()) > SPEED_TOLERANCE * legs[start:i].mean():
            out.append((start, i, float(np.linalg.norm(np.diff(path.points[start:i + 1], axis=0), axis=1).sum()
                                          / (path.times[i] - path.times[start]))))
            start = i
    return out


def _plan_path(generator, prompt: str, path: RootPath, cycle: float | None, seed: int, guidance,
               turn_rate_deg_s: float) -> tuple[list[dict], "_Along", list[float]]:
    """The stretches of one path (``seconds``, ``cycle_s``, ``path_m``, ``target_m_s``, ``decoded_m_s``,
    ``seed``: the sample walked, None: the request's; ``last``: the point it ends at), the path with
    its corners rounded for the first stretch's speed, and the arc lengths the stretches start and
    end at ``(len(plan) + 1,)``."""
    plan = _stretch_plan(generator, prompt, path, cycle, seed, guidance)
    radius = max(plan[0]["decoded_m_s"], 0.3) / math.radians(turn_rate_deg_s)
    along = _Along(rounded(path.points, radius))
    bounds = [0.0]
    for p in plan:  # each stretch ends at the rounded point nearest the path point it ends at
        k = int(np.argmin(np.linalg.norm(along.points - path.points[p["last"]], axis=1)))
        bounds.append(along.s[k])
    bounds[-1] = along.length
    if path.times is None:  # walked at the sample's own speed along the rounded path
        plan[0]["path_m"] = along.length
        plan[0]["seconds"] = along.length / plan[0]["decoded_m_s"]
    return plan, along, bounds


def _stretch_plan(generator, prompt: str, path: RootPath, cycle: float | None, seed: int, guidance) -> list[dict]:
    """The stretches of :func:`_plan_path`, the path's corners not yet rounded (without times: its one
    stretch's ``seconds`` and ``path_m`` are set there, from the rounded length)."""
    from core.synthesis import MAX_SEED

    c0 = float(generator.predicted_cycle([prompt])[0]) if cycle is None else float(cycle)
    v0 = decoded_speed(generator, prompt, c0, seed, guidance)
    if v0 < MIN_SPEED:
        raise PathError(f"{prompt!r} does not travel ({v0:.2f} m/s at its {c0:.2f} s cycle): a path needs "
                        "locomotion, e.g. 'a person walks', 'someone jogs', 'an old man shuffles along'")
    if path.times is None:  # walked at the sample's own speed
        return [{"seconds": None, "cycle_s": c0, "path_m": None, "target_m_s": v0, "decoded_m_s": v0,
                 "seed": None, "last": len(path.points) - 1}]
    seeds = [(seed + 7919 * k) % (MAX_SEED + 1) for k in range(CANDIDATE_SAMPLES)]
    speeds = [v0] + [decoded_speed(generator, prompt, c0, s, guidance) for s in seeds[1:]]
    plan = []
    for first, last, speed in _stretches(path):
        length = float(np.linalg.norm(np.diff(path.points[first:last + 1], axis=0), axis=1).sum())
        k = int(np.argmin([abs(math.log(max(v, 1e-3) / speed)) if v >= MIN_SPEED else math.inf for v in speeds]))
        c, v = _fit_cycle(generator, prompt, c0, speed, seeds[k], guidance, speeds[k])
        seconds = float(path.times[last] - path.times[first])
        plan.append({"seconds": seconds, "cycle_s": c, "path_m": length, "target_m_s": length / seconds,
                     "decoded_m_s": v, "seed": seeds[k], "last": last})
    return plan


def corners(along: "_Along") -> list[tuple[float, float, float]]:
    """``(start, end, turn)`` of each arc of a rounded path: arc lengths (metres) and the signed turn
    (radians, left positive, as :meth:`core.motion.Motion.heading`)."""
    h = along.heading  # (S,) per polyline segment
    bend = np.abs(np.diff(h)) > 1e-4  # vertex v + 1 joins segments v and v + 1
    out, v = [], 0
    while v < len(bend):
        if not bend[v]:
            v += 1
            continue
        w = v
        while w + 1 < len(bend) and bend[w + 1]:
            w += 1
        out.append((float(along.s[v + 1]), float(along.s[w + 1]), float(h[w + 1] - h[v])))
        v = w + 1
    return out


def turning_prompt(generator, prompt: str, side: str) -> str | None:
    """``prompt``'s turning variant for ``side`` ("left"/"right"): ``"<prompt>, turning left"``, where
    the travel head reads it as a turn to that side (:data:`CORNER_TURN`) and ``prompt`` itself as
    straight; None otherwise (a model without the head, a prompt that turns already)."""
    from core.synthesis import SIDELESS_TURN, STRAIGHT_TURN

    variant = f"{prompt.rstrip(' .,;')}, turning {side}"
    rates = generator.predicted_travel([prompt, variant])
    if rates is None:
        return None
    base, turn = np.asarray(rates[0]), np.asarray(rates[1])
    if abs(base[0]) >= STRAIGHT_TURN or base[3] > SIDELESS_TURN:
        return None
    if turn[0] * (1.0 if side == "left" else -1.0) < CORNER_TURN:
        return None
    return variant


def _fit_cycle(generator, prompt: str, c0: float, speed: float, seed: int, guidance,
               v0: float | None = None) -> tuple[float, float]:
    """``(cycle, decoded speed)`` of ``prompt``'s sample ``seed`` nearest ``speed`` m/s, from its
    cycle ``c0`` (where it goes ``v0`` m/s, measured when None) within :data:`CYCLE_RANGE` of it."""
    lo, hi = CYCLE_RANGE[0] * c0, CYCLE_RANGE[1] * c0
    c, v = c0, decoded_speed(generator, prompt, c0, seed, guidance) if v0 is None else v0
    for _ in range(3):  # speed goes about as 1 / cycle (the stride stays): a few steps converge
        if v < 1e-3:
            break
        c = float(np.clip(c * v / speed, lo, hi))
        v = decoded_speed(generator, prompt, c, seed, guidance)
    return c, v


def _corner_pieces(generator, prompt: str, plan: list[dict], bounds: list[float], along: "_Along", seed: int,
                   guidance) -> list[dict]:
    """The pieces a path segment is played as: its stretches, each cut where a corner long enough
    (:data:`MIN_CORNER_SECONDS`) is walked in the prompt's turning variant (:func:`turning_prompt`).
    Each piece: ``prompt``, ``seconds``, ``cycle_s``, ``seed``, ``s0``/``s1`` (arc lengths) and
    ``corner`` (the turning variant walked, or None)."""
    pieces = []
    variants: dict[str, str | None] = {}
    fits: dict[tuple, tuple[float, float]] = {}
    arcs = corners(along)
    for j, p in enumerate(plan):
        s0, s1 = bounds[j], bounds[j + 1]
        speed = (s1 - s0) / p["seconds"]  # m/s along the rounded path
        cut = [s0]
        kinds: list[str | None] = []
        for a, b, turn in arcs:
            a, b = max(a, s0), min(b, s1)
            if (b - a) / speed < MIN_CORNER_SECONDS:
                continue
            side = "left" if turn > 0 else "right"
            if side not in variants:
                variants[side] = turning_prompt(generator, prompt, side)
            variant = variants[side]
            if variant is None:
                continue
            sd = seed if p.get("seed") is None else p["seed"]
            key = (variant, round(speed, 2), sd)
            if key not in fits:
                c_turn = float(generator.predicted_cycle([variant])[0]) * p["cycle_s"] / max(plan[0]["cycle_s"], 1e-6)
                fits[key] = _fit_cycle(generator, variant, c_turn, speed, sd, guidance)
            c, v = fits[key]
            if abs(v / speed - 1.0) > CORNER_SPEED_TOLERANCE:
                continue
            cut += [a, b]
            kinds += [None, (variant, c)]
        cut.append(s1)
        kinds.append(None)
        for k, kind in enumerate(kinds):
            a, b = cut[k], cut[k + 1]
            if b - a <= 1e-6:
                continue
            seconds = p["seconds"] * (b - a) / (s1 - s0)
            if kind is None:
                piece = {"prompt": prompt, "cycle_s": p["cycle_s"], "corner": None}
            else:
                piece = {"prompt": kind[0], "cycle_s": kind[1], "corner": kind[0]}
            piece.update(seconds=seconds, seed=p.get("seed"), s0=a, s1=b)
            if pieces and piece["corner"] is None and pieces[-1]["corner"] is None \
                    and pieces[-1]["prompt"] == prompt and pieces[-1]["cycle_s"] == piece["cycle_s"]:
                pieces[-1]["s1"], pieces[-1]["seconds"] = b, pieces[-1]["seconds"] + seconds
            else:
                pieces.append(piece)
    return pieces


class PathSynthesis:
    """A request whose segments may each follow a path, made like :class:`core.synthesis.Synthesis`:
    :meth:`run` yields ``(done, total)``; :attr:`result` is a ``SynthesisResult`` whose ``motion`` is
    steered onto the paths and cleaned up (``raw_motion``: the decoder's), and :attr:`report` a
    :class:`PathResult` per segment with a path (None for the others).

    A segment with a path lasts as long as its path takes (its own ``seconds`` are not used); the
    segments without one are placed rigidly before and after it, so the chain stays continuous: those
    before lead into the path's start, those after go on from its end.

    Args:
        generator: the models.
        segments: :class:`core.synthesis.Segment` items (repeat mode; no loop where a path is).
        paths: one :class:`RootPath` or None per segment (at least one path).
        options: :class:`core.synthesis.SynthesisOptions`.
        turn_rate_deg_s: how fast the figure turns at a corner (the corners' radius).
        corner_gait: walk each corner long enough in the prompt's turning variant (the turning
            motion the model makes; :func:`turning_prompt`), else the straight gait steered round.
    """

    def __init__(self, generator, segments, paths, options=None, turn_rate_deg_s: float = 45.0,
                 corner_gait: bool = True):
        from core.synthesis import Segment, SynthesisOptions

        segments = [s if isinstance(s, Segment) else Segment(*s) for s in segments]
        paths = [p if p is None or isinstance(p, RootPath) else RootPath(p) for p in paths]
        if len(paths) != len(segments):
            raise PathError(f"one path (or None) per segment: {len(segments)} segments, {len(paths)} paths")
        if all(p is None for p in paths):
            raise PathError("no segment has a path to follow")
        for s, p in zip(segments, paths):
            if p is not None and (s.loop or s.mode != "repeat"):
                raise PathError(f"{s.prompt!r}: a segment that follows a path plays in repeat mode and does not "
                                "loop (it ends where the path does)")
        if not (isinstance(turn_rate_deg_s, (int, float)) and math.isfinite(turn_rate_deg_s) and turn_rate_deg_s > 0):
            raise PathError(f"turn_rate_deg_s must be a number above 0, got {turn_rate_deg_s!r}")
        self.generator, self.segments, self.paths = generator, segments, paths
        self.options = SynthesisOptions() if options is None else options
        self.turn_rate = float(turn_rate_deg_s)
        self.corner_gait = bool(corner_gait)
        self.result = None
        self.report: list[PathResult | None] = []

    def run(self):
        from core.cleanup import CleanupConfig, clean_up
        from core.synthesis import Segment, Synthesis, SynthesisOptions

        gen, options = self.generator, self.options
        seed = int(options.seed)
        total = len(self.segments) + 2
        yield 0, total
        expanded, owner, plans = [], [], []  # Synthesis segments, the request segment each is of, plans
        for i, (seg, path) in enumerate(zip(self.segments, self.paths)):
            if path is None:
                expanded.append(seg)
                owner.append(i)
                plans.append(None)
            else:
                plan, along, bounds = _plan_path(gen, seg.prompt, path, seg.cycle, seed, options.guidance,
                                                 self.turn_rate)
                pieces = (_corner_pieces(gen, seg.prompt, plan, bounds, along, seed, options.guidance)
                          if self.corner_gait else
                          [{"prompt": seg.prompt, "seconds": p["seconds"], "cycle_s": p["cycle_s"], "seed": p["seed"],
                            "s0": bounds[j], "s1": bounds[j + 1], "corner": None} for j, p in enumerate(plan)])
                expanded += [Segment(p["prompt"], p["seconds"], cycle=p["cycle_s"], seed=p["seed"], once=False)
                             for p in pieces]  # a path is walked step after step, never once
                owner += [i] * len(pieces)
                plans.append((plan, along, pieces))
            yield i + 1, total
        steady = SynthesisOptions(fps=options.fps, seed=seed, guidance=options.guidance, blend=options.blend,
                                  switch_pose_weight=options.switch_pose_weight,
                                  continue_pose_weight=options.continue_pose_weight, start_pose=options.start_pose,
                                  cleanup=False, heading=options.heading)
        synthesis = Synthesis(gen, expanded, steady)
        for _ in synthesis.run():
            pass
        result = synthesis.result
        raw = result.motion
        starts = [s["start_frame"] for s in result.segments] + [raw.num_frames]
        ranges = {}  # request segment -> (first frame, stop frame, its expanded indices)
        for k, i in enumerate(owner):
            a, b, ks = ranges.get(i, (starts[k], starts[k + 1], []))
            ranges[i] = (a, starts[k + 1], ks + [k])
        steered, self.report = _steer_chain(raw, self.segments, self.paths, plans, ranges, starts)
        motion = steered
        if options.cleanup:
            # the feet planted; no drift taken out (the path says where the root goes, slow walks included)
            lay = layout_for(raw.skeleton)
            contacts = result.features[:, lay.slices["contacts"]].astype(np.float64)
            motion = clean_up(steered, contacts, CleanupConfig(remove_drift=False),
                              rule=getattr(gen.autoencoder, "contact_rule", None))
        for i, rep in enumerate(self.report):
            if rep is not None:
                a, b, _ = ranges[i]
                d = distance_to_polyline(motion.root_positions[a:b][:, [0, 2]], rep.path.points)
                rep.deviation_m = {"mean": float(d.mean()), "worst": float(d.max())}
                rep.motion, rep.raw_motion, rep.steered = motion.slice(a, b), raw.slice(a, b), steered.slice(a, b)
        from core.synthesis import SynthesisResult

        self.synthesis = synthesis
        self.segment_seconds = [(ranges[i][1] - ranges[i][0]) / raw.fps for i in range(len(self.segments))]
        self.result = SynthesisResult(motion, result.features, result.fps, result.segments, result.pieces, raw, None)
        yield total, total


def follow_path(generator, prompt: str, path: RootPath, options=None, cycle: float | None = None,
                turn_rate_deg_s: float = 45.0, corner_gait: bool = True) -> PathResult:
    """Make ``prompt``'s locomotion follow ``path`` (module docstring; one segment of :class:`PathSynthesis`).

    Args:
        generator: the models (:class:`core.generator.PhaseGenerator`).
        prompt: a locomotion ("a person walks", "an old man shuffles along", "someone runs").
        path: the :class:`RootPath` (or anything :class:`RootPath` takes as points).
        options: :class:`core.synthesis.SynthesisOptions` (frame rate, seed, guidance, clean-up).
        cycle: seconds per period for a path without times (None: the prompt's predicted cycle).
        turn_rate_deg_s: how fast the figure turns at a corner (sets the corners' radius).
        corner_gait: walk the corners in the prompt's turning variant (:class:`PathSynthesis`).
    Raises:
        PathError: a bad path, or a prompt that does not travel.
    """
    from core.synthesis import Segment

    run = PathSynthesis(generator, [Segment(prompt, 1.0, cycle=cycle)], [path], options, turn_rate_deg_s, corner_gait)
    for _ in run.run():
        pass
    report = run.report[0]
    report.synthesis = run
    return report


def _rigid(raw: Motion, anchor: int, xz: np.ndarray, yaw: float, frames: slice, root: np.ndarray,
           heading: np.ndarray) -> None:
    """Put ``frames`` of ``raw`` rigidly so that its root at ``anchor`` lands at ``xz`` facing ``yaw``
    (writes ``root (T, 3)`` and ``heading (T,)``)."""
    raw_yaw = np.unwrap(raw.heading())
    turn = yaw - raw_yaw[anchor]
    c, s = math.cos(turn), math.sin(turn)
    rel = raw.root_positions[frames][:, [0, 2]] - raw.root_positions[anchor, [0, 2]]
    # rotation about +Y by ``turn`` in (x, z): x' = c x + s z, z' = -s x + c z (as rotation_y)
    root[frames, 0] = xz[0] + c * rel[:, 0] + s * rel[:, 1]
    root[frames, 2] = xz[1] - s * rel[:, 0] + c * rel[:, 1]
    heading[frames] = raw_yaw[frames] + turn


def _steer_chain(raw: Motion, segments, paths, plans, ranges, starts):
    """The chain's motion with each path segment on its path and the others placed rigidly around
    them; and a :class:`PathResult` (motion filled in later) per segment with a path."""
    T = raw.num_frames
    root = raw.root_positions.copy()
    heading = np.unwrap(raw.heading())
    placed = np.zeros(T, dtype=bool)
    reports: list[PathResult | None] = [None] * len(segments)
    for i, path in enumerate(paths):
        if path is None:
            continue
        a, b, ks = ranges[i]
        plan, along, pieces = plans[i]
        ends = [pieces[0]["s0"]] + [p["s1"] for p in pieces]
        part = raw.slice(a, b)
        local = [starts[k] - a for k in ks] + [b - a]
        xz, yaw = _steer(part, along, ends, local, [p["cycle_s"] for p in pieces])
        root[a:b, 0], root[a:b, 2], heading[a:b] = xz[:, 0], xz[:, 1], yaw
        placed[a:b] = True
        walked = [{"prompt": p["prompt"], "seconds": p["seconds"], "path_m": p["s1"] - p["s0"], "corner": bool(p["corner"])}
                  for p in pieces]
        reports[i] = PathResult(None, None, None, path, along.points, [{k: v for k, v in p.items() if k != "last"}
                                                                       for p in plan], pieces=walked)
    # the segments without a path: after a placed stretch they go on from its end, before the first
    # one they lead into its start
    f = 0
    while f < T:
        if placed[f]:
            f += 1
            continue
        g = f
        while g < T and not placed[g]:
            g += 1
        if f > 0:  # go on from the frame before
            _rigid(raw, f - 1, root[f - 1, [0, 2]], heading[f - 1], slice(f - 1, g), root, heading)
        elif g < T:  # lead into the frame after
            _rigid(raw, g, root[g, [0, 2]], heading[g], slice(f, g + 1), root, heading)
        f = g
    rotations = raw.rotations.copy()
    rotations[:, 0] = rotation_y(heading - np.unwrap(raw.heading())) @ rotations[:, 0]
    return Motion(raw.skeleton, rotations, root, raw.fps), reports


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Moving average of ``x (T,)`` over ``window`` frames, edges held."""
    if window <= 1 or len(x) < 2:
        return x.copy()
    pad = np.concatenate([np.full(window, x[0]), x, np.full(window, x[-1])])
    c = np.cumsum(np.concatenate([[0.0], pad]))
    half = window // 2
    idx = np.arange(len(x)) + window
    return (c[idx + window - half] - c[idx - half]) / window


def _steer(motion: Motion, along: _Along, ends: list[float], starts: list[int],
           cycles: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Root ground positions ``(T, 2)`` and headings ``(T,)`` of ``motion`` put on the path: each
    stretch's decoded root travel (frames ``starts[j]..starts[j + 1]``) mapped onto arc lengths
    ``ends[j]..ends[j + 1]``, facing along the tangent plus the body's sway about its own line."""
    T, fps = motion.num_frames, motion.fps
    xz = motion.root_positions[:, [0, 2]]
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(xz, axis=0), axis=1)])
    travelled = np.cumsum(step)  # (T,) metres the decoded root has gone
    s = np.zeros(T)
    for j in range(len(cycles)):
        a, b = starts[j], starts[j + 1]
        d0 = travelled[a - 1] if a > 0 else 0.0
        d1 = travelled[b - 1]
        scale = (ends[j + 1] - ends[j]) / max(d1 - d0, 1e-9)
        s[a:b] = ends[j] + (travelled[a:b] - d0) * scale
    yaw = np.unwrap(motion.heading())
    window = max(1, int(round(np.median(cycles) * fps)))
    sway = yaw - _smooth(yaw, window)  # the body's turn about its line of travel, in each period
    pos, tangent = along.at(s)
    return pos, tangent + sway
