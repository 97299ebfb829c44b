"""The Python packages the add-on needs inside Blender: which are missing, and installing them.

One list says what ``core`` needs at run time: ``requirements-runtime.txt``
at the extension root (shipped in the zip).  :func:`missing` checks it by
import name without importing anything (``importlib.util.find_spec``), so
the preferences and the operators name exactly the packages a user lacks,
by the names pip knows them by.

:class:`Install` runs Blender's own Python (``sys.executable``) as
``python -m pip install --target NEW -r requirements-runtime.txt`` in a
subprocess, where ``NEW`` is a fresh folder beside the dependency folder;
only when pip succeeds is ``NEW`` swapped in for the old folder, so a failed
or cancelled install leaves whatever worked before as it was.

No ``bpy`` here: the operator that drives an :class:`Install` is in
``prefs.py``.
"""

from __future__ import annotations

import collections
import importlib.util
import os
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass

EXTENSION_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNTIME_REQUIREMENTS = os.path.join(EXTENSION_ROOT, "requirements-runtime.txt")

# pip name -> import name, where the import name is not the pip name with "-" written "_".
IMPORT_NAMES: dict[str, str] = {}

_NAME = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)")


class DependencyError(Exception):
    """The runtime requirements cannot be read, or installing them failed; the text says why."""


@dataclass(frozen=True)
class Requirement:
    """One line of the requirements file: ``spec`` as pip takes it, ``name`` (pip), ``module`` (import)."""

    spec: str
    name: str
    module: str


def runtime_requirements(path: str | None = None) -> list[Requirement]:
    """The requirements in ``path`` (default :data:`RUNTIME_REQUIREMENTS`), in file order.

    Raises:
        DependencyError: the file cannot be read or has a line that is not ``name[specifier]``.
    """
    path = path or RUNTIME_REQUIREMENTS
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as err:
        raise DependencyError(f"cannot read the add-on's dependency list {path} ({err.strerror}); "
                              "reinstall the extension") from None
    out = []
    for number, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        match = _NAME.match(line)
        if line.startswith("-") or match is None:
            raise DependencyError(f"{path}, line {number}: {raw.strip()!r} is not a package requirement")
        name = match.group(1)
        out.append(Requirement(line, name, IMPORT_NAMES.get(name.lower(), name.replace("-", "_"))))
    return out


def _importable(module: str) -> bool:
    try:  # a module already imported gives its own spec back
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a broken parent, or a module without __spec__
        return False


def missing(requirements: list[Requirement] | None = None) -> list[Requirement]:
    """The requirements whose module cannot be found on ``sys.path`` (nothing is imported)."""
    requirements = runtime_requirements() if requirements is None else requirements
    return [r for r in requirements if not _importable(r.module)]


def missing_message(absent: list[Requirement]) -> str:
    """One line for the user naming exactly the ``absent`` packages, by their pip names."""
    names = ", ".join(r.name for r in absent)
    return (f"DiffusionPhase needs the Python package{'s' if len(absent) > 1 else ''} {names} in "
            "Blender's Python: press Install Dependencies in the add-on's preferences, or set "
            "Site-packages there to a folder that has them")


def pip_command(requirements_file: str, target: str) -> list[str]:
    """Blender's Python running pip: install ``requirements_file`` into the folder ``target``."""
    return [sys.executable, "-m", "pip", "install", "--disable-pip-version-check", "--no-input",
            "--target", target, "-r", requirements_file]


class Install:
    """``pip install --target`` into a fresh folder, swapped in for ``target`` only on success.

    Drive it with :meth:`start` and :meth:`poll` until :attr:`done`, then
    :meth:`finish` (a modal operator does, on a timer), or call :meth:`run`
    (start, :meth:`wait`, finish: headless).  :meth:`cancel` stops pip and removes
    the fresh folder.  ``target`` is never touched until pip has succeeded.
    """

    def __init__(self, target: str, requirements_file: str | None = None) -> None:
        self.target = os.path.abspath(target)
        self.requirements_file = requirements_file or RUNTIME_REQUIREMENTS
        self.lines: collections.deque[str] = collections.deque(maxlen=400)
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self._staging: str | None = None
        self._eof = False

    @property
    def done(self) -> bool:
        return self._proc is not None and self._eof and self._proc.poll() is not None

    @property
    def last_line(self) -> str:
        return self.lines[-1] if self.lines else ""

    def start(self) -> None:
        """Start pip (raises :class:`DependencyError` if it cannot be started)."""
        runtime_requirements(self.requirements_file)  # a bad or missing list fails here, not in pip
        parent = os.path.dirname(self.target)
        try:
            os.makedirs(parent, exist_ok=True)
            self._staging = tempfile.mkdtemp(prefix=os.path.basename(self.target) + ".new-", dir=parent)
        except OSError as err:
            raise DependencyError(f"cannot make a folder in {parent} for the dependencies "
                                  f"({err.strerror})") from None
        command = pip_command(self.requirements_file, self._staging)
        try:
            self._proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, text=True, errors="replace")
        except OSError as err:
            self._remove_staging()
            raise DependencyError(f"cannot run Blender's Python ({command[0]}): {err.strerror}") from None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            self._queue.put(line.rstrip())
        self._queue.put(None)

    def poll(self) -> list[str]:
        """The output lines since the last call (never blocks)."""
        new = []
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                break
            if line is None:
                self._eof = True
            elif line:
                new.append(line)
        self.lines.extend(new)
        return new

    def finish(self) -> str:
        """After :attr:`done`: swap the new folder in and return ``target``.

        Raises:
            DependencyError: pip failed (the message carries its last lines) or the swap
                failed; the previous folder is kept either way.
        """
        assert self._proc is not None and self.done
        self.poll()
        code = self._proc.returncode
        if code != 0:
            self._remove_staging()
            tail = " | ".join(list(self.lines)[-3:]) or "no output"
            raise DependencyError(f"installing the dependencies failed (pip exit code {code}): {tail}")
        return self._swap()

    def wait(self) -> None:
        """Block until pip has ended (after :meth:`start`)."""
        assert self._proc is not None and self._reader is not None
        self._reader.join()
        self._proc.wait()
        self.poll()

    def run(self) -> str:
        """:meth:`start`, :meth:`wait`, :meth:`finish` (blocking)."""
        self.start()
        self.wait()
        return self.finish()

    def cancel(self) -> None:
        """Stop pip and remove the new folder; the previous one stays."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._remove_staging()

    def _swap(self) -> str:
        assert self._staging is not None
        old = self.target + ".old"
        try:
            if os.path.lexists(old):
                shutil.rmtree(old)
            had_old = os.path.lexists(self.target)
            if had_old:
                os.rename(self.target, old)
        except OSError as err:
            self._remove_staging()
            raise DependencyError(f"cannot replace {self.target} ({err.strerror}); restart Blender "
                                  "and install again") from None
        try:
            os.rename(self._staging, self.target)
        except OSError as err:
            if had_old:
                os.rename(old, self.target)
            self._remove_staging()
            raise DependencyError(f"cannot move the new dependencies into {self.target} "
                                  f"({err.strerror}); the previous ones are kept") from None
        self._staging = None
        shutil.rmtree(old, ignore_errors=True)
        importlib.invalidate_caches()
        return self.target

    def _remove_staging(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
