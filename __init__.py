"""DiffusionPhase extension entry point.

Blender loads the folder holding ``blender_manifest.toml`` (the repository
root) as the package ``bl_ext.<repo>.diffusionphase``; this file forwards
to :mod:`.diffusionphase_addon`.  The import is done inside the functions
so that importing this file (pytest does, since it makes the repository
root a package) costs nothing and needs no ``bpy``.
"""


def register():
    from .diffusionphase_addon import register as _register

    _register()


def unregister():
    from .diffusionphase_addon import unregister as _unregister

    _unregister()
