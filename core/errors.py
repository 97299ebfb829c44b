"""Error types raised by ``core``.

Every failure a user can cause has its own type, and the message is written
for the person who caused it: it names the file (and line, for BVH text),
says what is wrong and, where possible, what to do instead.  The Blender
add-on turns these into ``self.report({'ERROR'}, str(err))``.
"""

from __future__ import annotations


class DiffusionPhaseError(Exception):
    """Base class of every error that ``core`` raises on purpose."""


def _where(path: str | None, line: int | None) -> str:
    """``"PATH, line N: "``, ``"PATH: "`` or nothing: where a file error points."""
    if path is None:
        return ""
    return f"{path}, line {line}: " if line is not None else f"{path}: "


class BVHError(DiffusionPhaseError):
    """A BVH file cannot be read or written (names file and line)."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        self.path, self.line, self.detail = path, line, message
        super().__init__(_where(path, line) + message)


class SkeletonError(DiffusionPhaseError):
    """A skeleton is malformed or does not match what an operation needs."""


class MotionError(DiffusionPhaseError):
    """Motion data is malformed (wrong shape, NaN values, too short...)."""


class MotionFileError(MotionError):
    """A motion file of another format than BVH cannot be read (names the file and line).

    Each reader has its own subclass (``AcclaimError``, ``DeepMimicError``, ``HumanML3DError``);
    ``detail`` is the message without the file and line (for a "PATH: REASON" report).
    """

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        self.path, self.line, self.detail = path, line, message
        super().__init__(_where(path, line) + message)


class DatasetError(DiffusionPhaseError):
    """A corpus or dataset cache cannot be built or read."""


class CaptionError(DatasetError):
    """A captions file is malformed or names clips that do not exist."""


class CheckpointError(DiffusionPhaseError):
    """A model checkpoint folder is missing, incomplete, corrupt or of another kind."""


class PromptError(DiffusionPhaseError):
    """A text prompt cannot be used (empty, or not text)."""


class TextEncoderError(DiffusionPhaseError):
    """A text encoder cannot be loaded (unknown name, missing package or weights)."""


class ConfigError(DiffusionPhaseError):
    """A named configuration or an override of one is invalid."""


class MetricError(DiffusionPhaseError):
    """A metric cannot be computed from what it was given (too few samples, bad shapes)."""


class GeneratorError(DiffusionPhaseError):
    """A motion generator under evaluation returned something unusable."""


class SynthesisError(DiffusionPhaseError):
    """A motion request cannot be made: no segments, a bad length, frame rate or mode."""


class RetargetError(DiffusionPhaseError):
    """A skeleton cannot be mapped onto the canonical rig, or a bone map does not fit a skeleton.

    ``slots``: the canonical slots no bone was found for, where that is the reason (else empty).
    """

    def __init__(self, message: str, slots: tuple[str, ...] = ()):
        super().__init__(message)
        self.slots = tuple(slots)


class PathError(DiffusionPhaseError):
    """A root path cannot be followed: too few or repeated points, too short, times that do not
    increase, a file that cannot be read, or a prompt that does not travel."""
