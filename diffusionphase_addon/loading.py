"""The shipped models, loaded once: in a background thread when Blender has a window.

Loading the generator (checkpoints, networks, the MiniLM text encoder) takes seconds, more on a
busy machine.  The first draw of the panel starts it in a background thread (:func:`preload`),
the panel shows "Loading models… 2.1 s" meanwhile, and Generate & Bake takes the loaded generator
(:func:`.generate.shared_generator` is :meth:`ModelLoader.get` of :data:`MODELS`), or waits for
the load in flight; it never loads twice.  Headless (``bpy.app.background``) nothing starts in
the background: the first Generate & Bake loads the models itself, as before.

The thread runs torch and file reading only, never ``bpy``; the panel's redraws while it runs are
asked for by a ``bpy.app.timers`` function on Blender's main thread.  One lock is held around the
creation of the generator, whichever thread creates it.  A failed load is kept with its message
(the panel shows it) and the next :meth:`ModelLoader.start` or :meth:`ModelLoader.get` tries again.
"""

from __future__ import annotations

import dataclasses
import textwrap
import threading
import time
import traceback
from typing import Callable

IDLE, LOADING, READY, FAILED = "IDLE", "LOADING", "READY", "FAILED"

#: How often (s) the panel is redrawn while the models load.
REDRAW_INTERVAL = 0.2


@dataclasses.dataclass(frozen=True)
class LoadState:
    """Where the load stands: ``state`` (IDLE, LOADING, READY, FAILED), the failure's
    ``message``, and ``seconds`` (so far while LOADING, the whole load once READY or FAILED)."""

    state: str
    message: str = ""
    seconds: float = 0.0


def load_shipped(clip_weights: str | None = None):
    """The shipped models as a :class:`core.generator.PhaseGenerator`, with its text encoder run
    once (its first call is slower than the rest)."""
    from core.generator import PhaseGenerator

    generator = PhaseGenerator.shipped(text_weights=clip_weights or None)
    generator.embed(["a person walks forward"])
    return generator


def failure_message(err: BaseException) -> str:
    """A load failure in one line: core's own errors by their text, anything else with its type."""
    from core.errors import DiffusionPhaseError

    return str(err) if isinstance(err, DiffusionPhaseError) else f"{type(err).__name__}: {err}"


class ModelLoader:
    """One generator, created once by ``load(clip_weights)``, in the background or on demand.

    Args:
        load: makes the generator (default :func:`load_shipped`); the tests count its calls.
    """

    def __init__(self, load: Callable[[str | None], object] = load_shipped):
        self._load = load
        self._lock = threading.Lock()   # held around the generator's creation
        self._guard = threading.Lock()  # held briefly around the fields below
        self._generator = None
        self._thread: threading.Thread | None = None
        self._state = LoadState(IDLE)
        self._started = 0.0

    def state(self) -> LoadState:
        """The current :class:`LoadState` (LOADING's seconds are counted up to now)."""
        with self._guard:
            state = self._state
            if state.state == LOADING:
                state = dataclasses.replace(state, seconds=time.perf_counter() - self._started)
            return state

    def start(self, clip_weights: str | None = None) -> bool:
        """Start loading in a background thread; False when the generator is there or a load is
        already running (a failed load is tried again)."""
        with self._guard:
            if self._generator is not None or (self._thread is not None and self._thread.is_alive()):
                return False
            self._thread = threading.Thread(target=self._background, args=(clip_weights,),
                                            name="DiffusionPhase models", daemon=True)
            self._begin()
        self._thread.start()
        return True

    def get(self, clip_weights: str | None = None):
        """The generator: made by the load that is running (waited for), or made now.

        Raises:
            whatever ``load`` raises (after a failure the next call tries again).
        """
        with self._lock:
            if self._generator is not None:
                return self._generator
            with self._guard:
                if self._state.state != LOADING:
                    self._begin()
            try:
                generator = self._load(clip_weights)
            except BaseException as err:
                self._end(None, failure_message(err))
                raise
            self._end(generator, "")
            return generator

    @property
    def current(self):
        """The generator held now, or None (nothing is loaded)."""
        with self._guard:
            return self._generator

    def set(self, generator) -> None:
        """Use ``generator`` from now on (tests, custom checkpoints); None forgets it (the next
        :meth:`get` loads again)."""
        with self._lock, self._guard:
            self._generator = generator
            self._state = LoadState(READY if generator is not None else IDLE)

    def wait(self, timeout: float | None = None) -> LoadState:
        """Wait for a background load to end (tests, benchmarks); returns the state then."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return self.state()

    # --- inside ---------------------------------------------------------------------
    def _begin(self) -> None:  # under _guard
        self._started = time.perf_counter()
        self._state = LoadState(LOADING)

    def _end(self, generator, message: str) -> None:
        with self._guard:
            seconds = time.perf_counter() - self._started
            self._generator = generator
            self._state = LoadState(READY if generator is not None else FAILED, message, seconds)

    def _background(self, clip_weights: str | None) -> None:
        try:
            self.get(clip_weights)
        except Exception:  # noqa: BLE001  (kept in the state for the panel; printed for the console)
            traceback.print_exc()


#: The add-on's models.
MODELS = ModelLoader()


def headless() -> bool:
    """True without a window (``bpy.app.background``): the models load on demand there."""
    import bpy

    return bool(bpy.app.background)


def preload(context=None) -> bool:
    """Start loading the shipped models in the background, once: not headless, not after a
    failed load (Generate & Bake tries again, on demand); True when a load started.  Call it from
    Blender's main thread: it reads the preferences here, and keeps the panel redrawn while the
    load runs."""
    import bpy

    if headless() or MODELS.state().state != IDLE:
        return False
    from .generate import _preferences_clip_weights

    if not MODELS.start(_preferences_clip_weights(context or bpy.context)):
        return False
    if not bpy.app.timers.is_registered(_redraw_while_loading):
        bpy.app.timers.register(_redraw_while_loading, first_interval=REDRAW_INTERVAL)
    return True


def _redraw_while_loading() -> float | None:
    """A ``bpy.app.timers`` function: redraw the 3D views (the panel's load line) until the
    load has ended, once more after it."""
    import bpy

    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas if window.screen else []:
            if area.type == "VIEW_3D":
                area.tag_redraw()
    return REDRAW_INTERVAL if MODELS.state().state == LOADING else None


def draw_status(layout, context) -> None:
    """The panel's model line: starts the load on the first draw, shows "Loading models… 2.1 s"
    while it runs, the failure with its message, and nothing once the models are there."""
    preload(context)
    state = MODELS.state()
    if state.state == LOADING:
        layout.label(text=f"Loading models… {state.seconds:.1f} s", icon="TIME")
    elif state.state == FAILED:
        box = layout.box()
        box.label(text="The models did not load (Generate & Bake tries again):", icon="ERROR")
        for line in textwrap.wrap(state.message, 48) or [""]:
            box.label(text=line)
