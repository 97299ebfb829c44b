"""Ctrl-C and SIGTERM on the command line (issue 14): the clean-up runs, the message says what was written.

In-process tests stand in for a signal at a chosen moment by raising it (``signal.raise_signal``) from a
wrapped write step; the subprocess tests send a real one to ``python -m core``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import matplotlib.figure
import pytest

from core import cli

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _raise(sig: int) -> None:
    """Deliver ``sig`` to this process now; refuse (test failure) where it would kill pytest or escape."""
    handler = signal.getsignal(sig)
    if handler in (signal.SIG_DFL, signal.SIG_IGN, None):
        pytest.fail(f"{signal.Signals(sig).name} has no handler: it would kill the process, no clean-up runs")
    signal.raise_signal(sig)


@pytest.fixture
def tiny_cli(tiny_generator, monkeypatch):
    """``python -m core generate`` in-process with the tiny test generator (fast; the files, not the motion)."""
    monkeypatch.setattr(cli, "generator_from_args", lambda args: tiny_generator)

    def run(*argv):
        try:
            return cli.main(["generate", "a person walks forward", "--seconds", "2", *argv])
        except KeyboardInterrupt:
            pytest.fail("the interruption escaped main()")
    return run


def _interrupt_replace(monkeypatch, sig: int, when) -> None:
    """Deliver ``sig`` when ``os.replace(src, dst)`` is about to move a finished temporary file for which
    ``when(src, dst)`` holds (the file is complete, not yet in place)."""
    real = os.replace

    def replace(src, dst, *a, **kw):
        if when(os.fspath(src), os.fspath(dst)):
            _raise(sig)
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("ext", [".bvh", ".npz"])
def test_interrupt_while_writing_the_motion_leaves_nothing(tmp_path, tiny_cli, monkeypatch, capsys, sig, ext):
    out = tmp_path / f"out{ext}"
    _interrupt_replace(monkeypatch, sig, lambda src, dst: src != dst and dst.startswith(str(tmp_path)))
    assert tiny_cli("--out", str(out), "--preview", str(tmp_path / "x.png")) == 128 + sig
    assert sorted(os.listdir(tmp_path)) == []     # no .part, .tmp.bvh, .tmp.npz
    assert capsys.readouterr().err.strip().splitlines()[-1] == "interrupted; nothing was written"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_while_drawing_the_preview_says_the_motion_was_written(tmp_path, tiny_cli, monkeypatch,
                                                                         capsys, sig):
    out, png, gif = tmp_path / "out.bvh", tmp_path / "x.png", tmp_path / "y.gif"
    real = matplotlib.figure.Figure.savefig

    def savefig(self, *a, **kw):  # the PNG is drawn, not yet in place
        real(self, *a, **kw)
        _raise(sig)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    assert tiny_cli("--out", str(out), "--preview", str(png), "--preview", str(gif)) == 128 + sig
    assert sorted(os.listdir(tmp_path)) == ["out.bvh"]
    assert out.read_text().startswith("HIERARCHY")
    assert (capsys.readouterr().err.strip().splitlines()[-1]
            == f"interrupted; {out} was written, the previews {png} and {gif} were not")


def test_interrupt_after_the_first_preview(tmp_path, tiny_cli, monkeypatch, capsys):
    out, png, gif = tmp_path / "out.bvh", tmp_path / "x.png", tmp_path / "y.gif"
    _interrupt_replace(monkeypatch, signal.SIGINT, lambda src, dst: dst == str(gif))
    assert tiny_cli("--out", str(out), "--preview", str(png), "--preview", str(gif)) == 130
    assert sorted(os.listdir(tmp_path)) == ["out.bvh", "x.png"]
    assert (capsys.readouterr().err.strip().splitlines()[-1]
            == f"interrupted; {out} and the preview {png} were written, the preview {gif} was not")


def test_an_old_file_kept_by_an_interruption_is_not_called_written(tmp_path, tiny_cli, monkeypatch, capsys):
    out = tmp_path / "out.bvh"
    out.write_text("old\n")
    _interrupt_replace(monkeypatch, signal.SIGINT, lambda src, dst: dst == str(out))
    assert tiny_cli("--out", str(out)) == 130
    assert out.read_text() == "old\n" and sorted(os.listdir(tmp_path)) == ["out.bvh"]
    assert capsys.readouterr().err.strip().splitlines()[-1] == "interrupted; nothing was written"


def test_the_signal_handlers_are_restored(tmp_path, tiny_cli):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    assert tiny_cli("--out", str(tmp_path / "out.bvh")) == 0
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_an_interrupt_lost_in_a_finalizer_stops_the_next_step(monkeypatch):
    """A signal that lands while a ``__del__`` runs has its raise dropped by Python ("Exception
    ignored in ..."); the work must still stop, at the next step of its progress."""
    lost = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: lost.append(info.exc_type))

    class Finalized:
        def __del__(self):
            signal.raise_signal(signal.SIGINT)  # the handler raises here, where Python drops it

    steps = []

    def work():
        for i in range(1, 4):
            steps.append(i)
            if i == 1:
                Finalized()  # collected at once: the interrupt is lost in its finalizer
            yield i, 3

    with pytest.raises(cli.Interrupted) as caught:
        with cli.interrupt_signals():
            cli.progress(work(), "generating", unit="sample")
    assert lost == [cli.Interrupted]  # the handler's own raise was indeed lost
    assert caught.value.signum == signal.SIGINT and steps == [1]  # stopped before the next step
    cli.check_interrupted()  # outside the context nothing is pending any more


# --- real signals, python -m core in a subprocess --------------------------------------------------------


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


def _started(path) -> bool:
    return os.path.exists(path) and "generating" in open(path, errors="replace").read()


def test_sigterm_during_generation_with_the_shipped_models(tmp_path):
    out, png = tmp_path / "out" / "walk.bvh", tmp_path / "out" / "walk.png"
    err = tmp_path / "stderr.txt"
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "core", "generate", "a person walks forward",
                                 "--seconds", "120", "--mode", "generate", "--out", str(out), "--preview", str(png)],
                                cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=fh)
        try:
            _wait_for(lambda: _started(err) or proc.poll() is not None, 120, "the progress bar")
            assert proc.poll() is None, open(err).read()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = open(err).read()
    assert rc == 128 + signal.SIGTERM, text
    assert "Traceback" not in text
    assert text.strip().splitlines()[-1].rsplit("\r", 1)[-1] == "interrupted; nothing was written"
    assert not (tmp_path / "out").exists() or os.listdir(tmp_path / "out") == []


# --- python -m core data build: the worker processes end with the parent ----------------------------------


@pytest.fixture(scope="module")
def long_clips(tmp_path_factory):
    """12 captioned clips of 2000 frames: a build that runs several seconds with its two workers busy."""
    import json

    import synth

    src = tmp_path_factory.mktemp("long") / "src"
    src.mkdir()
    text = synth.bandai_like_bvh(frames=2000)
    names = [f"walk_{i:02d}.bvh" for i in range(12)]
    for name in names:
        synth.write(text, src / name)
    (src / "captions.json").write_text(json.dumps({n: ["a person walks forward"] for n in names}))
    return src


def _children(pid: int) -> list[int]:
    kids = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return kids
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/children") as fh:
                kids += [int(k) for k in fh.read().split()]
        except OSError:
            pass
    return kids


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("how", ["SIGTERM to the parent", "Ctrl-C to the process group"])
def test_interrupted_build_ends_its_workers_and_leaves_no_cache(tmp_path, long_clips, how):
    out = tmp_path / "cache"
    err = tmp_path / "stderr.txt"
    sig = signal.SIGTERM if how.startswith("SIGTERM") else signal.SIGINT
    kids: set[int] = set()
    with open(err, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "core", "data", "build", "--source", str(long_clips),
                                 "--out", str(out), "--workers", "2"],
                                cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True)
        try:
            _wait_for(lambda: len(_children(proc.pid)) >= 2 or proc.poll() is not None, 60, "the two workers")
            time.sleep(0.3)  # both at work
            kids.update(_children(proc.pid))
            assert proc.poll() is None and len(kids) >= 2, open(err).read()
            if sig == signal.SIGTERM:
                proc.send_signal(sig)
            else:
                os.killpg(proc.pid, sig)  # what the terminal does on Ctrl-C
            rc = proc.wait(timeout=15)
            _wait_for(lambda: not any(_alive(k) for k in kids), 5, "the workers to end with the parent")
        finally:
            for k in kids:  # never leave orphans behind, whatever failed
                if _alive(k):
                    os.kill(k, signal.SIGKILL)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = open(err).read()
    assert rc == 128 + sig, text
    assert "Traceback" not in text, text
    assert text.strip().splitlines()[-1].rsplit("\r", 1)[-1] == "interrupted; nothing was written"
    assert os.listdir(tmp_path) == ["stderr.txt"]  # no cache, no .building-* / .old-* folder


# --- outputs that cannot be written are refused before any work (issue 14, B) ----------------------------


def _unwritable(tmp_path) -> dict[str, str]:
    """Paths no one can write, root included (permission bits do not stop root)."""
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "folder.bvh").mkdir()
    paths = {"under a file": str(tmp_path / "a_file" / "sub" / "x"), "a folder": str(tmp_path / "folder.bvh")}
    if os.path.isdir("/proc"):
        paths["in /proc"] = "/proc/x"
    return paths


@pytest.mark.parametrize("which", ["--out", "--preview"])
@pytest.mark.parametrize("where", ["under a file", "a folder", "in /proc"])
def test_generate_refuses_an_unwritable_output_before_any_work(tmp_path, monkeypatch, capsys, which, where):
    paths = _unwritable(tmp_path)
    if where not in paths:
        pytest.skip("no /proc here")
    bad = paths[where]
    if not bad.endswith(".bvh"):
        bad += ".bvh" if which == "--out" else ".png"
    elif which == "--preview":
        os.rename(bad, bad[:-4] + ".png")
        bad = bad[:-4] + ".png"
    monkeypatch.setattr(cli, "generator_from_args", lambda args: pytest.fail("the model loaded before the check"))
    argv = ["generate", "a person walks", "--out", str(tmp_path / "ok.bvh") if which == "--preview" else bad]
    if which == "--preview":
        argv += ["--preview", bad]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and bad in err, err
    assert not os.path.exists(tmp_path / "ok.bvh")


def test_interrupted_training_says_the_checkpoint_was_not_written_and_where_it_resumes(tiny_cache, tmp_path,
                                                                                     monkeypatch, capsys):
    from core.cli import main as cli_main
    from core.train.common import Trainer

    def stop_at_step_4(self, step):
        if step == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "after_step", stop_at_step_4)
    out, work = tmp_path / "ae", tmp_path / "work"
    args = ["train", "autoencoder", "--config", "tiny", "--set", "steps=6", "--set", "val_every=3",
            "--dataset", tiny_cache, "--out", str(out), "--work", str(work)]
    assert cli_main(args) == 130
    err = capsys.readouterr().err
    assert f"interrupted; the checkpoint {out} was not written; the run resumes from {work / 'resume.pt'}" in err
    assert not out.exists() and (work / "resume.pt").exists()
    monkeypatch.undo()
    assert cli_main(args) == 0 and out.exists()  # started again, it finishes from the resume file
