"""Rigid clumps of overlapping spheres (the multisphere method of EDEM and LIGGGHTS).

A :class:`Clump` is a template: member sphere offsets and radii in the body's principal
frame, about its centre of mass, scaled so that the clump's volume-equivalent diameter
is 1; and the principal moments of inertia per unit mass (I / (m d^2)).  The mass
properties are those of the union of the spheres (overlaps counted once), computed on
a voxel grid (:func:`union_properties`), not as a sum of the spheres.

Templates:

* :func:`chain` (and :func:`dimer`, :func:`trimer`): equal spheres in a line, of a given
  aspect ratio (length over width);
* :func:`ellipsoid`: a sphere-filled prolate spheroid of a given aspect ratio, each member
  the largest sphere inside the spheroid about its point of the long axis;
* :meth:`Clump.from_spheres`: a user's own list of offsets and radii.

:data:`SPHERE` (aspect ratio 1) is the null template: a world of it runs as spheres.
Orientations are unit quaternions (x, y, z, w), Warp's order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VOXELS = 160
"""Voxels along the longest side of a template's bounding box in :func:`union_properties`."""


@dataclass(frozen=True)
class Clump:
    """A rigid clump template (see the module docstring).

    ``offsets`` (n x 3) and ``radii`` (n) of the members in the principal frame, in units
    of the volume-equivalent diameter; ``inertia`` the principal moments per unit mass
    and squared equivalent diameter, ascending; ``aspect_ratio`` the longest over the
    shortest extent; ``name`` for records."""

    offsets: np.ndarray
    radii: np.ndarray
    inertia: np.ndarray
    aspect_ratio: float
    name: str

    @property
    def n_spheres(self) -> int:
        return len(self.radii)

    @property
    def is_sphere(self) -> bool:
        return self.n_spheres == 1

    @property
    def extent(self) -> float:
        """The diameter of the smallest sphere about the centre of mass that holds the
        clump, per equivalent diameter (the lattice spacing a loose fill needs)."""
        return float(2.0 * np.max(np.linalg.norm(self.offsets, axis=1) + self.radii))

    @classmethod
    def from_spheres(cls, offsets, radii, name: str = "custom", voxels: int = VOXELS) -> "Clump":
        """A template from member ``offsets`` (n x 3, any frame and units) and ``radii``
        (n): the union's volume, centre of mass and inertia tensor are computed on a
        voxel grid, the members moved to the principal frame about the centre of mass
        and scaled to a volume-equivalent diameter of 1.  The members must form one
        connected body (each overlapping or touching another)."""
        x = np.asarray(offsets, float).reshape(-1, 3)
        r = np.asarray(radii, float).reshape(-1)
        if len(r) == 0 or len(r) != len(x):
            raise ValueError(f"a clump needs n >= 1 offsets and as many radii, got "
                             f"{len(x)} and {len(r)}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError("clump offsets must be finite and radii > 0")
        _check_connected(x, r)
        if len(r) == 1:
            return SPHERE
        volume, centre, tensor = union_properties(x, r, voxels)
        moments, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0:        # a right-handed principal frame
            axes[:, 0] = -axes[:, 0]
        d_eq = (6.0 * volume / math.pi) ** (1.0 / 3.0)
        body = (x - centre) @ axes / d_eq
        radius = r / d_eq
        lo = (body - radius[:, None]).min(axis=0)
        hi = (body + radius[:, None]).max(axis=0)
        size = np.sort(hi - lo)
        return cls(body, radius, moments / volume / d_eq**2, float(size[-1] / size[0]), name)

    def bounding_spheroid(self) -> tuple[float, float]:
        """Length and width (per equivalent diameter) of the smallest spheroid about the
        principal x axis, of the clump's own length over width, that holds every member:
        a loose fill of clumps aligned along one axis is a fill of these spheroids, that
        is of spheres stretched along it."""
        lo = (self.offsets - self.radii[:, None]).min(axis=0)
        hi = (self.offsets + self.radii[:, None]).max(axis=0)
        length, width = float(hi[0] - lo[0]), float(max(hi[1] - lo[1], hi[2] - lo[2]))
        if self.is_sphere:
            return length, width
        # points on the members' surfaces, against the spheroid of those semi-axes
        t = np.linspace(0.0, math.pi, 361)
        rim = np.column_stack([np.cos(t), np.sin(t)])          # (x, rho) half circle
        x = self.offsets[:, :1] + self.radii[:, None] * rim[None, :, 0]
        rho = (np.hypot(self.offsets[:, 1:2], self.offsets[:, 2:3])
               + self.radii[:, None] * rim[None, :, 1])
        # (a 0.1 % margin covers the sampling of the rims)
        k = 1.001 * math.sqrt(float(np.max((x / (0.5 * length))**2 + (rho / (0.5 * width))**2)))
        return k * length, k * width

    def scaled(self, diameter: float) -> tuple[np.ndarray, np.ndarray]:
        """Member offsets and radii [m] of a clump of volume-equivalent ``diameter``."""
        return self.offsets * diameter, self.radii * diameter


SPHERE = Clump(np.zeros((1, 3)), np.array([0.5]), np.full(3, 0.1), 1.0, "sphere")
"""The null template: one sphere (I = m d^2 / 10)."""


def _check_connected(x: np.ndarray, r: np.ndarray):
    n = len(r)
    linked = np.linalg.norm(x[:, None] - x[None], axis=2) <= (r[:, None] + r[None]) * (1 + 1e-9)
    seen = {0}
    front = [0]
    while front:
        i = front.pop()
        for j in np.flatnonzero(linked[i]):
            if int(j) not in seen:
                seen.add(int(j))
                front.append(int(j))
    if len(seen) < n:
        apart = min(set(range(n)) - seen)
        raise ValueError(f"clump sphere {apart} touches none of the others: a clump must be "
                         f"one connected body")


def union_properties(offsets, radii, voxels: int = VOXELS):
    """Volume, centre of mass (3) and inertia tensor about it (3 x 3, unit density) of
    the union of spheres, by the midpoint rule on a grid of ``voxels`` cells along the
    bounding box's longest side (relative error about 1e-3 at the default)."""
    x = np.asarray(offsets, float).reshape(-1, 3)
    r = np.asarray(radii, float).reshape(-1)
    lo = (x - r[:, None]).min(axis=0)
    hi = (x + r[:, None]).max(axis=0)
    h = float((hi - lo).max()) / int(voxels)
    counts = np.maximum(np.ceil((hi - lo) / h).astype(int), 1)
    mid = 0.5 * (lo + hi)      # the grid centred on the box keeps symmetric shapes so
    axes = [mid[k] + (np.arange(counts[k]) - 0.5 * (counts[k] - 1)) * h for k in range(3)]
    volume = 0.0
    first = np.zeros(3)
    second = np.zeros((3, 3))
    gy, gz = np.meshgrid(axes[1], axes[2], indexing="ij")
    plane = np.column_stack([gy.ravel(), gz.ravel()])
    for px in axes[0]:         # one slab of voxels at a time keeps the memory small
        p = np.column_stack([np.full(len(plane), px), plane])
        inside = np.zeros(len(p), bool)
        for c, rc in zip(x, r):
            inside |= np.einsum("ij,ij->i", p - c, p - c) <= rc * rc
        q = p[inside]
        volume += len(q)
        first += q.sum(axis=0)
        second += q.T @ q
    if volume == 0:
        raise ValueError("the clump's spheres are smaller than one voxel")
    cell = h**3
    centre = first / volume
    second = second * cell - volume * cell * np.outer(centre, centre)
    volume *= cell
    tensor = np.trace(second) * np.eye(3) - second
    return volume, centre, tensor


def chain(n: int, aspect_ratio: float) -> Clump:
    """``n`` equal spheres in a line whose length over width is ``aspect_ratio``
    (1 < AR <= n: neighbours overlap, or touch at AR = n)."""
    n = int(n)
    ar = float(aspect_ratio)
    if n < 2:
        raise ValueError(f"a chain needs n >= 2 spheres, got {n}")
    if not (1.0 < ar <= n):
        raise ValueError(f"a chain of {n} spheres has an aspect ratio in (1, {n}], got {ar!r}")
    spacing = 2.0 * (ar - 1.0) / (n - 1)       # sphere radius 1, length 2 + (n - 1) s
    x = np.zeros((n, 3))
    x[:, 0] = (np.arange(n) - 0.5 * (n - 1)) * spacing
    return Clump.from_spheres(x, np.ones(n), name=f"chain{n}")


def dimer(aspect_ratio: float) -> Clump:
    """Two equal overlapping spheres of ``aspect_ratio`` in (1, 2]."""
    return chain(2, aspect_ratio)


def trimer(aspect_ratio: float) -> Clump:
    """Three equal spheres in a line, ``aspect_ratio`` in (1, 3]."""
    return chain(3, aspect_ratio)


def _spheroid_members(aspect_ratio: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres along the long axis and radii of the largest spheres inside the prolate
    spheroid x^2/a^2 + (y^2 + z^2)/b^2 <= 1 (b = 1, a = AR): centres evenly from -xm to
    xm, xm = a - b^2/a (where the inscribed sphere is the tip's osculating sphere)."""
    a = float(aspect_ratio)
    xm = a - 1.0 / a
    c = np.linspace(-xm, xm, n)
    r = np.sqrt(np.maximum(1.0 - c * c / (a * a - 1.0), 0.0))
    return c, np.maximum(r, 1.0 / a)


def ellipsoid_spheres(aspect_ratio: float) -> int:
    """The default member count of :func:`ellipsoid`: the fewest odd number (>= 3; odd,
    so that a member at the centre gives the spheroid's full width) for which each pair
    of neighbours overlaps by at least half the smaller one's radius."""
    for n in range(3, 200, 2):
        c, r = _spheroid_members(aspect_ratio, n)
        gap = np.diff(c)
        if np.all(gap <= r[1:] + r[:-1] - 0.5 * np.minimum(r[1:], r[:-1])):
            return n
    raise ValueError(f"aspect ratio {aspect_ratio!r} needs more than 200 spheres")


def ellipsoid(aspect_ratio: float, n: int | None = None) -> Clump:
    """A prolate spheroid of ``aspect_ratio`` (>= 1) filled with ``n`` spheres along its
    long axis (default :func:`ellipsoid_spheres`); aspect ratio 1 is :data:`SPHERE`."""
    ar = float(aspect_ratio)
    if not (math.isfinite(ar) and ar >= 1.0):
        raise ValueError(f"aspect ratio must be >= 1, got {aspect_ratio!r}")
    if ar == 1.0:
        return SPHERE
    n = ellipsoid_spheres(ar) if n is None else int(n)
    if n < 2:
        raise ValueError(f"an ellipsoid clump needs n >= 2 spheres, got {n}")
    c, r = _spheroid_members(ar, n)
    if np.any(np.diff(c) > r[1:] + r[:-1]):
        raise ValueError(f"{n} spheres leave gaps in an ellipsoid of aspect ratio {ar:g}; "
                         f"use at least {ellipsoid_spheres(ar)}")
    x = np.zeros((n, 3))
    x[:, 0] = c
    return Clump.from_spheres(x, r, name=f"ellipsoid{n}")


def random_quaternions(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` unit quaternions (x, y, z, w) uniform over the rotations (Shoemake)."""
    u = rng.random((int(n), 3))
    a, b = np.sqrt(1.0 - u[:, 0]), np.sqrt(u[:, 0])
    t1, t2 = 2.0 * math.pi * u[:, 1], 2.0 * math.pi * u[:, 2]
    return np.column_stack([a * np.sin(t1), a * np.cos(t1), b * np.sin(t2), b * np.cos(t2)])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors ``v`` (n x 3 or 3) rotated by unit quaternions ``q`` (n x 4 or 4, x y z w)."""
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """The rotation matrices (n x 3 x 3) of unit quaternions (n x 4, x y z w)."""
    q = np.asarray(q, float).reshape(-1, 4)
    eye = np.eye(3)
    return np.stack([rotate(q, eye[k]) for k in range(3)], axis=2)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a b of quaternions (x, y, z, w; rows broadcast): the rotation b,
    then a."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    av, aw = a[..., :3], a[..., 3:4]
    bv, bw = b[..., :3], b[..., 3:4]
    return np.concatenate([aw * bv + bw * av + np.cross(av, bv),
                           aw * bw - np.sum(av * bv, axis=-1, keepdims=True)], axis=-1)
