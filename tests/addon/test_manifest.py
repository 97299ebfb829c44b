"""The repository root is a valid Blender extension, and its build installs and works.

``blender_ext.py`` ships inside the ``bpy`` wheel (Blender's own extension
CLI).  Installing runs in a subprocess because ``BLENDER_USER_RESOURCES``
must be set before ``bpy`` is imported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile

import bpy
import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BLENDER_EXT = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli",
                           "blender_ext.py")


def _ext(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, BLENDER_EXT, *args], capture_output=True, text=True,
                          timeout=120)


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    proc = _ext("build", "--source-dir", REPO_ROOT, "--output-dir", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (zip_path,) = out.glob("*.zip")
    return zip_path


def test_manifest_validates():
    assert os.path.isfile(BLENDER_EXT)
    proc = _ext("validate", REPO_ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_build_ships_core_and_addon_but_no_tests(built_zip):
    assert built_zip.name == "diffusionphase-0.1.0.zip"
    with zipfile.ZipFile(built_zip) as zf:
        names = zf.namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "core/__init__.py" in names and "core/motion.py" in names
    assert "diffusionphase_addon/__init__.py" in names and "diffusionphase_addon/bake.py" in names
    for kind in ("autoencoder", "diffusion", "evaluator"):  # the shipped models, cards and all
        assert {f"models/{kind}/config.json", f"models/{kind}/model.safetensors", f"models/{kind}/README.md"} <= set(names)
    banned = ("tests/", "benchmarks/", ".venv/", ".venv-clip/", ".ci/", "scripts/", ".git", "dist/", "out/",
              "cache/")
    assert not [n for n in names if n.startswith(banned)]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]


_INSTALL = r"""
import json, os, sys
import bpy
zip_path, bvh_path = sys.argv[1], sys.argv[2]
result = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True)
name = "bl_ext.user_default.diffusionphase"
bpy.ops.wm.read_homefile(use_empty=True)
imported = bpy.ops.diffphase.import_bvh(filepath=bvh_path)
import core
obj = bpy.context.active_object
print("RESULT " + json.dumps({
    "panel": hasattr(bpy.types, "DIFFPHASE_PT_main"),
    "prefs": bpy.context.preferences.addons[name].preferences is not None,
    "install": sorted(result),
    "enabled": name in bpy.context.preferences.addons,
    "module": sys.modules[name].__file__,
    "core": core.__file__,
    "import": sorted(imported),
    "bones": len(obj.data.bones),
    "frames": list(obj.animation_data.action.frame_range),
}))
"""


def test_built_zip_installs_enables_and_imports(built_zip, tmp_path, bvh_path, motion):
    user = tmp_path / "user_resources"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", _INSTALL, str(built_zip), str(bvh_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    info = json.loads(line[len("RESULT "):])
    assert info["install"] == ["FINISHED"] and info["enabled"] and info["panel"] and info["prefs"]
    # Loaded from the installed copy, core included, not from this checkout.
    assert info["module"].startswith(str(user)) and info["core"].startswith(str(user))
    assert info["import"] == ["FINISHED"]
    assert info["bones"] == motion.skeleton.num_joints
    assert info["frames"] == [1.0, float(motion.num_frames)]
