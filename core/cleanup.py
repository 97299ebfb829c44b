"""Contact-aware clean-up of generated motion: planted feet on a floor, and no slow drift in place.

Generated feet float above where real feet rest, slide while they should stand, and a figure that
stands in place drifts and turns slowly.  :func:`clean_up` takes a :class:`~core.motion.Motion`
and per-frame foot contacts (the decoder's labels, or found from the motion by
:func:`detect_contacts`) and gives back the same motion with

* **a floor**: the root is moved up or down, smoothly over time, so the planted joints sit at
  their resting height above ``floor_height`` (no floating, no penetration);
* **no drift in place**: where both feet are planted, the slow part (a low-pass) of the root's
  horizontal velocity and of its turn rate is taken out; a walk, whose feet take turns, keeps
  all of its travel;
* **planted feet**: every contact interval of every foot holds the foot at one world position
  (the mean of the interval, its height put on the floor), with the foot's world rotation held
  at its mean while heel and toe are both down; the leg is solved by an analytic two-bone IK
  (hip, knee, ankle: law of cosines, the knee kept in the plane of the original knee, pushed
  forward along the thigh's pole where the leg is straight), and the correction fades in and out
  over ``blend_seconds`` around each interval by a cubic Hermite fade that lands and lifts the
  foot at rest (frames outside keep their local rotations exactly).  Heel-first and toe-last
  frames pivot about the planted joint: while only the toe is down, the toe stays where the flat
  foot put it and the heel rises;
* **reach**: where a plant lies beyond a leg's reach the root is lowered a little, smoothly (at
  most ``max_drop``); past that the foot slides with the body rather than tearing the leg, and
  the IK straightens the leg softly (no snap).

The same code serves every rig whose contact joints :func:`core.features.contact_joints` finds
(a foot per side, its parent the knee, the knee's parent the hip; a toe that is the foot's child).

**Loops.**  With ``loop=True`` the motion is one period: time is a circle.  Contacts that run
over the end continue at the start, fades wrap round, the low-passes are circular, and world
positions on the far side of the seam are carried over by the loop's own rigid motion (the turn
and travel of one period).  The cleaned loop is a loop again: cleaning two periods gives the
cleaned period twice.
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

from core.contacts import ContactRule
from core.errors import ConfigError, MotionError
from core.features import contact_joints
from core.motion import Motion
from core.loops import GroundTurn as _Turn
from core.loops import ground_turn as _loop_turn
from core.loops import seam_root as _seam_turn
from core.rotations import axis_angle_to_matrix, heading_of, nearest_rotations, rotation_between, rotation_y, wrap_angle
from core.skeleton import FORWARD, Skeleton, joint_side


@dataclass(frozen=True)
class CleanupConfig:
    """How :func:`clean_up` treats contacts, the floor and drift.

    Attributes:
        blend_seconds: the IK fades in over this long before a contact and out after it (cut
            short where the gap to the next contact is shorter).
        contact_threshold: a soft contact label above this counts as planted.
        min_contact_seconds: planted runs shorter than this are dropped (a flicker, not a step).
        max_gap_seconds: breaks in a contact no longer than this are filled.
        trim_seconds: each contact run is shortened by this at both ends before it is planted.  The
            labels (the dataset's rule, and :func:`detect_contacts`) are looser than where a real
            foot stands still (:mod:`core.contacts`): on the corpus's real test clips, labelled
            spans cover 51-52% of a walk's frames per foot and 18% of a run's, the calibrated rule
            43-45% and 4%; trimmed by 0.05 s (a frame at 20 fps) they cover 41-42% and 6%.
        contact_speed: :func:`detect_contacts`: a planted joint moves slower than this, m/s
            (the dataset's rule, :class:`core.features.FeatureConfig`).
        contact_height: :func:`detect_contacts`: and sits at most this far above its resting
            height over the clip's floor, m.
        floor_height: world Y of the ground, m; None leaves heights as they are (feet are planted
            at the mean height of each contact, the root is not moved up or down).
        toe_height: height of a planted toe joint above the ground, m.  0.057 is the most common
            per-clip median toe height on the corpus's flat-foot frames (heel and toe both slower
            than 0.15 m/s; train split, 2,423 clips, both feet): the medians spread from 0.05 to
            0.17 m because some takes stand higher.  STACK_FACTS' 0.042 m is one clip's.
        foot_pitch_deg: slope of the ankle-to-toe line of a flat foot, degrees: the ankle rests
            ``|toe offset| * sin(pitch)`` above the toe (39.6 gives 0.0749 m on the shipped rig,
            the median ankle-minus-toe height on the same frames, nearly the same in every clip).
        ankle_height: resting height of the ankle joint above the ground, m; None: from the
            toe height and ``foot_pitch_deg`` (0.132 m on the shipped rig; ``toe_height + 0.075``
            on a rig with no toe joint).
        floor_seconds: the root's vertical shift is a Gaussian-weighted mean (this sigma) of
            the planted joints' height errors, so it changes slowly.
        reach: a planted leg is stretched to at most this fraction of its length (0.998 leaves the
            knee bent about 5 degrees); where a plant is farther, the root is lowered.
        max_drop: the most the root is lowered for the reach, m (beyond, the IK stretches the leg
            straight and the foot stops short).
        reach_seconds: the lowering is spread over this long either side of where it is needed.
        remove_drift: take out the slow root travel and turn where both feet are planted.
        drift_seconds: sigma of the low-pass that finds the drift (slower than weight shifts:
            a 5 s sway loses 4% of its amplitude at 2 s).
        standing_seconds: sigma over which "both feet planted" is averaged.
        standing_low, standing_high: that average maps to the in-place weight 0 at or below
            ``standing_low`` and 1 at or above ``standing_high`` (a walk's double support is
            10-30% of its frames; standing is 100%).
    """

    blend_seconds: float = 0.2
    contact_threshold: float = 0.5
    min_contact_seconds: float = 0.05
    max_gap_seconds: float = 0.1
    trim_seconds: float = 0.05
    contact_speed: float = 0.5
    contact_height: float = 0.06
    floor_height: float | None = 0.0
    toe_height: float = 0.057
    foot_pitch_deg: float = 39.6
    ankle_height: float | None = None
    floor_seconds: float = 1.0
    reach: float = 0.998
    max_drop: float = 0.05
    reach_seconds: float = 0.1
    remove_drift: bool = True
    drift_seconds: float = 2.0
    standing_seconds: float = 0.5
    standing_low: float = 0.5
    standing_high: float = 0.9

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "remove_drift":
                if not isinstance(value, bool):
                    raise ConfigError(f"remove_drift must be True or False, got {value!r}")
                continue
            if value is None and f.name in ("floor_height", "ankle_height"):
                continue
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ConfigError(f"clean-up setting {f.name} must be a finite number, got {value!r}")
            if f.name not in ("floor_height",) and value < 0:
                raise ConfigError(f"clean-up setting {f.name} must be 0 or more, got {value}")
        if not self.standing_low < self.standing_high:
            raise ConfigError(f"standing_low ({self.standing_low}) must be below standing_high ({self.standing_high})")


# --- small numerics --------------------------------------------------------------------------

def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_wrap = wrap_angle
_yaw = heading_of  # (T,) heading of root rotations (T, 3, 3)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _log(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` -> rotation vectors ``(N, 3)``."""
    from scipy.spatial.transform import Rotation

    if len(R) == 0:
        return np.zeros((0, 3))
    return Rotation.from_matrix(R).as_rotvec()


def _log_at(idx: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(N, 3)`` of ``A[idx] @ B[idx]^T``, computed once per distinct index."""
    uniq, inverse = np.unique(idx, return_inverse=True)
    return _log(A[uniq] @ np.swapaxes(B[uniq], -1, -2))[inverse]


def _gaussian(sigma: float) -> np.ndarray:
    half = max(1, int(math.ceil(4 * sigma)))
    x = np.arange(-half, half + 1)
    return np.exp(-0.5 * (x / sigma) ** 2)


def _blur(x: np.ndarray, sigma: float, circular: bool) -> np.ndarray:
    """``x (T, ...)`` convolved along time with a Gaussian of ``sigma`` frames (unnormalised: divide
    by the blur of the weights).  ``circular``: on the circle of ``T`` frames; else zeros outside."""
    T = x.shape[0]
    if sigma <= 0 or T == 1:
        return x.copy()
    k = _gaussian(sigma)
    half = len(k) // 2
    flat = x.reshape(T, -1)
    if circular:
        kp = np.zeros(T)
        np.add.at(kp, np.arange(-half, half + 1) % T, k)  # the kernel wrapped onto the circle
        out = np.fft.irfft(np.fft.rfft(flat, axis=0) * np.fft.rfft(kp)[:, None], n=T, axis=0)
    else:
        n = 1 << int(math.ceil(math.log2(T + len(k) - 1)))
        out = np.fft.irfft(np.fft.rfft(flat, n, axis=0) * np.fft.rfft(k, n)[:, None], n, axis=0)[half: half + T]
    return out.reshape(x.shape)


def _weighted_mean(values: np.ndarray, weights: np.ndarray, sigma: float,
                   circular: bool) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-weighted local mean of ``values (T, ...)`` with ``weights (T,)``: ``(mean, has)``;
    ``has (T,)`` is False where no weight is near (the mean is 0 there)."""
    expand = (-1,) + (1,) * (values.ndim - 1)
    den = _blur(weights, sigma, circular)
    num = _blur(values * weights.reshape(expand), sigma, circular)
    has = den > 1e-9
    mean = np.where(has.reshape(expand), num / np.where(has, den, 1.0).reshape(expand), 0.0)
    return mean, has


# --- runs of frames ----------------------------------------------------------------------------

def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, stops)`` of the True runs of ``mask (T,)``, on a line."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _run_bounds(mask: np.ndarray, circular: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, lengths)`` of the True runs; on the circle a run may go on past the end."""
    T = len(mask)
    if circular and mask.all():
        return np.array([0]), np.array([T])
    r = 0
    if circular and mask.any():
        r = int(np.flatnonzero(mask != np.roll(mask, 1))[0])  # start the circle at a change
    s, e = _runs(np.roll(mask, -r))
    return (s + r) % T, e - s


def _set_runs(mask: np.ndarray, starts: np.ndarray, lengths: np.ndarray, value: bool) -> None:
    if len(starts) == 0:
        return
    offsets = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    mask[(np.repeat(starts, lengths) + offsets) % len(mask)] = value


def clean_flags(mask: np.ndarray, min_len: int, max_gap: int, circular: bool = False, trim: int = 0) -> np.ndarray:
    """``mask (T,)`` with gaps of at most ``max_gap`` frames filled, then ``trim`` frames taken off
    both ends of every run, then runs shorter than ``min_len`` dropped.  On a line a gap that
    touches either end is not a gap, and a run is not trimmed where it touches an end (the contact
    goes on past the clip)."""
    m = np.array(mask, dtype=bool)
    T = len(m)
    if max_gap > 0 and m.any() and not m.all():
        s, n = _run_bounds(~m, circular)
        ok = n <= max_gap
        if not circular:
            ok &= (s > 0) & (s + n < T)
        _set_runs(m, s[ok], n[ok], True)
    if trim > 0 and m.any() and not m.all():
        s, n = _run_bounds(m, circular)
        k = np.minimum(trim, n)
        head = np.ones(len(s), bool) if circular else s > 0
        tail = np.ones(len(s), bool) if circular else s + n < T
        _set_runs(m, s[head], k[head], False)
        _set_runs(m, (s + n - k)[tail], k[tail], False)
    if min_len > 1 and m.any() and not (circular and m.all()):
        s, n = _run_bounds(m, circular)
        short = n < min_len
        _set_runs(m, s[short], n[short], False)
    return m


def _nearest(mask: np.ndarray, circular: bool):
    """For every frame, the nearest True frame at or before it and at or after it.

    Returns ``(prev, dist_prev, wrapped_prev, next, dist_next, wrapped_next)``, each ``(T,)``;
    a distance is ``inf`` where there is none (on a line), and ``wrapped`` says the frame was
    found round the circle (in the period before or after).
    """
    T = len(mask)
    idx = np.arange(T)
    prev = np.maximum.accumulate(np.where(mask, idx, -1))
    nxt = np.minimum.accumulate(np.where(mask, idx, T)[::-1])[::-1]
    wp, wn = prev < 0, nxt >= T
    dp = (idx - prev).astype(np.float64)
    dn = (nxt - idx).astype(np.float64)
    if circular and mask.any():
        true = np.flatnonzero(mask)
        prev = np.where(wp, true[-1], prev)
        nxt = np.where(wn, true[0], nxt)
        dp = np.where(wp, idx + T - prev, dp)
        dn = np.where(wn, nxt + T - idx, dn)
    else:
        dp[wp], dn[wn] = np.inf, np.inf
        prev, nxt = np.clip(prev, 0, T - 1), np.clip(nxt, 0, T - 1)
        wp, wn = np.zeros(T, bool), np.zeros(T, bool)
    return prev, dp, wp, nxt, dn, wn


def _hermite(dist: np.ndarray, frames) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite fade over ``frames + 1`` steps: ``(h00, h10 * (frames + 1))`` at ``dist`` frames
    from where a correction holds fully.  ``h00`` falls from 1 to 0 with zero slope at both ends;
    ``offset * h00 - velocity * h10 (frames + 1)`` starts at ``offset`` with slope ``-velocity`` and
    ends at 0 with slope 0."""
    span = np.asarray(frames, np.float64) + 1.0
    s = np.clip(dist / span, 0.0, 1.0)
    return 1.0 - _smoothstep(s), (s ** 3 - 2 * s ** 2 + s) * span


def _fades(mask: np.ndarray, frames: int, loop: bool):
    """Hermite fades out of and into the True runs of ``mask`` over ``frames`` frames, each cut to the
    gap it lies in (a fade ends where the next run begins, so the two ends of a gap never overlap).

    Returns ``(prev, wrapped_prev, h_prev, v_prev, next, wrapped_next, h_next, v_next, faded)``:
    per frame the nearest run frame before and after it (see :func:`_nearest`) and the
    :func:`_hermite` weights of their corrections; ``faded`` marks the frames outside runs that
    some fade reaches.
    """
    p, dp, wp, n, dn, wn = _nearest(mask, loop)
    span = np.maximum(np.minimum(frames, dp + dn - 1.0), 0.0)  # the gap's length where it has runs on both sides
    h1, v1 = _hermite(dp, span)
    h2, v2 = _hermite(dn, span)
    faded = ~mask & (h1 + h2 > 0)
    return p, wp, h1, v1, n, wn, h2, v2, faded


# --- legs -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Leg:
    """One leg's joints and contact columns (the order of :func:`core.features.contact_joints`)."""

    hip: int
    knee: int
    foot: int
    toe: int | None
    foot_column: int
    toe_column: int | None


def legs(skeleton: Skeleton) -> list[Leg]:
    """The legs of ``skeleton``: each contact foot, its parent (the knee) and the knee's (the hip)."""
    return list(_rig(skeleton.names, skeleton.parents)[1])


@functools.lru_cache(maxsize=16)
def _rig(names: tuple[str, ...], parents: tuple[int, ...]) -> tuple[tuple[int, ...], tuple[Leg, ...]]:
    """``(contact joints, legs)`` of a joint hierarchy (names are read once per rig, not per call)."""
    skeleton = Skeleton(names, parents, np.zeros((len(names), 3)))
    cj = contact_joints(skeleton)
    out = []
    for side in (1, -1):
        foot = toe = None
        for col, j in enumerate(cj):
            if joint_side(skeleton.names[j]) != side:
                continue
            if "toe" in skeleton.names[j].lower():
                toe = (col, j)
            elif foot is None:
                foot = (col, j)
        if foot is None:
            continue
        knee = skeleton.parents[foot[1]]
        hip = skeleton.parents[knee] if knee > 0 else -1
        if knee <= 0 or hip <= 0:
            continue
        if toe is not None and skeleton.parents[toe[1]] != foot[1]:
            toe = None
        out.append(Leg(hip, knee, foot[1], None if toe is None else toe[1], foot[0],
                       None if toe is None else toe[0]))
    return cj, tuple(out)


def _clearances(skeleton: Skeleton, leg: Leg, config: CleanupConfig,
                rule: ContactRule | None = None) -> tuple[float, float]:
    """``(ankle, toe)`` resting heights above the ground, m: the rig's calibrated ``rule``, else
    the config's."""
    if rule is not None:
        rest = _rule_rest(rule, skeleton)
        return rest[leg.foot_column], rest[leg.toe_column] if leg.toe_column is not None else config.toe_height
    if config.ankle_height is not None:
        return float(config.ankle_height), float(config.toe_height)
    if leg.toe is None:
        return config.toe_height + 0.075, float(config.toe_height)
    drop = np.linalg.norm(skeleton.offsets[leg.toe]) * math.sin(math.radians(config.foot_pitch_deg))
    return float(config.toe_height + drop), float(config.toe_height)


def _rule_rest(rule: ContactRule, skeleton: Skeleton) -> tuple[float, ...]:
    cj = _rig(skeleton.names, skeleton.parents)[0]
    if len(rule.rest) != len(cj):
        raise ConfigError(f"the contact rule has {len(rule.rest)} resting heights; this rig has {len(cj)} "
                          f"contact joints ({', '.join(skeleton.names[j] for j in cj)})")
    return rule.rest


def _joint_clearances(skeleton: Skeleton, config: CleanupConfig, rule: ContactRule | None = None) -> np.ndarray:
    """``(C,)`` resting height of each contact joint above the ground."""
    if rule is not None:
        return np.asarray(_rule_rest(rule, skeleton), np.float64)
    cj, leg_list = _rig(skeleton.names, skeleton.parents)
    out = np.full(len(cj), float(config.toe_height))
    for col, j in enumerate(cj):  # a foot whose leg was not recognised
        if "toe" not in skeleton.names[j].lower():
            out[col] = config.toe_height + 0.075
    for leg in leg_list:
        ankle, toe = _clearances(skeleton, leg, config)
        out[leg.foot_column] = ankle
        if leg.toe_column is not None:
            out[leg.toe_column] = toe
    return out


# --- contacts ---------------------------------------------------------------------------------

def _detect(p: np.ndarray, fps: float, skeleton: Skeleton, config: CleanupConfig,
            turn: _Turn | None, rule: ContactRule | None = None) -> np.ndarray:
    """Contacts ``(T, C)`` from contact-joint positions ``p (T, C, 3)`` (see :func:`detect_contacts`)."""
    T = p.shape[0]
    if p.shape[1] == 0:
        return np.zeros((T, 0))
    if T > 1:
        nxt = turn.apply(p[0]) if turn is not None else None
        ahead = np.concatenate([p[1:], nxt[None]], 0) if nxt is not None else None
        if ahead is None:
            d = np.diff(p, axis=0)
            d = np.concatenate([d, d[-1:]], 0)
        else:
            d = ahead - p
        speed = np.linalg.norm(d, axis=-1) * fps  # (T, C)
    else:
        speed = np.zeros(p.shape[:2])
    rel = p[..., 1] - _joint_clearances(skeleton, config, rule)[None]  # (T, C) height over the resting height
    # One floor for the whole clip (both feet, heel and toe), robust to a few low frames; the
    # "inverted_cdf" percentile of two periods of a loop is that of one.
    floor = float(np.percentile(rel.min(axis=1), 5, method="inverted_cdf"))
    return ((speed < config.contact_speed) & (rel < floor + config.contact_height)).astype(np.float64)


def detect_contacts(motion: Motion, config: CleanupConfig = CleanupConfig(), loop: bool = False,
                    next_root=None, rule: ContactRule | None = None) -> np.ndarray:
    """Foot contacts found from the motion: ``(T, C)`` 0/1 in :func:`core.features.contact_joints` order.

    A joint is planted where it moves slower than ``contact_speed`` and sits less than
    ``contact_height`` above its resting height (the rig's calibrated ``rule``, else ``toe_height``
    and ``ankle_height``) over the clip's floor.  The floor is one height for the whole clip, the 5th percentile over frames of the
    lowest contact joint (relative to its resting height) -- not each joint's own minimum, so a
    foot held up all clip long is not planted at its own lowest point.
    """
    turn = None
    if loop:
        pos, rot = _seam_turn(motion, next_root)
        turn = _loop_turn(motion.root_positions[0], motion.rotations[0, 0], pos, rot)
    cj = list(_rig(motion.skeleton.names, motion.skeleton.parents)[0])
    return _detect(motion.positions()[:, cj], motion.fps, motion.skeleton, config, turn, rule)


# --- root: drift and floor ------------------------------------------------------------------

def _standing(stances: list[np.ndarray], fps: float, config: CleanupConfig, loop: bool) -> np.ndarray:
    """``(T,)`` in-place weight: 1 where both feet have been planted nearly all the time lately."""
    both = np.logical_and.reduce(stances).astype(np.float64)
    mean, _ = _weighted_mean(both, np.ones(len(both)), config.standing_seconds * fps, loop)
    return _smoothstep((mean - config.standing_low) / (config.standing_high - config.standing_low))


def _floor_shift(heights: np.ndarray, flags: np.ndarray, clear: np.ndarray, fps: float,
                 config: CleanupConfig, loop: bool) -> np.ndarray:
    """``(T,)`` how far to lower the root so planted joints rest on the floor (a slow-changing mean)."""
    T = len(heights)
    rel = np.where(flags, heights - clear[None] - config.floor_height, np.inf)  # (T, C)
    err = rel.min(axis=1)  # the lowest planted joint touches the floor
    w = np.isfinite(err).astype(np.float64)
    if not w.any():
        return np.zeros(T)
    mean, has = _weighted_mean(np.where(w > 0, err, 0.0), w, config.floor_seconds * fps, loop)
    if not has.all():  # far from every contact: the nearest contacts' shift
        idx = np.flatnonzero(has)
        mean = np.interp(np.arange(T), idx, mean[idx], period=T if loop else None)
    return mean


# --- one leg's targets ----------------------------------------------------------------------

def _plant(a, R, f, g, o, c_a, c_t, floor, B, loop, turn):
    """Where one leg's ankle is held while the foot is planted, and the foot's rotation.

    Args:
        a: ``(T, 3)`` ankle positions; R: ``(T, 3, 3)`` foot world rotations; f, g: ``(T,)`` heel
        (ankle) and toe planted; o: ``(3,)`` toe offset in the foot's frame (zeros: no toe);
        c_a, c_t: resting heights; floor: ground height or None; B: fade frames; loop, turn: a
        loop and its rigid motion per period.
    Returns:
        ``(target (T, 3), rotation (T, 3, 3), turned (T,))``: the ankle's target on planted frames
        (``a`` elsewhere), the foot's world rotation (held while flat, faded around), and where
        that rotation changed.
    """
    T = len(a)
    stance = f | g
    if loop and stance.all():
        return _full_circle_targets(a, R, f, g, o, c_a, c_t, floor, turn)
    r = int(np.argmin(stance)) if loop and stance[0] and stance[-1] else 0
    order = (np.arange(T) + r) % T
    later = np.arange(T) >= T - r  # frames of the next period on the rolled line
    a, R, f, g, stance = a[order], R[order], f[order], g[order], stance[order]
    if r:
        a[later] = turn.apply(a[later])
        R[later] = turn.rotation @ R[later]
    idx = np.arange(T)
    R_after, R_before = _neighbours(R, loop, turn, rotation=True)
    lab = np.cumsum(stance & ~np.concatenate([[False], stance[:-1]])) - 1
    lab[~stance] = -1
    S = int(lab.max()) + 1
    turn_rot = turn.rotation if loop else np.eye(3)

    # Foot rotation: held at the stance's mean while heel and toe are both down, faded around.
    flat = f & g
    Rt = R.copy()
    rot_changed = flat.copy()
    if flat.any():
        M = np.zeros((S, 3, 3))
        np.add.at(M, lab[flat], R[flat])
        has = np.bincount(lab[flat], minlength=S) > 0
        hold = np.tile(np.eye(3), (S, 1, 1))
        hold[has] = nearest_rotations(M[has])
        Rt[flat] = hold[lab[flat]]
        # Turn away from the held rotation over B frames, leaving it at rest (a Hermite fade of
        # the offset that starts by undoing the foot's own turn).
        p, wp, h1, v1, n, wn, h2, v2, sel = _fades(flat, B, loop)
        if sel.any():
            q = np.flatnonzero(sel)
            pq, nq = p[q], n[q]
            # Rotation vectors at the flat frames that bound a fade: the held offset, and the foot's
            # own turn into the fade (logs only where needed: they are the costly part).
            offset_p = _log_at(pq, Rt, R)
            offset_n = _log_at(nq, Rt, R)
            spin_out = _log_at(pq, R_after, R)
            spin_in = _log_at(nq, R_before, R)
            r1 = h1[q, None] * offset_p - v1[q, None] * spin_out
            r2 = h2[q, None] * offset_n - v2[q, None] * spin_in
            r1 = np.where(wp[q, None], r1 @ turn_rot, r1)  # turn_rot.T @ r: into this period
            r2 = np.where(wn[q, None], r2 @ turn_rot.T, r2)
            Rt[q] = axis_angle_to_matrix(r1) @ axis_angle_to_matrix(r2) @ R[q]
            rot_changed |= sel
    toe_vec = Rt @ o  # (T, 3) ankle to toe

    # Ankle: one position per stance while the heel is down; the toe's pivot while only it is.
    Ta = a.copy()
    if S:
        cnt = np.bincount(lab[f], minlength=S)
        A = np.stack([np.bincount(lab[f], a[f, k], minlength=S) for k in range(3)], -1) / np.maximum(cnt, 1)[:, None]
        if floor is not None:
            need = np.full(S, -np.inf)
            np.maximum.at(need, lab[f], c_t - toe_vec[f, 1])
            A[:, 1] = floor + np.maximum(c_a, need)
        Ta[f] = A[lab[f]]
        only = g & ~f
        if only.any():
            pf = np.maximum.accumulate(np.where(f, idx, -1))
            nf = np.minimum.accumulate(np.where(f, idx, T)[::-1])[::-1]
            same_p = (pf >= 0) & (lab[np.clip(pf, 0, T - 1)] == lab)
            same_n = (nf < T) & (lab[np.clip(nf, 0, T - 1)] == lab)
            b = np.where(same_p, pf, np.where(same_n, nf, -1))
            C = np.zeros((T, 3))
            derived = only & (b >= 0)
            C[derived] = A[lab[derived]] + toe_vec[b[derived]]
            alone = only & (b < 0)  # stances with the toe alone down
            if alone.any():
                toe = a + R @ o
                tc = np.bincount(lab[alone], minlength=S)
                Cs = np.stack([np.bincount(lab[alone], toe[alone, k], minlength=S) for k in range(3)], -1)
                Cs /= np.maximum(tc, 1)[:, None]
                if floor is not None:
                    need = np.full(S, -np.inf)
                    np.maximum.at(need, lab[alone], c_a + toe_vec[alone, 1])
                    Cs[:, 1] = floor + np.maximum(c_t, need)
                C[alone] = Cs[lab[alone]]
            Ta[only] = C[only] - toe_vec[only]
    if r:  # back to this period's frames
        Ta[later] = turn.apply(Ta[later], -1.0)
        Rt[later] = turn.rotation.T @ Rt[later]
    out_a, out_R, out_c = np.empty_like(Ta), np.empty_like(Rt), np.empty_like(rot_changed)
    out_a[order], out_R[order], out_c[order] = Ta, Rt, rot_changed
    return out_a, out_R, out_c


def _full_circle_targets(a, R, f, g, o, c_a, c_t, floor, turn):
    """A loop's leg that is planted in every frame: the plant moves with the loop's own turn and travel
    (evenly over the period, so two periods give the same motion), and is still otherwise."""
    T = len(a)
    alpha = np.arange(T) / T
    spin = turn.spin(alpha)  # (T, 3, 3)
    if (f & g).any() and o.any():
        Rt = spin @ nearest_rotations((np.swapaxes(spin, -1, -2) @ R).sum(0)[None])[0]
        point = a
    elif f.any():
        Rt = R.copy()
        point = a
    else:
        Rt = R.copy()
        point = a + R @ o
    toe_vec = Rt @ o
    q = turn.apply(point, -alpha).mean(0)  # the plant, in the loop's own still frame
    plant = turn.apply(np.broadcast_to(q, (T, 3)), alpha)
    if f.any():
        if floor is not None:
            plant[:, 1] = floor + max(c_a, float(np.max(c_t - toe_vec[:, 1])))
        Ta = plant
    else:
        if floor is not None:
            plant[:, 1] = floor + max(c_t, float(np.max(c_a + toe_vec[:, 1])))
        Ta = plant - toe_vec
    return Ta, Rt, np.ones(T, bool)


def _neighbours(x: np.ndarray, loop: bool, turn, rotation: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(after, before)``: each frame's next and previous frame of positions ``(T, 3)`` or rotations
    ``(T, 3, 3)``; round the seam of a loop, the next period's first and the last period's last
    (carried by ``turn``), on a line the end continued."""
    after, before = np.roll(x, -1, 0), np.roll(x, 1, 0)
    if rotation:
        if loop:
            after[-1], before[0] = turn.rotation @ x[0], turn.rotation.T @ x[-1]
        else:
            after[-1], before[0] = x[-1], x[0]
    elif loop:
        after[-1], before[0] = turn.apply(x[:1])[0], turn.apply(x[-1:], -1.0)[0]
    else:
        after[-1], before[0] = 2 * x[-1] - x[-2], 2 * x[0] - x[1]
    return after, before


def _fade_positions(a, Ta, stance, B, loop, turn):
    """Ankle targets ``(T, 3)`` with the plants ``Ta`` (on ``stance`` frames) faded in and out.

    Over ``B`` frames either side of a stance the correction ``Ta - a`` falls to 0 by a cubic
    Hermite fade whose slope at the stance matches the plant's own speed, so the foot lands and
    leaves with no jump in its velocity.  Returns ``(targets, faded (T,))``.
    """
    a_after, a_before = _neighbours(a, loop, turn)
    t_after, t_before = _neighbours(Ta, loop, turn)
    d = np.where(stance[:, None], Ta - a, 0.0)
    # The plant's own step at a stance's ends (0 for a plant held still; nothing if one frame long).
    s_after, s_before = np.roll(stance, -1), np.roll(stance, 1)
    if not loop:
        s_after[-1], s_before[0] = False, False
    own_out = np.where(s_before[:, None], Ta - t_before, 0.0)  # stepping on past the last planted frame
    own_in = np.where(s_after[:, None], Ta - t_after, 0.0)  # and back before the first
    p, wp, h1, v1, n, wn, h2, v2, sel = _fades(stance, B, loop)
    out = Ta.copy()
    if sel.any():
        q = np.flatnonzero(sel)
        turn_rot = turn.rotation if loop else np.eye(3)
        d1 = h1[q, None] * d[p[q]] - v1[q, None] * (a_after[p[q]] - a[p[q]] - own_out[p[q]])
        d2 = h2[q, None] * d[n[q]] - v2[q, None] * (a_before[n[q]] - a[n[q]] - own_in[n[q]])
        d1 = np.where(wp[q, None], d1 @ turn_rot, d1)  # turn_rot.T @ d: into this period
        d2 = np.where(wn[q, None], d2 @ turn_rot.T, d2)
        out[q] = a[q] + d1 + d2
    return out, sel


def _reach_clamp(Ta, hip, stance, reach):
    """Plants ``Ta (T, 3)`` no farther than ``reach`` from the hip ``(T, 3)`` (the foot slides where the
    body outruns it)."""
    v = Ta - hip
    dist = np.linalg.norm(v, axis=-1)
    far = stance & (dist > reach)
    out = Ta.copy()
    out[far] = hip[far] + v[far] * (reach / dist[far])[:, None]
    return out


def _leg_length(skeleton: Skeleton, leg: Leg) -> float:
    return float(np.linalg.norm(skeleton.offsets[leg.knee]) + np.linalg.norm(skeleton.offsets[leg.foot]))


def _reach_drop(hips, targets, changed, lengths, fps, config, loop) -> np.ndarray:
    """``(T,)`` how far to lower the root so that every leg reaches its target with ``reach`` of its length.

    Args: per leg, ``hips (T, 3)``, ``targets (T, 3)``, ``changed (T,)`` and its length.  The need
    is spread over ``reach_seconds`` either side (a running maximum, then a Gaussian of half that),
    so the root sinks and rises smoothly; it is capped at ``max_drop``.
    """
    T = len(hips[0])
    need = np.zeros(T)
    for hip, target, mask, length in zip(hips, targets, changed, lengths):
        reach = length * config.reach
        dx = target - hip
        horiz = dx[:, 0] ** 2 + dx[:, 2] ** 2
        rise = hip[:, 1] - target[:, 1]
        low = rise - np.sqrt(np.maximum(reach ** 2 - horiz, 0.0))
        need = np.maximum(need, np.where(mask, np.clip(low, 0.0, config.max_drop), 0.0))
    if not need.any():
        return need
    k = int(round(config.reach_seconds * fps))
    if k > 0:
        from scipy.ndimage import maximum_filter1d

        need = maximum_filter1d(need, 2 * k + 1, mode="wrap" if loop else "constant", cval=0.0)
        need, _ = _weighted_mean(need, np.ones(T), k / 2, loop)
    return np.where(need > 1e-9, need, 0.0)


# --- the IK ---------------------------------------------------------------------------------

def two_bone_ik(hip: np.ndarray, knee: np.ndarray, ankle: np.ndarray, target: np.ndarray,
                pole: np.ndarray | None = None, soft: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Analytic two-bone IK: new knee and ankle positions that put the ankle on ``target``.

    The thigh and shin keep their lengths (``|knee - hip|``, ``|ankle - knee|``); the hip angle
    comes from the law of cosines, and the knee stays in the plane of the hip, the target and the
    original knee (or of ``pole``, a direction, where the leg is straight).  A target out of reach
    is met as closely as a leg can (straight, 1e-6 of its length short of full stretch, or folded
    no closer than the bones allow); nothing gives NaN.  With ``soft < 1``, targets beyond
    ``soft`` of the leg's length are reached ever more softly (the distance saturates
    exponentially at full length: "soft IK"), so a leg straightens smoothly instead of snapping
    straight and back.

    Args:
        hip, knee, ankle: ``(N, 3)`` joint positions.
        target: ``(N, 3)`` where the ankle should go.
        pole: ``(N, 3)`` direction the knee points where the leg is straight (default +Z, forward).
    Returns:
        ``(knee (N, 3), ankle (N, 3))``.
    """
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    v = target - hip
    d = np.linalg.norm(v, axis=-1)
    fallback = _unit(ankle - hip)
    u = np.where((d > 1e-9)[:, None], v / np.maximum(d, 1e-12)[:, None], fallback)
    full = l1 + l2
    if soft < 1.0:
        start = soft * full
        room = np.maximum(full - start, 1e-12)
        d = np.where(d > start, start + room * (1.0 - np.exp(-(d - start) / room)), d)
    dc = np.clip(d, np.abs(l1 - l2) * (1 + 1e-6) + 1e-9, full * (1 - 1e-6))
    if pole is None:
        pole = np.broadcast_to(FORWARD, hip.shape)
    bend = knee - hip
    n = bend - np.einsum("ni,ni->n", bend, u)[:, None] * u
    pn = pole - np.einsum("ni,ni->n", pole, u)[:, None] * u
    # Where the old knee is (nearly) on the line, or behind it (a leg overstretched backwards), it
    # says little: the knee is pushed to the pole's side by at least a tenth of the thigh (a bend of
    # about 11 degrees), smoothly, so it never flips through the straight leg.
    pu = _unit(pn)
    ahead = np.einsum("ni,ni->n", n, pu)
    n = n + np.maximum(0.1 * l1 - ahead, 0.0)[:, None] * pu
    weak = np.linalg.norm(n, axis=-1) < 1e-9
    if weak.any():
        alt = np.cross(u[weak], [1.0, 0.0, 0.0])
        n[weak] = alt - np.einsum("ni,ni->n", alt, u[weak])[:, None] * u[weak]
    n = _unit(n)
    cos = np.clip((l1 ** 2 + dc ** 2 - l2 ** 2) / np.maximum(2 * l1 * dc, 1e-12), -1.0, 1.0)
    sin = np.sqrt(1.0 - cos ** 2)
    new_knee = hip + l1[:, None] * (cos[:, None] * u + sin[:, None] * n)
    new_ankle = hip + dc[:, None] * u
    return new_knee, new_ankle


def _chain_fk(skeleton: Skeleton, rotations: np.ndarray, root: np.ndarray, joints) -> tuple[dict, dict]:
    """Forward kinematics of ``joints`` and their ancestors only: ``({j: (T, 3)}, {j: (T, 3, 3)})``
    world positions and rotations (as :func:`core.skeleton.forward_kinematics`)."""
    todo = set()
    for j in joints:
        while j >= 0 and j not in todo:
            todo.add(j)
            j = skeleton.parents[j]
    pos, glob = {}, {}
    for j in sorted(todo):  # parents come first
        p = skeleton.parents[j]
        if p < 0:
            pos[j], glob[j] = root, rotations[:, j]
        else:
            pos[j] = pos[p] + glob[p] @ skeleton.offsets[j]
            glob[j] = glob[p] @ rotations[:, j]
    return pos, glob


# --- all together ---------------------------------------------------------------------------

def clean_up(motion: Motion, contacts: np.ndarray | None = None, config: CleanupConfig = CleanupConfig(),
             loop: bool = False, next_root=None, rule: ContactRule | None = None) -> Motion:
    """The motion with planted feet on the floor and no slow drift where it stands (module docstring).

    Args:
        motion: ``T`` frames: local rotations ``(T, J, 3, 3)`` and root positions ``(T, 3)``.
        contacts: ``(T, C)`` contact weights in [0, 1] per contact joint, in
            :func:`core.features.contact_joints` order (foot_L, toe_L, foot_R, toe_R): e.g. the
            decoder's ``features[:, layout.slices["contacts"]]``.  None: :func:`detect_contacts`.
        config: the settings.
        loop: the motion is one period of a loop (time is a circle; the result is a loop too).
        next_root: for a loop, ``(position (3,), rotation (3, 3))`` of the root in the frame after
            the last (the first frame's repetition, carried on by one period's turn and travel);
            None: continued from the root's steps on either side of the seam.
        rule: the rig's contact calibration (:class:`core.contacts.ContactRule`: each contact
            joint's resting height above the floor, measured on its real motion); planted joints are
            put there.  None: the config's ``toe_height`` and ``foot_pitch_deg``.
    Returns:
        a new :class:`Motion` (same skeleton, rate and length).  Rigs without recognisable legs come
        back unchanged.
        """
    return _clean_up(motion, contacts, config, loop, next_root, rule)[0]


def clean_up_loop(motion: Motion, contacts: np.ndarray | None = None, config: CleanupConfig = CleanupConfig(),
                  next_root=None, rule: ContactRule | None = None) -> tuple[Motion, tuple[np.ndarray, np.ndarray]]:
    """:func:`clean_up` of one period of a loop, and ``(position (3,), rotation (3, 3))`` of the
    cleaned root in the frame after the last: the taking-out of drift changes how far and how
    much a loop turns each cycle, so the decoder's own next root no longer applies."""
    cleaned, next_after = _clean_up(motion, contacts, config, True, next_root, rule)
    if next_after is None:  # nothing cleaned (no legs): the seam is the motion's own
        from core.loops import seam_root

        next_after = seam_root(motion, next_root)
    return cleaned, next_after


def _clean_up(motion: Motion, contacts, config: CleanupConfig, loop: bool, next_root, rule):
    """:func:`clean_up`, and for a loop the cleaned root in the frame after the last (None when
    the motion came back unchanged)."""
    if not isinstance(config, CleanupConfig):
        raise ConfigError(f"config must be a CleanupConfig, not {type(config).__name__}")
    sk, fps, T = motion.skeleton, motion.fps, motion.num_frames
    cj, leg_list = _rig(sk.names, sk.parents)
    rot, root = motion.rotations, motion.root_positions
    needed = set(cj)
    for leg in leg_list:
        needed |= {leg.hip, leg.knee, leg.foot, sk.parents[leg.hip]}
    P, Gr = _chain_fk(sk, rot, root, needed)  # joint -> (T, 3), (T, 3, 3)
    turn = next_pos = next_rot = None
    if loop:
        next_pos, next_rot = _seam_turn(motion, next_root)
        turn = _loop_turn(root[0], rot[0, 0], next_pos, next_rot)
    if contacts is None:
        weights = _detect(np.stack([P[j] for j in cj], 1) if cj else np.zeros((T, 0, 3)), fps, sk, config, turn,
                          rule)
    else:
        weights = np.asarray(contacts, dtype=np.float64)
        if weights.shape != (T, len(cj)):
            raise MotionError(f"contacts have shape {weights.shape}; this motion needs ({T}, {len(cj)}): "
                              f"one column per contact joint ({', '.join(sk.names[j] for j in cj)})")
        if not np.isfinite(weights).all():
            raise MotionError("contacts contain NaN or infinite values")
    if not leg_list or T < 2:
        return motion, None
    min_len = max(1, int(round(config.min_contact_seconds * fps)))
    max_gap = int(round(config.max_gap_seconds * fps))
    trim = int(round(config.trim_seconds * fps))
    flags = np.stack([clean_flags(weights[:, c] > config.contact_threshold, min_len, max_gap, loop, trim)
                      for c in range(weights.shape[1])], 1)  # (T, C)
    stances = [flags[:, l.foot_column] | (flags[:, l.toe_column] if l.toe_column is not None else False)
               for l in leg_list]

    # The root: drift where the figure stands, then the floor.
    yaw = _yaw(rot[:, 0])
    steps = np.zeros((T, 3))
    steps[:-1] = root[1:] - root[:-1]
    turns = np.zeros(T)
    turns[:-1] = _wrap(yaw[1:] - yaw[:-1])
    valid = np.ones(T)
    if loop:
        steps[-1] = next_pos - root[-1]
        turns[-1] = _wrap(_yaw(next_rot[None])[0] - yaw[-1])
    else:
        valid[-1] = 0.0
    steps[:, 1] = 0.0
    dpsi = np.zeros(T)
    new_root = root.copy()
    corr = np.zeros((T, 3))
    corr_turn = np.zeros(T)
    if config.remove_drift:
        s = _standing(stances, fps, config, loop) * valid
        if s.any():
            H = rotation_y(yaw)
            local = np.einsum("tji,tj->ti", H, steps)  # heading-frame steps
            drift, _ = _weighted_mean(np.concatenate([local[:, [0, 2]], turns[:, None]], 1), s,
                                      config.drift_seconds * fps, loop)
            corr[:, [0, 2]] = s[:, None] * drift[:, :2]
            corr_turn = s * drift[:, 2]
            dpsi[1:] = -np.cumsum(corr_turn[:-1])
            Hn = rotation_y(yaw + dpsi)
            delta = np.einsum("tij,tj->ti", rotation_y(dpsi), steps) - np.einsum("tij,tj->ti", Hn, corr) - steps
            delta[:, 1] = 0.0
            new_root[1:] += np.cumsum(delta[:-1], axis=0)
    clear = _joint_clearances(sk, config, rule)
    if config.floor_height is not None:
        new_root[:, 1] -= _floor_shift(np.stack([P[j][:, 1] for j in cj], 1), flags, clear, fps, config, loop)
    if loop:  # the cleaned loop's own rigid motion per period
        last = rotation_y(np.array(dpsi[-1])) @ steps[-1] - rotation_y(np.array(yaw[-1] + dpsi[-1])) @ corr[-1]
        end_pos = new_root[-1] + np.array([last[0], 0.0, last[2]])
        end_pos[1] = new_root[0, 1]
        theta_end = dpsi[-1] - corr_turn[-1]
        turn = _loop_turn(new_root[0], rotation_y(np.array(dpsi[0])) @ rot[0, 0], end_pos,
                          rotation_y(np.array(theta_end)) @ next_rot)

    new_rot = rot.copy()
    Rd = rotation_y(dpsi)  # (T, 3, 3): the turn taken out, per frame
    new_rot[:, 0] = Rd @ rot[:, 0]

    def world(j, i=slice(None)):  # position of joint j after the root's change (frames i)
        return np.einsum("tij,tj->ti", Rd[i], P[j][i] - root[i]) + new_root[i]

    B = int(round(config.blend_seconds * fps))
    floor = config.floor_height
    plants = []
    for leg, stance in zip(leg_list, stances):
        ankle_p, foot_R = world(leg.foot), Rd @ Gr[leg.foot]
        c_a, c_t = _clearances(sk, leg, config, rule)
        o = sk.offsets[leg.toe] if leg.toe is not None else np.zeros(3)
        f = flags[:, leg.foot_column]
        g = flags[:, leg.toe_column] if leg.toe_column is not None else np.zeros(T, bool)
        plants.append((ankle_p, o, c_a, c_t) + _plant(ankle_p, foot_R, f, g, o, c_a, c_t, floor, B, loop, turn))
    # Lower the root where a plant is out of the leg's reach (smoothly; at most max_drop).
    lengths = [_leg_length(sk, leg) for leg in leg_list]
    hips = [world(leg.hip) for leg in leg_list]
    drop = _reach_drop(hips, [p[4] for p in plants], stances, lengths, fps, config, loop)
    new_root[:, 1] -= drop
    lowered = drop > 0
    for leg, stance, length, (ankle_p, o, c_a, c_t, plant, foot_target, turned) in zip(
            leg_list, stances, lengths, plants):
        hip_all = world(leg.hip)  # with the drop
        target = _reach_clamp(plant, hip_all, stance, length * config.reach)
        target, faded = _fade_positions(ankle_p, target, stance, B, loop, turn)
        changed = stance | faded | turned | lowered
        if floor is not None:  # nothing below the floor, planted or not
            low = floor + np.maximum(c_a, c_t - (foot_target @ o)[:, 1])
            under = target[:, 1] < low
            target[under, 1] = low[under]
            changed |= under
        i = np.flatnonzero(changed)
        if not len(i):
            continue
        hip_p, hip_R = hip_all[i], Rd[i] @ Gr[leg.hip][i]
        knee_p = world(leg.knee, i)
        ankle_now = world(leg.foot, i)
        parent_R = Rd[i] @ Gr[sk.parents[leg.hip]][i]
        shin_R = Rd[i] @ Gr[leg.knee][i]
        knee2, ankle2 = two_bone_ik(hip_p, knee_p, ankle_now, target[i], hip_R @ FORWARD, config.reach)
        s1 = rotation_between(knee_p - hip_p, knee2 - hip_p)
        thigh2 = s1 @ hip_R
        s2 = rotation_between(np.einsum("nij,nj->ni", s1, ankle_now - knee_p), ankle2 - knee2)
        shin2 = s2 @ s1 @ shin_R
        new_rot[i, leg.hip] = np.swapaxes(parent_R, -1, -2) @ thigh2
        new_rot[i, leg.knee] = np.swapaxes(thigh2, -1, -2) @ shin2
        new_rot[i, leg.foot] = np.swapaxes(shin2, -1, -2) @ foot_target[i]
    after = None
    if loop:  # the cleaned loop's first frame carried on by its own period's turn and travel
        after = (turn.apply(new_root[:1])[0], turn.rotation @ new_rot[0, 0])
    return Motion(sk, new_rot, new_root, fps), after
