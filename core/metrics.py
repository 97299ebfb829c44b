"""Text-to-motion metrics on evaluator embeddings (Guo et al. 2022, suppl. C).

The definitions follow the reference evaluation code that MDM and T2M-GPT
share (``utils/metrics.py`` and the evaluation loop), so numbers mean the same
thing as the paper's tables; only the evaluator that makes the embeddings is
ours.

* **R-precision** (:func:`r_precision`): the samples are shuffled and cut into
  batches of 32 (the remainder is dropped).  In each batch, for every text
  the 32 motions are ranked by Euclidean distance; top-k counts the texts whose
  own motion is among the k nearest.  (Rows are texts, as in the reference
  ``euclidean_distance_matrix(text, motion)``; "1 true caption + 31 others".)
* **MM-Dist** (multimodal distance): mean distance between each text and its
  own motion, over the same batches.
* **FID**: Fréchet distance between Gaussians fitted to two embedding sets.
* **Diversity**: mean distance between ``times`` random pairs of motions
  (two index draws without replacement).
* **MultiModality**: for each prompt, mean distance between ``times`` random
  pairs of its repeated generations.
* **Confidence interval**: mean and ``1.96 * std / sqrt(n)`` over repeated
  runs (std with ``ddof=0``, as the reference).

All functions take numpy arrays and a ``numpy.random.Generator`` where they
draw; none print.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import linalg

from core.contacts import ContactRule, contact_mask, joint_speed
from core.errors import MetricError


def euclidean_distance_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N1, N2)`` distances between rows of ``a (N1, D)`` and ``b (N2, D)``."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise MetricError(f"distance needs (N1, D) and (N2, D) arrays, got {a.shape} and {b.shape}")
    d2 = (a * a).sum(1)[:, None] - 2.0 * a @ b.T + (b * b).sum(1)[None, :]
    return np.sqrt(np.maximum(d2, 0.0))


def top_k_hits(dist: np.ndarray, top_k: int = 3) -> np.ndarray:
    """``(N, top_k)`` bool: row ``i``'s own column ``i`` is among its k smallest.

    Ties are broken by column order (a stable sort), as ``np.argsort`` does in
    the reference code.
    """
    order = np.argsort(dist, axis=1, kind="stable")[:, :top_k]  # (N, k)
    hit = order == np.arange(dist.shape[0])[:, None]
    return np.logical_or.accumulate(hit, axis=1)


def _batches(n: int, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    if n < batch_size:
        raise MetricError(f"R-precision needs at least {batch_size} samples, got {n}")
    perm = rng.permutation(n)
    usable = n // batch_size * batch_size
    return [perm[i:i + batch_size] for i in range(0, usable, batch_size)]


def r_precision(text: np.ndarray, motion: np.ndarray, rng: np.random.Generator,
                batch_size: int = 32, top_k: int = 3) -> tuple[np.ndarray, float]:
    """R-precision top-1..k and MM-Dist of paired embeddings.

    Args:
        text, motion: ``(N, D)``; row ``i`` of each belongs to sample ``i``.
    Returns:
        ``(precision (top_k,), mm_dist)``: the fraction of texts whose motion
        is within the k nearest of its batch, and the mean text-to-own-motion
        distance, both over the ``N // batch_size * batch_size`` used samples.
    """
    if text.shape != motion.shape:
        raise MetricError(f"text and motion embeddings differ in shape: {text.shape} vs {motion.shape}")
    hits = np.zeros(top_k)
    mm = 0.0
    used = 0
    for idx in _batches(len(text), batch_size, rng):
        dist = euclidean_distance_matrix(text[idx], motion[idx])  # (B, B)
        mm += float(np.trace(dist))
        hits += top_k_hits(dist, top_k).sum(0)
        used += len(idx)
    return hits / used, mm / used


def label_ceiling(labels: np.ndarray, rng: np.random.Generator, batch_size: int = 32,
                  top_k: int = 3) -> np.ndarray:
    """R-precision ``(top_k,)`` of an oracle that knows only each sample's label.

    Texts that share a label (same content and style) cannot be told apart by
    any evaluator; with ``n`` motions of the true label in a batch, ties broken
    at random, the true one is in the top k with probability ``min(1, k/n)``.
    The same batch draw as :func:`r_precision` for the same ``rng`` state.
    """
    labels = np.asarray(labels)
    out = np.zeros(top_k)
    used = 0
    for idx in _batches(len(labels), batch_size, rng):
        lab = labels[idx]
        same = (lab[:, None] == lab[None, :]).sum(1)  # (B,) including itself
        for k in range(1, top_k + 1):
            out[k - 1] += np.minimum(1.0, k / same).sum()
        used += len(idx)
    return out / used


def chance_r_precision(batch_size: int = 32, top_k: int = 3) -> np.ndarray:
    """R-precision ``(top_k,)`` of a random ranking: ``k / batch_size``."""
    return np.arange(1, top_k + 1) / batch_size


def activation_statistics(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(D,)`` and covariance ``(D, D)`` of ``x (N, D)`` (``np.cov``, ddof=1)."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise MetricError(f"statistics need (N >= 2, D) embeddings, got shape {x.shape}")
    return x.mean(0), np.cov(x, rowvar=False)


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray,
                     eps: float = 1e-6) -> float:
    """``|mu1 - mu2|^2 + tr(S1 + S2 - 2 sqrt(S1 S2))``.

    When the product is near-singular, ``eps`` is added to the diagonals (the
    reference code's fallback).
    """
    mu1, mu2 = np.atleast_1d(mu1), np.atleast_1d(mu2)
    sigma1, sigma2 = np.atleast_2d(sigma1), np.atleast_2d(sigma2)
    if mu1.shape != mu2.shape or sigma1.shape != sigma2.shape:
        raise MetricError("the two Gaussians differ in dimension")
    diff = mu1 - mu2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", linalg.LinAlgWarning)  # singular products are handled below
        covmean = linalg.sqrtm(sigma1 @ sigma2)
        if not np.isfinite(covmean).all():
            offset = np.eye(sigma1.shape[0]) * eps
            covmean = linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise MetricError(f"FID: imaginary component {np.max(np.abs(covmean.imag)):.3g}")
        covmean = covmean.real
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between embedding sets ``a (N1, D)`` and ``b (N2, D)``."""
    return frechet_distance(*activation_statistics(a), *activation_statistics(b))


def diversity(x: np.ndarray, rng: np.random.Generator, times: int = 300) -> float:
    """Mean distance between ``times`` random pairs of rows of ``x (N, D)``."""
    if len(x) < times:
        raise MetricError(f"Diversity with {times} pairs needs at least {times} samples, got {len(x)}")
    first = rng.choice(len(x), times, replace=False)
    second = rng.choice(len(x), times, replace=False)
    return float(np.linalg.norm(x[first] - x[second], axis=1).mean())


def multimodality(x: np.ndarray, rng: np.random.Generator, times: int = 10) -> float:
    """Mean distance between ``times`` random pairs of repeats, per prompt.

    Args:
        x: ``(P, R, D)``: ``R`` generations for each of ``P`` prompts.
    """
    if x.ndim != 3:
        raise MetricError(f"MultiModality needs (prompts, repeats, D) embeddings, got shape {x.shape}")
    if x.shape[1] < times:
        raise MetricError(f"MultiModality with {times} pairs needs at least {times} repeats, got {x.shape[1]}")
    first = rng.choice(x.shape[1], times, replace=False)
    second = rng.choice(x.shape[1], times, replace=False)
    return float(np.linalg.norm(x[:, first] - x[:, second], axis=2).mean())


def confidence_interval(values) -> tuple[float, float]:
    """``(mean, 1.96 * std / sqrt(n))`` of repeated measurements."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        raise MetricError("no measurements to summarise")
    return float(v.mean()), float(1.96 * v.std() / np.sqrt(v.size))


# --- motion-space errors (reconstruction) ---------------------------------

def mpjpe_mm(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean per-joint position error in millimetres of ``(..., J, 3)`` positions in metres."""
    if pred.shape != true.shape:
        raise MetricError(f"MPJPE of different shapes: {pred.shape} vs {true.shape}")
    return float(np.linalg.norm(pred - true, axis=-1).mean() * 1000.0)


def rotation_error_deg(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean geodesic angle in degrees between ``(..., 3, 3)`` rotation matrices."""
    if pred.shape != true.shape:
        raise MetricError(f"rotation error of different shapes: {pred.shape} vs {true.shape}")
    rel = np.swapaxes(pred, -1, -2) @ true
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


def seam_discontinuity(positions: np.ndarray) -> dict[str, float]:
    """How visible the wrap of a loop is, against the clip's own frame-to-frame change.

    Args:
        positions: ``(T, J, 3)`` root-relative joint positions (m) of one period,
            played as ``0, 1, ..., T-1, 0, 1, ...``.
    Returns:
        ``step_mm``: mean joint displacement across the seam (frame T-1 → 0);
        ``typical_step_mm``: the median of the same over the period's own frames;
        ``accel_mm``: mean change of velocity across the seam
        (``(p_0 - p_{T-1}) - (p_{T-1} - p_{T-2})``, and at frame 0);
        ``typical_accel_mm``: the median of the same inside the period.
    """
    p = np.asarray(positions, np.float64)
    if p.ndim != 3 or len(p) < 3:
        raise MetricError(f"a loop needs (T >= 3, J, 3) positions, got {p.shape}")
    step = np.linalg.norm(np.diff(p, axis=0), axis=-1).mean(-1)  # (T-1,)
    acc = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=-1).mean(-1)  # (T-2,)
    seam_step = np.linalg.norm(p[0] - p[-1], axis=-1).mean()
    seam_acc = max(np.linalg.norm(p[0] - 2 * p[-1] + p[-2], axis=-1).mean(),
                   np.linalg.norm(p[1] - 2 * p[0] + p[-1], axis=-1).mean())
    return {"step_mm": float(seam_step * 1000), "typical_step_mm": float(np.median(step) * 1000),
            "accel_mm": float(seam_acc * 1000), "typical_accel_mm": float(np.median(acc) * 1000)}


def joint_acceleration_mm(positions: np.ndarray) -> float:
    """Jitter: mean joint acceleration ``|p_{t+1} - 2 p_t + p_{t-1}|`` in mm per frame², root-relative.

    Args:
        positions: ``(T, J, 3)`` world positions (m); joint 0 is the root.
    The evaluator's embedding barely reacts to high-frequency noise (jitter that
    raises this number 6.6 times leaves FID unchanged), so the protocol reports it beside FID.
    """
    p = np.asarray(positions, np.float64)
    if len(p) < 3:
        return 0.0
    rel = p - p[:, :1]
    return float(np.linalg.norm(rel[2:] - 2 * rel[1:-1] + rel[:-2], axis=-1).mean() * 1000.0)


def foot_skate_mm(positions: np.ndarray, feet: tuple[int, ...], height: float = 0.05) -> float:
    """Foot skating: mean horizontal slide (mm per frame) of foot joints while they touch the ground.

    A foot joint touches the ground on frames where it is within ``height`` m of
    its own lowest point in the motion; the slide is its XZ step to the next frame.
    Returns 0 for motions with no contact frames.
    """
    p = np.asarray(positions, np.float64)[:, list(feet)]  # (T, C, 3)
    if len(p) < 2 or not feet:
        return 0.0
    y = p[..., 1]
    contact = (y < y.min(0, keepdims=True) + height)[:-1] & (y < y.min(0, keepdims=True) + height)[1:]
    slide = np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1)  # (T-1, C)
    return float(slide[contact].mean() * 1000.0) if contact.any() else 0.0


# --- physical plausibility per motion (benchmarks/physics.py) ------------------------------------------

def physics(positions: np.ndarray, fps: float, joints: tuple[int, ...], rule: ContactRule) -> dict[str, float]:
    """How a motion stands on the floor, and how smooth it is (``positions (T, J, 3)``, m, Y up, at ``fps``).

    Keys:
        contact_ratio: fraction of frames on which a foot (either joint of a side) touches the floor,
            averaged over the two sides.
        contact_height_cm: median height above rest of contact joints on their contact frames (NaN
            when there is none).
        stance_height_cm: median height above rest of contact joints on their slow frames (speed under
            the rule's): a floating foot shows here even when it never reaches contact height.
        lowest_cm: the lowest any contact joint gets, relative to its rest height (negative: below it).
        skate_m_s: median horizontal speed of contact joints on their contact frames (m/s; 0: planted).
        jerk: mean joint jerk ``|d³p/dt³|`` (m/s³) after resampling to 20 fps (so that rates compare).
        drift_m_s: the root's net horizontal travel divided by the clip's duration (m/s).
        penetration_cm: mean depth below rest of contact joints on the frames they are below it by
            more than 1 cm, times the fraction of such frames (0: never under the floor).
    """
    p = np.asarray(positions, np.float64)
    T = len(p)
    rest = np.asarray(rule.rest)[None]
    y = p[:, list(joints), 1] - rest  # (T, C) above rest
    v = joint_speed(p, fps)[:, list(joints)]
    contact = contact_mask(p, fps, joints, rule)
    C = len(joints)
    sides = [list(range(0, C // 2)), list(range(C // 2, C))] if C >= 2 else [list(range(C))]
    ratio = float(np.mean([contact[:, s].any(axis=1).mean() for s in sides])) if T else 0.0
    vh = np.linalg.norm(np.gradient(p[:, list(joints)][..., [0, 2]], axis=0), axis=-1) * fps if T > 1 \
        else np.zeros((T, C))
    slow = v < rule.speed
    below = y < -0.01
    out = {
        "contact_ratio": ratio,
        "contact_height_cm": float(np.median(y[contact]) * 100) if contact.any() else float("nan"),
        "stance_height_cm": float(np.median(y[slow]) * 100) if slow.any() else float("nan"),
        "lowest_cm": float(y.min() * 100) if T else float("nan"),
        "skate_m_s": float(np.median(vh[contact])) if contact.any() else float("nan"),
        "jerk": _jerk_at(p, fps, 20.0),
        "drift_m_s": float(np.linalg.norm(p[-1, 0, [0, 2]] - p[0, 0, [0, 2]]) / max((T - 1) / fps, 1e-9)),
        "penetration_cm": float((-y[below]).mean() * 100 * below.mean()) if below.any() else 0.0,
    }
    return out


def _jerk_at(p: np.ndarray, fps: float, rate: float) -> float:
    """Mean joint jerk (m/s³) of positions ``(T, J, 3)`` resampled to ``rate`` by a cubic spline (which
    keeps a cubic trajectory's jerk exact; linear resampling would add jerk at every kink)."""
    from scipy.interpolate import CubicSpline

    T = len(p)
    if T < 4:
        return 0.0
    t_new = np.arange(0.0, (T - 1) / fps + 1e-9, 1.0 / rate)
    if len(t_new) < 4:
        return 0.0
    q = p if abs(fps - rate) < 1e-9 else CubicSpline(np.arange(T) / fps, p, axis=0)(t_new)
    d3 = q[3:] - 3 * q[2:-1] + 3 * q[1:-2] - q[:-3]
    return float(np.linalg.norm(d3, axis=-1).mean() * rate ** 3)
