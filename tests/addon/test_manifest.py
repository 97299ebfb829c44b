"""The repository root is a valid Blender extension, and its build installs and works.

``blender_ext.py`` ships inside the ``bpy`` wheel (Blender's own extension
CLI).  Installing runs in a subprocess because ``BLENDER_USER_RESOURCES``
must be set before ``bpy`` is imported.

The zip is lean (``[build] paths_exclude_pattern``): no training code, no
evaluation protocol, no evaluator weights.  Two checks that nothing the
add-on needs was left out: every shipped module's imports (module level and
inside functions) resolve inside the zip, and Generate & Bake (shipped
models, onto a Rigify meta-rig: the retargeting path), Import BVH and the
batch script all run from the built zip alone.
"""

from __future__ import annotations

import ast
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
    for kind in ("autoencoder", "diffusion"):  # the models the add-on loads, cards and all
        assert {f"models/{kind}/config.json", f"models/{kind}/model.safetensors", f"models/{kind}/README.md"} <= set(names)
    assert "requirements-runtime.txt" in names  # what Install Dependencies installs
    banned = ("tests/", "benchmarks/", ".venv/", ".venv-clip/", ".ci/", "scripts/", ".git", "dist/", "out/",
              "cache/", "models/evaluator/", "core/train/", "core/baseline.py", "core/eval.py", "core/evaluator.py",
              "core/metrics.py", "core/data/build.py", "core/data/dataset.py", "core/__main__.py",
              "requirements.txt", "requirements-clip.txt", "pytest.ini")
    assert not [n for n in names if n.startswith(banned)]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]


# What the batch (diffusionphase_addon/batch.py) takes from core.cli; the rest of the CLI (train,
# eval, data build) is the repository's, and its modules are not shipped.
_CLI_USED = ("add_request_arguments", "request_from_args", "generator_from_args", "check_writable",
             "Outputs", "interrupt_signals")


def _imports(node: ast.AST, package: str) -> set[str]:
    """Every module ``node`` imports, anywhere inside it, as absolute names (plus ``from`` targets)."""
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                parts = package.split(".")[:len(package.split(".")) - n.level + 1]
                base = ".".join(parts + ([n.module] if n.module else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in n.names}
    return out


def _cli_imports(tree: ast.Module) -> set[str]:
    """The imports of the module level of core/cli.py and of the functions in ``_CLI_USED``, and of
    every function of cli.py those call, transitively."""
    defs = {n.name: n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    top = [n for n in tree.body if not isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    out = _imports(ast.Module(top, []), "core")
    todo, seen = list(_CLI_USED), set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        out |= _imports(defs[name], "core")
        todo += [n.id for n in ast.walk(defs[name]) if isinstance(n, ast.Name) and n.id in defs]
    return out


def _is_module(name: str) -> bool:
    path = os.path.join(REPO_ROOT, *name.split("."))
    return os.path.isfile(path + ".py") or os.path.isfile(os.path.join(path, "__init__.py"))


def test_every_module_the_zip_ships_imports_only_what_it_ships(built_zip):
    with zipfile.ZipFile(built_zip) as zf:
        sources = {n: zf.read(n).decode() for n in zf.namelist() if n.endswith(".py")}
    ours = {n[:-len(".py")].replace("/", ".").removesuffix(".__init__") for n in sources}
    ours.discard("__init__")
    lacking = {}
    for name, text in sources.items():
        if name == "__init__.py":
            continue
        module = name[:-len(".py")].replace("/", ".")
        package = module.removesuffix(".__init__") if name.endswith("__init__.py") else module.rpartition(".")[0]
        tree = ast.parse(text)
        wanted = _cli_imports(tree) if name == "core/cli.py" else _imports(tree, package)
        # A name under our packages must be a shipped module, or a name inside one (not a module
        # of the repository that the zip lacks).
        wanted = {w for w in wanted if w.split(".")[0] in ("core", "diffusionphase_addon")}
        absent = {w for w in wanted if w not in ours and (_is_module(w) or w.rpartition(".")[0] not in ours)}
        if absent:
            lacking[name] = sorted(absent)
    assert not lacking
    # The check sees lazy imports: the shipped CLI module does import training code in its commands.
    tree = ast.parse(sources["core/cli.py"])
    assert "core.train.common" in _imports(tree, "core") and "core.train.common" not in _cli_imports(tree)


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
bones, frames = len(obj.data.bones), list(obj.animation_data.action.frame_range)
# Generate & Bake with the shipped models onto a Rigify meta-rig (the retargeting path).
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.preferences.addon_enable(module="rigify")
bpy.ops.object.armature_human_metarig_add()
rig = bpy.context.active_object
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = 24, 1.0
settings = scene.diffusionphase
settings.target = rig
segment = settings.segments.add()
segment.prompt, segment.seconds = "a person walks forward", 1.0
baked = bpy.ops.diffphase.generate_bake()
print("RESULT " + json.dumps({
    "baked": sorted(baked),
    "rig_frames": list(rig.animation_data.action.frame_range),
    "core_modules": sorted(m for m in sys.modules if m == "core" or m.startswith("core.")),
    "panel": hasattr(bpy.types, "DIFFPHASE_PT_main"),
    "prefs": bpy.context.preferences.addons[name].preferences is not None,
    "install": sorted(result),
    "enabled": name in bpy.context.preferences.addons,
    "module": sys.modules[name].__file__,
    "core": core.__file__,
    "import": sorted(imported),
    "bones": bones,
    "frames": frames,
}))
"""


def test_built_zip_installs_enables_and_imports(built_zip, tmp_path, bvh_path, motion):
    user = tmp_path / "user_resources"
    user.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", _INSTALL, str(built_zip), str(bvh_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    info = json.loads(line[len("RESULT "):])
    assert info["install"] == ["FINISHED"] and info["enabled"] and info["panel"] and info["prefs"]
    # Loaded from the installed copy, core included, not from this checkout.
    assert info["module"].startswith(str(user)) and info["core"].startswith(str(user))
    assert info["import"] == ["FINISHED"]
    assert info["bones"] == motion.skeleton.num_joints
    assert info["frames"] == [1.0, float(motion.num_frames)]
    # Generate & Bake from the zip alone: shipped models, retargeted onto the meta-rig.
    assert info["baked"] == ["FINISHED"] and info["rig_frames"] == [1.0, 24.0]
    assert "core.generator" in info["core_modules"] and "core.retarget" in info["core_modules"]


_BATCH = r"""
import runpy, sys
sys.argv = [sys.argv[1], "--segment", "a person walks forward:1", "--out", "walk.blend",
            "--preview", "walk.png"]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
except SystemExit as err:
    print("EXIT", err.code)
print("CORE", sys.modules["core"].__file__)
"""


def test_the_batch_runs_from_the_built_zip_alone(built_zip, tmp_path):
    root = tmp_path / "extension"
    with zipfile.ZipFile(built_zip) as zf:
        zf.extractall(root)
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", _BATCH, str(root / "diffusionphase_addon" / "batch.py")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and "EXIT 0" in proc.stdout, proc.stdout + proc.stderr
    assert f"CORE {root / 'core' / '__init__.py'}" in proc.stdout
    assert (tmp_path / "walk.blend").is_file() and (tmp_path / "walk.png").is_file()
