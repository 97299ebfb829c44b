"""The headless batch job: BVH -> representation round trip -> baked .blend."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import bpy
import pytest

from diffusionphase_addon import batch
from diffusionphase_addon.bake import action_fcurves

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _run_batch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "diffusionphase_addon.batch", *args],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)


def test_batch_writes_a_blend_with_the_baked_clip(tmp_path, bvh_path, motion):
    out = tmp_path / "nested" / "scene.blend"
    proc = _run_batch("--bvh", str(bvh_path), "--fps", "20", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert out.is_file()
    # 12 frames at 30 fps span 11/30 s; at 20 fps that is frames 0..7 (t = 0 .. 0.35 s).
    frames = int((motion.num_frames - 1) / motion.fps * 20 + 1e-6) + 1
    J = motion.skeleton.num_joints
    summary = proc.stdout.strip().splitlines()[-1]
    assert summary.startswith(f"saved {out}: {frames} frames")
    assert f"{J} bones, {frames * (4 * J + 3)} keys" in summary
    mean_mm = float(re.search(r"round trip: mean ([0-9.]+) mm", proc.stdout).group(1))
    assert mean_mm < 0.1   # float32 features; decode(encode(m)) == m.canonicalized()

    bpy.ops.wm.open_mainfile(filepath=str(out))
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(obj.data.bones) == J
    action = obj.animation_data.action
    assert action is not None and action.name == "synthetic_clip"
    scene = bpy.context.scene
    assert tuple(action.frame_range) == (1, frames)
    assert (scene.frame_start, scene.frame_end) == (1, frames)
    assert scene.render.fps / scene.render.fps_base == pytest.approx(20.0)


def test_batch_reports_a_bad_file_without_a_traceback(tmp_path, capsys):
    # In-process (main() is what ``-m`` and ``blender --python`` run) to keep the suite fast.
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    out = tmp_path / "never.blend"
    assert batch.main(["--bvh", str(bad), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.startswith("diffusionphase batch: error: ") and "broken.bvh, line 3" in err
    assert err.count("\n") == 1
    assert not out.exists()
    assert batch.main(["--clip", "no_such_clip", "--corpus", str(tmp_path / "none.tar.xz"),
                       "--out", str(out)]) == 1
    assert "no such corpus archive" in capsys.readouterr().err


def test_parse_args_reads_after_double_dash(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["blender", "-b", "--python", "batch.py", "--",
                                      "--clip", "walk", "--out", "x.blend"])
    args = batch.parse_args()
    assert (args.clip, args.out, args.fps, args.bvh) == ("walk", "x.blend", None, None)  # the clip's own rate
    assert args.corpus == os.path.normpath(os.path.join(REPO_ROOT, "..", "shared", "data",
                                                        "bandai-namco-motion.tar.xz"))
    with pytest.raises(SystemExit):
        batch.parse_args(["--out", "x.blend"])      # needs --bvh or --clip
    with pytest.raises(SystemExit):
        batch.parse_args(["--clip", "walk", "--prompt", "a person walks", "--out", "x.blend"])  # one source


def test_batch_builds_its_request_as_the_generate_command_does():
    from core.cli import build_parser, request_from_args

    flags = ["--segment", "a person walks forward:3", "--segment", "a person waves:2.5", "--fps", "24",
             "--seed", "5", "--guidance", "2.0", "--blend", "0.3", "--switch-pose-weight", "0.6",
             "--cycle", "1.2", "--mode", "generate", "--no-cleanup"]
    from_batch = request_from_args(batch.parse_args(flags + ["--out", "x.blend"]))
    from_cli = request_from_args(build_parser().parse_args(["generate", *flags, "--out", "x.bvh"]))
    assert from_batch[0] == from_cli[0]  # the same segments
    keys = ("fps", "seed", "guidance", "blend", "switch_pose_weight", "start_pose", "join_pose", "cleanup")
    assert [getattr(from_batch[1], k) for k in keys] == [getattr(from_cli[1], k) for k in keys]
    assert from_batch[1].fps == 24.0 and from_batch[0][1].cycle == 1.2
    one = request_from_args(batch.parse_args(["--prompt", "a person jogs", "--out", "x.blend"]))
    assert one[0][0].seconds == 10.0 and one[1].fps == 30.0  # the generate command's defaults
    assert from_batch[1].cleanup is False and one[1].cleanup is True




def test_batch_generates_a_chain_with_the_shipped_models(tmp_path):
    out = tmp_path / "chain.blend"
    proc = _run_batch("--segment", "a person walks forward:2", "--segment", "a person waves:1.5",
                      "--fps", "24", "--out", str(out), "--preview", str(tmp_path / "chain.png"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    frames = 84  # 3.5 s at 24 fps
    assert f"saved {out}: {frames} frames" in proc.stdout
    assert "'a person walks forward'" in proc.stdout and (tmp_path / "chain.png").stat().st_size > 1000
    bpy.ops.wm.open_mainfile(filepath=str(out))
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    action = obj.animation_data.action
    assert tuple(action.frame_range) == (1, frames)
    assert bpy.context.scene.render.fps / bpy.context.scene.render.fps_base == pytest.approx(24.0)
    # A bad request fails before any work, with one line and no file.
    bad = _run_batch("--segment", "a person walks forward:0", "--out", str(tmp_path / "no.blend"))
    assert bad.returncode == 1 and "more than 0 seconds" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "no.blend").exists()


# --- Ctrl-C and SIGTERM (issue 14) ------------------------------------------------------------------------


def _raise(sig: int) -> None:
    """Deliver ``sig`` to this process now; refuse (test failure) where it would kill pytest."""
    import signal

    if signal.getsignal(sig) in (signal.SIG_DFL, signal.SIG_IGN, None):
        pytest.fail(f"{signal.Signals(sig).name} has no handler: it would kill the process, no clean-up runs")
    signal.raise_signal(sig)


def _interrupt_saving(monkeypatch, sig: int) -> None:
    """``bpy.ops.wm.save_as_mainfile`` as Blender stopped mid-save: ``<file>@`` half written, then ``sig``."""
    real = bpy.ops

    class Wm:
        def __getattr__(self, name):
            return getattr(real.wm, name)

        @staticmethod
        def save_as_mainfile(filepath, **_kw):
            with open(filepath + "@", "wb") as fh:  # Blender writes <file>@, then renames it
                fh.write(b"BLENDER-v500 (partial)")
            _raise(sig)
            raise AssertionError("the signal did not interrupt the save")

    class Ops:
        wm = Wm()

        def __getattr__(self, name):
            return getattr(real, name)

    monkeypatch.setattr(bpy, "ops", Ops())


@pytest.mark.parametrize("preview", [False, True])
@pytest.mark.parametrize("sig_name", ["SIGINT", "SIGTERM"])
def test_batch_interrupted_while_saving_says_what_was_written(tmp_path, bvh_path, monkeypatch, capsys,
                                                              sig_name, preview):
    import signal

    sig = getattr(signal, sig_name)
    out, png = tmp_path / "scene.blend", tmp_path / "strip.png"
    _interrupt_saving(monkeypatch, sig)
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        rc = batch.main(["--bvh", str(bvh_path), "--out", str(out)] + (["--preview", str(png)] if preview else []))
    except KeyboardInterrupt:
        pytest.fail("the interruption escaped main() (a traceback on the console)")
    assert rc == 128 + sig
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    err = capsys.readouterr().err
    expected = f"the preview {png} was written, {out} was not" if preview else "nothing was written"
    assert err == f"diffusionphase batch: interrupted; {expected}\n"
    assert sorted(os.listdir(tmp_path)) == sorted(["synthetic_clip.bvh"] + (["strip.png"] if preview else []))


def _handles_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a SIGTERM handler installed (``SigCgt`` of /proc/PID/status)."""
    import signal

    try:
        with open(f"/proc/{pid}/status") as fh:
            caught = next(int(line.split()[1], 16) for line in fh if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught >> (signal.SIGTERM - 1) & 1)


def test_ctrl_c_during_the_batch_prints_one_line_and_exits_130(tmp_path):
    import signal
    import time

    out = tmp_path / "jog.blend"
    proc = subprocess.Popen([sys.executable, "-m", "diffusionphase_addon.batch", "--prompt", "a person jogs",
                             "--seconds", "60", "--mode", "generate", "--out", str(out)],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60  # until the batch has its handlers (the work is then under way), bounded
        while time.monotonic() < end and proc.poll() is None and not _handles_sigterm(proc.pid):
            time.sleep(0.05)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    # Before it, only the progress line (tqdm's \r updates) may be on stderr.
    assert stderr.endswith("\n") and stderr.count("\n") <= 2, stderr
    assert stderr.strip().splitlines()[-1].rsplit("\r", 1)[-1] == \
        "diffusionphase batch: interrupted; nothing was written"
    assert os.listdir(tmp_path) == []


# --- refused before any work (issue 14, B and C) ----------------------------------------------------------


@pytest.mark.parametrize("which", ["--out", "--preview"])
@pytest.mark.parametrize("where", ["under a file", "a folder", "in /proc"])
def test_batch_refuses_an_unwritable_output_before_any_work(tmp_path, bvh_path, monkeypatch, capsys, which, where):
    if where == "in /proc" and not os.path.isdir("/proc"):
        pytest.skip("no /proc here")
    ext = ".blend" if which == "--out" else ".png"
    (tmp_path / "a_file").write_text("x")
    (tmp_path / f"folder{ext}").mkdir()
    bad = {"under a file": str(tmp_path / "a_file" / f"x{ext}"), "a folder": str(tmp_path / f"folder{ext}"),
           "in /proc": f"/proc/x{ext}"}[where]
    monkeypatch.setattr(batch, "load_motion", lambda args: pytest.fail("the clip was read before the check"))
    out = bad if which == "--out" else str(tmp_path / "ok.blend")
    preview = ["--preview", bad] if which == "--preview" else []
    assert batch.main(["--bvh", str(bvh_path), "--out", out] + preview) == 1
    err = capsys.readouterr().err
    assert err.startswith("diffusionphase batch: error: ") and err.count("\n") == 1 and bad in err, err
    assert not os.path.exists(tmp_path / "ok.blend")


@pytest.mark.parametrize("out", ["x.bvh", "e10.txt", "scene", "scene.blend1", "out.blend/x.bvh"])
@pytest.mark.parametrize("source", [["--clip", "walk"], ["--segment", "a person walks forward:6"]])
def test_batch_refuses_an_out_that_is_not_a_blend(tmp_path, monkeypatch, capsys, out, source):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(batch, "load_generator", lambda args: pytest.fail("the models loaded before the check"))
    monkeypatch.setattr(batch, "load_motion", lambda args: pytest.fail("the clip was read before the check"))
    assert batch.main([*source, "--out", out]) == 1
    err = capsys.readouterr().err
    assert err == f"diffusionphase batch: error: --out must name a .blend file (the scene is saved as one), got {out!r}\n"
    assert os.listdir(tmp_path) == []
    assert batch.parse_args(["--clip", "walk", "--out", "Scene.BLEND"]).out == "Scene.BLEND"


@pytest.mark.parametrize("source", [["--clip", "walk"], ["--bvh", "walk.bvh"], ["--prompt", "a person walks"]])
def test_batch_refuses_a_frame_rate_above_core_s_cap(capsys, source):
    from core.synthesis import MAX_FPS

    for fps in ("1000", str(MAX_FPS + 0.5), "0", "-1", "nan", "inf"):
        with pytest.raises(SystemExit) as exc:
            batch.parse_args([*source, "--fps", fps, "--out", "x.blend"])
        assert exc.value.code == 2
        assert f"--fps must be above 0 and at most {MAX_FPS:g}, got {float(fps):g}" in capsys.readouterr().err
    assert batch.parse_args([*source, "--fps", f"{MAX_FPS:g}", "--out", "x.blend"]).fps == MAX_FPS


@pytest.mark.parametrize("flags, message", [
    (["--seed", "-1"], "seed must be a whole number from 0 to 2147483647, got -1"),
    (["--seed", str(10**30)], "seed must be a whole number from 0 to 2147483647"),
    (["--guidance", "nan"], "guidance scale must be a number of 0 or more"),
    (["--segment", "walk:6 hours"], "unit we do not read"),
])
def test_batch_refuses_bad_options_in_one_line_before_the_models_load(flags, message, tmp_path, monkeypatch,
                                                                      capsys):
    from core.generator import PhaseGenerator

    def no_models(*args, **kwargs):
        raise AssertionError("the models were loaded for a request that was bad from the start")

    monkeypatch.setattr(PhaseGenerator, "shipped", classmethod(no_models))
    source = [] if "--segment" in flags else ["--prompt", "a person walks forward"]
    assert batch.main([*source, *flags, "--out", str(tmp_path / "x.blend")]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "x.blend").exists()


# --- the batch makes the panel's scene (issue 17, point 7) ------------------------------------------------


@pytest.fixture
def tiny_batch(monkeypatch, tiny_generator):
    """The batch on the tiny random models (the plumbing is what is tested); the add-on unregistered after."""
    import diffusionphase_addon as addon

    monkeypatch.setattr(batch, "load_generator", lambda args: tiny_generator)
    yield
    addon.unregister()


def _fcurves(action):
    return list(action_fcurves(action))


def test_batch_saves_the_scene_the_panel_makes(tmp_path, tiny_batch, capsys):
    from diffusionphase_addon.props import MARKER_PREFIX

    out = tmp_path / "walk_wave.blend"
    assert batch.main(["--segment", "a person walks forward:1", "--segment", "a person waves:0.5", "--fps", "24",
                       "--seed", "3", "--guidance", "2", "--blend", "0.25", "--no-cleanup", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    # Segment lines as `python -m core generate` prints them: the motion's 0-based first frame.
    lines = [line for line in captured.out.splitlines() if "frames  cycle" in line]
    assert [line.split()[:2] for line in lines] == [["0", "24"], ["24", "12"]]
    assert "generating" in captured.err  # the progress bar, on stderr

    bpy.ops.wm.open_mainfile(filepath=str(out))
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == pytest.approx(24.0)
    markers = sorted((m.frame, m.name) for m in scene.timeline_markers)
    assert markers == [(1, MARKER_PREFIX + "a person walks forward"), (25, MARKER_PREFIX + "a person waves")]
    settings = scene.diffusionphase
    assert [(s.prompt, s.seconds, s.mode, s.loop) for s in settings.segments] == \
        [("a person walks forward", 1.0, "repeat", False), ("a person waves", 0.5, "repeat", False)]
    assert (settings.seed, settings.use_model_guidance, settings.guidance, settings.blend, settings.cleanup) == \
        (3, False, 2.0, 0.25, False)
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert settings.target == obj
    action = obj.animation_data.action
    assert action.name == "a person walks forward + a person waves"
    assert tuple(action.frame_range) == (1, 36) and (scene.frame_start, scene.frame_end) == (1, 36)
    assert not any(m.type == "CYCLES" for fc in _fcurves(action) for m in fc.modifiers)  # not a loop


def test_batch_once_flag_is_the_panel_s_play_setting(tmp_path, tiny_batch):
    out = tmp_path / "bow.blend"
    assert batch.main(["--prompt", "a person bows", "--seconds", "1", "--once", "--out", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert [seg.play for seg in bpy.context.scene.diffusionphase.segments] == ["once"]


def test_batch_nearest_caption_flag_is_the_panel_s_read_as_caption_setting(tmp_path, tiny_batch):
    for argv, nearest in (([], False), (["--nearest-caption"], True)):
        out = tmp_path / f"walk{len(argv)}.blend"
        assert batch.main(["--prompt", "a person walks", "--seconds", "1", *argv, "--out", str(out)]) == 0
        bpy.ops.wm.open_mainfile(filepath=str(out))
        assert bpy.context.scene.diffusionphase.read_as_caption is nearest


def test_batch_loop_gets_the_panel_s_cycles_modifiers(tmp_path, tiny_batch):
    out = tmp_path / "jog_loop.blend"
    assert batch.main(["--prompt", "a person jogs", "--seconds", "1", "--loop", "--out", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    scene = bpy.context.scene
    (seg,) = scene.diffusionphase.segments
    assert (seg.prompt, seg.seconds, seg.loop) == ("a person jogs", 1.0, True)
    assert [m.frame for m in scene.timeline_markers] == [1]
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    curves = _fcurves(obj.animation_data.action)
    assert curves and all(any(m.type == "CYCLES" for m in fc.modifiers) for fc in curves)


def test_batch_plays_flags_the_panel_cannot_hold_and_says_so(tmp_path, tiny_batch, capsys):
    out = tmp_path / "slow.blend"
    assert batch.main(["--prompt", "a person walks forward", "--seconds", "1", "--cycle", "0.8",
                       "--guidance", "0.5", "--continue-pose-weight", "0.123", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "cycle 0.80 s" in captured.out  # the motion follows the request, as `core generate` does
    assert "note: --cycle has no field in the panel" in captured.err
    assert "note: --continue-pose-weight has no field in the panel" in captured.err
    assert "note: --guidance 0.5 is outside the panel's range; the scene's settings hold 1" in captured.err
    bpy.ops.wm.open_mainfile(filepath=str(out))
    assert [s.prompt for s in bpy.context.scene.diffusionphase.segments] == ["a person walks forward"]


@pytest.mark.parametrize("where", ["under a file", "not a blend"])
def test_batch_refuses_a_bad_out_before_generating(tmp_path, monkeypatch, capsys, where):
    from core.generator import PhaseGenerator

    def no_models(*args, **kwargs):
        raise AssertionError("the models were loaded for an --out that cannot be written")

    monkeypatch.setattr(PhaseGenerator, "shipped", classmethod(no_models))
    monkeypatch.setattr(batch, "load_generator", no_models)
    (tmp_path / "a_file").write_text("x")
    out = str(tmp_path / "a_file" / "x.blend") if where == "under a file" else str(tmp_path / "e10.txt")
    rc = batch.main(["--segment", "a person walks forward:6", "--segment", "a person waves:4", "--out", out])
    assert rc == 1
    err = capsys.readouterr().err
    assert err.startswith("diffusionphase batch: error: ") and err.count("\n") == 1 and out in err, err
    assert "generating" not in err
    assert os.listdir(tmp_path) == ["a_file"]


def test_a_bvh_keeps_its_own_frame_rate_unless_fps_is_given(tmp_path, bvh_path, motion, capsys):
    out = tmp_path / "clip.blend"
    assert motion.fps == 30.0
    assert batch.main(["--bvh", str(bvh_path), "--out", str(out)]) == 0
    assert f"saved {out}: {motion.num_frames} frames" in capsys.readouterr().out
    bpy.ops.wm.open_mainfile(filepath=str(out))
    scene = bpy.context.scene
    assert scene.render.fps / scene.render.fps_base == pytest.approx(30.0)
    (obj,) = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert tuple(obj.animation_data.action.frame_range) == (1, motion.num_frames)
