"""Triangle meshes with per-triangle albedo and material, built from boxes, cylinders and spheres.

The synthetic world is a few thousand of these primitives merged into one mesh per frame; each
triangle carries its albedo (RGB, 0..1), a material id (how it is shaded) and an instance id (the
track id of the object it belongs to, 0 for everything that is not an object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.geometry import rotation_z

# Material ids: how a surface is shaded (see render.py).
SOLID = 1  # plain diffuse surface with the triangle's albedo
GLASS = 2  # dark, slightly reflective (vehicle windows)
EMISSIVE = 3  # lamps and vehicle lights: bright at night
FACADE = 4  # building wall with a procedural grid of windows
FOLIAGE = 5  # tree crowns: albedo modulated by a noise texture
# Ground materials are analytic (render.py shades the z = 0 plane by world position).
GROUND = 6


@dataclass
class Mesh:
    """``vertices`` [V, 3] float32 metres; ``triangles`` [T, 3] int32; ``albedo`` [T, 3] float32;
    ``material`` [T] uint8; ``instance`` [T] int32 (track id, 0 = not an object); ``part`` [V]
    int32, the convex primitive (box, prism, sphere, cone) each vertex belongs to, so silhouettes
    can be filled part by part."""

    vertices: np.ndarray
    triangles: np.ndarray
    albedo: np.ndarray
    material: np.ndarray
    instance: np.ndarray
    part: np.ndarray

    @property
    def num_triangles(self) -> int:
        return len(self.triangles)

    def placed(self, x: float, y: float, yaw: float, z: float = 0.0) -> Mesh:
        """This mesh turned by ``yaw`` about +z and moved to ``(x, y, z)``."""
        R = rotation_z(yaw)[:2, :2].astype(np.float32)
        v = self.vertices.copy()
        v[:, :2] = v[:, :2] @ R.T + np.array([x, y], np.float32)
        v[:, 2] += z
        return Mesh(v, self.triangles, self.albedo, self.material, self.instance, self.part)

    def with_instance(self, instance_id: int) -> Mesh:
        return Mesh(
            self.vertices,
            self.triangles,
            self.albedo,
            self.material,
            np.full(len(self.triangles), instance_id, np.int32),
            self.part,
        )


def merge(meshes: list[Mesh]) -> Mesh:
    """One mesh holding all ``meshes`` (triangle attributes follow their triangles)."""
    meshes = [m for m in meshes if m.num_triangles]
    if not meshes:
        return empty_mesh()
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    part_offsets = np.cumsum([0] + [int(m.part.max()) + 1 for m in meshes[:-1]])
    return Mesh(
        np.concatenate([m.vertices for m in meshes]).astype(np.float32),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]).astype(np.int32),
        np.concatenate([m.albedo for m in meshes]).astype(np.float32),
        np.concatenate([m.material for m in meshes]).astype(np.uint8),
        np.concatenate([m.instance for m in meshes]).astype(np.int32),
        np.concatenate([m.part + o for m, o in zip(meshes, part_offsets)]).astype(np.int32),
    )


def empty_mesh() -> Mesh:
    return Mesh(
        np.zeros((0, 3), np.float32),
        np.zeros((0, 3), np.int32),
        np.zeros((0, 3), np.float32),
        np.zeros(0, np.uint8),
        np.zeros(0, np.int32),
        np.zeros(0, np.int32),
    )


def _mesh(vertices, triangles, albedo, material) -> Mesh:
    n = len(triangles)
    return Mesh(
        np.asarray(vertices, np.float32),
        np.asarray(triangles, np.int32),
        np.tile(np.asarray(albedo, np.float32), (n, 1)),
        np.full(n, material, np.uint8),
        np.zeros(n, np.int32),
        np.zeros(len(vertices), np.int32),
    )


_BOX_TRIS = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom
        [4, 5, 6], [4, 6, 7],  # top
        [0, 1, 5], [0, 5, 4],  # front (x+) uses corners 0,1 and 4,5
        [2, 3, 7], [2, 7, 6],  # back
        [1, 2, 6], [1, 6, 5],  # right
        [3, 0, 4], [3, 4, 7],  # left
    ]
)  # fmt: skip
_BOX_SIGNS = np.array(
    [[1, 1, -1], [1, -1, -1], [-1, -1, -1], [-1, 1, -1], [1, 1, 1], [1, -1, 1], [-1, -1, 1], [-1, 1, 1]],
    np.float32,
)


def box(center, size, albedo, material=SOLID, yaw: float = 0.0) -> Mesh:
    """Axis-aligned box (turned by ``yaw`` about its centre) of ``size`` (l, w, h) metres."""
    v = 0.5 * np.asarray(size, np.float32) * _BOX_SIGNS
    if yaw:
        v = v @ rotation_z(yaw).astype(np.float32).T
    return _mesh(v + np.asarray(center, np.float32), _BOX_TRIS, albedo, material)


def cylinder(base, radius: float, height: float, albedo, material=SOLID, segments: int = 8, axis: str = "z") -> Mesh:
    """Closed prism with ``segments`` sides; ``base`` is the centre of its bottom (axis z) or of
    its middle (axis y, used for wheels)."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    if axis == "z":
        lo = np.column_stack([ring, np.zeros(segments)])
        hi = np.column_stack([ring, np.full(segments, height)])
    else:  # axis y, centred: ring in the xz plane
        lo = np.column_stack([ring[:, 0], np.full(segments, -height / 2), ring[:, 1]])
        hi = np.column_stack([ring[:, 0], np.full(segments, height / 2), ring[:, 1]])
    v = np.concatenate([lo, hi, [lo.mean(0)], [hi.mean(0)]])
    i = np.arange(segments)
    j = (i + 1) % segments
    sides = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    caps = np.concatenate(
        [
            np.stack([np.full(segments, 2 * segments), j, i], 1),
            np.stack([np.full(segments, 2 * segments + 1), i + segments, j + segments], 1),
        ]
    )
    return _mesh(v + np.asarray(base, np.float32), np.concatenate([sides, caps]), albedo, material)


def sphere(
    center, radius: float, albedo, material=SOLID, rings: int = 5, segments: int = 8, squash: float = 1.0
) -> Mesh:
    """UV sphere of ``radius`` metres (``squash`` scales its height)."""
    lat = np.linspace(0, np.pi, rings + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    body = np.stack([np.sin(la) * np.cos(lo), np.sin(la) * np.sin(lo), np.cos(la) * squash], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, squash]], body, [[0, 0, -squash]]]) * radius
    tris = []
    n_in = rings - 1
    for s in range(segments):
        t = (s + 1) % segments
        tris.append([0, 1 + s, 1 + t])
        for r in range(n_in - 1):
            a, b = 1 + r * segments + s, 1 + r * segments + t
            c, d = a + segments, b + segments
            tris += [[a, c, d], [a, d, b]]
        last = 1 + (n_in - 1) * segments
        tris.append([len(v) - 1, last + t, last + s])
    return _mesh(v + np.asarray(center, np.float32), tris, albedo, material)


def cone(base, radius: float, height: float, albedo, material=SOLID, segments: int = 8) -> Mesh:
    """Cone standing on ``base`` (centre of its bottom disc)."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a), np.zeros(segments)])
    v = np.concatenate([ring, [[0, 0, height]], [[0, 0, 0]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    tris = np.concatenate(
        [np.stack([i, j, np.full(segments, segments)], 1), np.stack([np.full(segments, segments + 1), j, i], 1)]
    )
    return _mesh(v + np.asarray(base, np.float32), tris, albedo, material)
