"""Meshes with analytic tangents, the camera, and CPU ray casts for the references.

Texture coordinates follow the baked files: t = 0 is the first (top) row, so a
surface's "up the image" direction is -dP/dt.  Every mesh carries position,
normal, tangent (+s), bitangent (up the image) and (s, t).
"""

from __future__ import annotations

import math

import numpy as np


def perspective(fov_y_degrees: float, aspect: float, near: float = 0.1, far: float = 100.0) -> np.ndarray:
    """OpenGL projection matrix (row-major numpy; transpose when uploading)."""
    f = 1.0 / math.tan(math.radians(fov_y_degrees) / 2)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def orthographic(half_width: float, half_height: float, near: float = 0.1, far: float = 100.0) -> np.ndarray:
    """OpenGL orthographic projection."""
    return np.array([[1 / half_width, 0, 0, 0], [0, 1 / half_height, 0, 0],
                     [0, 0, -2 / (far - near), -(far + near) / (far - near)], [0, 0, 0, 1]])


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """World -> view matrix."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


class Camera:
    """A camera and the world-space rays through pixel centres (row 0 at the top)."""

    def __init__(self, size, eye, target, fov=40.0, ortho=None, up=(0.0, 1.0, 0.0)):
        self.size = tuple(size)
        self.eye = np.asarray(eye, float)
        self.view = look_at(eye, target, up)
        aspect = size[0] / size[1]
        self.ortho = ortho
        if ortho is None:
            self.projection = perspective(fov, aspect)
            self.tan_half = math.tan(math.radians(fov) / 2)
        else:
            self.projection = orthographic(ortho * aspect, ortho)
        self.aspect = aspect

    @property
    def matrix(self) -> np.ndarray:
        """Projection @ view."""
        return self.projection @ self.view

    def rays(self, pixels: np.ndarray):
        """Origins and unit directions for ``(M, 2)`` (column, row) pixel indices."""
        width, height = self.size
        x = (pixels[:, 0] + 0.5) / width * 2 - 1
        y = 1 - (pixels[:, 1] + 0.5) / height * 2
        rotation = self.view[:3, :3].T
        if self.ortho is None:
            local = np.stack([x * self.tan_half * self.aspect, y * self.tan_half, -np.ones_like(x)], -1)
            directions = local @ rotation.T
            directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
            return np.broadcast_to(self.eye, directions.shape).copy(), directions
        local = np.stack([x * self.ortho * self.aspect, y * self.ortho, np.zeros_like(x)], -1)
        origins = self.eye + local @ rotation.T
        forward = -self.view[2, :3]
        return origins, np.broadcast_to(forward, origins.shape).copy()


def sphere_mesh(segments: int = 96, rings: int = 64, radius: float = 1.0, centre=(0.0, 0.0, 0.0)):
    """UV sphere: s = atan2(x, z) / 2pi + 1/2, t = theta / pi (t = 0 at +Y)."""
    s = np.linspace(0, 1, segments + 1)
    t = np.linspace(0, 1, rings + 1)
    tt, ss = np.meshgrid(t, s, indexing="ij")
    phi = 2 * np.pi * (ss - 0.5)
    theta = np.pi * tt
    normal = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], -1)
    tangent = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], -1)
    bitangent = np.stack([-np.cos(theta) * np.sin(phi), np.sin(theta), -np.cos(theta) * np.cos(phi)], -1)
    position = np.asarray(centre) + radius * normal
    return _grid_mesh(position, normal, tangent, bitangent, ss, tt)


def torus_mesh(major: float = 0.6, minor: float = 0.22, segments: int = 96, rings: int = 48, centre=(0.0, 0.0, 0.0),
               axis: str = "y"):
    """Torus around the y axis (or x), for the second reflective / solid object."""
    s = np.linspace(0, 1, segments + 1)
    t = np.linspace(0, 1, rings + 1)
    tt, ss = np.meshgrid(t, s, indexing="ij")
    a, b = 2 * np.pi * ss, 2 * np.pi * tt
    ring_centre = np.stack([major * np.cos(a), np.zeros_like(a), major * np.sin(a)], -1)
    normal = np.stack([np.cos(b) * np.cos(a), np.sin(b), np.cos(b) * np.sin(a)], -1)
    position = ring_centre + minor * normal
    tangent = np.stack([-np.sin(a), np.zeros_like(a), np.cos(a)], -1)
    bitangent = np.cross(normal, tangent)
    if axis == "x":
        swap = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1]], float)
        position, normal, tangent, bitangent = (v @ swap for v in (position, normal, tangent, bitangent))
    return _grid_mesh(position + np.asarray(centre), normal, tangent, bitangent, ss, tt)


def cylinder_mesh(radius: float = 0.6, height: float = 1.6, segments: int = 96, rings: int = 8, centre=(0, 0, 0)):
    """Open cylinder along y: s around (as the sphere), t = 0 at the top."""
    s = np.linspace(0, 1, segments + 1)
    t = np.linspace(0, 1, rings + 1)
    tt, ss = np.meshgrid(t, s, indexing="ij")
    phi = 2 * np.pi * (ss - 0.5)
    normal = np.stack([np.sin(phi), np.zeros_like(phi), np.cos(phi)], -1)
    position = np.asarray(centre) + np.stack([radius * np.sin(phi), height * (0.5 - tt), radius * np.cos(phi)], -1)
    tangent = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], -1)
    bitangent = np.broadcast_to(np.array([0.0, 1.0, 0.0]), normal.shape)
    return _grid_mesh(position, normal, tangent, bitangent, ss, tt)


def plane_mesh(size: float = 2.0, cells: int = 1, centre=(0.0, 0.0, 0.0), horizontal: bool = False):
    """Square plane facing +Z (or +Y when horizontal), s right, t down the image."""
    s = np.linspace(0, 1, cells + 1)
    tt, ss = np.meshgrid(s, s, indexing="ij")
    x = (ss - 0.5) * size
    y = (0.5 - tt) * size
    zero = np.zeros_like(x)
    if horizontal:  # lies in XZ, t grows toward +Z (the viewer)
        position = np.stack([x, zero, -y], -1)
        normal = np.broadcast_to([0.0, 1.0, 0.0], position.shape)
        bitangent = np.broadcast_to([0.0, 0.0, -1.0], position.shape)
    else:
        position = np.stack([x, y, zero], -1)
        normal = np.broadcast_to([0.0, 0.0, 1.0], position.shape)
        bitangent = np.broadcast_to([0.0, 1.0, 0.0], position.shape)
    tangent = np.broadcast_to([1.0, 0.0, 0.0], position.shape)
    return _grid_mesh(position + np.asarray(centre), normal, tangent, bitangent, ss, tt)


def _grid_mesh(position, normal, tangent, bitangent, s, t):
    rows, cols = s.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, :-1].ravel(), index[1:, 1:].ravel()
    triangles = np.stack([a, c, b, b, c, d], -1).reshape(-1)
    flat = lambda v: np.ascontiguousarray(np.asarray(v, float).reshape(rows * cols, -1))  # noqa: E731
    arrays = {"in_position": flat(position), "in_normal": flat(normal), "in_tangent": flat(tangent),
              "in_bitangent": flat(bitangent), "in_uv": flat(np.stack([s, t], -1))}
    return arrays, triangles


def hit_sphere(origins, directions, centre=(0.0, 0.0, 0.0), radius=1.0, far=False):
    """Ray parameter of the near (or far) sphere hit; inf where missed."""
    oc = origins - np.asarray(centre)
    b = (oc * directions).sum(-1)
    c = (oc * oc).sum(-1) - radius * radius
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = -b + root if far else -b - root
    return np.where((disc > 0) & (t > 0), t, np.inf)


def hit_cylinder(origins, directions, radius, height, centre=(0.0, 0.0, 0.0), far=False):
    """Ray parameter of the near (or far) hit on an open y-axis cylinder; inf where missed."""
    o = origins - np.asarray(centre)
    a = directions[:, 0] ** 2 + directions[:, 2] ** 2
    b = o[:, 0] * directions[:, 0] + o[:, 2] * directions[:, 2]
    c = o[:, 0] ** 2 + o[:, 2] ** 2 - radius * radius
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = (-b + root) / np.where(a > 0, a, 1) if far else (-b - root) / np.where(a > 0, a, 1)
    y = o[:, 1] + t * directions[:, 1]
    ok = (disc > 0) & (t > 0) & (np.abs(y) <= height / 2)
    return np.where(ok, t, np.inf)


def sphere_uv(points, centre=(0.0, 0.0, 0.0)):
    """(s, t) of the sphere parametrisation at surface points."""
    n = points - np.asarray(centre)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return np.arctan2(n[:, 0], n[:, 2]) / (2 * np.pi) + 0.5, np.arccos(np.clip(n[:, 1], -1, 1)) / np.pi
