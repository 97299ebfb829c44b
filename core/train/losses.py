"""The kinematic losses of the trainers: Eq. 4 of the autoencoder, the diffusion's decoded terms.

They are kept apart from the noise schedule and the networks (house style: kinematic losses
live with the losses).  Features are the unnormalised ``(B, T, D)`` of :mod:`core.features`.
"""

from __future__ import annotations

import numpy as np
import torch

from core.diffusion import masked_mean
from core.phase import frame_times
from core.rotations import rotation_y, sixd_to_matrix
from core.skeleton import forward_kinematics


def root_trajectory(features: torch.Tensor, layout) -> tuple[torch.Tensor, torch.Tensor]:
    """Yaw ``(B, T)`` and root XZ ``(B, T, 2)`` integrated from unnormalised ``features (B, T, D)``.

    The same integration as :func:`core.features.decode`: frame ``t`` has the sum of
    the steps before it, each turned from the heading frame into the world.
    """
    yaw_vel = features[..., layout.slices["yaw_velocity"]][..., 0]  # (B, T)
    yaw = torch.cumsum(yaw_vel, 1) - yaw_vel
    vx, vz = features[..., layout.slices["root_velocity"]].unbind(-1)
    c, s = torch.cos(yaw), torch.sin(yaw)
    wx, wz = c * vx + s * vz, -s * vx + c * vz
    xz = torch.stack([torch.cumsum(wx, 1) - wx, torch.cumsum(wz, 1) - wz], -1)
    return yaw, xz


def period_travel(features: torch.Tensor, lengths: torch.Tensor, layout) -> torch.Tensor:
    """Net turn (radians) and root travel (metres, in the start's heading frame) over the first
    ``lengths (B,)`` frames of unnormalised ``features (B, T, D)``: ``(B, 3)`` as (yaw, x, z).

    Where :func:`root_trajectory` puts the root after those frames (their steps summed, each
    turned by the yaw before it); frames from ``lengths`` on do not count.
    """
    keep = (torch.arange(features.shape[1], device=features.device)[None, :] < lengths[:, None]).to(features.dtype)  # (B, T)
    steps = torch.cat([features * keep[..., None], torch.zeros_like(features[:, :1])], 1)  # one frame past the end
    yaw, xz = root_trajectory(steps, layout)
    return torch.cat([yaw[:, -1:], xz[:, -1]], -1)


def planted_foot_errors(p_pred: torch.Tensor, p_true: torch.Tensor, pred: torch.Tensor, target: torch.Tensor,
                        mask: torch.Tensor, layout, counts: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """How the decoded feet move where the real ones stand: ``(slide, height)`` mean squared errors.

    ``p_pred, p_true (B, T, J, 3)`` are root-relative joint positions in the heading frame (the FK of
    :func:`reconstruction_loss`), ``pred, target (B, T, D)`` unnormalised features, ``mask (B, T)``.
    On the frames where the target's contact label says a foot joint is planted (and on the next
    frame too, for the slide), ``slide`` is the squared error (m²) of that joint's world step to the
    next frame (root step and turn included, in the heading frame of the first frame), and
    ``height`` the squared error (m²) of its world height (root height included).  A decoder whose
    root velocity disagrees with its legs slides the feet even when every joint is near its target;
    the position and velocity terms, root-relative, cannot see that.

    ``counts``: the two means' denominators (``"foot_slide"``, ``"foot_height"``) counted on a whole
    batch these rows are part of (:func:`reconstruction_counts`); default: on these rows.
    """
    s = layout.slices
    cj = list(layout.contact_joints)
    contact = _contacts(target, mask, layout)  # (B, T, C)

    def world(p, f):  # contact joints (B, T, C, 3) in the heading frame, root height added
        q = p[:, :, cj].clone()
        q[..., 1] = q[..., 1] + f[..., s["root_height"]]
        return q

    def steps(q, f):  # (B, T - 1, C, 3): H_t^T (world_{t+1} - world_t)
        turn = rotation_y(f[:, :-1, s["yaw_velocity"]][..., 0])  # (B, T - 1, 3, 3)
        vx, vz = f[:, :-1, s["root_velocity"]].unbind(-1)
        root = torch.stack([vx, torch.zeros_like(vx), vz], -1)  # (B, T - 1, 3)
        return (turn[:, :, None] @ q[:, 1:, ..., None])[..., 0] + root[:, :, None] - q[:, :-1]

    q_pred, q_true = world(p_pred, pred), world(p_true, target)
    both = contact[:, 1:] * contact[:, :-1]  # (B, T - 1, C)
    if counts is None:
        counts = _foot_counts(contact)
    slide = (((steps(q_pred, pred) - steps(q_true, target)) ** 2).sum(-1) * both).sum() / counts["foot_slide"]
    height = (((q_pred[..., 1] - q_true[..., 1]) ** 2) * contact).sum() / counts["foot_height"]
    return slide, height


def _contacts(target: torch.Tensor, mask: torch.Tensor, layout) -> torch.Tensor:
    """``(B, T, C)`` 1 where the target's contact label says a foot joint is planted (in ``mask``)."""
    return (target[..., layout.slices["contacts"]] > 0.5).float() * mask.float()[..., None]


def _foot_counts(contact: torch.Tensor) -> dict[str, torch.Tensor]:
    both = contact[:, 1:] * contact[:, :-1]  # (B, T - 1, C)
    return {"foot_slide": both.sum().clamp(min=1), "foot_height": contact.sum().clamp(min=1)}


def reconstruction_counts(target: torch.Tensor, mask: torch.Tensor, layout) -> dict[str, torch.Tensor]:
    """The denominators of :func:`reconstruction_loss`'s means on a batch of ``target (B, T, D)``
    features, ``mask (B, T)``: entries, frames, joint positions, pairs of frames, planted feet.

    Given for some rows of a batch (a process's shard, a micro-batch), they make each term those
    rows' part of the whole batch's mean, and the parts of all rows add up to it.
    """
    m = mask.float()[..., None]
    J = layout.num_joints
    out = {"features": m.sum() * target.shape[-1], "trajectory": m.sum().clamp(min=1), "fk": m.sum() * J}
    if target.shape[1] > 1:
        pair = m[:, 1:] * m[:, :-1]  # (B, T - 1, 1): both frames real
        out["velocity"] = (pair.sum() * J).clamp(min=1)
        if layout.contact_joints:
            out.update(_foot_counts(_contacts(target, mask, layout)))
    return out


def reconstruction_loss(model, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, layout,
                        weights, counts: dict | None = None) -> dict[str, torch.Tensor]:
    """Eq. 4 on unnormalised ``pred, target (B, T, D)``, masked by ``mask (B, T)``.

    ``model`` is the :class:`core.autoencoder.PhaseAutoencoder` (its normalisation and skeleton);
    ``weights`` has ``fk_weight`` (λ of Eq. 4, positions in metres), ``velocity_weight`` (our
    addition: the MSE of frame-to-frame joint displacements, against decoder jitter the position
    term barely sees) and ``trajectory_weight`` (the MSE of the integrated root trajectory, against
    the bias that makes a repeated cycle turn), ``foot_slide_weight`` / ``foot_height_weight``
    (:func:`planted_foot_errors`: planted feet that slide or float) and ``root_height_weight`` (the
    MSE of the root's height in metres on every frame: the position term is root-relative and the
    foot terms see only planted frames, so a jump's flight or a sit's drop is otherwise one feature
    in 257), e.g. an ``AutoencoderTrainConfig``.

    ``counts``: every mean's denominator counted on a whole batch these rows are part of
    (:func:`reconstruction_counts`); default: on these rows.
    """
    m = mask.float()[..., None]
    c = counts if counts is not None else reconstruction_counts(target, mask, layout)
    feat = (((model.normalize(pred) - model.normalize(target)) ** 2) * m).sum() / c["features"]
    out = {"features": feat, "loss": feat}
    if weights.trajectory_weight > 0:
        yaw_p, xz_p = root_trajectory(pred, layout)
        yaw_t, xz_t = root_trajectory(target, layout)
        err = (yaw_p - yaw_t) ** 2 + ((xz_p - xz_t) ** 2).sum(-1)  # (B, T)
        out["trajectory"] = (err * m[..., 0]).sum() / c["trajectory"]
        out["loss"] = out["loss"] + weights.trajectory_weight * out["trajectory"]
    root_w = weights.root_height_weight
    if root_w > 0:
        h = layout.slices["root_height"]
        err = ((pred[..., h] - target[..., h]) ** 2).sum(-1)  # (B, T), m²
        out["root_height"] = (err * m[..., 0]).sum() / c["trajectory"]
        out["loss"] = out["loss"] + root_w * out["root_height"]
    if weights.fk_weight > 0 and model.skeleton is not None:
        sl = layout.slices["rotations"]
        J = layout.num_joints

        def positions(f):
            rot = sixd_to_matrix(f[..., sl].reshape(*f.shape[:2], J, 6))  # (B, T, J, 3, 3)
            pos, _ = forward_kinematics(model.skeleton, rot, torch.zeros(*f.shape[:2], 3, device=f.device))
            return pos  # (B, T, J, 3), root at the origin, heading frame

        p_pred, p_true = positions(pred), positions(target)
        fk = (((p_pred - p_true) ** 2).sum(-1) * m[..., 0, None]).sum() / c["fk"]
        out["fk"] = fk
        out["loss"] = out["loss"] + weights.fk_weight * fk
        if weights.velocity_weight > 0 and pred.shape[1] > 1:
            pair = m[:, 1:] * m[:, :-1]  # (B, T - 1, 1): both frames real
            dv = (p_pred[:, 1:] - p_pred[:, :-1]) - (p_true[:, 1:] - p_true[:, :-1])
            vel = ((dv ** 2).sum(-1) * pair).sum() / c["velocity"]
            out["velocity"] = vel
            out["loss"] = out["loss"] + weights.velocity_weight * vel
        slide_w, height_w = weights.foot_slide_weight, weights.foot_height_weight
        if (slide_w > 0 or height_w > 0) and layout.contact_joints and pred.shape[1] > 1:
            slide, height = planted_foot_errors(p_pred, p_true, pred, target, mask, layout, c)
            out["foot_slide"], out["foot_height"] = slide, height
            out["loss"] = out["loss"] + slide_w * slide + height_w * height
    return out


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, count=None) -> torch.Tensor:
    """Mean of ``(pred - target)²`` over ``mask (B, T)`` frames of ``(B, T, D)`` tensors (``count``:
    the whole batch's :func:`core.diffusion.masked_count`, for rows that are part of one)."""
    return masked_mean((pred - target) ** 2, mask, count)


def masked_velocity_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """MDM's velocity term: the mean of ``((pred[t+1] - pred[t]) - (target[t+1] - target[t]))²`` over the
    pairs of consecutive frames both in ``mask (B, T)``, for ``(B, T, D)`` tensors (MDM takes it of joint
    positions; the motion-space baseline takes it of its normalised features)."""
    both = mask[:, 1:] & mask[:, :-1]  # (B, T - 1)
    return masked_mse(pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1], both)


def decoded_motion(autoencoder, z: torch.Tensor, cycle_frames: torch.Tensor, frames: int) -> torch.Tensor:
    """Normalised features ``(B, frames, D)`` of latents ``z (B, 3, M)`` repeated from ``k = 0`` at
    ``cycle_frames (B,)`` frames a period, as a clip that starts there (the motion term's prediction;
    band-limited where the autoencoder was trained so, as the generator plays it)."""
    source = autoencoder.periodic_source(z, cycle_frames.double())
    return autoencoder.play(source, frame_times(frames), "replicate", normalized=True)


def decoded_travel(autoencoder, z: torch.Tensor, cycle_frames: torch.Tensor, layout,
                   frames: int | None = None) -> torch.Tensor:
    """``(B, 3)`` net turn and root travel over one whole period of latents ``z (B, 3, M)``.

    The period is decoded amid the signal's own continuation, so the decoder's end padding
    never touches the frames that count.  ``frames``: how many to decode (default: the longest
    period; for rows that are part of a batch, the batch's longest, as it decodes them).
    """
    source = autoencoder.periodic_source(z, cycle_frames.double())
    frames = int(cycle_frames.max()) if frames is None else frames
    feats = autoencoder.play(source, frame_times(frames), "continue")
    return period_travel(feats, cycle_frames, layout)


def real_travel(clips, rows: list[tuple[int, int, int]], layout) -> torch.Tensor:
    """``(N, 3)`` net turn and root travel of real segments ``(clip, t_s, t_e)`` over ``t_e - t_s``
    frames (one period) of ``clips[clip].features``."""
    out = torch.zeros(len(rows), 3)
    for r, (c, a, b) in enumerate(rows):
        f = torch.from_numpy(np.array(clips[c].features[a:b], np.float32))[None]
        out[r] = period_travel(f, torch.tensor([b - a]), layout)[0]
    return out
