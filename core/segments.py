"""Primary-segment detection (paper Eq. 1, suppl. A).

For a clip with per-frame features ``d_i`` the primary movement runs from
``t_s`` to ``t_e`` chosen by

    argmin  l1 * |d_ts - d_te| / s  -  l2 * (t_e - t_s) / T  -  l3 * |d_te - d_T| / s
                                                             [-  l4 * |d_ts - d_1| / s]

where ``s`` is the clip's median frame distance (so the lambdas do not
depend on the units of ``d``).  The first term asks for a loop (start and end
poses alike), the second for a long segment, the third keeps the end away
from the closing pose.  The top-W pairs, kept apart from one another, give
the periodicity-based augmentation of the diffusion training.

``l4`` is ours, not the paper's: the lead-in mirror of the third term.
Without it a clip that starts and ends in the same still pose (a bow, a
wave from rest) scores best as one whole "loop" from rest to rest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from core.errors import MotionError
from core.features import FeatureLayout


@dataclass(frozen=True)
class SegmentConfig:
    """Knobs of Eq. 1 (the paper's lambda_1..3 and W).

    Attributes:
        lambda1: weight of the start/end pose distance.
        lambda2: weight of the segment length (fraction of the clip).
        lambda3: weight of the end pose's distance from the last frame.
        lambda4: weight of the start pose's distance from the first frame (ours).
        top_w: how many (t_s, t_e) pairs to keep per clip.
        min_seconds: shortest segment considered.
        separation_seconds: two kept pairs differ by at least this in t_s or t_e.
        velocity_weight: seconds; joint velocities (m/s) enter ``d_i`` times this.
    """

    lambda1: float = 1.0
    lambda2: float = 1.0
    lambda3: float = 0.5
    lambda4: float = 0.5
    top_w: int = 5
    min_seconds: float = 0.6
    separation_seconds: float = 0.3
    velocity_weight: float = 0.1


def pose_descriptors(features: np.ndarray, layout: FeatureLayout, fps: float,
                     config: SegmentConfig = SegmentConfig()) -> np.ndarray:
    """``d_i`` from the pose representation: root-relative joint positions (m),
    joint velocities (m/s times ``velocity_weight``) and root height.

    Args:
        features: ``(T, D)``.
    Returns:
        ``(T, 3(J-1) + 3J + 1)``.
    """
    s = layout.slices
    return np.concatenate([
        features[:, s["positions"]],
        features[:, s["velocities"]] * fps * config.velocity_weight,
        features[:, s["root_height"]],
    ], axis=1).astype(np.float64)


def distance_matrix(d: np.ndarray) -> np.ndarray:
    """``(T, T)`` Euclidean distances between the rows of ``d`` ``(T, F)``."""
    sq = (d * d).sum(1)
    return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2 * d @ d.T, 0.0))


def primary_segments(d: np.ndarray, fps: float,
                     config: SegmentConfig = SegmentConfig()) -> list[tuple[int, int, float]]:
    """Top-W ``(t_s, t_e, cost)`` by Eq. 1, best first; frame indices, ``t_e`` inclusive.

    Args:
        d: ``(T, F)`` per-frame descriptors.
    A clip too short for ``min_seconds`` gives its whole length as one pair.
    """
    T = d.shape[0]
    if T == 0:
        raise MotionError("cannot find segments in an empty clip")
    min_len = max(2, int(round(config.min_seconds * fps)))
    if T <= min_len:
        return [(0, T - 1, 0.0)]
    D = distance_matrix(d)
    scale = float(np.median(D[np.triu_indices(T, 1)])) or 1.0
    ts, te = np.triu_indices(T, min_len)
    cost = (config.lambda1 * D[ts, te] / scale
            - config.lambda2 * (te - ts) / (T - 1)
            - config.lambda3 * D[te, T - 1] / scale
            - config.lambda4 * D[ts, 0] / scale)
    order = np.argsort(cost, kind="stable")
    sep = max(1, int(round(config.separation_seconds * fps)))
    chosen: list[tuple[int, int, float]] = []
    for k in order:
        a, b = int(ts[k]), int(te[k])
        if all(abs(a - ca) >= sep or abs(b - cb) >= sep for ca, cb, _ in chosen):
            chosen.append((a, b, float(cost[k])))
            if len(chosen) == config.top_w:
                break
    return chosen


# --- actions done once ------------------------------------------------------------------
#: A clip is of an action done once (a raise of the hand, a bow, a pick-up, a stand-up) where its
#: best Eq. 1 segment spans under this share of it: nothing in it repeats, and the "period" Eq. 1
#: finds is a piece of the action (a raise's 0.8 s of 2.5 s, a bow's 0.6 s of 4.6 s), which played
#: over and over becomes another action (a wave, a bob).  Walks, runs and waves span 0.65-0.85.
ONE_OFF_SHARE = 0.4
#: ... and the clip is at most this long (seconds): a long clip of many things (a 50 s take of
#: gestures, a 38 s idle) is no single action, and its whole length is too long for one period.
ONE_OFF_SECONDS = 8.0


def one_off_clip(clip, fps: float) -> bool:
    """Whether ``clip`` (a :class:`core.data.dataset.Clip`) is, by itself, one action done once."""
    T = len(clip.features)
    if not clip.segments or T < 2 or T / fps > ONE_OFF_SECONDS:
        return False
    a, b = clip.segments[0]
    return (b - a) / (T - 1) < ONE_OFF_SHARE


def one_off_contents(clips, fps: float) -> tuple[str, ...]:
    """The contents (sorted) most of whose clips are one action done once (:func:`one_off_clip`):
    the label is a content's, so that every clip of a content is played the same way."""
    votes: dict[str, list[bool]] = {}
    for c in clips:
        votes.setdefault(c.content, []).append(one_off_clip(c, fps))
    return tuple(sorted(k for k, v in votes.items() if 2 * sum(v) > len(v)))


def trained_one_off(model) -> tuple[str, ...]:
    """The contents a loaded autoencoder or diffusion was trained on as done once (its checkpoint's
    ``one_off_contents``; empty for one trained without ``one_off`` or built in memory)."""
    from core.checkpoint import training_record

    return tuple(training_record(model).get("one_off_contents") or ())


def whole_clip(clip):
    """``clip`` with its whole length as its one segment (from its first frame to its last)."""
    return dataclasses.replace(clip, segments=((0, len(clip.features) - 1),))


def played_once(clips, contents) -> list:
    """``clips`` with each clip of ``contents`` made a :func:`whole_clip`: the action is encoded as one
    period, from its first frame to its last, to be played once (the paper's lowest frequency, one
    cycle a period, is what lets a period hold a motion that does not repeat)."""
    once = set(contents)
    return [whole_clip(c) if c.content in once and len(c.features) > 1 else c for c in clips]
