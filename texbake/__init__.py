"""texbake: a batch texture baker that is correct where it matters.

The heavy stack (numba, OpenImageIO, OpenEXR, moderngl) is imported only by the
modules that need it, so ``import texbake`` and ``texbake --help`` stay fast.
"""

__version__ = "0.2.0"

__all__ = ["__version__"]
