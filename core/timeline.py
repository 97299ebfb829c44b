"""Where each segment of a request falls on the output timeline (pure Python, no torch).

The synthesizer and the Blender add-on's timeline markers both place segments
with :func:`segment_frames`, so a marker always sits on the frame where its
segment's motion begins.
"""

from __future__ import annotations

from typing import Sequence


def segment_frames(seconds: Sequence[float], fps: float, first_frame: int = 0) -> list[tuple[int, int]]:
    """``(start_frame, frames)`` of segments lasting ``seconds`` each, played back to back at ``fps``.

    Boundaries are rounded from the running total of seconds, so the frame counts add up to
    ``round(sum(seconds) * fps)`` however the lengths fall.

    >>> segment_frames([1.0, 0.5, 1.0], 30)
    [(0, 30), (30, 15), (45, 30)]
    """
    out, t = [], 0.0
    for s in seconds:
        start = int(round(t * fps))
        t += float(s)
        out.append((first_frame + start, int(round(t * fps)) - start))
    return out
