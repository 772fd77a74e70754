"""Headless OpenGL through EGL (Mesa llvmpipe on CPU machines), one context per process.

Creating contexts repeatedly or forking after creating one is unreliable
(moderngl #414/#415), so the context is created lazily, once, and reused.
"""

from __future__ import annotations

import numpy as np

from ..errors import PreviewUnavailableError

INSTALL_HINT = ("install Mesa's EGL/GL (Debian: apt-get install libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri), "
                "or point GLCONTEXT_LINUX_LIBEGL at libEGL")
_CONTEXT = None
GL_TEXTURE_CUBE_MAP_SEAMLESS = 0x884F


def context():
    """The process-wide moderngl context (EGL, OpenGL >= 3.3).

    Returns
    -------
    moderngl.Context

    Raises
    ------
    PreviewUnavailableError
        One line naming the libraries to install.
    """
    global _CONTEXT
    if _CONTEXT is not None:
        return _CONTEXT
    try:
        import moderngl
    except ImportError as exc:
        raise PreviewUnavailableError(f"the preview needs moderngl ({exc}); pip install moderngl") from None
    try:
        _CONTEXT = moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as exc:  # glcontext raises bare Exceptions with EGL codes
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PreviewUnavailableError(f"headless OpenGL (EGL) unavailable: {detail}; {INSTALL_HINT}") from None
    _CONTEXT.enable_direct(GL_TEXTURE_CUBE_MAP_SEAMLESS)
    return _CONTEXT


def renderer_string() -> str:
    """``GL_RENDERER`` and ``GL_VERSION`` of the context, for reports."""
    info = context().info
    return f"{info['GL_RENDERER']} | {info['GL_VERSION']}"


_TARGETS = {}


def target(size) -> "Target":
    """The cached render target of this size (released framebuffers leave moderngl
    re-binding a deleted object on the next creation, so targets are reused)."""
    key = tuple(int(v) for v in size)
    if key not in _TARGETS:
        _TARGETS[key] = Target(key)
    return _TARGETS[key]


class Target:
    """A float32 RGBA framebuffer with depth, read back top row first."""

    def __init__(self, size):
        ctx = context()
        self.size = tuple(size)
        self.colour = ctx.renderbuffer(self.size, 4, dtype="f4")
        self.depth = ctx.depth_renderbuffer(self.size)
        self.fbo = ctx.framebuffer(color_attachments=[self.colour], depth_attachment=self.depth)

    def begin(self, clear=(0.0, 0.0, 0.0, 0.0)):
        """Bind, clear, enable depth testing."""
        ctx = context()
        self.fbo.use()
        ctx.viewport = (0, 0, *self.size)
        ctx.enable(ctx.DEPTH_TEST)
        self.fbo.clear(*clear, depth=1.0)

    def read(self) -> np.ndarray:
        """``(H, W, 4)`` float32, row 0 at the top."""
        data = np.frombuffer(self.fbo.read(components=4, dtype="f4"), dtype=np.float32)
        return data.reshape(self.size[1], self.size[0], 4)[::-1].copy()



def program(vertex: str, fragment: str):
    """Compile a program; GLSL errors become PreviewUnavailableError with the log line."""
    try:
        return context().program(vertex_shader=vertex, fragment_shader=fragment)
    except Exception as exc:
        raise PreviewUnavailableError(f"shader failed to compile: {str(exc).strip().splitlines()[-1]}") from None


def mesh_vao(prog, arrays: dict, indices: np.ndarray):
    """A vertex array from named float32 attribute arrays and uint32 triangle indices."""
    ctx = context()
    names = [name for name in arrays if name in prog]
    data = np.concatenate([np.asarray(arrays[n], np.float32).reshape(len(arrays[n]), -1) for n in names], axis=1)
    fmt = " ".join(f"{np.asarray(arrays[n]).reshape(len(arrays[n]), -1).shape[1]}f" for n in names)
    vbo = ctx.buffer(np.ascontiguousarray(data, dtype=np.float32).tobytes())
    ibo = ctx.buffer(np.ascontiguousarray(indices, dtype=np.uint32).tobytes())
    return ctx.vertex_array(prog, [(vbo, fmt, *names)], index_buffer=ibo)


def texture_2d(levels, repeat: bool = True):
    """Upload 2d float levels ``(H, W, C)`` (row 0 -> t = 0) with trilinear filtering."""
    ctx = context()
    base = levels[0]
    height, width, channels = base.shape
    tex = ctx.texture((width, height), channels, np.ascontiguousarray(base, np.float32).tobytes(), dtype="f4")
    _mips(tex, levels, lambda t, data, level: t.write(data, level=level))
    tex.repeat_x = tex.repeat_y = repeat
    return tex


def texture_cube(levels):
    """Upload KTX-ordered cube levels ``(6, N, N, C)`` with their own mips."""
    ctx = context()
    size, channels = levels[0].shape[1], levels[0].shape[3]
    tex = ctx.texture_cube((size, size), channels, None, dtype="f4")
    for face in range(6):
        tex.write(face, np.ascontiguousarray(levels[0][face], np.float32).tobytes())
    if len(levels) > 1:
        # moderngl cannot write one cube mip level, so allocate the chain and replace
        # every level with texbake's own (seamless) mips through glTexSubImage2D.
        tex.build_mipmaps(0, len(levels) - 1)
        _cube_levels(tex, levels)
        tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
    else:
        tex.filter = (ctx.LINEAR, ctx.LINEAR)
    return tex


# GL enums for the cube-map calls moderngl does not offer
_GL_TEXTURE_CUBE_MAP, _GL_CUBE_POSITIVE_X, _GL_FLOAT = 0x8513, 0x8515, 0x1406
_GL_TEXTURE_3D = 0x806F
_GL_UNPACK_ALIGNMENT, _GL_PACK_ALIGNMENT = 0x0CF5, 0x0D05
_GL_FORMATS = {1: 0x1903, 2: 0x8227, 3: 0x1907, 4: 0x1908}  # GL_RED, GL_RG, GL_RGB, GL_RGBA


def _libgl():
    import ctypes
    import ctypes.util

    return ctypes.CDLL(ctypes.util.find_library("OpenGL") or ctypes.util.find_library("GL") or "libGL.so.1")


def _cube_levels(tex, levels):
    import ctypes

    libgl = _libgl()
    libgl.glBindTexture(_GL_TEXTURE_CUBE_MAP, tex.glo)
    libgl.glPixelStorei(_GL_UNPACK_ALIGNMENT, 1)
    for level in range(1, len(levels)):
        size = levels[level].shape[1]
        for face in range(6):
            data = np.ascontiguousarray(levels[level][face], np.float32)
            libgl.glTexSubImage2D(_GL_CUBE_POSITIVE_X + face, level, 0, 0, size, size, _GL_FORMATS[data.shape[-1]],
                                  _GL_FLOAT, data.ctypes.data_as(ctypes.c_void_p))


def read_cube_level(tex, level: int, size: int, channels: int) -> np.ndarray:
    """Read one mip level of a cube texture back (``(6, n, n, C)`` float32), for tests."""
    import ctypes

    libgl = _libgl()
    libgl.glBindTexture(_GL_TEXTURE_CUBE_MAP, tex.glo)
    libgl.glPixelStorei(_GL_PACK_ALIGNMENT, 1)
    out = np.empty((6, size, size, channels), np.float32)
    for face in range(6):
        libgl.glGetTexImage(_GL_CUBE_POSITIVE_X + face, level, _GL_FORMATS[channels], _GL_FLOAT,
                            out[face].ctypes.data_as(ctypes.c_void_p))
    return out


def texture_3d(levels):
    """Upload volume levels ``(D, H, W, C)`` with GL_REPEAT on S, T and R."""
    ctx = context()
    depth, height, width, channels = levels[0].shape
    tex = ctx.texture3d((width, height, depth), channels, np.ascontiguousarray(levels[0], np.float32).tobytes(),
                        dtype="f4")
    tex.repeat_x = tex.repeat_y = tex.repeat_z = True
    _mips(tex, levels, _volume_level)
    return tex


def _volume_level(tex, data: bytes, level: int) -> None:
    """Replace one mip level of a 3D texture (moderngl's ``Texture3D.write`` has no level)."""
    import ctypes

    libgl = _libgl()
    libgl.glBindTexture(_GL_TEXTURE_3D, tex.glo)
    libgl.glPixelStorei(_GL_UNPACK_ALIGNMENT, 1)
    width, height, depth = (max(1, v >> level) for v in tex.size)
    buffer = ctypes.create_string_buffer(data, len(data))
    libgl.glTexSubImage3D(_GL_TEXTURE_3D, level, 0, 0, 0, width, height, depth, _GL_FORMATS[tex.components],
                          _GL_FLOAT, buffer)


def _mips(tex, levels, write):
    ctx = context()
    if len(levels) > 1:
        tex.build_mipmaps(0, len(levels) - 1)
        for level in range(1, len(levels)):
            write(tex, np.ascontiguousarray(levels[level], np.float32).tobytes(), level)
        tex.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
    else:
        tex.filter = (ctx.LINEAR, ctx.LINEAR)
