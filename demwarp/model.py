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

from . import clumps, contact
from .materials import (BodyForces, ContactLaw, Material, effective_shear, effective_youngs,
                        get_material, wall_law_from)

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


@dataclass(frozen=True)
class Motion:
    """A change of a wall's motion at simulated time ``time`` [s]: from then on it
    translates at ``velocity`` [m/s] and spins at ``rpm`` about its own axis (None
    keeps the current value)."""

    time: float
    velocity: tuple | None = None
    rpm: float | None = None

    def __post_init__(self):
        t = float(self.time)
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"motion time must be >= 0 s, got {self.time!r}")
        if self.velocity is not None:
            object.__setattr__(self, "velocity", tuple(_vec("motion velocity", self.velocity)))
        if self.rpm is not None and not math.isfinite(float(self.rpm)):
            raise ValueError(f"motion rpm must be finite, got {self.rpm!r}")


def spin_up(rpm: float, duration: float, start: float = 0.0, steps: int = 20) -> tuple:
    """A schedule that takes a wall's spin from rest to ``rpm`` over ``duration`` [s]
    from ``start``, as a staircase of ``steps`` equal rises (each at the middle of its
    interval, so the mean spin follows the ramp)."""
    if not (duration > 0 and int(steps) >= 1):
        raise ValueError(f"spin-up needs duration > 0 s and steps >= 1, got "
                         f"{duration!r}, {steps!r}")
    return tuple(Motion(start + duration * (k + 0.5) / steps, rpm=rpm * (k + 1) / steps)
                 for k in range(int(steps)))


WALL_KINDS = ("annulus", "cylinder", "cone", "rectangle")


@dataclass
class Wall:
    """An analytic wall.  Build with :meth:`plane`, :meth:`disc`, :meth:`cylinder`,
    :meth:`cone`, :meth:`rectangle` (or :meth:`box`, five rectangles).

    ``velocity`` [m/s] translates it; ``rpm`` spins it about its own axis (normal for a
    plane, disc or rectangle) through ``origin``; for the axisymmetric shapes the spin
    changes only the surface velocity, a rectangle turns in its plane.  ``schedule``:
    :class:`Motion` changes at set times (a plug that starts sliding at t0, a drum that
    spins up, a cone lifted at a set speed).  ``material`` (a Material or a name of
    :data:`demwarp.materials.MATERIALS`) gives the wall's elastic properties, and
    ``law`` its particle-wall contact parameters (default: the world's wall law).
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
    material: Material | str | None = None
    name: str = ""
    top_radius: float = 0.0
    tangent: np.ndarray | None = None
    half_width: float = 0.0
    half_height: float = 0.0
    schedule: tuple = ()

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

    @classmethod
    def cone(cls, base, axis, radius: float, top_radius: float, length: float, **kw) -> "Wall":
        """A cone frustum shell: radius ``radius`` at ``base``, ``top_radius`` at
        ``base + length * axis`` (a funnel or a hopper; either radius may be 0 for a
        full cone).  Both sides act; its two rims are contact edges."""
        return cls("cone", _vec("base", base), _unit("axis", axis), radius=radius,
                   top_radius=top_radius, length=length, **kw)

    @classmethod
    def rectangle(cls, center, normal, tangent, width: float, height: float, **kw) -> "Wall":
        """A finite rectangle (a plate or a gate, at any orientation): ``width`` [m]
        along ``tangent`` (made perpendicular to ``normal``), ``height`` along
        normal x tangent.  Both sides act; its edges are contact edges."""
        n = _unit("normal", normal)
        t = _vec("tangent", tangent)
        t = t - (t @ n) * n
        if np.linalg.norm(t) < 1e-12:
            raise ValueError(f"rectangle tangent {tangent!r} is parallel to its normal")
        return cls("rectangle", _vec("center", center), n, tangent=t / np.linalg.norm(t),
                   half_width=0.5 * float(width), half_height=0.5 * float(height), **kw)

    @classmethod
    def box(cls, center, size, **kw) -> list:
        """An open-topped box of inner ``size`` (x, y, z) [m] standing with its floor's
        centre at ``center``: floor and four sides, five rectangles named ``floor``,
        ``x-``, ``x+``, ``y-``, ``y+``."""
        c = _vec("box center", center)
        sx, sy, sz = (float(v) for v in _vec("box size", size))
        if min(sx, sy, sz) <= 0:
            raise ValueError(f"box size must be > 0 m each, got {size!r}")
        ez = np.array([0.0, 0.0, 1.0])
        mid = c + 0.5 * sz * ez
        return [cls.rectangle(c, ez, (1, 0, 0), sx, sy, name="floor", **kw),
                cls.rectangle(mid - [0.5 * sx, 0, 0], (1, 0, 0), (0, 1, 0), sy, sz,
                              name="x-", **kw),
                cls.rectangle(mid + [0.5 * sx, 0, 0], (-1, 0, 0), (0, 1, 0), sy, sz,
                              name="x+", **kw),
                cls.rectangle(mid - [0, 0.5 * sy, 0], (0, 1, 0), (1, 0, 0), sx, sz,
                              name="y-", **kw),
                cls.rectangle(mid + [0, 0.5 * sy, 0], (0, -1, 0), (1, 0, 0), sx, sz,
                              name="y+", **kw)]

    def __post_init__(self):
        self.origin = _vec("wall origin", self.origin)
        self.axis = _unit("wall axis", self.axis)
        self.velocity = _vec("wall velocity", self.velocity)
        label = self.name or self.kind
        if self.kind not in WALL_KINDS:
            raise ValueError(f"wall kind must be one of {', '.join(WALL_KINDS)}, got "
                             f"{self.kind!r}")
        if isinstance(self.material, str):
            self.material = get_material(self.material)
        for key in ("radius", "inner_radius", "length", "rpm", "top_radius", "half_width",
                    "half_height"):
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise ValueError(f"wall {label}: {key} must be finite, got {v!r}")
        self.schedule = tuple(sorted(self.schedule, key=lambda m: m.time))
        for m in self.schedule:
            if not isinstance(m, Motion):
                raise ValueError(f"wall {label}: schedule entries must be Motion, got {m!r}")
        if self.kind == "rectangle":
            if self.tangent is None:
                raise ValueError(f"wall {label}: a rectangle needs a tangent")
            self.tangent = _unit("wall tangent", self.tangent)
            if abs(self.tangent @ self.axis) > 1e-9:
                raise ValueError(f"wall {label}: tangent must be perpendicular to the normal")
            if not (self.half_width > 0 and self.half_height > 0):
                raise ValueError(f"wall {label}: rectangle width and height must be > 0 m, "
                                 f"got {2 * self.half_width!r}, {2 * self.half_height!r}")
            return
        if self.kind == "cone":
            if not (self.radius >= 0 and self.top_radius >= 0
                    and self.radius + self.top_radius > 0):
                raise ValueError(f"wall {label}: cone radii must be >= 0 m and not both 0, "
                                 f"got {self.radius!r}, {self.top_radius!r}")
            if self.length <= 0:
                raise ValueError(f"wall {label}: cone length must be > 0 m, got {self.length!r}")
            return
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

    def closest_points(self, p: np.ndarray) -> np.ndarray:
        """Closest points of the wall surface to points p (n x 3), host-side (for
        checks; the kernels' ``wall_closest_point`` is the same geometry)."""
        p = np.atleast_2d(np.asarray(p, float))
        rel = p - self.origin
        if self.kind == "rectangle":
            side = np.cross(self.axis, self.tangent)
            s = np.clip(rel @ self.tangent, -self.half_width, self.half_width)
            t = np.clip(rel @ side, -self.half_height, self.half_height)
            return self.origin + s[:, None] * self.tangent + t[:, None] * side
        h = rel @ self.axis
        radial = rel - h[:, None] * self.axis
        rho = np.sqrt(np.einsum("ij,ij->i", radial, radial))
        on_axis = rho <= 0
        e = radial / np.where(on_axis, 1.0, rho)[:, None]
        if on_axis.any():    # a point on the axis: any radial direction will do
            other = np.array([0.0, 1.0, 0.0]) if abs(self.axis[0]) > 0.9 else np.array([1.0, 0, 0])
            fallback = np.cross(self.axis, other)
            e[on_axis] = fallback / np.linalg.norm(fallback)
        if self.kind == "annulus":
            hq, rq = np.zeros_like(h), np.clip(rho, self.inner_radius, self.radius)
        elif self.kind == "cylinder":
            hq, rq = np.clip(h, 0.0, self.length), np.full_like(h, self.radius)
        else:
            dr = self.top_radius - self.radius
            t = np.clip(((rho - self.radius) * dr + h * self.length) / (dr**2 + self.length**2),
                        0.0, 1.0)
            hq, rq = t * self.length, self.radius + t * dr
        return self.origin + hq[:, None] * self.axis + rq[:, None] * e

    def surface_point_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points p (n x 3) to the wall surface (host-side, for checks)."""
        p = np.atleast_2d(np.asarray(p, float))
        d = p - self.closest_points(p)
        return np.sqrt(np.einsum("ij,ij->i", d, d))

    def same_surface(self, other: "Wall") -> bool:
        if self.kind != other.kind or abs(abs(self.axis @ other.axis) - 1) > 1e-9:
            return False
        d = other.origin - self.origin
        if self.kind == "rectangle":
            return (np.linalg.norm(d) < 1e-12 and abs(abs(self.tangent @ other.tangent) - 1) < 1e-9
                    and math.isclose(self.half_width, other.half_width)
                    and math.isclose(self.half_height, other.half_height))
        if self.kind == "annulus":
            return (abs(d @ self.axis) < 1e-12 and math.isclose(self.radius, other.radius)
                    and math.isclose(self.inner_radius, other.inner_radius))
        off_axis = d - (d @ self.axis) * self.axis
        return (np.linalg.norm(off_axis) < 1e-12 and math.isclose(self.radius, other.radius)
                and np.linalg.norm(d) < 1e-12 and math.isclose(self.length, other.length)
                and math.isclose(self.top_radius, other.top_radius))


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
    clump: "Clumps | None" = None


@dataclass
class Clumps:
    """The rigid bodies of a world of clumps: the template, and per body its centre of
    mass, volume-equivalent radius, orientation (x, y, z, w), velocity and angular
    velocity (the world's ``positions`` and ``radii`` are then the member spheres', body
    after body)."""

    template: clumps.Clump
    positions: np.ndarray
    radii: np.ndarray
    orientations: np.ndarray
    velocities: np.ndarray
    spins: np.ndarray

    def members(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Member positions, radii, velocities and spins, body after body."""
        t = self.template
        n, k = len(self.radii), t.n_spheres
        d = 2.0 * self.radii
        offsets = clumps.rotate(np.repeat(self.orientations, k, axis=0),
                                np.tile(t.offsets, (n, 1)) * np.repeat(d, k)[:, None])
        spins = np.repeat(self.spins, k, axis=0)
        x = np.repeat(self.positions, k, axis=0) + offsets
        v = np.repeat(self.velocities, k, axis=0) + np.cross(spins, offsets)
        return x, np.outer(d, t.radii).ravel(), v, spins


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
                  wall_overlap: float = 0.05, body: BodyForces | None = None,
                  shape: clumps.Clump | None = None, orientations=None) -> int:
        """Add a world and return its index.

        positions (n x 3) [m] and radii (n) [m] of its particles, relative to the world's
        own origin; ``box`` = (lo, hi) corners of the sink box: particles that leave it are
        removed and counted.  ``wall_law`` defaults to ``law`` without wall cohesion (the
        reference twins' choice).  ``body``: the world's body forces beside gravity
        (:class:`BodyForces`, default none).  A particle overlapping a wall by more than
        ``wall_overlap`` of its radius is refused as a placement error (a bed taken from a
        settled, loaded state may pass a larger tolerance).

        ``shape``: a :class:`demwarp.clumps.Clump` template (default, or one of a single
        sphere: spheres).  Each particle is then a rigid clump: ``positions`` are the
        centres of mass, ``radii`` the volume-equivalent radii, ``velocities`` and
        ``spins`` the bodies' (spins about the centre of mass, in the world frame), and
        ``orientations`` (n x 4, x y z w; default the template's own frame) turn the
        template.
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
        v = np.zeros_like(x) if velocities is None else np.asarray(velocities, float)
        s = np.zeros_like(x) if spins is None else np.asarray(spins, float)
        if v.shape != x.shape or s.shape != x.shape:
            raise ValueError(f"world {w}: velocities and spins must have shape {x.shape}")
        bodies = None
        if shape is not None and not shape.is_sphere:
            q = np.tile([0.0, 0.0, 0.0, 1.0], (len(r), 1)) if orientations is None \
                else np.asarray(orientations, float)
            if q.shape != (len(r), 4) or not np.all(np.isfinite(q)):
                raise ValueError(f"world {w}: orientations must be {len(r)} finite "
                                 f"quaternions (n x 4), got shape {q.shape}")
            norm = np.linalg.norm(q, axis=1)
            if np.any(norm < 1e-12):
                raise ValueError(f"world {w}: orientation of particle "
                                 f"{int(np.argmin(norm))} is a zero quaternion")
            bodies = Clumps(shape, x, r, q / norm[:, None], v, s)
            x, r, v, s = bodies.members()
        per_body = 1 if bodies is None else shape.n_spheres
        for k, wall in enumerate(walls):
            if x.shape[0]:
                gap = wall.surface_point_distance(x) - r
                p = int(np.argmin(gap))
                if gap[p] < -wall_overlap * r[p]:
                    raise ValueError(
                        f"world {w}: particle {p // per_body} at {x[p].tolist()} overlaps "
                        f"wall {k} "
                        f"({wall.name or wall.kind}) by {-gap[p]:.3g} m "
                        f"({-gap[p] / r[p]:.0%} of its radius)")
        self.worlds.append(World(x, r, material, law, walls, (lo, hi),
                                 wall_law if wall_law is not None else wall_law_from(law),
                                 v, s, label, BodyForces() if body is None else body, bodies))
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
    contact sub-model of each family, :func:`demwarp.contact.select`), ``clumped``
    (whether some world has clumps: then the per-particle arrays hold the member
    spheres, and :meth:`_pack_bodies` adds the bodies' arrays).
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
        self.clumped = any(w.clump is not None for w in worlds)
        if self.clumped:
            self._pack_bodies()
        self.positions = np.concatenate([w.positions for w in worlds])
        self.velocities = np.concatenate([w.velocities for w in worlds])
        self.spins = np.concatenate([w.spins for w in worlds])
        self.box_lo = np.array([w.box[0] for w in worlds])
        self.box_hi = np.array([w.box[1] for w in worlds])

    def _pack_bodies(self):
        """The rigid bodies of a model with clumps (a sphere of a world without is a body
        of one member): ``n_bodies``, ``body_start`` (first member of each body, members
        contiguous), ``body_of`` (per member), ``body_world``, ``body_mass``,
        ``body_inertia`` (principal moments, n_bodies x 3), ``body_positions``,
        ``body_orientations``, ``body_velocities``, ``body_spins``, ``body_radius``
        (volume-equivalent), ``member_offsets`` (body frame) and ``world_body_start``.
        ``mass`` is then each member's share of its body's mass (by r^3), so that masses
        summed over members are the bodies'."""
        sizes, x, q, v, s, rb, mb, ib, off = [], [], [], [], [], [], [], [], []
        for w in self.worlds:
            rho = w.material.density
            c = w.clump
            if c is None:
                n = len(w.radii)
                sizes.append(np.ones(n, int))
                x.append(w.positions)
                q.append(np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
                v.append(w.velocities)
                s.append(w.spins)
                rb.append(w.radii)
                m = rho * 4.0 / 3.0 * math.pi * w.radii**3
                mb.append(m)
                ib.append(np.repeat((0.4 * m * w.radii**2)[:, None], 3, axis=1))
                off.append(np.zeros((n, 3)))
                continue
            t, n = c.template, len(c.radii)
            d = 2.0 * c.radii
            sizes.append(np.full(n, t.n_spheres))
            x.append(c.positions)
            q.append(c.orientations)
            v.append(c.velocities)
            s.append(c.spins)
            rb.append(c.radii)
            m = rho * math.pi / 6.0 * d**3
            mb.append(m)
            ib.append(np.outer(m * d * d, t.inertia))
            off.append((t.offsets[None] * d[:, None, None]).reshape(-1, 3))
        sizes = np.concatenate(sizes)
        self.n_bodies = len(sizes)
        self.body_start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
        self.body_of = np.repeat(np.arange(self.n_bodies), sizes).astype(np.int32)
        self.body_world = self.world[self.body_start[:-1]]
        self.world_body_start = np.searchsorted(self.body_start, self.world_start).astype(np.int64)
        self.body_positions = np.concatenate(x)
        self.body_orientations = np.concatenate(q)
        self.body_velocities = np.concatenate(v)
        self.body_spins = np.concatenate(s)
        self.body_radius = np.concatenate(rb)
        self.body_mass = np.concatenate(mb)
        self.body_inertia = np.concatenate(ib)
        self.member_offsets = np.concatenate(off)
        cube = self.radius**3
        share = cube / np.bincount(self.body_of, cube)[self.body_of]
        self.mass = self.body_mass[self.body_of] * share

    def particle_slice(self, w: int) -> slice:
        """World ``w``'s rows of per-particle arrays: its spheres, or of a model with
        clumps its bodies (as :meth:`demwarp.simulation.Simulation.bodies` lists them)."""
        sl = self.world_slice(w)
        if self.clumped:
            return slice(int(self.world_body_start[w]), int(self.world_body_start[w + 1]))
        return sl

    def particle_count(self, w: int) -> int:
        """Particles of world ``w``: its spheres, or its clumps (not their members)."""
        sl = self.particle_slice(w)
        return sl.stop - sl.start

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
                  surface_energy=law.surface_energy, air_drag=0.0)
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
