"""When a foot touches the floor: one contact rule per rig, calibrated once on real motion.

The resting height of each contact joint (:func:`core.features.contact_joints`: ankle and toe of
each foot) is measured on the rig's real clips by :func:`calibrate`, stored in the autoencoder's
checkpoint (``config.json``, ``"contacts"``), and read by everything that asks where a foot stands:

* the physics benchmark (:func:`core.metrics.physics`) decides contact with :func:`contact_mask`
  and measures floating and penetration against these heights;
* the clean-up (:mod:`core.cleanup`) puts planted joints at these heights above the floor;
* the preview's foot strip (:func:`core.preview.foot_strip`) marks planted frames by the same rule.

The dataset's contact labels (:func:`core.features.foot_contacts`) are the one exception: they
are part of the training data (each joint against its own lowest point in the clip, looser
limits) and stay as the models were trained on them.

Torch-free.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from core.errors import ConfigError


@dataclass(frozen=True)
class ContactRule:
    """A foot joint touches the floor where it is within ``height`` m of its resting height and
    slower than ``speed`` m/s.

    Attributes:
        rest: ``(C,)`` each contact joint's height (m, Y up, over a floor at Y = 0) when it stands
            on the floor, in :func:`core.features.contact_joints` order.
        height: m above the resting height that still counts as touching.
        speed: m/s; a faster joint is moving, not planted.
    """

    rest: tuple[float, ...]
    height: float = 0.03
    speed: float = 0.3

    def __post_init__(self):
        values = tuple(self.rest)
        if any(isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) for v in values):
            raise ConfigError(f"contact rest heights must be finite numbers, got {self.rest!r}")
        for name in ("height", "speed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"contact {name} must be a number above 0, got {v!r}")
        object.__setattr__(self, "rest", tuple(float(v) for v in values))

    def to_dict(self) -> dict:
        return {"rest": list(self.rest), "height": self.height, "speed": self.speed}

    @classmethod
    def from_dict(cls, data: dict) -> "ContactRule":
        """The rule of a checkpoint's ``"contacts"`` entry (:class:`ConfigError` when malformed)."""
        if not isinstance(data, dict) or not isinstance(data.get("rest"), list):
            raise ConfigError(f"a contact rule is an object with a 'rest' list, got {data!r}")
        return cls(tuple(data["rest"]), data.get("height", 0.03), data.get("speed", 0.3))


def joint_speed(positions: np.ndarray, fps: float) -> np.ndarray:
    """``(T, J)`` joint speeds (m/s) of ``positions (T, J, 3)``, central differences (one-sided at the ends)."""
    p = np.asarray(positions, np.float64)
    if len(p) < 2:
        return np.zeros(p.shape[:2])
    return np.linalg.norm(np.gradient(p, axis=0), axis=-1) * fps


def calibrate(motions: list[tuple[np.ndarray, float]], joints: tuple[int, ...],
              height: float = 0.03, speed: float = 0.3) -> ContactRule:
    """A :class:`ContactRule` from real clips ``[(positions (T, J, 3), fps), ...]``: each joint's resting
    height is the median height of its slow frames (under 0.15 m/s) in the lowest fifth of its clip."""
    rests = []
    for j in joints:
        heights = []
        for pos, fps in motions:
            y = np.asarray(pos)[:, j, 1]
            slow = joint_speed(pos, fps)[:, j] < 0.15
            low = y <= np.percentile(y, 20)
            heights.append(y[slow & low])
        pooled = np.concatenate(heights) if heights else np.zeros(0)
        rests.append(float(np.median(pooled)) if len(pooled) else 0.0)
    return ContactRule(tuple(rests), height, speed)


def contact_mask(positions: np.ndarray, fps: float, joints: tuple[int, ...], rule: ContactRule,
                 floor: float = 0.0) -> np.ndarray:
    """``(T, C)`` bool: contact joint ``c`` touches a floor at Y = ``floor`` on frame ``t``.

    Args:
        positions: ``(T, J, 3)`` world positions (m, Y up) at ``fps``.
        joints: the ``C`` contact joints, in the order of ``rule.rest``.
    """
    if len(joints) != len(rule.rest):
        raise ConfigError(f"the contact rule has {len(rule.rest)} resting heights for {len(joints)} contact joints")
    p = np.asarray(positions, np.float64)
    y = p[:, list(joints), 1] - floor  # (T, C)
    v = joint_speed(p, fps)[:, list(joints)]
    return (y < np.asarray(rule.rest)[None] + rule.height) & (v < rule.speed)
