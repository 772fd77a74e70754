"""texbake: a batch texture baker that is correct where it matters.

The heavy stack (numba, OpenImageIO, OpenEXR, moderngl) is imported only by the
modules that need it, so ``import texbake`` and ``texbake --help`` stay fast.  The
Python API (``texbake.cube``, ``texbake.write``, ``texbake.bake``, ...) lives in
:mod:`texbake.api` and loads on first use.
"""

__version__ = "0.2.0"

#: The Python API (:mod:`texbake.api`), loaded on first use so ``import texbake`` stays cheap.
_API = ("cube", "cube_ibl", "noise3d", "normalmap", "displacement", "brdf_lut", "read", "write", "bake", "preview",
        "IblSet", "BakeResult", "PreviewResult", "WriteResult")

__all__ = ["__version__", "Texture", "ConfigError", "TexbakeError", *_API]


def __getattr__(name):
    if name in _API:
        from . import api

        return getattr(api, name)
    if name == "Texture":
        from .texture import Texture

        return Texture
    if name in ("ConfigError", "TexbakeError"):
        from . import errors

        return getattr(errors, name)
    raise AttributeError(f"module 'texbake' has no attribute {name!r}")


def _module_command(module: str) -> list:
    """The command line of a child process running ``python -m module`` from this texbake's
    package, whatever the working directory holds (``-m`` looks there first, and would run
    another checkout's code).  Append the module's own arguments."""
    import os
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return [sys.executable, "-c", f"import runpy, sys; sys.path[0] = {root!r}; "
            f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)"]


def __dir__():
    return sorted(set(globals()) | set(__all__))
