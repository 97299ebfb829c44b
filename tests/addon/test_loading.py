"""The models loaded once, in the background or on demand, and torch's threads (headless).

The loads here are stand-ins (they count their calls and hand back the tiny random models), so
the tests check the plumbing: one load for any number of calls, a failure kept with its message
and tried again, Generate & Bake taking the preloaded generator (or waiting for the load in
flight), and the Threads preference reaching torch.
"""

from __future__ import annotations

import threading
import types

import bpy
import pytest
import torch

import diffusionphase_addon as addon
from diffusionphase_addon import generate as gen_mod
from diffusionphase_addon import loading, prefs, threads, ui
from diffusionphase_addon.loading import FAILED, IDLE, LOADING, READY, ModelLoader
from mock_layout import MockLayout


class CountingLoad:
    """A stand-in for :func:`loading.load_shipped`: counts calls, may wait for ``gate`` or fail."""

    def __init__(self, result, gate: threading.Event | None = None, fail: str | None = None):
        self.result, self.gate, self.fail = result, gate, fail
        self.calls = []

    def __call__(self, clip_weights=None):
        self.calls.append(clip_weights)
        if self.gate is not None:
            assert self.gate.wait(10), "the test never opened the gate"
        if self.fail:
            raise OSError(self.fail)
        return self.result


@pytest.fixture
def keep_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def test_two_background_starts_and_a_get_load_once(tiny_generator):
    gate = threading.Event()
    load = CountingLoad(tiny_generator, gate)
    models = ModelLoader(load)
    assert models.state().state == IDLE
    assert models.start("w.pt") is True
    assert models.start("w.pt") is False  # already loading
    assert models.state().state == LOADING
    gate.set()
    assert models.get() is tiny_generator  # waits for the load in flight, does not load again
    assert models.state().state == READY and models.state().seconds > 0
    assert models.start() is False and models.get() is tiny_generator
    assert load.calls == ["w.pt"]


def test_calls_from_many_threads_load_once(tiny_generator):
    gate = threading.Event()
    load = CountingLoad(tiny_generator, gate)
    models = ModelLoader(load)
    got = []
    workers = [threading.Thread(target=lambda: got.append(models.get())) for _ in range(4)]
    for w in workers:
        w.start()
    models.start()
    gate.set()
    for w in workers:
        w.join(10)
    assert got == [tiny_generator] * 4 and len(load.calls) == 1


def test_a_failed_load_keeps_its_message_and_the_next_attempt_retries(tiny_generator):
    load = CountingLoad(tiny_generator, fail="models/diffusion/model.safetensors: disk error")
    models = ModelLoader(load)
    assert models.start()
    state = models.wait(10)
    assert state.state == FAILED and state.message == "OSError: models/diffusion/model.safetensors: disk error"
    with pytest.raises(OSError, match="disk error"):  # on demand it tries again, and says why it failed
        models.get()
    assert len(load.calls) == 2
    load.fail = None
    assert models.start() is True  # a failed load may start again
    assert models.wait(10).state == READY and models.get() is tiny_generator
    assert len(load.calls) == 3


def test_set_replaces_and_none_forgets(tiny_generator):
    load = CountingLoad(tiny_generator)
    models = ModelLoader(load)
    other = object()
    models.set(other)
    assert models.get() is other and models.state().state == READY and load.calls == []
    models.set(None)
    assert models.state().state == IDLE
    assert models.get() is tiny_generator and len(load.calls) == 1


@pytest.fixture
def scene_with_a_segment(monkeypatch):
    addon.register()
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    seg = scene.diffusionphase.segments.add()
    seg.prompt, seg.seconds = "walk forward", 1.0
    yield scene
    addon.unregister()


def test_generate_and_bake_uses_the_preloaded_generator(scene_with_a_segment, tiny_generator, monkeypatch):
    load = CountingLoad(tiny_generator)
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    loading.MODELS.start()
    assert loading.MODELS.wait(10).state == READY
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert len(load.calls) == 1
    assert scene_with_a_segment.diffusionphase.target.animation_data.action is not None


def test_generate_and_bake_waits_for_the_load_in_flight(scene_with_a_segment, tiny_generator, monkeypatch):
    gate = threading.Event()
    load = CountingLoad(tiny_generator, gate)
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    loading.MODELS.start()
    opener = threading.Timer(0.3, gate.set)
    opener.start()
    try:
        assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    finally:
        gate.set()
        opener.join()
    assert len(load.calls) == 1


def test_generate_and_bake_reports_a_failed_load(scene_with_a_segment, tiny_generator, monkeypatch, helpers):
    load = CountingLoad(tiny_generator, fail="cannot read models/autoencoder")
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    before = helpers.snapshot()
    with pytest.raises(RuntimeError, match="OSError: cannot read models/autoencoder"):  # reported as an error
        bpy.ops.diffphase.generate_bake()
    assert helpers.snapshot() == before
    assert loading.MODELS.state().message == "OSError: cannot read models/autoencoder"
    load.fail = None  # the next press tries again
    assert bpy.ops.diffphase.generate_bake() == {"FINISHED"}
    assert len(load.calls) == 2


def test_headless_nothing_loads_in_the_background(monkeypatch, tiny_generator):
    load = CountingLoad(tiny_generator)
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    assert bpy.app.background
    assert loading.preload(bpy.context) is False
    assert loading.MODELS.state().state == IDLE and load.calls == []


def test_with_a_window_the_first_draw_starts_one_load_and_a_failure_stays_shown(
        scene_with_a_segment, tiny_generator, monkeypatch):
    load = CountingLoad(tiny_generator, fail="no space left")
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    monkeypatch.setattr(loading, "headless", lambda: False)
    try:
        assert loading.preload(bpy.context) is True
        assert bpy.app.timers.is_registered(loading._redraw_while_loading)
        assert loading.MODELS.wait(10).state == FAILED
        assert loading.preload(bpy.context) is False  # redraws do not start it again
        assert "OSError: no space left" in " ".join(panel_labels())
        assert len(load.calls) == 1
        load.fail = None
        assert gen_mod.shared_generator() is tiny_generator  # the press tries again
        assert len(load.calls) == 2
    finally:
        if bpy.app.timers.is_registered(loading._redraw_while_loading):
            bpy.app.timers.unregister(loading._redraw_while_loading)




def panel_labels() -> list[str]:
    log = []
    ui.DIFFPHASE_PT_main.draw(types.SimpleNamespace(layout=MockLayout(log)), bpy.context)
    return [kw.get("text", args[0] if args else "") for name, args, kw in log if name == "label"]


def test_panel_shows_the_load_then_nothing(scene_with_a_segment, tiny_generator, monkeypatch):
    gate = threading.Event()
    monkeypatch.setattr(loading, "MODELS", ModelLoader(CountingLoad(tiny_generator, gate)))
    loading.MODELS.start()
    try:
        assert any(t.startswith("Loading models… ") and t.endswith(" s") for t in panel_labels())
    finally:
        gate.set()
    assert loading.MODELS.wait(10).state == READY
    assert not any("models" in t for t in panel_labels())


def test_panel_shows_a_failed_load_with_its_message(scene_with_a_segment, tiny_generator, monkeypatch):
    monkeypatch.setattr(loading, "MODELS", ModelLoader(CountingLoad(tiny_generator, fail="no space left")))
    loading.MODELS.start()
    assert loading.MODELS.wait(10).state == FAILED
    text = " ".join(panel_labels())
    assert "did not load" in text and "OSError: no space left" in text


@pytest.mark.parametrize("cores, want", [(1, 1), (2, 1), (3, 1), (4, 2), (8, 4), (64, 4)])
def test_automatic_threads(cores, want):
    assert threads.automatic_threads(cores) == want


def test_configure_torch_sets_the_threads(keep_threads):
    assert threads.configure_torch(3) == 3 and torch.get_num_threads() == 3
    assert threads.configure_torch(0) == threads.automatic_threads()
    assert torch.get_num_threads() == threads.automatic_threads()


def test_interop_threads_are_set_at_most_once_and_never_raise(keep_threads, monkeypatch):
    torch.ones(4) @ torch.ones(4)  # whatever ran before, the second call is too late for torch
    for _ in range(2):
        monkeypatch.setattr(threads, "_interop_tried", False)
        threads.configure_torch(2)
    assert torch.get_num_threads() == 2


def test_the_threads_preference_is_applied_when_core_is_first_imported(keep_threads, monkeypatch):
    monkeypatch.setattr(prefs, "preferences", lambda context=None: types.SimpleNamespace(threads=3))
    monkeypatch.setattr(addon, "_threads_applied", False)
    addon.import_core()
    assert torch.get_num_threads() == 3
    torch.set_num_threads(1)
    addon.import_core()  # only the first import sets them
    assert torch.get_num_threads() == 1


def test_changing_the_threads_preference_applies_it(keep_threads):
    prefs._threads_changed(types.SimpleNamespace(threads=2), bpy.context)
    assert torch.get_num_threads() == 2
    addon.register()
    try:
        prop = prefs.DIFFPHASE_AP_preferences.bl_rna.properties["threads"]
        assert (prop.default, prop.hard_min) == (0, 0)
    finally:
        addon.unregister()


def test_the_modal_bake_waits_for_the_models_with_the_window_live(scene_with_a_segment, tiny_generator,
                                                                   monkeypatch):
    """Pressed while the background load runs, the modal operator keeps returning to Blender (timer
    ticks say "loading models"), then makes the job and bakes, the models loaded once."""
    import types

    from diffusionphase_addon import generate as gen_mod

    gate = threading.Event()
    load = CountingLoad(tiny_generator, gate)
    monkeypatch.setattr(loading, "MODELS", ModelLoader(load))
    loading.MODELS.start()
    op = types.SimpleNamespace(report=lambda *a: None, _timer=None, _job=None, new_seed=False)
    for name in ("modal", "_stop", "_finish", "_failed"):
        setattr(op, name, types.MethodType(getattr(gen_mod.DIFFPHASE_OT_generate_bake, name), op))
    tick = types.SimpleNamespace(type="TIMER")
    try:
        assert op.modal(bpy.context, tick) == {"RUNNING_MODAL"}
        assert op._job is None and scene_with_a_segment.diffusionphase.status.startswith("loading models")
    finally:
        gate.set()
    assert loading.MODELS.wait(10).state == READY
    for _ in range(30):
        result = op.modal(bpy.context, tick)
        if result != {"RUNNING_MODAL"}:
            break
    assert result == {"FINISHED"} and len(load.calls) == 1
    assert scene_with_a_segment.diffusionphase.target.animation_data.action is not None
