"""A stand-in for ``bpy.types.UILayout`` that records what a panel draws (shared by the panel tests)."""

from __future__ import annotations

import types


class MockLayout:
    """Records every call as ``(name, args, kwargs)`` in ``log``; rows, columns, boxes and splits are
    layouts that record into the same log."""

    def __init__(self, log):
        self.log = log
        self.enabled = True
        self.scale_x = self.scale_y = 1.0

    def __getattr__(self, name):
        def call(*args, **kw):
            self.log.append((name, args, kw))
            if name in ("row", "column", "box", "split"):
                return MockLayout(self.log)
            return types.SimpleNamespace(direction=None)
        return call
