"""Model: the static description of a batch of worlds (particles' sizes and masses,
materials and contact laws, walls, sinks), as in NVIDIA Newton's Model / State split.

A :class:`ModelBuilder` collects worlds; :meth:`ModelBuilder.finalize` checks them and
packs them into flat arrays: particle i belongs to world ``world[i]``, and every world has
the same number of wall slots (walls of one slot may differ between worlds in their values,
for example an orifice diameter or a drum speed).  The arrays that change in time live in
:class:`demwarp.simulation.State`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import contact
from .materials import (BodyForces, ContactLaw, Material, effective_shear, effective_youngs,
                        wall_law_from)

INFINITE = 1.0e30


def _vec(name: str, value) -> np.ndarray:
    a = np.asarray(value, dtype=float).reshape(-1)
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return a


def _unit(name: str, value) -> np.ndarray:
    a = _vec(name, value)
    n = np.linalg.norm(a)
    if n == 0:
        raise ValueError(f"{name} must be a non-zero vector, got {value!r}")
    return a / n


@dataclass
class Wall:
    """An analytic wall.  Build with :meth:`plane`, :meth:`disc` or :meth:`cylinder`.

    ``velocity`` [m/s] translates it; ``rpm`` spins it about its own axis (normal for a
    plane or disc) through ``origin``; the spin changes only the surface velocity, since
    the shapes are symmetric about that axis.  ``law`` and ``material`` override the
    world's wall law and the particle material for this wall.
    """

    kind: str
    origin: np.ndarray
    axis: np.ndarray
    radius: float = INFINITE
    inner_radius: float = 0.0
    length: float = 0.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rpm: float = 0.0
    law: ContactLaw | None = None
    material: Material | None = None
    name: str = ""

    @classmethod
    def plane(cls, point, normal, *, extent: float = INFINITE, **kw) -> "Wall":
        """A plane (two-sided) of circular extent ``extent`` [m] about ``point``."""
        return cls("annulus", _vec("point", point), _unit("normal", normal), radius=extent, **kw)

    @classmethod
    def disc(cls, center, normal, radius: float, hole: float = 0.0, **kw) -> "Wall":
        """A flat disc of outer radius ``radius`` with a central hole of radius ``hole``."""
        return cls("annulus", _vec("center", center), _unit("normal", normal),
                   radius=radius, inner_radius=hole, **kw)

    @classmethod
    def cylinder(cls, base, axis, radius: float, length: float, **kw) -> "Wall":
        """A cylinder shell of ``radius`` from ``base`` to ``base + length * axis``."""
        return cls("cylinder", _vec("base", base), _unit("axis", axis),
                   radius=radius, length=length, **kw)

    def __post_init__(self):
        self.origin = _vec("wall origin", self.origin)
        self.axis = _unit("wall axis", self.axis)
        self.velocity = _vec("wall velocity", self.velocity)
        label = self.name or self.kind
        if self.kind not in ("annulus", "cylinder"):
            raise ValueError(f"wall kind must be 'annulus' or 'cylinder', got {self.kind!r}")
        for key in ("radius", "inner_radius", "length", "rpm"):
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise ValueError(f"wall {label}: {key} must be finite, got {v!r}")
        if self.radius <= 0:
            raise ValueError(f"wall {label}: radius must be > 0 m, got {self.radius!r}")
        if self.kind == "annulus":
            if not 0 <= self.inner_radius < self.radius:
                raise ValueError(f"wall {label}: hole radius {self.inner_radius!r} m must be "
                                 f">= 0 and below the outer radius {self.radius!r} m")
        elif self.length <= 0:
            raise ValueError(f"wall {label}: cylinder length must be > 0 m, got {self.length!r}")

    @property
    def omega(self) -> float:
        return self.rpm * 2.0 * math.pi / 60.0

    def moved(self, **changes) -> "Wall":
        return replace(self, **changes)

    def surface_point_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points p (n x 3) to the wall surface (host-side, for checks)."""
        rel = p - self.origin
        h = rel @ self.axis
        radial = rel - h[:, None] * self.axis
        rho = np.linalg.norm(radial, axis=1)
        if self.kind == "annulus":
            target = np.clip(rho, self.inner_radius, self.radius)
            return np.sqrt(h**2 + (rho - target) ** 2)
        zc = np.clip(h, 0.0, self.length)
        return np.sqrt((h - zc) ** 2 + (rho - self.radius) ** 2)

    def same_surface(self, other: "Wall") -> bool:
        if self.kind != other.kind or abs(abs(self.axis @ other.axis) - 1) > 1e-9:
            return False
        d = other.origin - self.origin
        if self.kind == "annulus":
            return (abs(d @ self.axis) < 1e-12 and math.isclose(self.radius, other.radius)
                    and math.isclose(self.inner_radius, other.inner_radius))
        off_axis = d - (d @ self.axis) * self.axis
        return (np.linalg.norm(off_axis) < 1e-12 and math.isclose(self.radius, other.radius)
                and np.linalg.norm(d) < 1e-12 and math.isclose(self.length, other.length))


@dataclass
class World:
    """One independent world: particles, material, laws, walls and its sink box."""

    positions: np.ndarray
    radii: np.ndarray
    material: Material
    law: ContactLaw
    walls: list
    box: tuple
    wall_law: ContactLaw | None = None
    velocities: np.ndarray | None = None
    spins: np.ndarray | None = None
    label: str = ""
    body: BodyForces = field(default_factory=BodyForces)


class ModelBuilder:
    """Collects worlds, then :meth:`finalize` packs them into a :class:`Model`."""

    def __init__(self, gravity=(0.0, 0.0, -9.81), submodels: dict | None = None):
        """``submodels`` names contact sub-models by family (see
        :func:`demwarp.contact.select`); the others follow from the laws' parameters."""
        self.gravity = _vec("gravity", gravity)
        self.submodels = dict(submodels or {})
        self.worlds: list[World] = []

    def add_world(self, positions, radii, *, material: Material, law: ContactLaw,
                  box, walls=(), wall_law: ContactLaw | None = None,
                  velocities=None, spins=None, label: str = "",
                  wall_overlap: float = 0.05, body: BodyForces | None = None) -> int:
        """Add a world and return its index.

        positions (n x 3) [m] and radii (n) [m] of its particles, relative to the world's
        own origin; ``box`` = (lo, hi) corners of the sink box: particles that leave it are
        removed and counted.  ``wall_law`` defaults to ``law`` without wall cohesion (the
        reference twins' choice).  ``body``: the world's body forces beside gravity
        (:class:`BodyForces`, default none).  A particle overlapping a wall by more than
        ``wall_overlap`` of its radius is refused as a placement error (a bed taken from a
        settled, loaded state may pass a larger tolerance).
        """
        w = len(self.worlds)
        x = np.asarray(positions, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"world {w}: positions must be (n, 3), got shape {x.shape}")
        r = np.asarray(radii, dtype=float).reshape(-1)
        if r.size != x.shape[0]:
            raise ValueError(f"world {w}: {x.shape[0]} positions but {r.size} radii")
        bad = np.flatnonzero(~np.isfinite(r) | (r <= 0))
        if bad.size:
            raise ValueError(f"world {w}: radius of particle {bad[0]} must be > 0 m, "
                             f"got {r[bad[0]]!r}")
        bad = np.flatnonzero(~np.all(np.isfinite(x), axis=1))
        if bad.size:
            raise ValueError(f"world {w}: position of particle {bad[0]} is not finite: "
                             f"{x[bad[0]].tolist()}")
        lo, hi = (_vec("box lo", box[0]), _vec("box hi", box[1]))
        if np.any(hi <= lo):
            raise ValueError(f"world {w}: sink box must have lo < hi, got {lo.tolist()}, "
                             f"{hi.tolist()}")
        walls = list(walls)
        for a in range(len(walls)):
            for b in range(a + 1, len(walls)):
                if walls[a].same_surface(walls[b]):
                    raise ValueError(f"world {w}: overlapping walls {a} "
                                     f"({walls[a].name or walls[a].kind}) and {b} "
                                     f"({walls[b].name or walls[b].kind}) are the same surface")
        for k, wall in enumerate(walls):
            if x.shape[0]:
                gap = wall.surface_point_distance(x) - r
                p = int(np.argmin(gap))
                if gap[p] < -wall_overlap * r[p]:
                    raise ValueError(
                        f"world {w}: particle {p} at {x[p].tolist()} overlaps wall {k} "
                        f"({wall.name or wall.kind}) by {-gap[p]:.3g} m "
                        f"({-gap[p] / r[p]:.0%} of its radius)")
        v = np.zeros_like(x) if velocities is None else np.asarray(velocities, float)
        s = np.zeros_like(x) if spins is None else np.asarray(spins, float)
        if v.shape != x.shape or s.shape != x.shape:
            raise ValueError(f"world {w}: velocities and spins must have shape {x.shape}")
        self.worlds.append(World(x, r, material, law, walls, (lo, hi),
                                 wall_law if wall_law is not None else wall_law_from(law),
                                 v, s, label, BodyForces() if body is None else body))
        return w

    def finalize(self) -> "Model":
        if not self.worlds:
            raise ValueError("a model needs at least one world")
        return Model(self.worlds, self.gravity, self.submodels)


class Model:
    """Static description of a batch of worlds, packed into flat numpy arrays.

    Attributes: ``n_worlds``, ``n_walls`` (wall slots per world), ``n_particles``,
    ``radius``, ``mass``, ``world`` (per particle), ``world_start`` (first particle of each
    world), ``worlds`` (the :class:`World` records), ``gravity``, ``submodels`` (the
    contact sub-model of each family, :func:`demwarp.contact.select`).
    """

    def __init__(self, worlds: list, gravity: np.ndarray, submodels: dict | None = None):
        self.worlds = worlds
        self.gravity = gravity
        laws = [w.law for w in worlds] + [w.wall_law for w in worlds] + \
            [wall.law for w in worlds for wall in w.walls if wall.law is not None]
        self.laws = laws
        self.submodels = contact.select(laws + [w.body for w in worlds], submodels)
        self.n_worlds = len(worlds)
        self.n_walls = max(len(w.walls) for w in worlds)
        counts = np.array([len(w.radii) for w in worlds], dtype=np.int64)
        self.world_start = np.concatenate([[0], np.cumsum(counts)])
        self.n_particles = int(counts.sum())
        if self.n_particles == 0:
            raise ValueError("a model needs at least one particle")
        self.radius = np.concatenate([w.radii for w in worlds])
        density = np.concatenate([np.full(len(w.radii), w.material.density) for w in worlds])
        self.mass = density * 4.0 / 3.0 * math.pi * self.radius**3
        self.world = np.repeat(np.arange(self.n_worlds), counts).astype(np.int32)
        self.positions = np.concatenate([w.positions for w in worlds])
        self.velocities = np.concatenate([w.velocities for w in worlds])
        self.spins = np.concatenate([w.spins for w in worlds])
        self.box_lo = np.array([w.box[0] for w in worlds])
        self.box_hi = np.array([w.box[1] for w in worlds])

    def world_slice(self, w: int) -> slice:
        if not 0 <= w < self.n_worlds:
            raise ValueError(f"world index {w!r} out of range 0..{self.n_worlds - 1}")
        return slice(int(self.world_start[w]), int(self.world_start[w + 1]))

    # contact parameters, as the kernels take them (the fields of
    # demwarp.contact's sub-models)
    def pair_law_values(self, w: int) -> dict:
        """The particle-particle parameters of world ``w``, with its body forces."""
        world = self.worlds[w]
        values = _law_values(world.law, world.material, world.material, cohesion=True)
        values.update(air_drag=world.body.air_drag)
        return values

    def wall_law_values(self, w: int, k: int) -> dict:
        world = self.worlds[w]
        if k >= len(world.walls):
            return _law_values(world.wall_law, world.material, world.material,
                               cohesion=world.wall_law.cohesion)
        wall = world.walls[k]
        law = wall.law if wall.law is not None else world.wall_law
        other = wall.material if wall.material is not None else world.material
        return _law_values(law, world.material, other, cohesion=law.cohesion)


def _law_values(law: ContactLaw, a: Material, b: Material, cohesion: bool) -> dict:
    values = dict(effective_youngs=effective_youngs(a, b), effective_shear=effective_shear(a, b),
                  beta=law.beta, restitution=law.restitution, mu_s=law.mu_s, mu_r=law.mu_r,
                  ced=law.ced if cohesion else 0.0, restitution_slope=law.restitution_slope,
                  rolling_damping=law.rolling_damping, cohesion_range=law.cohesion_range,
                  air_drag=0.0)
    values.update(law.extra)
    return values


def lattice_fill(n: int, diameters: np.ndarray, *, center_xy=(0.0, 0.0), radius: float,
                 z0: float, rng: np.random.Generator, jitter: float = 0.1,
                 gap: float = 1.05) -> np.ndarray:
    """Positions for ``n`` spheres of the given diameters on a jittered cubic lattice
    inside a vertical cylinder (centre ``center_xy``, ``radius``) from height ``z0`` up,
    none overlapping another or the cylinder: the loose start of a pour.  The lattice
    spacing is ``gap`` times the largest diameter; the order of the spheres is shuffled
    by ``rng`` so that sizes are mixed."""
    if n < 0:
        raise ValueError(f"particle count must be >= 0, got {n!r}")
    d = np.asarray(diameters, float)
    if d.size != n:
        raise ValueError(f"{n} particles but {d.size} diameters")
    if n == 0:
        return np.zeros((0, 3))
    a = gap * float(d.max()) * (1.0 + 2.0 * jitter)
    half = float(d.max()) / 2.0
    m = int(np.floor((radius - half) / a))
    if m < 0:
        raise ValueError(f"cylinder radius {radius!r} m is smaller than one particle")
    g = np.arange(-m, m + 1) * a
    gx, gy = np.meshgrid(g, g, indexing="ij")
    keep = np.hypot(gx, gy) <= radius - half - math.sqrt(2.0) * jitter * a
    layer = np.stack([gx[keep], gy[keep]], axis=1)
    if len(layer) == 0:
        raise ValueError(f"cylinder radius {radius!r} m holds no lattice site")
    layers = int(np.ceil(n / len(layer)))
    pts = np.concatenate([np.column_stack([layer, np.full(len(layer), z0 + half + k * a)])
                          for k in range(layers)])[:n]
    pts[:, :2] += np.asarray(center_xy, float)
    pts += rng.uniform(-jitter * a, jitter * a, size=pts.shape) * [1, 1, 0]
    return pts
