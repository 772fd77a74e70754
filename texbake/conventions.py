"""Every named convention texbake uses, in one place.

Bugs in cube-map tools start with two copies of a face table disagreeing, so this
module is the only place the tables live.  The numba kernels compile the scalar
functions defined here instead of restating them.

Cube faces (OpenGL / Vulkan / KTX)
----------------------------------
Face order is +X, -X, +Y, -Y, +Z, -Z.  For texel (i, j) of an N x N face, with j
the row counted from the top, ``a = 2 (i + 0.5) / N - 1`` and
``b = 2 (j + 0.5) / N - 1``; the unnormalised direction is
``MAJOR[f] + a * U[f] + b * V[f]``:

=====  =============  ===================
face   direction      (sc, tc, ma) in GL
=====  =============  ===================
+X     ( 1, -b, -a)   (-rz, -ry, rx)
-X     (-1, -b,  a)   (+rz, -ry, rx)
+Y     ( a,  1,  b)   (+rx, +rz, ry)
-Y     ( a, -1, -b)   (+rx, -rz, ry)
+Z     ( a, -b,  1)   (+rx, -ry, rz)
-Z     (-a, -b, -1)   (-rx, -ry, rz)
=====  =============  ===================

Tie-break: the major axis is x when ``|x| >= |y|`` and ``|x| >= |z|``, else y when
``|y| >= |z|``, else z.  So edges and corners go to the X faces first, then Y
(the same rule as OpenEXR's ``faceAndPixelPosition``).

Lat-long presets
----------------
``u`` runs left to right and ``v`` top to bottom over [0, 1]; texel (i, j) of a
W x H panorama has its centre at ``((i + 0.5) / W, (j + 0.5) / H)``.

==========  =====================================  =========  ======  ==============
preset      direction -> (u, v)                    centre     +X at   handedness
==========  =====================================  =========  ======  ==============
openexr     u = 1/2 - atan2(x, z) / 2pi,           +Z         u=0.25  right-handed
            v = 1/2 - asin(y) / pi
gltf        u = 1/2 + atan2(z, x) / 2pi,           +X         u=0.5   right-handed
            v = 1/2 - asin(y) / pi                            (+Z at u=0.75)
cmft        u = 1/2 + atan2(x, z) / 2pi,           +Z         u=0.75  left-handed
            v = acos(y) / pi
==========  =====================================  =========  ======  ==============

Yaw turns the environment by ``yaw`` degrees about +Y, right-hand rule (+Z moves
towards +X): the value at direction d is the panorama's value at ``R(-yaw) d``.

The contract: sampling a baked cube with ``texture(samplerCube, d)`` returns the
panorama's value in direction d, d in the panorama's own frame under its preset.

OpenEXR ``envmap = cube``
-------------------------
Faces are stacked vertically (N wide, 6N high) in the order +X, -X, +Y, -Y, +Z, -Z
and sampled on the cube edges: pixel position p in 0..N-1 maps to ``2 p / (N-1) - 1``.
Each face's orientation follows ``ImfEnvmap.cpp`` (``CubeMap::pixelPosition`` and
``CubeMap::direction``); see :func:`exr_cube_directions`.  Net effect: an EXR cube
is the KTX cube of the world mirrored in z, i.e. KTX = EXR with the +Z and -Z
images swapped, up to the half-texel shift of border sampling.

Normal-map frames
-----------------
Tangent space, +X right, +Z out of the surface; +Y up the image for ``opengl``,
down the image for ``directx`` (only the green channel differs).
"""

from __future__ import annotations

import math

import numpy as np

CUBE_FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")

#: Unit major axis of each face.
FACE_MAJOR = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)
#: Direction in which the face-plane coordinate ``a`` (left to right) grows.
FACE_U = np.array(
    [[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], dtype=np.float64
)
#: Direction in which the face-plane coordinate ``b`` (top to bottom) grows.
FACE_V = np.array(
    [[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], dtype=np.float64
)

LATLONG_PRESETS = ("openexr", "gltf", "cmft")
NORMAL_CONVENTIONS = {"opengl": 1.0, "directx": -1.0}


def major_face(x: float, y: float, z: float) -> int:
    """Face index chosen by the documented tie-break for direction (x, y, z).

    Parameters
    ----------
    x, y, z : float
        A direction, not necessarily normalised.

    Returns
    -------
    int
        Face index 0..5 in KTX order.
    """
    ax, ay, az = abs(x), abs(y), abs(z)
    if ax >= ay and ax >= az:
        return 0 if x >= 0 else 1
    if ay >= az:
        return 2 if y >= 0 else 3
    return 4 if z >= 0 else 5


def direction_to_face(directions: np.ndarray):
    """Map directions to (face, s, t) with s, t in [0, 1] (t from the top).

    Parameters
    ----------
    directions : numpy.ndarray
        ``(..., 3)`` directions.

    Returns
    -------
    face : numpy.ndarray of int
    s, t : numpy.ndarray of float64
    """
    d = np.asarray(directions, dtype=np.float64)
    ax, ay, az = np.abs(d[..., 0]), np.abs(d[..., 1]), np.abs(d[..., 2])
    is_x = (ax >= ay) & (ax >= az)
    is_y = ~is_x & (ay >= az)
    axis = np.where(is_x, 0, np.where(is_y, 1, 2))
    comp = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    face = 2 * axis + (comp < 0)
    ma = np.abs(comp)
    a = np.einsum("...k,...k->...", d, FACE_U[face]) / ma
    b = np.einsum("...k,...k->...", d, FACE_V[face]) / ma
    return face, 0.5 * (a + 1.0), 0.5 * (b + 1.0)


def face_directions(size: int) -> np.ndarray:
    """Unit directions of every texel centre of a GL/KTX cube of face size ``size``.

    Parameters
    ----------
    size : int
        Face size N.

    Returns
    -------
    numpy.ndarray
        ``(6, N, N, 3)`` float64 unit vectors, rows top to bottom.
    """
    coords = (np.arange(size, dtype=np.float64) + 0.5) * (2.0 / size) - 1.0
    b, a = np.meshgrid(coords, coords, indexing="ij")
    d = (
        FACE_MAJOR[:, None, None, :]
        + a[None, :, :, None] * FACE_U[:, None, None, :]
        + b[None, :, :, None] * FACE_V[:, None, None, :]
    )
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def mirror_cube_x(faces: np.ndarray) -> np.ndarray:
    """The GL/KTX cube of direction ``(-x, y, z)``: +X and -X swapped, every face's columns reversed.

    three.js samples every cube texture that is not a render target at ``(-x, y, z)``
    (its ``flipEnvMap``), so this layout (``--layout threejs``) reads back unmirrored
    there.  The map is its own inverse.

    Parameters
    ----------
    faces : numpy.ndarray
        ``(6, N, N, C)`` in KTX face order.

    Returns
    -------
    numpy.ndarray
        A new ``(6, N, N, C)`` array.
    """
    return np.ascontiguousarray(faces[[1, 0, 2, 3, 4, 5], :, ::-1])


# Scalar lat-long maps.  They use only math functions numba can compile, and numpy
# ufuncs broadcast them over arrays, so kernels and tests share one definition.

def openexr_dir_to_uv(x, y, z):
    """OpenEXR / OpenImageIO y-up preset: direction -> (u, v)."""
    r = np.sqrt(x * x + y * y + z * z)
    return 0.5 - np.arctan2(x, z) / (2.0 * math.pi), 0.5 - np.arcsin(np.minimum(np.maximum(y / r, -1.0), 1.0)) / math.pi


def openexr_uv_to_dir(u, v):
    """OpenEXR / OpenImageIO y-up preset: (u, v) -> unit direction."""
    lon = 2.0 * math.pi * (0.5 - u)
    lat = math.pi * (0.5 - v)
    return np.sin(lon) * np.cos(lat), np.sin(lat), np.cos(lon) * np.cos(lat)


def gltf_dir_to_uv(x, y, z):
    """glTF-IBL-Sampler / three.js preset: direction -> (u, v)."""
    r = np.sqrt(x * x + y * y + z * z)
    return 0.5 + np.arctan2(z, x) / (2.0 * math.pi), 0.5 - np.arcsin(np.minimum(np.maximum(y / r, -1.0), 1.0)) / math.pi


def gltf_uv_to_dir(u, v):
    """glTF-IBL-Sampler / three.js preset: (u, v) -> unit direction."""
    phi = 2.0 * math.pi * (u - 0.5)
    lat = math.pi * (0.5 - v)
    return np.cos(phi) * np.cos(lat), np.sin(lat), np.sin(phi) * np.cos(lat)


def cmft_dir_to_uv(x, y, z):
    """cmft / py360convert preset: direction -> (u, v)."""
    r = np.sqrt(x * x + y * y + z * z)
    return 0.5 + np.arctan2(x, z) / (2.0 * math.pi), np.arccos(np.minimum(np.maximum(y / r, -1.0), 1.0)) / math.pi


def cmft_uv_to_dir(u, v):
    """cmft / py360convert preset: (u, v) -> unit direction."""
    phi = 2.0 * math.pi * (u - 0.5)
    theta = math.pi * v
    return np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)


LATLONG_DIR_TO_UV = {"openexr": openexr_dir_to_uv, "gltf": gltf_dir_to_uv, "cmft": cmft_dir_to_uv}
LATLONG_UV_TO_DIR = {"openexr": openexr_uv_to_dir, "gltf": gltf_uv_to_dir, "cmft": cmft_uv_to_dir}


def validate_choice(value: str, choices, field: str) -> str:
    """Return ``value`` lower-cased if it is one of ``choices``.

    Parameters
    ----------
    value : str
        The user's value.
    choices : iterable of str
        Accepted names.
    field : str
        Field name for the error message.

    Returns
    -------
    str
        The normalised value.

    Raises
    ------
    ValueError
        Naming the field, the value and the valid choices.
    """
    normalised = str(value).strip().lower()
    if normalised not in choices:
        raise ValueError(f"{field}: expected one of {', '.join(choices)}, got {value!r}")
    return normalised


def yaw_matrix(yaw_degrees: float) -> np.ndarray:
    """Rotation that takes world directions to panorama directions, ``R(-yaw)``.

    Parameters
    ----------
    yaw_degrees : float
        Environment yaw about +Y in degrees (right-hand rule).

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` float64 matrix M with ``d_panorama = M @ d_world``.
    """
    t = -math.radians(yaw_degrees)
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def direction_to_latlong(directions: np.ndarray, preset: str, yaw_degrees: float = 0.0):
    """Panorama (u, v) seen in world direction ``d`` under ``preset`` and ``yaw``.

    Parameters
    ----------
    directions : numpy.ndarray
        ``(..., 3)`` world directions.
    preset : str
        One of ``LATLONG_PRESETS``.
    yaw_degrees : float
        Environment yaw.

    Returns
    -------
    u, v : numpy.ndarray
        Panorama coordinates in [0, 1], u wrapped.
    """
    d = np.asarray(directions, dtype=np.float64) @ yaw_matrix(yaw_degrees).T
    u, v = LATLONG_DIR_TO_UV[preset](d[..., 0], d[..., 1], d[..., 2])
    return np.mod(u, 1.0), v


#: OpenEXR strip faces as ``MAJOR + a * EXR_FACE_U + b * EXR_FACE_V`` with
#: ``a = 2 px / (N-1) - 1`` (column) and ``b = 2 py / (N-1) - 1`` (row in the face,
#: from the top), derived from ``CubeMap::pixelPosition`` / ``CubeMap::direction``:
#: +X (1, -b, a), -X (-1, -b, -a), +Y (a, 1, -b), -Y (a, -1, b), +Z (-a, -b, 1),
#: -Z (a, -b, -1).
EXR_FACE_U = np.array(
    [[0, 0, 1], [0, 0, -1], [1, 0, 0], [1, 0, 0], [-1, 0, 0], [1, 0, 0]], dtype=np.float64
)
EXR_FACE_V = np.array(
    [[0, -1, 0], [0, -1, 0], [0, 0, -1], [0, 0, 1], [0, -1, 0], [0, -1, 0]], dtype=np.float64
)


def exr_face_coordinates(size: int):
    """Face-plane coordinate of each OpenEXR pixel and the half-width of its footprint.

    Border sampling puts pixel p at ``2 p / (N-1) - 1``; a 1-pixel face samples the
    face centre and covers the whole face.

    Parameters
    ----------
    size : int
        Face size N.

    Returns
    -------
    scale, offset, half : float
        Coordinate of pixel p is ``p * scale + offset``; its footprint spans
        ``+-half`` around that.
    """
    if size == 1:
        return 0.0, 0.0, 1.0
    return 2.0 / (size - 1), -1.0, 1.0 / (size - 1)


def exr_cube_directions(size: int) -> np.ndarray:
    """Unit direction of every pixel of an OpenEXR ``envmap=cube`` strip.

    Parameters
    ----------
    size : int
        Face size N.

    Returns
    -------
    numpy.ndarray
        ``(6, N, N, 3)`` float64, in strip order, rows from the top of each face.
    """
    scale, offset, _ = exr_face_coordinates(size)
    coords = np.arange(size, dtype=np.float64) * scale + offset
    b, a = np.meshgrid(coords, coords, indexing="ij")
    d = (
        FACE_MAJOR[:, None, None, :]
        + a[None, :, :, None] * EXR_FACE_U[:, None, None, :]
        + b[None, :, :, None] * EXR_FACE_V[:, None, None, :]
    )
    return d / np.linalg.norm(d, axis=-1, keepdims=True)
